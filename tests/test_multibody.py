"""Models from Drake systems: f and g equal the plant's own dynamics; bad plants are refused."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.math import cos as math_cos
from pydrake.math import sin as math_sin
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
)
from pydrake.symbolic import Variable, cos, sin
from pydrake.systems.framework import DiagramBuilder, LeafSystem, LeafSystem_
from pydrake.systems.primitives import SymbolicVectorSystem
from pydrake.systems.scalar_conversion import TemplateSystem

from hocbf_drake import HOCBF, ClassK, ControlAffineModel
from hocbf_drake.compile import compile_expressions
from hocbf_drake.multibody import MultibodyModel, model_from_system
from hocbf_drake.systems import ControlAffinePlant, HocbfClfController

CART_POLE = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
ACROBOT = "package://drake/examples/acrobot/Acrobot.urdf"
LINEAR = [ClassK.linear(1.0), ClassK.linear(1.0)]


def parsed_plant(url, *, shoulder_actuator=False, configure=None):
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromUrl(url)
    if shoulder_actuator:
        plant.AddJointActuator("shoulder", plant.GetJointByName("shoulder"))
    if configure is not None:
        configure(plant)
    plant.Finalize()
    return plant


def chain_plant(links, time_step=0.0):
    """A planar chain of `links` actuated revolute joints, built in code (continuous, or
    discrete of `time_step`)."""
    plant = MultibodyPlant(time_step=time_step)
    parent = plant.world_body()
    for i in range(links):
        inertia = RotationalInertia(0.1 + 0.01 * i, 0.1 + 0.02 * i, 0.08)
        body = plant.AddRigidBody(f"link{i}", SpatialInertia.MakeFromCentralInertia(
            1.0 + 0.3 * i, [0.0, 0.0, -0.5], inertia))
        frame = parent.body_frame() if i == 0 else plant.AddFrame(FixedOffsetFrame(
            f"end{i}", parent.body_frame(), RigidTransform([0.0, 0.0, -1.0])))
        joint = plant.AddJoint(RevoluteJoint(f"joint{i}", frame, body.body_frame(),
                                             [0.0, 1.0, 0.0], damping=0.05 * (i + 1)))
        plant.AddJointActuator(f"motor{i}", joint)
        parent = body
    plant.Finalize()
    return plant


def compiled_dynamics(model):
    """xdot(x, u) from the model's f and g, compiled."""
    n, q = model.num_states, model.num_controls
    fn = compile_expressions([*model.f, *model.g.reshape(-1)], model.argument_groups())

    def xdot(x, u):
        out = np.array(fn(list(x), [], []))
        return out[:n] + out[n:].reshape(n, q) @ np.asarray(u)

    return xdot


def plant_xdot(plant, context, x, u):
    context.SetContinuousState(x)
    plant.get_actuation_input_port().FixValue(context, u)
    return plant.EvalTimeDerivatives(context).CopyToVector()


def _rotor_and_limits(plant):
    actuator = plant.get_mutable_joint_actuator(plant.GetJointActuatorIndices()[0])
    actuator.set_default_rotor_inertia(0.05)
    actuator.set_default_gear_ratio(4.0)
    actuator.set_effort_limit(20.0)


PLANTS = {
    "cart_pole": lambda: parsed_plant(CART_POLE),
    "acrobot": lambda: parsed_plant(ACROBOT),
    "two_link_arm": lambda: parsed_plant(ACROBOT, shoulder_actuator=True),
    "acrobot_rotor_inertia_effort_limit": lambda: parsed_plant(
        ACROBOT, configure=_rotor_and_limits),
    "chain3": lambda: chain_plant(3),
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_f_and_g_equal_the_plants_forward_dynamics(name):
    plant = PLANTS[name]()
    mb = MultibodyModel(route="symbolic", plant=plant)
    model = mb.model
    assert model.num_states == plant.num_multibody_states()
    assert model.num_controls == plant.num_actuators()
    xdot = compiled_dynamics(model)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(7)
    limit = np.where(np.isfinite(model.u_max), model.u_max, 30.0)
    for _ in range(50):
        x = rng.uniform(-np.pi, np.pi, model.num_states) * np.r_[
            np.ones(plant.num_positions()), 2.0 * np.ones(plant.num_velocities())]
        u = rng.uniform(-limit, limit)
        expected = plant_xdot(plant, context, x, u)
        np.testing.assert_allclose(xdot(x, u), expected, rtol=0.0,
                                   atol=1e-9 * (1.0 + np.abs(expected).max()))


def test_state_and_control_order_follow_the_plant_ports():
    plant = parsed_plant(ACROBOT, shoulder_actuator=True)
    mb = MultibodyModel(route="symbolic", plant=plant)
    names = [v.get_name() for v in mb.model.state]
    assert names == plant.GetStateNames(add_model_instance_prefix=False)
    assert [v.get_name() for v in mb.control] == ["u_elbow", "u_shoulder"]
    assert mb.position("shoulder").EqualTo(mb.model.state[0])
    assert mb.position("elbow").EqualTo(mb.model.state[1])
    assert mb.velocity("elbow").EqualTo(mb.model.state[3])
    # the elbow actuator (index 0) drives v[1], the shoulder (index 1) v[0]
    context = plant.CreateDefaultContext()
    x = np.array([0.3, -0.4, 0.2, 0.1])
    base = plant_xdot(plant, context, x, [0.0, 0.0])
    only_elbow = plant_xdot(plant, context, x, [1.0, 0.0])
    g = compile_expressions(mb.model.g.reshape(-1), mb.model.argument_groups())
    np.testing.assert_allclose(np.array(g(list(x), [], [])).reshape(4, 2)[:, 0],
                               only_elbow - base, atol=1e-12)


def test_plant_context_parameters_are_used():
    plant = parsed_plant(CART_POLE)
    context = plant.CreateDefaultContext()
    plant.GetBodyByName("Cart").SetMass(context, 4.0)
    model = MultibodyModel(route="symbolic", plant=plant, plant_context=context).model
    default = MultibodyModel(route="symbolic", plant=plant).model
    x, u = np.array([0.1, 0.5, -0.2, 0.3]), np.array([3.0])
    np.testing.assert_allclose(compiled_dynamics(model)(x, u),
                               plant_xdot(plant, context, x, u), atol=1e-12)
    assert not np.allclose(compiled_dynamics(default)(x, u), compiled_dynamics(model)(x, u))


def test_bounds_default_to_effort_limits_and_may_not_exceed_them():
    plant = parsed_plant(ACROBOT, configure=_rotor_and_limits)
    model = MultibodyModel(route="symbolic", plant=plant).model
    np.testing.assert_array_equal(model.u_min, [-20.0])
    np.testing.assert_array_equal(model.u_max, [20.0])
    tighter = MultibodyModel(route="symbolic", plant=plant, u_min=-5.0, u_max=8.0).model
    np.testing.assert_array_equal([tighter.u_min[0], tighter.u_max[0]], [-5.0, 8.0])
    with pytest.raises(ValueError, match=r"'elbow' exceeds its effort limit 20.0"):
        MultibodyModel(route="symbolic", plant=plant, u_max=25.0)
    free = MultibodyModel(route="symbolic", plant=parsed_plant(CART_POLE)).model
    assert free.u_min[0] == -np.inf and free.u_max[0] == np.inf


def test_position_barriers_have_relative_degree_two():
    plant = parsed_plant(ACROBOT, shoulder_actuator=True)
    mb = MultibodyModel(route="symbolic", plant=plant)
    limits = mb.joint_limit_hocbfs("elbow", lower=-1.0, upper=1.2, class_k=LINEAR)
    assert [h.name for h in limits] == ["elbow_lower", "elbow_upper"]
    assert [h.relative_degree for h in limits] == [2, 2]
    x = np.array([0.2, 0.5, 0.0, 0.0])
    np.testing.assert_allclose([h.evaluate(x).psi[0] for h in limits], [1.5, 0.7])
    hand = mb.frame_position("hand")
    wall = HOCBF(mb.model, hand[0] + 2.5, class_k=LINEAR, name="wall")
    assert wall.relative_degree == 2
    # the underactuated acrobot: the shoulder limit still has relative degree 2
    acrobot = MultibodyModel(route="symbolic", plant=parsed_plant(ACROBOT))
    (shoulder,) = acrobot.joint_limit_hocbfs("shoulder", upper=1.0, lower=-np.inf,
                                              class_k=LINEAR)
    assert shoulder.relative_degree == 2


def test_frame_position_matches_the_plants_kinematics():
    plant = parsed_plant(ACROBOT)
    mb = MultibodyModel(route="symbolic", plant=plant)
    point = [0.1, 0.0, -0.3]
    p = compile_expressions(mb.frame_position("hand", point), mb.model.argument_groups())
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("hand")
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 2)
        plant.SetPositions(context, q)
        expected = plant.CalcPointsPositions(context, frame, np.array(point).reshape(3, 1),
                                             plant.world_frame()).reshape(-1)
        np.testing.assert_allclose(p([*q, 0.0, 0.0], [], []), expected, atol=1e-12)


def test_joint_limit_margin_moves_the_barriers_inside():
    mb = MultibodyModel(route="symbolic", plant=parsed_plant(CART_POLE))
    low, high = mb.joint_limit_hocbfs("CartSlider", lower=-1.0, upper=1.0, margin=0.1,
                                      class_k=LINEAR)
    x = np.array([0.5, 0.0, 0.0, 0.0])
    assert low.evaluate(x).psi[0] == pytest.approx(1.4)
    assert high.evaluate(x).psi[0] == pytest.approx(0.4)
    with pytest.raises(ValueError, match=r"margin=-0\.1"):
        mb.joint_limit_hocbfs("CartSlider", lower=-1.0, upper=1.0, margin=-0.1,
                              class_k=LINEAR)
    with pytest.raises(ValueError, match="no finite limit"):
        mb.joint_limit_hocbfs("PolePin", class_k=LINEAR)
    with pytest.raises(ValueError, match="no joint named 'Rail'"):
        mb.position("Rail")


@pytest.mark.parametrize("route", ["numeric", "symbolic"])
def test_the_model_takes_the_name_given(route):
    plant = parsed_plant(CART_POLE)
    plant.set_name("cart_pole_plant")
    assert MultibodyModel(route=route, plant=plant).model.name == "cart_pole_plant"
    model = MultibodyModel(route=route, plant=plant, name="cart").model
    assert model.name == "cart"
    with pytest.raises(ValueError, match="than 'cart'"):  # the name in the messages
        HocbfClfController(model=model, dt=0.1, hocbfs=MultibodyModel(
            route=route, plant=plant).joint_limit_hocbfs("CartSlider", lower=-1.0, upper=1.0,
                                                         class_k=LINEAR))


@pytest.mark.parametrize("method", ["joint_limit_hocbfs", "plant_hocbf"])
def test_hocbf_arguments_reach_the_symbolic_routes_barriers(method):
    """state_samples (an HOCBF argument) bounds where the relative degree is sought. The
    pole's L_g L_f b = -(M^-1 B)_pole = -m_p l cos(theta) / det M vanishes with the pole
    horizontal: sampled only there, no relative degree is found; sampled as by default, 2."""
    mb = MultibodyModel(route="symbolic", plant=parsed_plant(CART_POLE))
    horizontal = [0.2, np.pi / 2, 0.3, -0.4]

    def barrier(**kwargs):
        if method == "plant_hocbf":
            return mb.plant_hocbf(lambda plant, context: plant.GetPositions(context)[1] + 3.0,
                                  class_k=LINEAR, **kwargs)
        return mb.joint_limit_hocbfs("PolePin", lower=-3.0, upper=3.0, class_k=LINEAR,
                                     **kwargs)[0]

    with pytest.raises(ValueError, match=r"relative degree .* was not found"):
        barrier(state_samples=(horizontal, horizontal))
    found = barrier()
    assert found.relative_degree == 2
    assert abs(found.evaluate(horizontal).a[0]) < 1e-15  # it does vanish there


# --- bad plants ---------------------------------------------------------------


def test_discrete_unfinalized_unactuated_and_scene_graph_plants_are_refused():
    discrete = MultibodyPlant(time_step=0.01)
    Parser(discrete).AddModelsFromUrl(ACROBOT)
    discrete.Finalize()
    with pytest.raises(ValueError, match=r"is discrete \(time_step=0.01\)"):
        MultibodyModel(route="symbolic", plant=discrete)
    unfinalized = MultibodyPlant(time_step=0.0)
    Parser(unfinalized).AddModelsFromUrl(ACROBOT)
    with pytest.raises(ValueError, match="is not finalized"):
        MultibodyModel(route="symbolic", plant=unfinalized)
    pendulum = MultibodyPlant(time_step=0.0)
    Parser(pendulum).AddModelsFromUrl("package://drake/examples/pendulum/Pendulum.urdf")
    pendulum.RemoveAllJointActuatorEffortLimits()
    for index in list(pendulum.GetJointActuatorIndices()):
        pendulum.RemoveJointActuator(pendulum.get_joint_actuator(index))
    pendulum.Finalize()
    with pytest.raises(ValueError, match="has no actuators"):
        MultibodyModel(route="symbolic", plant=pendulum)
    builder = DiagramBuilder()
    with_geometry, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(with_geometry).AddModelsFromUrl(ACROBOT)
    with_geometry.Finalize()
    with pytest.raises(ValueError, match="registered with a SceneGraph"):
        MultibodyModel(route="symbolic", plant=with_geometry)


class _NumericOnly(LeafSystem):
    """A Python LeafSystem without scalar conversion."""

    def __init__(self):
        super().__init__()
        self.DeclareContinuousState(1)
        self.DeclareVectorInputPort("u", 1)

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, self.get_input_port().Eval(context)[0])


def test_a_system_without_symbolic_conversion_gets_a_clear_error():
    system = _NumericOnly()
    system.set_name("my_numeric_plant")
    with pytest.raises(ValueError, match=r"'my_numeric_plant' \(_NumericOnly\) cannot be "
                                         r"converted to symbolic.*TemplateSystem"):
        model_from_system(system)


def test_dynamics_not_affine_in_the_input_get_a_clear_error():
    x, u = Variable("x"), Variable("u")
    system = SymbolicVectorSystem(state=[x], input=[u], dynamics=[u**2])
    system.set_name("squared_input")
    with pytest.raises(ValueError, match=r"'squared_input'.*not affine.*not control affine"):
        model_from_system(system)
    system = SymbolicVectorSystem(state=[x], input=[u], dynamics=[sin(u) + x])
    with pytest.raises(ValueError, match="not control affine"):
        model_from_system(system)


def test_port_and_state_problems_get_clear_errors():
    x, u = Variable("x"), Variable("u")
    system = SymbolicVectorSystem(state=[x], input=[u], dynamics=[u])
    with pytest.raises(ValueError, match="input_port=5 is not an input port"):
        model_from_system(system, input_port=5)
    with pytest.raises(ValueError, match="no input port named 'torque'"):
        model_from_system(system, input_port="torque")
    with pytest.raises(ValueError, match="does not belong to the system"):
        model_from_system(system, input_port=_NumericOnly().get_input_port())
    discrete = SymbolicVectorSystem(state=[x], input=[u], dynamics=[x + u], time_period=0.1)
    with pytest.raises(ValueError, match="discrete or abstract state"):
        model_from_system(discrete)


# --- any symbolic LeafSystem ---------------------------------------------------


def test_symbolic_vector_system_gives_its_f_and_g():
    x, v, u = Variable("x"), Variable("v"), Variable("u")
    # a nested quotient: Drake's derivative keeps `u * (0 / ...)` terms in d/du
    mass = 1.0 + x**2 / (2.0 + x**2)
    system = SymbolicVectorSystem(state=[x, v], input=[u],
                                  dynamics=[v, (u - 0.5 * v - sin(x)) / mass])
    model = model_from_system(system, u_min=-2.0, u_max=2.0)
    fn = compiled_dynamics(model)
    for xv, uu in [((0.3, -1.0), 0.7), ((-2.0, 0.5), -1.5), ((1.2, 0.0), 0.0)]:
        m = 1.0 + xv[0] ** 2 / (2.0 + xv[0] ** 2)
        expected = [xv[1], (uu - 0.5 * xv[1] - np.sin(xv[0])) / m]
        np.testing.assert_allclose(fn(xv, [uu]), expected, atol=1e-12)
    np.testing.assert_array_equal([model.u_min[0], model.u_max[0]], [-2.0, 2.0])
    assert model.time is None
    hocbf = HOCBF(model, 1.0 - model.state[0], class_k=LINEAR)
    assert hocbf.relative_degree == 2


def test_time_varying_system_keeps_its_time():
    x, u, t = Variable("x"), Variable("u"), Variable("t")
    system = SymbolicVectorSystem(time=t, state=[x], input=[u], dynamics=[-x + cos(t) * u])
    model = model_from_system(system)
    assert model.time is not None
    fn = compile_expressions([model.f[0], model.g[0, 0]], model.argument_groups())
    np.testing.assert_allclose(fn([0.4], [1.3], []), [-0.4, np.cos(1.3)], atol=1e-12)


def test_a_diagram_converts_too():
    x = Variable("x")
    model = ControlAffineModel(state=[x], f=[-x], g=[[2.0]])
    plant = ControlAffinePlant(model=model)
    again = model_from_system(plant)
    fn = compiled_dynamics(again)
    np.testing.assert_allclose(fn([0.5], [1.5]), [-0.5 + 3.0], atol=1e-12)


@TemplateSystem.define("_Unicycle_")
def _Unicycle_(T):

    class Impl(LeafSystem_[T]):
        """A user's TemplateSystem: x = (px, py, theta), u = (speed, turn rate)."""

        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareContinuousState(3)
            self.DeclareVectorInputPort("u", 2)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port().Eval(context)
            derivatives.get_mutable_vector().SetFromVector(
                [u[0] * math_cos(x[2]), u[0] * math_sin(x[2]), u[1]])

    return Impl


def test_a_users_template_system_converts():
    system = _Unicycle_[None]()
    model = model_from_system(system, u_min=[0.0, -1.0], u_max=[2.0, 1.0])
    fn = compiled_dynamics(model)
    np.testing.assert_allclose(fn([1.0, 2.0, 0.3], [1.5, -0.2]),
                               [1.5 * np.cos(0.3), 1.5 * np.sin(0.3), -0.2], atol=1e-12)
    # a distance barrier: the speed enters its first derivative, relative degree 1
    px, py = model.state[0], model.state[1]
    h = HOCBF(model, (px - 3.0) ** 2 + (py - 2.0) ** 2 - 1.0, class_k=[ClassK.linear(1.0)])
    assert h.relative_degree == 1
