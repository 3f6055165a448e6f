"""The numeric route of MultibodyModel: f, g and rows equal the plant's own dynamics,
the symbolic route's rows and the simulated motion; bad input is refused by name."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import (
    ModelInstanceIndex,
    MultibodyForces,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from hocbf_drake import HOCBF, ClassK
from hocbf_drake.clf import CLF
from hocbf_drake.diagrams import add_safety_filter
from hocbf_drake.model import ControlAffineModel
from hocbf_drake.multibody import MultibodyModel, PlantModel
from hocbf_drake.multibody.arms import IIWA14_URDF
from hocbf_drake.multibody.numeric import PlantState
from hocbf_drake.qp import QpStatus
from hocbf_drake.systems.controller import HocbfClfController, InfeasibleQpError
from tests.plant_motion import constant_input_motion
from tests.test_multibody import (
    ACROBOT,
    CART_POLE,
    _rotor_and_limits,
    chain_plant,
    parsed_plant,
    plant_xdot,
)

# Non-linear class-K functions (q != 1), so the jets alpha_1' and alpha_2 are exercised.
POWER = [ClassK.power(1.5, 1.5), ClassK.power(2.0, 0.8)]
POWER_1 = [ClassK.power(2.0, 1.5)]
P1, P2 = 2.0, 3.0
LINEAR = [ClassK.linear(P1), ClassK.linear(P2)]


# --- plants -------------------------------------------------------------------


def add_iiwa(plant):
    """The shipped iiwa 14 URDF, iiwa_link_0 welded to the world; its model instance."""
    (instance,) = Parser(plant).AddModels(str(IIWA14_URDF))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", instance))
    return instance


def iiwa_plant():
    plant = MultibodyPlant(time_step=0.0)
    add_iiwa(plant)
    plant.Finalize()
    return plant


def chain_with_rotor():
    """chain_plant(3) (joint damping 0.05 i) with reflected rotor inertia on joint 0."""
    plant = chain_plant(3)
    _rotor_and_limits(plant)  # defaults changed after Finalize: new contexts take them
    return plant


def box_and_pendulum():
    """A free-floating box (quaternion: qdot != v) carrying an actuated pendulum."""
    plant = MultibodyPlant(time_step=0.0)
    box = plant.AddRigidBody("box", plant.AddModelInstance("box"), SpatialInertia(
        2.0, [0.0, 0.0, 0.0], UnitInertia.SolidBox(0.2, 0.3, 0.4)))
    link = plant.AddRigidBody("link", plant.AddModelInstance("pendulum"),
                              SpatialInertia.MakeFromCentralInertia(
                                  1.0, [0.0, 0.0, -0.5], RotationalInertia(0.1, 0.1, 0.02)))
    joint = plant.AddJoint(RevoluteJoint("pin", box.body_frame(), link.body_frame(),
                                         [0.0, 1.0, 0.0], damping=0.2))
    plant.AddJointActuator("motor", joint)
    plant.Finalize()
    return plant


PLANTS = {
    "cart_pole": lambda: parsed_plant(CART_POLE),
    "acrobot_with_shoulder_actuator": lambda: parsed_plant(ACROBOT, shoulder_actuator=True),
    "iiwa14": iiwa_plant,
    "chain3_damping_rotor_inertia": chain_with_rotor,
    "floating_box_and_pendulum": box_and_pendulum,
}


def random_state(plant, rng, speed=2.0, *, instance=None):
    """x = (q, v) (of the plant or an instance): q inside the joint limits, unit quaternions.

    Inside the limits, because a continuous plant adds joint-limit penalty forces
    beyond them, which no control-affine model has.
    """
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = rng.uniform(np.maximum(lower + 0.05, -np.pi), np.minimum(upper - 0.05, np.pi))
    for body in plant.GetFloatingBaseBodies():
        start = plant.get_body(body).floating_positions_start()
        q[start:start + 4] /= np.linalg.norm(q[start:start + 4])
    v = rng.uniform(-speed, speed, plant.num_velocities())
    if instance is None:
        return np.concatenate([q, v])
    return np.concatenate([plant.GetPositionsFromArray(instance, q),
                           plant.GetVelocitiesFromArray(instance, v)])


def random_control(model, rng, scale=30.0):
    """u inside the bounds (effort limits: the plant clamps beyond them)."""
    high = np.where(np.isfinite(model.u_max), model.u_max, scale)
    low = np.where(np.isfinite(model.u_min), model.u_min, -scale)
    return rng.uniform(low, high)


def assert_close(actual, expected, tol=1e-9):
    """|actual - expected| <= tol (1 + max |expected|), entrywise."""
    expected = np.asarray(expected, dtype=float)
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=tol * (1.0 + np.abs(expected).max(initial=0.0)))


# --- 1. f and g are the plant's own dynamics ------------------------------------


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_f_and_g_equal_the_plants_time_derivatives(name):
    plant = PLANTS[name]()
    mb = MultibodyModel(plant=plant)
    model = mb.model
    assert isinstance(model, PlantModel)
    assert model.num_states == plant.num_multibody_states()
    assert model.num_controls == plant.num_actuators()
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u = random_state(plant, rng), random_control(model, rng)
        f, g = model.dynamics_at(x)
        assert f.shape == (model.num_states,) and g.shape == (model.num_states, u.size)
        assert_close(f, plant_xdot(plant, context, x, np.zeros(u.size)))
        assert_close(f + g @ u, plant_xdot(plant, context, x, u))


def test_plant_context_parameters_are_taken():
    plant = parsed_plant(CART_POLE)
    context = plant.CreateDefaultContext()
    plant.GetBodyByName("Cart").SetMass(context, 4.0)
    model = MultibodyModel(plant=plant, plant_context=context).model
    x, u = np.array([0.1, 0.5, -0.2, 0.3]), np.array([3.0])
    f, g = model.dynamics_at(x)
    expected = plant_xdot(plant, context, x, u)
    assert_close(f + g @ u, expected)
    default = plant_xdot(plant, plant.CreateDefaultContext(), x, u)
    assert np.abs(default - expected).max() > 0.1  # the mass matters


def test_inverse_dynamics_split_is_gravity_minus_bias_minus_damping():
    """numeric.py: -CalcInverseDynamics(vdot = 0, force elements) = tau_g - C v - damping v."""
    plant = iiwa_plant()
    context = plant.CreateDefaultContext()
    damping = np.array([plant.get_joint(plant.get_joint_actuator(i).joint().index())
                        .GetDamping(context) for i in plant.GetJointActuatorIndices()])
    np.testing.assert_array_equal(damping, np.full(7, 0.5))
    forces = MultibodyForces(plant)
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = random_state(plant, rng)
        v = x[7:]
        plant.SetPositionsAndVelocities(context, x)
        plant.CalcForceElementsContribution(context, forces)
        tau = -plant.CalcInverseDynamics(context, np.zeros(7), forces)
        expected = (plant.CalcGravityGeneralizedForces(context) - plant.CalcBiasTerm(context)
                    - damping * v)
        assert_close(tau, expected)


# --- 2. one model instance of a larger plant -------------------------------------


def iiwa_and_acrobot():
    """The iiwa and a separate acrobot welded at the origin: uncoupled dynamics."""
    plant = MultibodyPlant(time_step=0.0)
    iiwa = add_iiwa(plant)
    (acrobot,) = Parser(plant).AddModelsFromUrl(ACROBOT)
    plant.Finalize()
    return plant, iiwa, acrobot


@pytest.mark.parametrize("by", ["name", "index"])
def test_model_instance_is_the_instances_rows_of_the_full_dynamics(by):
    plant, iiwa, acrobot = iiwa_and_acrobot()
    rng = np.random.default_rng(3)
    held = plant.CreateDefaultContext()  # where the model holds the acrobot
    plant.SetPositionsAndVelocities(held, acrobot, random_state(plant, rng, instance=acrobot))
    mb = MultibodyModel(plant=plant, plant_context=held,
                        model_instance="iiwa14" if by == "name" else iiwa)
    model = mb.model
    assert (model.num_states, model.num_controls) == (14, 7)
    assert [v.get_name() for v in model.state] == plant.GetStateNames(iiwa, False)
    assert [v.get_name() for v in mb.control] == [f"u_iiwa_joint_{i}" for i in range(1, 8)]
    context = plant.CreateDefaultContext()
    for _ in range(20):
        plant.SetPositionsAndVelocities(context, random_state(plant, rng))
        # the model's state is what the instance's state port outputs
        x = plant.get_state_output_port(iiwa).Eval(context)
        np.testing.assert_array_equal(x, plant.GetPositionsAndVelocities(context, iiwa))
        u_iiwa, u_acrobot = random_control(model, rng), rng.uniform(-5.0, 5.0, 1)
        u = np.zeros(plant.num_actuators())
        plant.SetActuationInArray(iiwa, u_iiwa, u)
        plant.SetActuationInArray(acrobot, u_acrobot, u)
        plant.get_actuation_input_port().FixValue(context, u)
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        nq = plant.num_positions()
        expected = np.concatenate([plant.GetPositionsFromArray(iiwa, xdot[:nq]),
                                   plant.GetVelocitiesFromArray(iiwa, xdot[nq:])])
        f, g = model.dynamics_at(x)
        assert_close(f + g @ u_iiwa, expected)


def test_model_instance_barriers_and_the_other_instances_joints():
    plant, iiwa, _ = iiwa_and_acrobot()
    mb = MultibodyModel(plant=plant, model_instance=iiwa)
    np.testing.assert_array_equal(mb.model.u_max, [320, 320, 176, 176, 110, 40, 40])
    np.testing.assert_array_equal(mb.model.u_min, -mb.model.u_max)
    lower, _ = mb.joint_limit_hocbfs("iiwa_joint_7", class_k=LINEAR)  # the joint's own limits
    np.testing.assert_allclose(lower.evaluate(np.zeros(14)).psi[0], 3.05432619099, atol=1e-12)
    (upper,) = mb.joint_limit_hocbfs("iiwa_joint_4", upper=1.5, lower=-np.inf, class_k=LINEAR)
    x = np.zeros(14)
    x[3], x[10] = 0.5, 0.25  # q4, v4
    row = upper.evaluate(x)
    np.testing.assert_allclose(row.psi, [1.0, -0.25 + P1 * 1.0], atol=1e-12)
    with pytest.raises(ValueError, match=r"'elbow'"):  # the acrobot's joint
        mb.joint_limit_hocbfs("elbow", lower=-1.0, upper=1.0, class_k=LINEAR)


def hand_z(plant, context):
    """The hand's height, of whichever iiwa instance the plant has first."""
    frame = plant.GetFrameByName("iiwa_link_ee", plant.GetModelInstanceByName("iiwa14"))
    return plant.CalcPointsPositions(context, frame, np.zeros((3, 1)),
                                     plant.world_frame())[2, 0]


def iiwa_barriers(mb):
    """A joint limit, a velocity limit, a hand plane and a user barrier of the iiwa."""
    return [*mb.joint_limit_hocbfs("iiwa_joint_2", class_k=POWER, margin=0.1),
            *mb.joint_velocity_hocbfs("iiwa_joint_6", class_k=POWER_1),
            mb.point_half_space_hocbf("iiwa_link_ee", normal=[0.0, 0.0, 1.0],
                                      plane_point=[0.0, 0.0, 0.1], class_k=POWER,
                                      name="hand_above_table"),
            mb.plant_hocbf(hand_z, class_k=POWER, name="hand_z")]


def assert_same_rows(barriers, reference, states):
    assert [h.name for h in barriers] == [h.name for h in reference]
    for h, r in zip(barriers, reference, strict=True):
        assert h.relative_degree == r.relative_degree, h.name
        for x in states:
            actual, expected = h.evaluate(x), r.evaluate(x)
            assert_close(actual.psi, expected.psi)
            assert_close(actual.a, expected.a)
            assert_close(actual.c, expected.c)


def test_model_instance_rows_equal_those_of_the_arm_alone():
    plant, iiwa, _ = iiwa_and_acrobot()
    alone = iiwa_plant()
    rng = np.random.default_rng(9)
    states = [random_state(alone, rng) for _ in range(20)]
    assert_same_rows(iiwa_barriers(MultibodyModel(plant=plant, model_instance=iiwa)),
                     iiwa_barriers(MultibodyModel(plant=alone)), states)


def two_arms():
    """Two iiwas from the same file ("iiwa14", "iiwa14_1", 1 m apart along y): same names."""
    plant = MultibodyPlant(time_step=0.0)
    add_iiwa(plant)
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    (second,) = parser.AddModels(str(IIWA14_URDF))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", second),
                     RigidTransform([0.0, 1.0, 0.0]))
    plant.Finalize()
    return plant, second


def arm_barriers(mb, joint="iiwa_joint_4", frame="iiwa_link_ee"):
    return [*mb.joint_limit_hocbfs(joint, class_k=POWER),
            mb.point_half_space_hocbf(frame, normal=[0.0, 0.0, 1.0], plane_point=[0.0, 0.0, 0.1],
                                      class_k=POWER, name="hand_above_table")]


@pytest.mark.parametrize("by", ["object", "name"])
def test_joint_and_frame_names_resolve_in_the_model_instance(by):
    """With model_instance, a joint or frame name means the instance's own (two arms)."""
    plant, second = two_arms()
    mb = MultibodyModel(plant=plant, model_instance=second)
    if by == "name":
        barriers = arm_barriers(mb)
    else:
        barriers = arm_barriers(mb, plant.GetJointByName("iiwa_joint_4", second),
                                plant.GetFrameByName("iiwa_link_ee", second))
    alone = iiwa_plant()
    rng = np.random.default_rng(10)
    states = [random_state(alone, rng) for _ in range(5)]
    assert_same_rows(barriers, arm_barriers(MultibodyModel(plant=alone)), states)


def a_welded_frame(mb):
    return mb.point_half_space_hocbf("base_link", normal=[0.0, 0.0, 1.0],
                                     plane_point=[0.0, 0.0, -1.0], class_k=LINEAR)


def a_constant(mb):
    return mb.plant_hocbf(lambda plant, context: 1.0 + 0.0 * plant.GetPositions(context)[0],
                          class_k=LINEAR, name="constant")


@pytest.mark.parametrize("route", ["symbolic", "numeric"])
@pytest.mark.parametrize(("build", "name"), [(a_welded_frame, "base_link_half_space"),
                                             (a_constant, "constant")])
def test_a_barrier_no_control_moves_is_refused_on_both_routes(route, build, name):
    """b of the acrobot's welded base (or a constant): L_g L_f b = 0 everywhere, no row."""
    mb = MultibodyModel(plant=parsed_plant(ACROBOT), route=route)
    with pytest.raises(ValueError, match=name):
        build(mb)


def test_a_frame_of_another_instance_is_refused_like_its_joints():
    plant, second = two_arms()
    mb = MultibodyModel(plant=plant, model_instance=second)
    first = plant.GetModelInstanceByName("iiwa14")
    with pytest.raises(ValueError, match="iiwa_joint_4"):
        mb.joint_limit_hocbfs(plant.GetJointByName("iiwa_joint_4", first), class_k=LINEAR)
    with pytest.raises(ValueError, match="iiwa_link_ee"):
        mb.point_half_space_hocbf(plant.GetFrameByName("iiwa_link_ee", first),
                                  normal=[0.0, 0.0, 1.0], plane_point=[0.0, 0.0, 0.1],
                                  class_k=LINEAR)


# --- 3. numeric rows equal the symbolic route's ----------------------------------


def hand_height(plant, context):
    """A user barrier of q: for T = AutoDiffXd (numeric route) or Expression (symbolic)."""
    p = plant.CalcPointsPositions(context, plant.GetFrameByName("hand"),
                                  np.array([[0.1], [0.0], [0.05]]), plant.world_frame())
    return p[2, 0] + 2.5 + 0.3 * p[0, 0] * p[0, 0]


def shoulder_speed(plant, context):
    """A user barrier of v: relative degree 1."""
    return plant.GetVelocities(context)[0] + 5.0


def cart_pole_barriers(mb):
    return [*mb.joint_limit_hocbfs("CartSlider", lower=-1.0, upper=1.5, margin=0.1,
                                   class_k=POWER),
            *mb.joint_velocity_hocbfs("CartSlider", lower=-2.0, upper=3.0, class_k=POWER_1),
            *mb.joint_velocity_hocbfs("PolePin", lower=-4.0, upper=4.0, margin=0.5,
                                      class_k=POWER_1)]


def acrobot_barriers(mb):
    return [*mb.joint_limit_hocbfs("shoulder", lower=-1.0, upper=1.2, class_k=POWER),
            *mb.joint_limit_hocbfs("elbow", lower=-2.0, upper=2.0, margin=0.05, class_k=POWER),
            *mb.joint_velocity_hocbfs("elbow", lower=-3.0, upper=3.0, class_k=POWER_1),
            mb.point_half_space_hocbf("hand", normal=[1.0, 0.0, -2.0],
                                      plane_point=[0.5, 0.0, 1.0], point=[0.1, 0.0, 0.05],
                                      margin=0.02, class_k=POWER, name="hand_plane"),
            mb.point_outside_sphere_hocbf("hand", center=[0.8, 0.0, -2.0], radius=0.3,
                                          margin=0.05, class_k=POWER),
            *mb.point_in_box_hocbfs("hand", lower=[-2.5, -np.inf, -3.5],
                                    upper=[2.5, np.inf, 1.0], class_k=POWER),
            mb.plant_hocbf(shoulder_speed, class_k=POWER_1, name="shoulder_speed")]


def chain_barriers(mb):
    return [*mb.joint_limit_hocbfs("joint0", lower=-1.0, upper=1.0, class_k=POWER),
            *mb.joint_limit_hocbfs("joint2", lower=-1.5, upper=0.5, class_k=POWER),
            mb.point_half_space_hocbf("link2", normal=[0.0, 0.0, 1.0],
                                      plane_point=[0.0, 0.0, -3.5], point=[0.1, 0.0, -1.0],
                                      class_k=POWER, name="tip_above_floor")]


ROW_CASES = {
    "cart_pole": (lambda: parsed_plant(CART_POLE), cart_pole_barriers),
    "acrobot": (lambda: parsed_plant(ACROBOT), acrobot_barriers),
    "chain3": (lambda: chain_plant(3), chain_barriers),
}


def both_routes(plant, barriers):
    """{route: {name: barrier}} built with the same arguments on both routes."""
    out = {}
    for route in ("numeric", "symbolic"):
        mb = MultibodyModel(plant=plant, route=route)
        out[route] = {h.name: h for h in barriers(mb)}
    return out


@pytest.mark.parametrize("case", sorted(ROW_CASES))
def test_numeric_rows_equal_the_symbolic_rows(case):
    make_plant, barriers = ROW_CASES[case]
    plant = make_plant()
    routes = both_routes(plant, barriers)
    assert list(routes["numeric"]) == list(routes["symbolic"])
    rng = np.random.default_rng(4)
    for name, numeric in routes["numeric"].items():
        symbolic = routes["symbolic"][name]
        assert numeric.relative_degree == symbolic.relative_degree, name
        k = symbolic.class_k_defaults * 1.3  # other run-time penalties and powers
        for _ in range(20):
            x = random_state(plant, rng)
            for parameters in (None, k):
                expected = symbolic.evaluate(x, class_k_parameters=parameters)
                actual = numeric.evaluate(x, class_k_parameters=parameters)
                assert_close(actual.psi, expected.psi)
                assert_close(actual.a, expected.a)
                assert_close(actual.c, expected.c)
    states = np.array([random_state(plant, rng) for _ in range(20)])
    values = {route: next(iter(hs.values())).model.barrier_values(
        list(hs.values()), states, np.zeros(len(states))) for route, hs in routes.items()}
    assert_close(values["numeric"], values["symbolic"])


@pytest.mark.parametrize("case", sorted(ROW_CASES))
def test_the_controllers_batched_rows_equal_the_symbolic_rows(case):
    """The row source a controller uses (PlantRows: every joint-limit and frame row in one
    batch, the power-family chain on arrays) against the symbolic route, row by row,
    with other penalties and powers, at states where b and psi_1 take both signs."""
    make_plant, barriers = ROW_CASES[case]
    plant = make_plant()
    routes = both_routes(plant, barriers)
    numeric, symbolic = list(routes["numeric"].values()), list(routes["symbolic"].values())
    source = numeric[0].model.row_source(numeric, [])
    batched = [i for members, *_ in source._batches for i in members]
    assert len(batched) >= 2 and batched == [i for i, h in enumerate(numeric)
                                             if h.relative_degree == 2 and not h.switchable]
    rng = np.random.default_rng(5)
    k = np.concatenate([h.class_k_defaults * 1.3 for h in symbolic])
    offsets = np.cumsum([0] + [h.class_k_defaults.size for h in symbolic])
    signs = set()
    for _ in range(30):
        x = random_state(plant, rng, speed=4.0)
        rows = source(x, 0.0, np.zeros(0), k)
        psi = rows.psi
        for i, h in enumerate(symbolic):
            expected = h.evaluate(x, class_k_parameters=k[offsets[i]:offsets[i + 1]])
            assert_close(rows.barrier_a[i], expected.a)
            assert_close(rows.barrier_c[i], expected.c)
            assert_close(psi[source._psi_slices[i]], expected.psi)
            if i in batched:
                signs.add(tuple(np.sign(expected.psi)))
    assert {(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)} <= signs


def test_frame_point_barrier_values():
    """b itself (both routes share the normal's scaling, so check it by hand)."""
    mb = MultibodyModel(plant=parsed_plant(ACROBOT))
    barriers = {h.name: h for h in acrobot_barriers(mb)}
    assert [name for name in barriers if name.startswith("hand_box")] == [
        "hand_box_x_lower", "hand_box_x_upper", "hand_box_z_lower", "hand_box_z_upper"]
    # at q = 0 the acrobot hangs straight down: the hand at (0, 0.25, -3.1) (Acrobot.urdf)
    expected = {"hand_box_x_lower": 2.5, "hand_box_x_upper": 2.5, "hand_box_z_lower": 0.4,
                "hand_box_z_upper": 4.1,
                # n = (1, 0, -2) / sqrt(5), Q = hand + (0.1, 0, 0.05), margin 0.02
                "hand_plane": ((0.1 - 0.5) - 2.0 * (-3.05 - 1.0)) / np.sqrt(5.0) - 0.02,
                # |hand - (0.8, 0, -2)|^2 - (0.3 + 0.05)^2
                "hand_sphere": 0.8**2 + 0.25**2 + 1.1**2 - 0.35**2}
    # the same box for Q = hand + (0.1, 0, 0.05) = (0.1, 0.25, -3.05), margin 0.02
    for h in mb.point_in_box_hocbfs("hand", lower=[-2.5, -np.inf, -3.5], upper=[2.5, np.inf, 1.0],
                                    point=[0.1, 0.0, 0.05], margin=0.02, class_k=POWER,
                                    name="tip_box"):
        barriers[h.name] = h
    expected.update({"tip_box_x_lower": 2.58, "tip_box_x_upper": 2.38,
                     "tip_box_z_lower": 0.43, "tip_box_z_upper": 4.03})
    # and a sphere about (0, 1, -3) kept from Q: |Q - c|^2 - (0.2 + 0.02)^2, by its name
    keep_out = mb.point_outside_sphere_hocbf("hand", center=[0.0, 1.0, -3.0], radius=0.2,
                                             point=[0.1, 0.0, 0.05], margin=0.02,
                                             class_k=POWER, name="tip_keep_out")
    barriers[keep_out.name] = keep_out
    expected["tip_keep_out"] = 0.1**2 + 0.75**2 + 0.05**2 - 0.22**2
    for name, value in expected.items():
        np.testing.assert_allclose(barriers[name].evaluate(np.zeros(4)).psi[0], value,
                                   rtol=0.0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("route", ["numeric", "symbolic"])
def test_velocity_barriers_against_their_limits_margin_and_the_plants_acceleration(route):
    """b = v - lower - margin and upper - margin - v by hand, and the row (m = 1) against the
    plant's own acceleration: a = +-(dvdot/du), c = +-vdot(u = 0) + alpha_1(b) (eq. 18)."""
    plant = parsed_plant(CART_POLE)
    mb = MultibodyModel(plant=plant, route=route)
    p, q = 2.0, 1.5  # POWER_1: alpha_1(s) = 2 sign(s) |s|^1.5
    lower, upper = mb.joint_velocity_hocbfs("PolePin", lower=-4.0, upper=3.0, margin=0.5,
                                            class_k=POWER_1)
    assert (lower.name, upper.name) == ("PolePin_velocity_lower", "PolePin_velocity_upper")
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(12)
    for pole_speed in (-3.2, 0.0, 1.7, 2.6):
        x = np.concatenate([rng.uniform(-1.0, 1.0, 3), [pole_speed]])  # (x, theta, xd, thd)
        vdot0 = plant_xdot(plant, context, x, [0.0])[2:]
        dvdot_du = plant_xdot(plant, context, x, [1.0])[2:] - vdot0  # linear in u
        for h, b, sign in ((lower, pole_speed + 4.0 - 0.5, 1.0),
                           (upper, 3.0 - 0.5 - pole_speed, -1.0)):
            row = h.evaluate(x)
            assert h.relative_degree == 1 and row.psi.size == 1
            np.testing.assert_allclose(row.psi[0], b, rtol=0.0, atol=1e-12, err_msg=h.name)
            assert_close(row.a, [sign * dvdot_du[1]])
            assert_close(row.c, sign * vdot0[1] + p * np.sign(b) * abs(b) ** q)
    # The defaults are the joint's own velocity limits (the iiwa's URDF: 1.4835 rad/s on
    # joint 1), a margin inside them.
    arm = MultibodyModel(plant=iiwa_plant(), route="numeric")
    low, high = arm.joint_velocity_hocbfs("iiwa_joint_1", margin=0.2, class_k=POWER_1)
    x = np.zeros(14)
    x[7] = 0.3
    np.testing.assert_allclose([low.evaluate(x).psi[0], high.evaluate(x).psi[0]],
                               [0.3 + 1.4835298641951802 - 0.2, 1.4835298641951802 - 0.2 - 0.3],
                               rtol=0.0, atol=1e-12)


def test_the_filter_stops_a_joint_at_its_velocity_limit_less_the_margin():
    """A torque that would spin the iiwa's joint 4 past its velocity limit (1.3090 rad/s, the
    URDF's): filtered, v4 stays below upper - margin (it comes to within 2% of the margin of
    it); alone it passes the limit."""
    upper, margin, dt = 1.3089969389957472, 0.3, 0.005
    runs = {}
    for filtered in (False, True):
        builder = DiagramBuilder()
        plant = builder.AddSystem(iiwa_plant())
        mb = MultibodyModel(plant=iiwa_plant())
        context = plant.CreateDefaultContext()
        push = np.zeros(7)
        push[3] = 30.0
        nominal = builder.AddSystem(ConstantVectorSource(
            -plant.CalcGravityGeneralizedForces(context) + push))
        builder.Connect(nominal.get_output_port(), plant.get_actuation_input_port())
        if filtered:
            add_safety_filter(builder, model=mb.model, dt=dt,
                              hocbfs=mb.joint_velocity_hocbfs("iiwa_joint_4", margin=margin,
                                                              class_k=[ClassK.linear(20.0)]),
                              plant_state_port=plant.get_state_output_port(),
                              plant_actuation_port=plant.get_actuation_input_port())
        logger = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=dt / 5)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.AdvanceTo(0.8)
        runs[filtered] = logger.FindLog(simulator.get_context()).data()[7 + 3]
    assert runs[False].max() > upper  # the nominal alone passes the limit
    v4 = runs[True]
    assert v4.max() <= upper - margin + 1e-3  # held at the edge (the ZOH's dip: < 1e-3)
    assert v4.max() >= upper - margin - 0.02 * margin  # and it does reach it


def test_user_barrier_of_q_equals_the_symbolic_route():
    plant = parsed_plant(ACROBOT, shoulder_actuator=True)
    routes = both_routes(plant, lambda mb: [mb.plant_hocbf(hand_height, class_k=POWER)])
    numeric, symbolic = routes["numeric"]["plant_barrier"], routes["symbolic"]["plant_barrier"]
    assert numeric.relative_degree == symbolic.relative_degree == 2
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = random_state(plant, rng)
        expected, actual = symbolic.evaluate(x), numeric.evaluate(x)
        assert_close(actual.psi, expected.psi)  # b and psi_1 = (db/dq) v + alpha_1: exact
        assert_close(actual.a, expected.a)
        # c holds Jdot_b v, a central difference of the exact bdot at q +- e v with
        # e |v| = 1e-5 (MultibodyModel.plant_hocbf): O(1e-10) truncation plus
        # O(eps |bdot| |v| / 1e-5) rounding, measured <= 4e-10 (1 + |c|) on 200 states;
        # hence 1e-7 rather than 1e-9 (a wrong Jdot_b v term is O(1)).
        assert_close(actual.c, expected.c, tol=1e-7)


def test_user_barrier_of_v_has_relative_degree_one_on_both_routes():
    plant = parsed_plant(ACROBOT, shoulder_actuator=True)
    routes = both_routes(plant, lambda mb: [mb.plant_hocbf(shoulder_speed, class_k=POWER_1)])
    numeric, symbolic = routes["numeric"]["plant_barrier"], routes["symbolic"]["plant_barrier"]
    assert numeric.relative_degree == symbolic.relative_degree == 1
    rng = np.random.default_rng(6)
    for _ in range(20):
        x = random_state(plant, rng)
        expected, actual = symbolic.evaluate(x), numeric.evaluate(x)
        np.testing.assert_allclose(actual.psi, [x[2] + 5.0], rtol=1e-15)
        assert_close(actual.psi, expected.psi)
        assert_close(actual.a, expected.a)
        assert_close(actual.c, expected.c)


# --- 4. frame-point rows against the plant's simulated motion -----------------------


STEP = 1e-4  # the integrator's fixed step (RK5: its error is far below the FD error)
PERIOD = 1e-3  # the log period, the finite-difference step h


def simulate(plant, x0, u, duration):
    """The plant under a constant u from x0; (t, x) logged every PERIOD."""
    return constant_input_motion(plant, x0, u, duration, period=PERIOD, step=STEP)


def acrobot_frame_barriers(mb):
    return [mb.point_half_space_hocbf("hand", normal=[1.0, 0.0, -2.0],
                                      plane_point=[0.5, 0.0, 1.0], point=[0.1, 0.0, 0.05],
                                      class_k=LINEAR, name="hand_plane"),
            mb.point_outside_sphere_hocbf("hand", center=[0.8, 0.0, -2.0], radius=0.3,
                                          class_k=LINEAR),
            mb.plant_hocbf(hand_height, class_k=LINEAR, name="hand_height")]


def iiwa_frame_barriers(mb):
    return [mb.point_half_space_hocbf("iiwa_link_ee", normal=[0.3, -1.0, 0.5],
                                      plane_point=[0.0, 0.8, 0.0], class_k=LINEAR,
                                      name="hand_plane"),
            mb.point_outside_sphere_hocbf("iiwa_link_7", center=[0.4, 0.2, 0.6], radius=0.1,
                                          point=[0.0, 0.05, 0.1], class_k=LINEAR,
                                          name="link7_sphere")]


def box_corner_height(plant, context):
    """A user barrier of the box's quaternion and position (qdot = N(q) v)."""
    p = plant.CalcPointsPositions(context, plant.GetFrameByName("box"),
                                  np.array([[0.1], [0.15], [0.2]]), plant.world_frame())
    return p[2, 0] + 2.0 + 0.5 * p[0, 0] * p[1, 0]


def box_frame_barriers(mb):
    return [mb.point_half_space_hocbf("box", normal=[0.2, 0.3, 1.0], plane_point=[0.0, 0.0, -2.0],
                                      point=[0.1, 0.15, 0.2], class_k=LINEAR,
                                      name="box_corner_plane"),
            mb.plant_hocbf(box_corner_height, class_k=LINEAR, name="box_corner_height"),
            mb.point_outside_sphere_hocbf("link", center=[0.3, 0.0, -1.5], radius=0.2,
                                          point=[0.0, 0.0, -1.0], class_k=LINEAR,
                                          name="pendulum_tip_sphere")]


def iiwa_gravity_compensation(plant, x):
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    return -plant.CalcGravityGeneralizedForces(context)


MOTION_CASES = {
    "acrobot": (lambda: parsed_plant(ACROBOT), acrobot_frame_barriers,
                lambda plant, x, rng: rng.uniform(-5.0, 5.0, 1)),
    "floating_box_and_pendulum": (box_and_pendulum, box_frame_barriers,
                                  lambda plant, x, rng: rng.uniform(-5.0, 5.0, 1)),
    "iiwa14": (iiwa_plant, iiwa_frame_barriers,
               lambda plant, x, rng: iiwa_gravity_compensation(plant, x)
               + rng.uniform(-10.0, 10.0, 7)),
}


@pytest.mark.parametrize("case", sorted(MOTION_CASES))
def test_frame_point_rows_match_finite_differences_of_the_motion(case):
    make_plant, barriers, control = MOTION_CASES[case]
    mb = MultibodyModel(plant=make_plant())  # the model's plant; another one is simulated
    simulated = make_plant()
    rng = np.random.default_rng(7)
    x0 = random_state(simulated, rng, speed=1.0)
    u = control(simulated, x0, rng)
    t, x = simulate(simulated, x0, u, duration=0.4)
    assert t.size == 401 and np.allclose(np.diff(t), PERIOD)
    for h in barriers(mb):
        rows = [h.evaluate(xk) for xk in x]
        b = np.array([r.psi[0] for r in rows])
        bdot = np.array([r.psi[1] for r in rows]) - P1 * b  # psi_1 = bdot + p1 b
        bddot = np.array([r.a @ u + r.c - P1 * (r.psi[1] - P1 * b[k]) - P2 * r.psi[1]
                          for k, r in enumerate(rows)])  # c = bddot - a.u + p1 bdot + p2 psi_1
        assert np.ptp(b) > 0.02, h.name  # the barrier does move
        # fourth-order central differences, step h = PERIOD: truncation h^4 |b^(5)| / 30
        # and h^4 |b^(6)| / 90 (~1e-12 x O(1e4) here), rounding 64 eps |b| / (12 h^2)
        # ~ 1e-9; measured <= 2e-8 on |bddot| ~ 50. A wrong term (bias acceleration,
        # damping, rotor inertia) is O(0.1) or more.
        fd_bdot = (-b[4:] + 8.0 * b[3:-1] - 8.0 * b[1:-3] + b[:-4]) / (12.0 * PERIOD)
        fd_bddot = (-b[4:] + 16.0 * b[3:-1] - 30.0 * b[2:-2] + 16.0 * b[1:-3]
                    - b[:-4]) / (12.0 * PERIOD**2)
        assert_close(bdot[2:-2], fd_bdot, tol=1e-8)
        assert_close(bddot[2:-2], fd_bddot, tol=1e-8)


# --- 5. the controller on either route ---------------------------------------------


def arm_filter(route):
    plant = parsed_plant(ACROBOT, shoulder_actuator=True)
    mb = MultibodyModel(plant=plant, route=route, u_min=-20.0, u_max=20.0)
    hocbfs = [*mb.joint_limit_hocbfs("shoulder", lower=-1.0, upper=1.0, class_k=POWER),
              *mb.joint_limit_hocbfs("elbow", lower=-1.2, upper=1.2, class_k=POWER),
              mb.point_half_space_hocbf("hand", normal=[-1.0, 0.0, 0.0],
                                        plane_point=[1.6, 0.0, 0.0], class_k=POWER,
                                        name="hand_wall"),
              # another point of the same frame in the same QP (one PlantState for all rows)
              mb.point_outside_sphere_hocbf("hand", center=[1.2, 0.0, -3.0], radius=0.2,
                                            point=[0.0, 0.0, 0.3], class_k=POWER)]
    return HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.01,
                              use_nominal_control=True)


# (x = shoulder, elbow, their speeds; u_nom = elbow, shoulder torque), each pushing at a row
FILTER_CASES = [
    ([0.9, 0.2, 0.8, 0.0], [0.0, 15.0]),  # shoulder toward its upper limit
    ([-0.8, -1.0, -0.5, -1.0], [-8.0, -6.0]),  # both toward their lower limits
    ([0.5, 0.6, 0.6, 0.4], [10.0, 10.0]),  # both upper limits
    ([0.12, -1.04, -0.52, 0.95], [-12.6, -10.7]),  # the hand toward the wall at x = 1.6
    ([0.33, 0.2, 0.32, -0.09], [-11.7, -6.1]),  # the hand's other point toward the sphere
    ([0.1, 1.1, 0.0, 1.5], [5.0, -3.0]),  # elbow toward its upper limit
]


@pytest.mark.parametrize("class_k", ["defaults", "set_in_the_context"])
@pytest.mark.parametrize(("x", "u_nominal"), FILTER_CASES)
def test_controller_gives_the_same_qp_answer_on_both_routes(x, u_nominal, class_k):
    answers = {}
    for route in ("numeric", "symbolic"):
        controller = arm_filter(route)
        context = controller.CreateDefaultContext()
        controller.get_state_input_port().FixValue(context, x)
        controller.get_nominal_control_input_port().FixValue(context, u_nominal)
        if class_k == "set_in_the_context":
            for h in controller.hocbfs:
                controller.set_class_k_parameters(context, h.name, [3.0, 1.5, 2.0, 0.8])
        values = controller.EvalUniquePeriodicDiscreteUpdate(context)
        diagnostics = controller.layout.unpack(values.get_vector(1).value())
        assert diagnostics.status == QpStatus.SOLVED, route
        assert any(diagnostics.active.values()), route  # a row shapes the answer
        answers[route] = values.get_vector(0).value().copy()
        answers[route + "_psi"] = np.concatenate(list(diagnostics.psi.values()))
    assert np.abs(answers["numeric"] - np.asarray(u_nominal)).max() > 0.1  # filtered
    assert_close(answers["numeric"], answers["symbolic"])
    assert_close(answers["numeric_psi"], answers["symbolic_psi"])


# --- 6. bad input -------------------------------------------------------------------


def unactuated_plant():
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromUrl(ACROBOT)
    for index in list(plant.GetJointActuatorIndices()):
        plant.RemoveJointActuator(plant.get_joint_actuator(index))
    plant.Finalize()
    return plant


def numeric_arm():
    return MultibodyModel(plant=parsed_plant(ACROBOT, shoulder_actuator=True))


def symbolic_clf():
    symbolic = MultibodyModel(plant=parsed_plant(ACROBOT, shoulder_actuator=True),
                              route="symbolic").model
    return CLF(symbolic, symbolic.state[2] ** 2, rate=1.0, slack_weight=10.0, name="speed_clf")


def nan_barrier(plant, context):
    return plant.GetPositions(context)[0] * np.nan


BAD_INPUT = {
    "unknown_frame": (lambda: numeric_arm().point_half_space_hocbf(
        "gripper", normal=[0, 0, 1], plane_point=[0, 0, 0], class_k=LINEAR),
        r"no frame named 'gripper'"),
    "unknown_frame_sphere": (lambda: numeric_arm().point_outside_sphere_hocbf(
        "gripper", center=[0, 0, 0], radius=1.0, class_k=LINEAR), r"no frame named 'gripper'"),
    "unknown_frame_box": (lambda: numeric_arm().point_in_box_hocbfs(
        "gripper", lower=[-1, -1, -1], upper=[1, 1, 1], class_k=LINEAR),
        r"no frame named 'gripper'"),
    "unknown_joint": (lambda: numeric_arm().joint_limit_hocbfs(
        "knee", lower=-1.0, upper=1.0, class_k=LINEAR), r"no joint named 'knee'"),
    "unknown_joint_velocity": (lambda: numeric_arm().joint_velocity_hocbfs(
        "knee", lower=-1.0, upper=1.0, class_k=LINEAR[:1]), r"no joint named 'knee'"),
    "weld_joint_limit": (lambda: numeric_arm().joint_limit_hocbfs(
        "base_weld", lower=-1.0, upper=1.0, class_k=LINEAR),
        r"the joint 'base_weld' \(weld\) has 0 positions"),
    "floating_joint_limit": (lambda: MultibodyModel(plant=box_and_pendulum()).joint_limit_hocbfs(
        "box", lower=-1.0, upper=1.0, class_k=LINEAR),
        r"the joint 'box' \(quaternion_floating\) has 7 positions"),
    "no_actuators": (lambda: MultibodyModel(plant=unactuated_plant()),
                     r"has no actuators"),
    "instance_without_actuators": (lambda: MultibodyModel(
        plant=box_and_pendulum(), model_instance="box"),
        r"has no actuators in model instance 'box'"),
    "unknown_instance_name": (lambda: MultibodyModel(plant=iiwa_plant(), model_instance="iiwa7"),
                              r"no model instance named 'iiwa7'"),
    "instance_index_out_of_range": (lambda: MultibodyModel(
        plant=iiwa_plant(), model_instance=ModelInstanceIndex(9)),
        r"model_instance=.*9.* is not a model instance"),
    "instance_of_symbolic_route": (lambda: MultibodyModel(
        plant=parsed_plant(ACROBOT), route="symbolic", model_instance="Acrobot"),
        r"route='symbolic' models the whole plant.* model_instance.* need route='numeric'"),
    "nan_barrier": (lambda: numeric_arm().plant_hocbf(nan_barrier, class_k=LINEAR,
                                                       name="broken"),
                    r"the barrier 'broken' h\(plant, context\) returned nan"),
    "bogus_route": (lambda: MultibodyModel(plant=parsed_plant(ACROBOT), route="bogus"),
                    r"route='bogus' must be one of"),
    "clf_built_on_the_numeric_model": (lambda: CLF(
        numeric_arm().model, 1.0, rate=1.0, slack_weight=1.0, name="speed_clf"),
        r"the CLF 'speed_clf' needs a symbolic ControlAffineModel"),
    "clf_in_a_numeric_controller": (lambda: HocbfClfController(
        model=numeric_arm().model, hocbfs=[], clfs=[symbolic_clf()], dt=0.01),
        r"'speed_clf' was built on another model"),
    "clf_rows_from_the_numeric_model": (lambda: numeric_arm().model.row_source(
        [], [symbolic_clf()]), r"CLFs \['speed_clf'\] need a symbolic model"),
    "symbolic_hocbf_on_the_numeric_model": (lambda: HOCBF(
        numeric_arm().model, numeric_arm().positions[0] + 1.0, class_k=LINEAR, name="raw"),
        r"the HOCBF 'raw' needs a symbolic ControlAffineModel"),
    "intersample_interval": (lambda: HocbfClfController(
        model=(mb := numeric_arm()).model, dt=0.01, intersample="interval",
        hocbfs=mb.joint_limit_hocbfs("elbow", lower=-1.0, upper=1.0, class_k=LINEAR)),
        r"intersample='interval' needs a symbolic ControlAffineModel"),
    "frame_position": (lambda: numeric_arm().frame_position("hand"),
                       r"frame_position gives expressions: it needs route='symbolic'"),
    "symbolic_hocbf_arguments": (lambda: numeric_arm().joint_limit_hocbfs(
        "elbow", lower=-1.0, upper=1.0, class_k=LINEAR, seed=3),
        r"\['seed'\] are HOCBF arguments of route='symbolic'"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_is_a_value_error_naming_it(case):
    build, message = BAD_INPUT[case]
    with pytest.raises(ValueError, match=message):
        build()


def test_a_discrete_plant_with_scene_graph_is_accepted():
    builder = DiagramBuilder()
    discrete, _ = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    add_iiwa(discrete)
    discrete.Finalize()
    model = MultibodyModel(plant=discrete).model
    continuous = iiwa_plant()
    reference = MultibodyModel(plant=continuous).model
    context = continuous.CreateDefaultContext()
    rng = np.random.default_rng(8)
    for _ in range(20):
        x, u = random_state(continuous, rng), random_control(reference, rng)
        f, g = model.dynamics_at(x)
        f_ref, g_ref = reference.dynamics_at(x)
        assert_close(f, f_ref)
        assert_close(g, g_ref)
        assert_close(f + g @ u, plant_xdot(continuous, context, x, u))
    states = [random_state(continuous, rng) for _ in range(5)]
    assert_same_rows(iiwa_barriers(MultibodyModel(plant=discrete)),
                     iiwa_barriers(MultibodyModel(plant=continuous)), states)


def test_symbolic_route_is_a_control_affine_model():
    mb = MultibodyModel(plant=parsed_plant(ACROBOT), route="symbolic")
    assert isinstance(mb.model, ControlAffineModel) and mb.route == "symbolic"
    assert MultibodyModel(plant=parsed_plant(ACROBOT)).route == "numeric"


@pytest.mark.parametrize("route", ["symbolic", "numeric"])
def test_a_non_finite_state_is_reported_not_fatal(route):
    """As on the symbolic route: a NaN state gives a non-finite row; the controller's
    initial-state check names it, and without the check the QP is NON_FINITE. (Drake's
    SetPositionsAndVelocities refuses a non-finite state with SystemExit, which no
    `except Exception` catches: it would end the program.)"""
    mb = MultibodyModel(plant=parsed_plant(ACROBOT, shoulder_actuator=True), route=route)
    hocbfs = [*mb.joint_limit_hocbfs("elbow", lower=-1.0, upper=1.0, class_k=LINEAR),
              mb.point_half_space_hocbf("hand", normal=[0.0, 0.0, 1.0],
                                        plane_point=[0.0, 0.0, -5.0], class_k=LINEAR)]
    x = [np.nan, 0.2, 0.3, 0.4]
    for check, error, message in (
            (False, InfeasibleQpError, r"NON_FINITE .*non-finite values \[nan, 0.2"),
            (True, ValueError, r"the initial state x=\[nan, 0.2, 0.3, 0.4\] is outside")):
        controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.01,
                                        check_initial_state=check)
        context = controller.CreateDefaultContext()
        controller.get_state_input_port().FixValue(context, x)
        with pytest.raises(error, match=message):
            Simulator(controller, context).Initialize()
    for h in hocbfs:
        assert not np.isfinite(h.evaluate(x).c), h.name


def test_a_state_is_refused_by_name_when_not_finite_and_taken_when_huge():
    """The finite check's fast path (a dot product) overflows on huge finite entries: those
    are taken (checked entry by entry); NaN and inf are refused, naming the state."""
    model = MultibodyModel(plant=parsed_plant(ACROBOT)).model
    state = model.state_at([1e200, 0.2, 0.3, 0.4])
    assert state.q[0] == 1e200
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match=r"the state x=\[0.1, .*\] or the parameters"):
            model.state_at([0.1, bad, 0.3, 0.4])


def test_the_mass_solve_equals_lu_and_takes_lu_where_cholesky_fails():
    """PlantState._solve: LAPACK's Cholesky (dposv) on a mass matrix, numpy's LU where M is
    not positive definite in floating point; both against numpy.linalg.solve."""
    rng = np.random.default_rng(0)
    B = rng.normal(size=(4, 2))
    tau = rng.normal(size=4)
    A = rng.normal(size=(4, 4))
    for M in (A @ A.T + 4.0 * np.eye(4), np.diag([2.0, -1.0, 3.0, 1.0]) + 0.1):  # SPD; not
        vdot, Minv_B, same = PlantState._solve(M, tau, B)
        expected = np.linalg.solve(M, np.column_stack([tau, B]))
        np.testing.assert_allclose(vdot, expected[:, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Minv_B, expected[:, 1:], rtol=1e-12, atol=1e-12)
        assert same is M
