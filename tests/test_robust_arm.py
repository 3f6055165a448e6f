"""Robust rows on the numeric route (issue 19): the margins against brute-force worst cases of
the plant's own dynamics, the payload's certified cone bound, the momentum observer and its
bound, the delay predictor, the arm with an unknown payload, and bad input."""

import itertools

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    JacobianWrtVariable,
    RotationalInertia,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    TrajectorySource,
    ZeroOrderHold,
)
from pydrake.trajectories import PiecewisePolynomial

from hocbf_drake import ClassK, MultibodyModel
from hocbf_drake.diagrams import add_safety_filter
from hocbf_drake.multibody.arms import add_iiwa14, iiwa14_control_plant
from hocbf_drake.robust import (
    AdditiveError,
    EstimatedTorqueError,
    ParameterBox,
    PayloadError,
    SampledDataError,
    check_model_error,
)
from hocbf_drake.systems.controller import HocbfClfController
from hocbf_drake.systems.momentum_observer import MomentumObserver, bound_optimal_gains
from tests.test_multibody import chain_plant
from tests.updates import filter_update

K = [ClassK.linear(4.0), ClassK.linear(8.0)]
HAND, TABLE = "iiwa_link_ee", [0.0, 0.0, 0.14]
LINK7 = "iiwa_link_7"


def arm_barriers(mb):
    """Two joint limits, the hand above a table, a point off a sphere (relative degree 2) and
    a velocity limit (1): w by hand below."""
    return [*mb.joint_limit_hocbfs("iiwa_joint_2", class_k=K, margin=0.01),
            *mb.joint_limit_hocbfs("iiwa_joint_4", class_k=K, margin=0.01),
            mb.point_half_space_hocbf(HAND, normal=[0, 0, 1], plane_point=TABLE, class_k=K,
                                      name="table"),
            mb.point_outside_sphere_hocbf(HAND, center=[0.5, 0.3, 0.2], radius=0.1, class_k=K,
                                          name="ball"),
            mb.joint_velocity_hocbfs("iiwa_joint_6", class_k=K[:1], upper=np.inf,
                                     lower=-1.5)[0]]


def row_gradients(plant, x):
    """d psi_{m-1} / dv of each arm_barriers row, from Drake's kinematics (not the rows'
    code): +-e_j for a joint limit, n^T J for the half-space, 2 (p - c)^T J for the sphere,
    e_6 for the velocity limit (m = 1: psi_0 = b = v_6 + 1.5)."""
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    frame, world = plant.GetFrameByName(HAND), plant.world_frame()
    p = plant.CalcPointsPositions(context, frame, np.zeros(3), world).reshape(3)
    J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame,
                                                np.zeros(3), world, world)
    e = np.eye(7)
    return np.array([e[1], -e[1], e[3], -e[3], J[2], 2.0 * (p - [0.5, 0.3, 0.2]) @ J, e[5]])


def states(plant, count, seed):
    rng = np.random.default_rng(seed)
    low, high = plant.GetPositionLowerLimits() + 0.3, plant.GetPositionUpperLimits() - 0.3
    return [np.concatenate([rng.uniform(low, high), rng.uniform(-1.0, 1.0, 7)])
            for _ in range(count)]


def rows_with(mb, hocbfs, errors, x, inputs=None):
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    return mb.model.row_source(hocbfs, [], model_error=errors)(x, 0.0, np.zeros(0), k, inputs)


def accelerations(plant, context, x, u, tau_ext=None):
    """vdot of the plant at x under actuation u and an external generalised force."""
    plant.SetPositionsAndVelocities(context, x)
    plant.get_actuation_input_port().FixValue(context, u)
    plant.get_applied_generalized_force_input_port().FixValue(
        context, np.zeros(7) if tau_ext is None else tau_ext)
    return plant.EvalTimeDerivatives(context).CopyToVector()[7:]


# --- 1. additive errors: the margin is the exact worst case ---------------------------------


@pytest.mark.parametrize("on", ["acceleration", "torque"])
def test_a_box_bound_margin_is_the_worst_vertex_and_no_sample_is_worse(on):
    """Every vertex of the box (2^7) and 500 interior samples, through the plant's own
    dynamics (an applied generalised force for a torque error): none moves a row by more
    than its margin, and the worst vertex moves it by exactly the margin (1e-9)."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    D = np.array([0.5, 0.4, 0.3, 0.3, 0.2, 0.1, 0.1]) * (30.0 if on == "torque" else 1.0)
    error = AdditiveError(D, on=on)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(1)
    vertices = np.array(list(itertools.product((-1.0, 1.0), repeat=7))) * D
    inside = rng.uniform(-D, D, (500, 7))

    def shift(d, x, u, base):  # the change of vdot a d makes
        return d if on == "acceleration" else accelerations(plant, context, x, u, d) - base

    for x in states(plant, 4, seed=2):
        mu = rows_with(mb, hocbfs, [error], x).model_error
        w = row_gradients(plant, x)
        u = rng.uniform(-50.0, 50.0, 7)
        base = accelerations(plant, context, x, u)
        moves = np.array([w @ shift(d, x, u, base) for d in vertices])  # rows x vertices
        np.testing.assert_allclose(moves.min(axis=0), -mu, rtol=1e-9, atol=1e-12)
        inner = np.array([w @ shift(d, x, u, base) for d in inside])
        assert np.all(inner.min(axis=0) >= -mu - 1e-12)


def test_a_2_norm_bound_and_a_viscous_part_by_value():
    """|d|_2 <= D: margin |w|_2 D, attained at d = -D w/|w|; |d_j| <= D_j + k_j |v_j|: the
    vertices of the velocity-scaled box."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    rng = np.random.default_rng(3)
    for x in states(plant, 3, seed=4):
        w = row_gradients(plant, x)
        mu = rows_with(mb, hocbfs, [AdditiveError(0.7, norm="2")], x).model_error
        attained = np.array([wi @ (-0.7 * wi / np.linalg.norm(wi)) for wi in w])
        np.testing.assert_allclose(-mu, attained, rtol=1e-12)
        sphere = rng.normal(size=(400, 7))
        sphere *= 0.7 / np.linalg.norm(sphere, axis=1, keepdims=True)
        assert np.all((sphere @ w.T).min(axis=0) >= -mu - 1e-12)
        gain = np.full(7, 0.5)
        mu = rows_with(mb, hocbfs, [AdditiveError(0.1, velocity_gain=gain)], x).model_error
        bound = 0.1 + 0.5 * np.abs(x[7:])
        vertices = np.array(list(itertools.product((-1.0, 1.0), repeat=7))) * bound
        np.testing.assert_allclose((vertices @ w.T).min(axis=0), -mu, rtol=1e-12)


def test_the_controller_keeps_the_margin_and_reports_it():
    """The QP's rows are the nominal rows less the margin: a nominal control on the table
    row's edge is pushed off it by exactly margin / |a| in the row's direction."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    (table,) = [h for h in arm_barriers(mb) if h.name == "table"]
    x = states(plant, 1, seed=5)[0]
    row = table.evaluate(x)
    u_edge = -row.c * row.a / (row.a @ row.a)  # a . u + c = 0
    controller = HocbfClfController(model=mb.model, hocbfs=[table], dt=0.005,
                                    use_nominal_control=True, check_initial_state=False,
                                    model_error=AdditiveError(0.5))
    u, diagnostics = filter_update(controller, x, u_edge)
    mu = 0.5 * np.abs(row_gradients(plant, x)[4]).sum()
    assert diagnostics.model_error["table"] == pytest.approx(mu, rel=1e-12)
    np.testing.assert_allclose(u - u_edge, mu * row.a / (row.a @ row.a), rtol=1e-9, atol=1e-9)
    assert diagnostics.active["table"]


# --- 2. the payload: a certified cone bound -------------------------------------------------


def payload_plant():
    """The iiwa with a payload body on iiwa_link_7 whose mass, centre and inertia the
    context sets (RigidBody.SetSpatialInertiaInBodyFrame)."""
    plant = MultibodyPlant(time_step=0.0)
    arm = add_iiwa14(plant)
    body = plant.AddRigidBody("payload", arm, SpatialInertia(
        1.0, np.zeros(3), UnitInertia(0.0, 0.0, 0.0)))
    plant.WeldFrames(plant.GetFrameByName(LINK7), body.body_frame())
    plant.Finalize()
    return plant, body


def test_every_sampled_payload_moves_a_row_by_less_than_its_cone_margin():
    """600 payloads of the set (mass to 6 kg, centre within 0.08 m of (0, 0, 0.12), inertia
    to 0.02 kg m^2) at 3 states and 3 controls each: the true change of every row (the plant
    with the payload against the model without) stays within the margin; the bound is within
    a factor of the worst sample (the table row, whose load is the payload's weight)."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    hocbfs = arm_barriers(mb)
    centre, radius = np.array([0.0, 0.0, 0.12]), 0.08
    for iota in (0.0, 0.02):
        error = PayloadError(LINK7, mass_max=6.0, com_lower=centre - radius,
                             com_upper=centre + radius, com_radius=radius, inertia_max=iota)
        plant, body = payload_plant()
        context, model_context = plant.CreateDefaultContext(), model_plant.CreateDefaultContext()
        rng = np.random.default_rng(6)
        worst = np.zeros(len(hocbfs))
        for x in states(model_plant, 3, seed=7):
            rows = rows_with(mb, hocbfs, [error], x)
            coef, cones = rows.cones()
            w = row_gradients(model_plant, x)
            gravity = -model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
            for u in (gravity, gravity + rng.uniform(-20, 20, 7), rng.uniform(-60, 60, 7)):
                margin = rows.model_error + coef @ [np.linalg.norm(E @ u + e) for E, e in cones]
                base = accelerations(model_plant, model_context, x, u)
                for _ in range(100):
                    m = rng.uniform(0.0, 6.0)
                    c = centre + _in_ball(rng, radius)
                    inertia = _rotational(rng, iota)
                    body.SetSpatialInertiaInBodyFrame(
                        context, SpatialInertia.MakeFromCentralInertia(m, c, inertia))
                    move = w @ (accelerations(plant, context, x, u) - base)
                    assert np.all(move >= -margin - 1e-9)
                    worst = np.maximum(worst, -move / margin)
        # measured: the table row's worst sample reaches 0.62 of its bound (0.61 with inertia)
        assert worst[4] > 0.4


def test_a_payload_beside_a_torque_error_keeps_the_error_s_push_through_the_payload():
    """A 10 kg point mass and a 60 N m torque box at once (the certified cones: the torque
    acts through the mass matrix with the payload in it): no sampled (mass, torque vertex)
    at 4 states x 2 controls moves a row by more than its margin. Without the payload's
    share of the torque (|J_c M^-1 d| in the cones' norms) a joint limit's move reached 1.08
    times its margin here."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    hocbfs = arm_barriers(mb)
    centre, D = np.array([0.0, 0.0, 0.12]), 60.0
    errors = [PayloadError(LINK7, mass_max=10.0, com_lower=centre, com_upper=centre),
              AdditiveError(D, on="torque")]
    plant, body = payload_plant()
    context, model_context = plant.CreateDefaultContext(), model_plant.CreateDefaultContext()
    limit = model_plant.GetEffortUpperLimits() - D
    rng = np.random.default_rng(6)
    worst = np.zeros(len(hocbfs))
    for x in states(model_plant, 4, seed=7):
        rows = rows_with(mb, hocbfs, errors, x)
        coef, cones = rows.cones()
        w = row_gradients(model_plant, x)
        gravity = -model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
        for u in (gravity, np.clip(gravity + rng.uniform(-20, 20, 7), -limit, limit)):
            margin = rows.model_error + coef @ [np.linalg.norm(E @ u + e) for E, e in cones]
            base = accelerations(model_plant, model_context, x, u)
            for _ in range(150):
                body.SetSpatialInertiaInBodyFrame(context, SpatialInertia.MakeFromCentralInertia(
                    10.0 * rng.uniform() ** 0.2, centre, RotationalInertia(0.0, 0.0, 0.0)))
                d = D * rng.choice([-1.0, 1.0], 7)
                move = w @ (accelerations(plant, context, x, u, d) - base)
                assert np.all(move >= -margin - 1e-9)
                worst = np.maximum(worst, -move / margin)
    assert worst.max() > 0.4  # measured 0.55: the bound is not vacuous


def _at(plant, x):
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    return context


def _in_ball(rng, radius):
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * radius * rng.uniform() ** (1 / 3)


def _rotational(rng, iota):
    """A rotational inertia about the centre of spectral norm <= iota (a valid one)."""
    if iota == 0.0:
        return RotationalInertia(0.0, 0.0, 0.0)
    moments = np.sort(rng.uniform(0.0, iota, 3))
    moments[2] = min(moments[2], moments[0] + moments[1])  # the triangle inequality
    return RotationalInertia(*moments)


# --- 3. the momentum observer ---------------------------------------------------------------


def observed_constant_torque(gain, *, E0=10.0, duration=0.5, noise=0.0):
    """The iiwa under a constant torque and a constant external torque (the plant's applied
    generalised force), a MomentumObserver at 5 ms watching: (t, r, E, tau_ext)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(iiwa14_control_plant())
    mb = MultibodyModel(plant=iiwa14_control_plant())
    tau_ext = np.array([3.0, -5.0, 2.0, 4.0, -1.0, 0.5, 0.2])
    builder.Connect(builder.AddSystem(ConstantVectorSource(tau_ext)).get_output_port(),
                    plant.get_applied_generalized_force_input_port())
    q0 = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0])
    u = -plant.CalcGravityGeneralizedForces(_at(plant, np.concatenate([q0, np.zeros(7)]))) \
        + np.array([5.0, -5.0, 3.0, 4.0, -2.0, 1.0, 1.0])
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    observer = builder.AddSystem(MomentumObserver(model=mb.model, period=0.005, gain=gain,
                                                  rate_bound=0.0, initial_bound=E0,
                                                  velocity_noise_bound=noise,
                                                  quadrature_bound=1e-3))
    builder.Connect(plant.get_state_output_port(), observer.get_state_input_port())
    builder.Connect(source.get_output_port(), observer.get_applied_control_input_port())
    log = LogVectorOutput(observer.get_estimate_output_port(), builder, publish_period=0.005)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0)
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()[:7].T, data.data()[7:].T, tau_ext


def test_the_observer_converges_to_a_constant_torque_and_its_bound_holds():
    """A constant external torque: the estimate is within 0.1 N m of it by t = ln(E_0 / 0.1) /
    K_O (0.092 s) and |tau - r| <= E at every sample; |tau - r| < 1e-3 N m by 0.5 s."""
    gain, E0 = 50.0, 10.0
    t, r, E, tau_ext = observed_constant_torque(gain, E0=E0)
    error = np.abs(r - tau_ext)
    assert np.all(error <= E + 1e-12)
    stated = np.log(E0 / 0.1) / gain
    assert error[t >= stated + 0.005].max() < 0.1 < error[0].max()
    assert error[-1].max() < 1e-3


def test_each_joint_converges_at_its_own_gain():
    """Gains 20 and 200 1/s on alternate joints: after 10 samples (50 ms) a joint's error is
    its torque times (1 - alpha)^10, alpha = 1 - exp(-K_O 5 ms): exp(-1) = 0.37 at 20, 5e-5
    at 200 (within the 1e-3 N m the quadrature leaves), and the bound holds."""
    gains = np.array([20.0, 200.0, 20.0, 200.0, 20.0, 200.0, 20.0])
    t, r, E, tau_ext = observed_constant_torque(gains, duration=0.06)
    error = np.abs(r - tau_ext)
    assert np.all(error <= E + 1e-12)
    k = int(np.argmin(np.abs(t - 0.05)))
    slow, fast = gains == 20.0, gains == 200.0
    assert error[k, slow] == pytest.approx(np.exp(-1.0) * np.abs(tau_ext[slow]), abs=2e-3)
    assert error[k, fast].max() < 2e-3
    with pytest.raises(ValueError, match=r"gain=\[20.0, 200.0\] must be one value or 7"):
        observed_constant_torque([20.0, 200.0])


def observed_ramp(rho, horizons, *, duration=0.3, period=0.005):
    """The iiwa under gravity compensation and an external torque rising at rho (N m/s) on
    every joint from 1 N m, one MomentumObserver (K_O 50 1/s) per horizon (s): (t,
    tau(t) as a function, {H: (r, E) per sample}). The sample at t is what a filter
    updating at t reads: the observer's output before its own update at t."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(iiwa14_control_plant())
    mb = MultibodyModel(plant=iiwa14_control_plant())
    start, slope = np.full(7, 1.0), np.full(7, rho)
    ramp = PiecewisePolynomial.FirstOrderHold(
        [0.0, 2.0 * duration], np.column_stack([start, start + slope * 2.0 * duration]))
    builder.Connect(builder.AddSystem(TrajectorySource(ramp)).get_output_port(),
                    plant.get_applied_generalized_force_input_port())
    q0 = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0])
    u = -plant.CalcGravityGeneralizedForces(_at(plant, np.concatenate([q0, np.zeros(7)])))
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    logs = {}
    for H in horizons:
        observer = builder.AddSystem(MomentumObserver(
            model=mb.model, period=period, gain=50.0, rate_bound=rho, initial_bound=2.0,
            quadrature_bound=1e-3, horizon=H))
        builder.Connect(plant.get_state_output_port(), observer.get_state_input_port())
        builder.Connect(source.get_output_port(), observer.get_applied_control_input_port())
        logs[H] = LogVectorOutput(observer.get_estimate_output_port(), builder,
                                  publish_period=period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0)
    simulator.AdvanceTo(duration)
    out = {}
    for H, log in logs.items():
        data = log.FindLog(simulator.get_context())
        t, out[H] = data.sample_times(), (data.data()[:7].T, data.data()[7:].T)
    return t, lambda time: start + slope * np.asarray(time)[:, None], out


def test_a_horizon_covers_the_period_a_filter_acts_in_with_what_it_read():
    """A torque error rising at exactly the stated rate (the observer's worst case). What
    a filter reads at t (made at t - Delta) is tight at t, within the quadrature bound,
    and its control acts until t + Delta, where the error is E + rho Delta: the bound of
    horizon=0 fails there by nearly rho Delta (0.1 N m), and horizon=Delta states exactly
    rho Delta more and holds."""
    rho, period = 20.0, 0.005
    t, tau, out = observed_ramp(rho, (0.0, period), period=period)
    (r0, E0), (r1, E1) = out[0.0], out[period]
    np.testing.assert_allclose(E1 - E0, rho * period, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r1, r0)
    k = t >= 0.1  # the estimate settled (K_O = 50 1/s)
    now = np.abs(tau(t)[k] - r0[k]) - E0[k]  # horizon 0's own claim, at its period's end
    assert now.max() <= 1e-12 and now.max() > -2e-3  # tight: the ramp is the worst
    acting = np.abs(tau(t + period)[k] - r0[k])  # the end of the period the control acts in
    assert np.all(acting <= E1[k] + 1e-12)
    assert (acting - E0[k]).max() > rho * period - 2e-3  # horizon 0 falls short by ~0.1 N m
    for bad in (-0.001, float("nan"), True, "1"):
        with pytest.raises(ValueError, match=r"horizon=.* must be a finite number of seconds"):
            MomentumObserver(model=MultibodyModel(plant=iiwa14_control_plant()).model,
                             period=period, gain=50.0, rate_bound=rho, initial_bound=2.0,
                             horizon=bad)


def test_the_bound_optimal_gains_make_the_observers_steady_bound_least():
    """With velocity noise 0.01 rad/s and rate bounds 50 N m/s, the observer's own steady
    bound E (its output after 2 s) at the gains `bound_optimal_gains` gives is no larger, joint
    by joint, than at 0.7 or 1.4 times them; without noise the gain is inf (alpha = 1)."""
    plant = iiwa14_control_plant()
    context = _at(plant, np.concatenate([[0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0], np.zeros(7)]))
    M = plant.CalcMassMatrix(context)
    rho, noise = 50.0, 0.01
    gains = bound_optimal_gains(M, period=0.005, rate_bound=rho, velocity_noise_bound=noise)
    alpha = 0.005 * np.sqrt(rho / (2.0 * np.abs(M).sum(axis=1) * noise))
    assert np.allclose(gains, -np.log(1.0 - alpha) / 0.005) and (alpha < 1.0).all()

    def steady(g):
        builder = DiagramBuilder()
        observer = builder.AddSystem(MomentumObserver(
            model=MultibodyModel(plant=iiwa14_control_plant()).model, period=0.005, gain=g,
            rate_bound=rho, initial_bound=10.0, velocity_noise_bound=noise))
        x0 = np.concatenate([[0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0], np.zeros(7)])
        builder.ExportInput(observer.get_state_input_port())
        builder.ExportInput(observer.get_applied_control_input_port())
        simulator = Simulator(builder.Build())
        simulator.get_system().get_input_port(0).FixValue(simulator.get_mutable_context(), x0)
        simulator.get_system().get_input_port(1).FixValue(simulator.get_mutable_context(),
                                                          np.zeros(7))
        simulator.AdvanceTo(2.0)
        return observer.get_estimate_output_port().Eval(
            observer.GetMyContextFromRoot(simulator.get_context()))[7:]

    best = steady(gains)
    assert (best <= steady(0.7 * gains) + 1e-12).all()
    assert (best <= steady(1.4 * gains) + 1e-12).all()
    assert np.isinf(bound_optimal_gains(M, period=0.005, rate_bound=rho,
                                        velocity_noise_bound=0.0)).all()
    with pytest.raises(ValueError, match=r"velocity_noise_bound=-0\.01 must be one value"):
        bound_optimal_gains(M, period=0.005, rate_bound=rho, velocity_noise_bound=-0.01)


# --- 4. a sample of delay ---------------------------------------------------------------------


def delayed_joint(predict):
    """One actuated link, a torque driving it into its upper limit q <= 0.5 (margin 0), the
    filter at dt = 0.05 (class-K 10, 20: the approach fast for the period) and the plant
    getting each torque one period late; policy "hold" (without the predictor the QPs go
    infeasible once the limit is passed). (With class-K 4, 8 one period of delay does not
    break the limit.)"""
    builder = DiagramBuilder()
    plant = builder.AddSystem(chain_plant(1))
    mb = MultibodyModel(plant=chain_plant(1), u_min=-30.0, u_max=30.0)
    (upper,) = mb.joint_limit_hocbfs("joint0", lower=-np.inf, upper=0.5,
                                     class_k=[ClassK.linear(10.0), ClassK.linear(20.0)])
    push = builder.AddSystem(ConstantVectorSource([25.0]))
    delay = builder.AddSystem(ZeroOrderHold(0.05, 1))  # one period: the filter's u_k from t_k+1
    builder.Connect(delay.get_output_port(), plant.get_actuation_input_port())
    controller = add_safety_filter(builder, model=mb.model, hocbfs=[upper], dt=0.05,
                                   plant_state_port=plant.get_state_output_port(),
                                   plant_actuation_port=delay.get_input_port(),
                                   nominal_control_port=push.get_output_port(),
                                   actuation_delay=1 if predict else 0,
                                   infeasibility_policy="hold")
    log = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=0.001)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(3.0)
    q = log.FindLog(simulator.get_context()).data()[0]
    return q, controller


def test_add_safety_filter_fits_the_estimator_to_the_filter():
    """The estimator's bound must cover until the control chosen with it stops acting:
    (1 + actuation_delay) dt after its next period, plus a discrete plant's step; its
    period must be dt (refused by name otherwise). With a delay it reads the control
    through a one-period hold: at every sample what the plant got, the filter's control
    of a period before (a changing nominal, so the two differ). The plant's step is found
    through the hold and through a Diagram that exports the plant's actuation."""
    def built(horizon, *, delay=0, period=0.05, plant_step=0.0, wrapped=False):
        builder = DiagramBuilder()
        inner = DiagramBuilder() if wrapped else builder
        plant = inner.AddSystem(chain_plant(1, time_step=plant_step))
        mb = MultibodyModel(plant=chain_plant(1), u_min=-30.0, u_max=30.0)
        (upper,) = mb.joint_limit_hocbfs("joint0", lower=-np.inf, upper=0.5,
                                         class_k=[ClassK.linear(10.0), ClassK.linear(20.0)])
        push = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
            [0.0, 1.0], [[0.0, 20.0]])))
        actuation, state = plant.get_actuation_input_port(), plant.get_state_output_port()
        if wrapped:  # the plant inside a Diagram that exports its ports
            inner.ExportInput(actuation, "actuation")
            inner.ExportOutput(state, "state")
            station = builder.AddSystem(inner.Build())
            actuation, state = station.get_input_port(0), station.get_output_port(0)
        if delay:  # the plant gets each control a period late
            hold = builder.AddSystem(ZeroOrderHold(0.05, 1))
            builder.Connect(hold.get_output_port(), actuation)
            actuation = hold.get_input_port()
        observer = MomentumObserver(model=mb.model, period=period, gain=20.0, rate_bound=5.0,
                                    initial_bound=5.0, horizon=horizon)
        add_safety_filter(builder, model=mb.model, hocbfs=[upper], dt=0.05,
                          plant_state_port=state,
                          plant_actuation_port=actuation,
                          nominal_control_port=push.get_output_port(), actuation_delay=delay,
                          infeasibility_policy="hold", estimator=observer)
        return builder, plant, observer

    with pytest.raises(ValueError, match=r"horizon=0.0 s .* horizon=0.05\b"):
        built(0.0)
    with pytest.raises(ValueError, match=r"actuation_delay=1\) .* horizon=0.1\b"):
        built(0.05, delay=1)
    with pytest.raises(ValueError, match=r"a plant step of 0.001 s more: .* horizon=0.051"):
        built(0.05, plant_step=0.001)
    # the plant's step found behind a Diagram that exports its actuation, behind the hold
    with pytest.raises(ValueError, match=r"a plant step of 0.001 s more: .* horizon=0.051"):
        built(0.05, plant_step=0.001, wrapped=True)
    with pytest.raises(ValueError, match=r"a plant step of 0.001 s more: .* horizon=0.101"):
        built(0.1, delay=1, plant_step=0.001)
    with pytest.raises(ValueError, match=r"a plant step of 0.002 s more: .* horizon=0.102"):
        built(0.1, delay=1, plant_step=0.002, wrapped=True)
    built(0.102, delay=1, plant_step=0.002, wrapped=True)  # enough: no error
    with pytest.raises(ValueError, match=r"the estimator's period 0.025 s is not the "
                                         r"filter's dt=0.05 s"):
        built(0.05, period=0.025)
    with pytest.raises(ValueError, match=r"actuation_delay=2 must be 0 or 1"):  # not a horizon
        built(0.0, delay=2)
    builder, plant, observer = built(0.1, delay=1)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    got, read, filtered = [], [], []
    controller = diagram.GetSubsystemByName("safety_filter")
    assert controller.actuation_delay == 1
    for k in range(1, 12):
        simulator.AdvanceTo(0.05 * k + 0.01)
        got.append(plant.get_actuation_input_port().Eval(plant.GetMyContextFromRoot(root)))
        read.append(observer.get_applied_control_input_port().Eval(
            observer.GetMyContextFromRoot(root)))
        filtered.append(controller.get_control_output_port().Eval(
            controller.GetMyContextFromRoot(root)))
    np.testing.assert_array_equal(read, got)
    np.testing.assert_array_equal(np.array(read)[1:], np.array(filtered)[:-1])
    assert np.abs(np.array(read) - np.array(filtered)).max() > 0.5


def test_the_delay_predictor_takes_the_estimated_torque_error_in():
    """With an EstimatedTorqueError the state one period ahead is Heun's rule on the plant's
    own dynamics with the estimate r applied as a generalised force (Drake's time
    derivatives, not the controller's model); without one, with none. The campaign's
    held-out draws (seed 1) broke the table barrier by up to 2e-3 in 2 of its 176
    estimator runs with a delay before: the payload's torque, which the prediction left
    out, moved the predicted state."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=iiwa14_control_plant())
    context = plant.CreateDefaultContext()
    x = states(plant, 1, seed=4)[0]
    u = -plant.CalcGravityGeneralizedForces(_at(plant, x)) + np.linspace(-5.0, 5.0, 7)
    r = np.array([3.0, -8.0, 2.0, 6.0, -1.0, 0.5, 0.2])
    dt = 0.005

    def heun(tau_ext):
        def rate(y):
            return np.concatenate([y[7:], accelerations(plant, context, y, u, tau_ext)])
        k1 = rate(x)
        return x + 0.5 * dt * (k1 + rate(x + dt * k1))

    controller = HocbfClfController(model=mb.model, hocbfs=arm_barriers(mb), dt=dt,
                                    use_nominal_control=True, actuation_delay=1,
                                    model_error=[EstimatedTorqueError()])
    predicted = controller._predicted(x, 0.0, np.zeros(0), u, r)
    np.testing.assert_allclose(predicted, heun(r), rtol=0, atol=1e-9)
    np.testing.assert_allclose(controller._predicted(x, 0.0, np.zeros(0), u), heun(None),
                               rtol=0, atol=1e-9)
    assert np.abs(predicted - heun(None)).max() > 1e-4  # r moves it


def test_the_delay_predictor_keeps_a_joint_limit_the_delay_breaks():
    late, _ = delayed_joint(predict=False)
    predicted, _ = delayed_joint(predict=True)
    assert late.max() > 0.5 + 0.5  # a period of delay: the rows acted on the old state
    assert predicted.max() <= 0.5 + 2e-3  # the zero-order hold's own dip only
    assert predicted.max() > 0.5 - 0.02  # and it reaches the limit


# --- 5. the sampled-data margin ---------------------------------------------------------------


def test_the_sampled_data_margin_is_lipschitz_times_the_motion_bound():
    """With stated Lipschitz constants: L_q . dq + L_v . dv, dv = T a + e_v, dq = T (|v| +
    T a) + e_q (T = 2 dt with a delay), by hand."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    L = {h.name: (np.full(7, 2.0 + i), np.full(7, 0.5 * i)) for i, h in enumerate(hocbfs)}
    a, e_q, e_v, dt = np.linspace(1.0, 4.0, 7), 1e-3, 0.02, 0.005
    error = SampledDataError(period=dt, delay_steps=1, position_error=e_q, velocity_error=e_v,
                             acceleration_bound=a, lipschitz=L)
    x = states(plant, 1, seed=8)[0]
    T = 2 * dt
    dv, dq = T * a + e_v, T * (np.abs(x[7:]) + T * a) + e_q
    expected = [L[h.name][0] @ dq + L[h.name][1] @ dv for h in hocbfs]
    np.testing.assert_allclose(rows_with(mb, hocbfs, [error], x).model_error, expected,
                               rtol=1e-12)


def test_the_estimated_lipschitz_constants_cover_a_row_s_own_slopes():
    """Estimated from 16 states: every slope |d row / dx_j| measured at 3 other states (u = 0)
    is within it (an estimate, checked out of its sample)."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    error = SampledDataError(period=0.005, samples=16)
    source = mb.model.row_source(hocbfs, [], model_error=[error])
    L_q, L_v = source.lipschitz(error)
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    plain = mb.model.row_source(hocbfs, [])
    for x in states(plant, 3, seed=9):
        for j in range(14):
            step = np.zeros(14)
            step[j] = 1e-6
            up, down = (plain(x + s, 0.0, np.zeros(0), k) for s in (step, -step))
            slope = np.abs(up.barrier_c - down.barrier_c) / 2e-6  # u = 0
            assert np.all(slope <= np.concatenate([L_q, L_v], axis=1)[:, j] + 1e-3)


# --- 6. bad input -------------------------------------------------------------------------------


BAD = {
    "negative bound": (lambda: AdditiveError(-1.0), r"bound=-1.0 must be"),
    "nan bound": (lambda: AdditiveError([1.0, np.nan]), r"bound=\[1.0, nan\]"),
    "two-norm of a vector": (lambda: AdditiveError([1.0, 2.0], norm="2"), "one value"),
    "unknown norm": (lambda: AdditiveError(1.0, norm="inf"), "norm='inf'"),
    "unknown place": (lambda: AdditiveError(1.0, on="force"), "on='force'"),
    "negative payload": (lambda: PayloadError(LINK7, mass_max=-2.0), r"mass_max=-2.0 must be"),
    "inverted payload box": (lambda: PayloadError(LINK7, mass_max=1.0, com_lower=[0, 0, 0.2],
                                                  com_upper=[0, 0, 0.1]), "inverted box"),
    "nan payload box": (lambda: PayloadError(LINK7, mass_max=1.0, com_lower=[0, 0, np.nan]),
                        "must be 3 finite numbers"),
    "empty parameter box": (lambda: ParameterBox({}), "non-empty"),
    "inverted parameter box": (lambda: ParameterBox({"M": (2.0, 1.0)}), "inverted box"),
    "bad delay": (lambda: SampledDataError(period=0.01, delay_steps=2), "delay_steps=2"),
    "bad period": (lambda: SampledDataError(period=0.0), "period=0.0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_statements_are_refused_by_name(case):
    build, message = BAD[case]
    with pytest.raises(ValueError, match=message):
        build()


def filter_of(errors, **kwargs):
    mb = MultibodyModel(plant=iiwa14_control_plant())
    return HocbfClfController(model=mb.model, hocbfs=arm_barriers(mb), dt=0.005,
                              use_nominal_control=True, model_error=errors, **kwargs)


BAD_FOR_THE_MODEL = {
    "a bound of the wrong length": ([AdditiveError([1.0, 2.0, 3.0])], "has 3 entries; the "
                                    "model has 7"),
    "a payload frame that does not exist": ([PayloadError("gripper", mass_max=1.0)],
                                            "frame='gripper'"),
    "a symbolic model's error": ([AdditiveError(1.0, on="state")], "symbolic"),
    "a parameter box on a plant": ([ParameterBox({"M": (1.0, 2.0)})], "symbolic"),
    "a period other than dt": ([SampledDataError(period=0.01)], "period=0.01"),
    "not a statement": ([1.5], "must be an AdditiveError"),
}


@pytest.mark.parametrize("case", sorted(BAD_FOR_THE_MODEL))
def test_statements_the_model_cannot_take_are_refused_by_name(case):
    errors, message = BAD_FOR_THE_MODEL[case]
    with pytest.raises(ValueError, match=message):
        filter_of(errors)


AT_REST = np.concatenate([[0.0, 1.1, 0.0, -1.2, 0.0, 1.2, 0.0], np.zeros(7)])


def refusal_at(controller, x):
    """The ValueError's text when the controller, started at x under a zero nominal control,
    refuses its model-error bound at the initial state."""
    context = controller.CreateDefaultContext()
    controller.get_state_input_port().FixValue(context, x)
    controller.get_nominal_control_input_port().FixValue(context, np.zeros(7))
    with pytest.raises(ValueError, match="model_error bound makes the QP infeasible at the "
                       "initial state") as info:
        Simulator(controller, context).Initialize()
    return str(info.value)


def test_a_bound_too_large_at_the_initial_state_is_refused_naming_the_row_and_effort():
    """A torque error of 300 N m on every joint: the hand cannot be kept off the table at x0
    whatever the control; the error names the row, its margin and the effort it would need,
    under either policy."""
    for policy in ("stop", "hold"):
        text = refusal_at(filter_of([AdditiveError(300.0, on="torque")],
                                    infeasibility_policy=policy), AT_REST)
        assert "too large for the control bound" in text and "margin of" in text
        assert "the control bound x" in text


def test_an_estimate_port_is_declared_and_read():
    """EstimatedTorqueError: a 2 nv input port; the margin -w M^-1 r + |w M^-1| E by hand."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.005,
                                    use_nominal_control=True,
                                    model_error=EstimatedTorqueError(port="tau_hat"))
    assert controller.GetInputPort("tau_hat").size() == 14
    x = states(plant, 1, seed=10)[0]
    r, E = np.linspace(-3.0, 3.0, 7), np.linspace(0.1, 0.7, 7)
    rows = rows_with(mb, hocbfs, [EstimatedTorqueError(port="tau_hat")], x,
                     {"tau_hat": np.concatenate([r, E])})
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x[:7])
    wMinv = row_gradients(plant, x) @ np.linalg.inv(plant.CalcMassMatrix(context))
    np.testing.assert_allclose(rows.model_error, -wMinv @ r + np.abs(wMinv) @ E, rtol=1e-9)


def test_the_check_names_rows_that_cannot_keep_their_margin_anywhere_in_the_bound():
    """check_model_error: each robust row's best value over the control box is its value at
    the box's best vertex (no sampled control does better); a 300 N m torque error fails at
    rest where a 5 N m one does not, and each failure's effort factor meets the row."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    X = [np.concatenate([[0.0, 1.1, 0.0, -1.2, 0.0, 1.2, 0.0], np.zeros(7)]),
         *states(plant, 2, seed=11)]
    assert check_model_error(mb.model, hocbfs, AdditiveError(5.0, on="torque"), X).holds
    result = check_model_error(mb.model, hocbfs, AdditiveError(300.0, on="torque"), X)
    assert not result.holds and result.states == 3
    rng = np.random.default_rng(12)
    for failure in result.failures:
        i = [h.name for h in hocbfs].index(failure["hocbf"])
        rows = rows_with(mb, hocbfs, [AdditiveError(300.0, on="torque")],
                         np.asarray(failure["x"]))
        a, c = rows.barrier_a[i], rows.barrier_c[i]
        sampled = rng.uniform(mb.model.u_min, mb.model.u_max, (2000, 7)) @ a + c
        assert sampled.max() <= failure["best"] + 1e-9 < 0.0
        s = failure["effort"]  # the control bound times s just meets the row
        best_scaled = np.where(a > 0, a * s * mb.model.u_max, a * s * mb.model.u_min).sum() + c
        assert best_scaled == pytest.approx(0.0, abs=1e-9 * (1 + abs(c)))
    payload = PayloadError(LINK7, mass_max=5.0, com_lower=[-0.1, -0.1, 0.05],
                           com_upper=[0.1, 0.1, 0.25], com_radius=0.1)
    assert check_model_error(mb.model, hocbfs, payload, X[:1]).holds


def test_the_cone_program_answer_keeps_every_row_with_the_exact_norms_and_reports_nan():
    """A payload filter: its answer meets every robust row `a u + c - coef . |E u + e|` >= 0
    (the norms recomputed here), it passes a safe nominal control through (no Clarabel
    call), the margin on
    diagnostics is the margin at the answer; a NaN state is NON_FINITE and the control held."""
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    hocbfs = arm_barriers(mb)
    payload = PayloadError(LINK7, mass_max=3.0, com_lower=[-0.05, -0.05, 0.1],
                           com_upper=[0.05, 0.05, 0.2])
    controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.005,
                                    use_nominal_control=True, check_initial_state=False,
                                    model_error=payload, infeasibility_policy="hold")
    assert controller.socp is not None
    context = controller.CreateDefaultContext()
    rng = np.random.default_rng(13)
    moved = passed = 0
    for x in states(plant, 6, seed=14):
        gravity = -plant.CalcGravityGeneralizedForces(_at(plant, x))
        u_nom = gravity + rng.uniform(-40.0, 40.0, 7)
        controller.get_state_input_port().FixValue(context, x)
        controller.get_nominal_control_input_port().FixValue(context, u_nom)
        values = controller.EvalUniquePeriodicDiscreteUpdate(context)
        u = values.get_vector(0).value()
        diagnostics = controller.layout.unpack(values.get_vector(1).value())
        rows = rows_with(mb, hocbfs, [payload], x)
        coef, cones = rows.cones()
        margin = rows.model_error + coef @ [np.linalg.norm(E @ u + e) for E, e in cones]
        assert np.all(rows.barrier_a @ u + rows.barrier_c - coef @ [
            np.linalg.norm(E @ u + e) for E, e in cones] >= -1e-7)
        np.testing.assert_allclose(list(diagnostics.model_error.values()), margin, rtol=1e-9)
        moved += np.abs(u - u_nom).max() > 1e-4
        safe = np.all(rows.barrier_a @ u_nom + rows.barrier_c - coef @ [
            np.linalg.norm(E @ u_nom + e) for E, e in cones] >= 0.0)
        # a safe nominal is the answer without Clarabel (the rows checked, cones and all)
        assert diagnostics.status == 0
        assert diagnostics.solver == ("active_set" if safe else "clarabel")
        if safe:
            np.testing.assert_array_equal(u, u_nom)
            passed += 1
    assert moved  # some nominal control was unsafe for some payload of the set
    assert passed  # and some safe
    assert_a_nan_state_is_held(controller, context, states(plant, 1, seed=15)[0])


def assert_a_nan_state_is_held(controller, context, x):
    """x with a NaN position: the controller's QP is NON_FINITE and the control held."""
    x = np.array(x, dtype=float)
    x[3] = np.nan
    controller.get_state_input_port().FixValue(context, x)
    diagnostics = controller.layout.unpack(
        controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(1).value())
    assert diagnostics.status == 3 and diagnostics.held  # NON_FINITE, held
