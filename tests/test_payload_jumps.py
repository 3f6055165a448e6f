"""A payload's torque error jumps at the control's steps (issue 19): the jump bound against the
plant's own dynamics with sampled payloads, the observer and the rows that bound the jumps
apart, and bad input."""

import numpy as np
import pytest
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from hocbf_drake import MultibodyModel
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.multibody.numeric import payload_frame
from hocbf_drake.robust import (
    CONTROL_HISTORY,
    EstimatedTorqueError,
    PayloadError,
    jump_bound,
    jump_terms,
)
from hocbf_drake.systems.controller import HocbfClfController
from hocbf_drake.systems.momentum_observer import MomentumObserver, filter_horizon
from tests.test_robust_arm import (
    LINK7,
    _at,
    _in_ball,
    _rotational,
    accelerations,
    arm_barriers,
    payload_plant,
    row_gradients,
    states,
)

PERIOD = 5 * 2.0**-10


@pytest.mark.parametrize("iota", [0.0, 0.02])
def test_every_sampled_payload_s_jump_stays_within_the_jump_bound(iota):
    """300 payloads of the set (mass to 6 kg, centre within 0.08 m of (0, 0, 0.12), inertia to
    iota kg m^2) at 3 states and 2 steps of the control each: the true change of the torque
    error when u steps by Delta u (the plant with the payload against the model without, at
    the same state) moves no row and no joint's torque by more than `jump_bound`; the worst
    sample reaches a good part of it (not vacuous); a step of 0 gives 0 and twice the step
    twice the bound."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    model = mb.model
    centre, radius = np.array([0.0, 0.0, 0.12]), 0.08
    error = PayloadError(LINK7, mass_max=6.0, com_lower=centre - radius,
                         com_upper=centre + radius, com_radius=radius, inertia_max=iota)
    frame = payload_frame(model, error)
    plant, body = payload_plant()
    context, model_context = plant.CreateDefaultContext(), model_plant.CreateDefaultContext()
    rng = np.random.default_rng(11)
    worst_rows, worst_joints = 0.0, 0.0
    for x in states(model_plant, 3, seed=5):
        state = model.state_at(x)
        w = row_gradients(model_plant, x)
        M = state.mass_and_forces()[0]
        rows_terms, joint_terms = jump_terms(state, error, frame, w), jump_terms(
            state, error, frame, M)
        u = -model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
        for step in (rng.uniform(-5.0, 5.0, 7), rng.uniform(-40.0, 40.0, 7)):
            bound_rows = jump_bound(*rows_terms, step)
            bound_joints = jump_bound(*joint_terms, step)
            assert jump_bound(*rows_terms, np.zeros(7)) == pytest.approx(np.zeros(len(w)))
            assert jump_bound(*rows_terms, 2.0 * step) == pytest.approx(2.0 * bound_rows)
            model_move = (accelerations(model_plant, model_context, x, u + step)
                          - accelerations(model_plant, model_context, x, u))
            for _ in range(50):
                body.SetSpatialInertiaInBodyFrame(context, SpatialInertia.MakeFromCentralInertia(
                    rng.uniform(0.0, 6.0), centre + _in_ball(rng, radius),
                    _rotational(rng, iota)))
                true_move = (accelerations(plant, context, x, u + step)
                             - accelerations(plant, context, x, u))
                jump = model_move - true_move  # vdot's jump the torque error's jump gives
                rows, joints = np.abs(w @ jump), np.abs(M @ jump)  # w M^-1 dtau, dtau
                assert np.all(rows <= bound_rows + 1e-9)
                assert np.all(joints <= bound_joints + 1e-9)
                worst_rows = max(worst_rows, float((rows / bound_rows).max()))
                worst_joints = max(worst_joints, float((joints / bound_joints).max()))
    # measured: the worst row reaches 0.53 of its bound, the worst joint 0.45 (0.45 and 0.41
    # with inertia)
    assert worst_rows > 0.3 and worst_joints > 0.3, (worst_rows, worst_joints)


def test_the_rows_bound_the_steps_since_the_estimate_s_control_by_two_cones():
    """An EstimatedTorqueError with jumps: the rows keep the estimate's own margin (by value)
    and add two cones `|E (u - u_held)|`, u_held the oldest entry of the history (the
    control the estimate's period held), with the jump terms' coefficients: the sum of the
    steps made since and the one being chosen is `u - u_held`. The controller keeps `age +
    actuation_delay` outputs before its last and refuses solve_at without them, naming the
    shape."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    hocbfs = arm_barriers(mb)
    error = PayloadError(LINK7, mass_max=4.0, com_lower=[-0.1, -0.1, 0.05],
                         com_upper=[0.1, 0.1, 0.25], com_radius=0.1)
    x = states(mb.plant, 1, seed=3)[0]
    estimate = np.concatenate([np.full(7, 0.2), np.full(7, 0.5)])
    made = np.array([np.full(7, 1.0), np.full(7, -1.0), np.linspace(-2.0, 2.0, 7)])
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    plain = mb.model.row_source(hocbfs, [], model_error=[EstimatedTorqueError()])(
        x, 0.0, np.zeros(0), k, {"torque_error_estimate": estimate})
    source = mb.model.row_source(hocbfs, [], model_error=[EstimatedTorqueError(jumps=error)])
    assert source.control_history == 1  # the age
    rows = source(x, 0.0, np.zeros(0), k, {"torque_error_estimate": estimate,
                                             CONTROL_HISTORY: made})
    assert rows.model_error == pytest.approx(plain.model_error, rel=1e-12)
    state = mb.model.state_at(x)
    coef, E1, E2 = jump_terms(state, error, payload_frame(mb.model, error),
                              row_gradients(mb.plant, x)[:6])
    cone_coef, cones = rows.cones()
    assert cone_coef[:6] == pytest.approx(coef, rel=1e-9)
    assert coef.min() > 0.0
    u = np.linspace(-3.0, 3.0, 7)
    assert [np.linalg.norm(E @ u + e) for E, e in cones] == pytest.approx(
        [np.linalg.norm(E1 @ (u - made[2])), np.linalg.norm(E2 @ (u - made[2]))], rel=1e-9)
    for age, delay, count in ((1, 1, 3), (0, 1, 2), (0, 0, 1)):
        controller = HocbfClfController(
            model=mb.model, hocbfs=hocbfs, dt=0.005, use_nominal_control=True,
            actuation_delay=delay, model_error=[EstimatedTorqueError(jumps=error, age=age)])
        with pytest.raises(ValueError, match=rf"previous_controls'\] of shape \(4, 7\) must "
                                             rf"be the last {count} outputs \({count} x 7\)"):
            controller.solve_at(x, 0.0, parameters=np.zeros(0), class_k_parameters=k,
                                inputs={"torque_error_estimate": estimate,
                                        CONTROL_HISTORY: np.zeros((4, 7))},
                                nominal_control=np.zeros(7))


def test_a_current_observer_is_read_at_its_own_sample_and_needs_a_period_less():
    """Two observers on the same inputs, one `current` (an unrestricted update, which Drake
    runs before the discrete ones): a discrete reader at t_k reads from it the estimate it
    reads from the other at t_k+1, number for number; filter_horizon is a period shorter.
    (The period binary, 5 2^-10 s: at 5 ms the discrete observer's events, at an offset of
    one period, fall an ulp from the reader's at some samples; the current one's are on
    the reader's clock.)"""

    class Reader(LeafSystem):
        def __init__(self):
            super().__init__()
            self.ports = [self.DeclareVectorInputPort(name, 14) for name in ("late", "now")]
            self.read = []
            self.DeclareDiscreteState(1)
            self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._read)

        def _read(self, context, state):
            self.read.append([port.Eval(context).copy() for port in self.ports])

    builder = DiagramBuilder()
    plant = builder.AddSystem(iiwa14_control_plant())
    mb = MultibodyModel(plant=iiwa14_control_plant())
    q0 = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0])
    u = -plant.CalcGravityGeneralizedForces(_at(plant, np.concatenate([q0, np.zeros(7)])))
    source = builder.AddSystem(ConstantVectorSource(u + 3.0))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.full(7, 4.0))).get_output_port(),
                    plant.get_applied_generalized_force_input_port())  # a torque error
    reader = builder.AddSystem(Reader())
    for port, current in zip(reader.ports, (False, True), strict=True):
        observer = builder.AddSystem(MomentumObserver(
            model=mb.model, period=PERIOD, gain=50.0, rate_bound=1.0, initial_bound=2.0,
            current=current))
        assert observer.current is current
        builder.Connect(plant.get_state_output_port(), observer.get_state_input_port())
        builder.Connect(source.get_output_port(), observer.get_applied_control_input_port())
        builder.Connect(observer.get_estimate_output_port(), port)
    simulator = Simulator(builder.Build())
    plant.SetPositions(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0)
    simulator.AdvanceTo(0.1)
    late, now = (np.array(values) for values in zip(*reader.read, strict=True))
    assert np.abs(now[1:-1, :7]).max() > 1.0  # the estimates move towards the 4 N m
    np.testing.assert_array_equal(now[1:-1], late[2:])
    assert filter_horizon(0.005, actuation_delay=1, plant_step=0.001, current=True) == \
        pytest.approx(0.006)
    assert filter_horizon(0.005, actuation_delay=1, plant_step=0.001) == pytest.approx(0.011)


def observed_bounds(mb, x, controls, **options):
    """A MomentumObserver's E after updates 1, 2, 3 at a fixed state x (gain 50 1/s, rate 0,
    E_0 1), the control stepping from controls[0] to controls[1] after the first period."""
    steps = PiecewisePolynomial.ZeroOrderHold([0.0, 1.5 * PERIOD, 1.0],
                                              np.column_stack([*controls, controls[1]]))
    builder = DiagramBuilder()
    observer = builder.AddSystem(MomentumObserver(
        model=mb.model, period=PERIOD, gain=50.0, rate_bound=0.0, initial_bound=1.0,
        **options))
    builder.Connect(builder.AddSystem(ConstantVectorSource(x)).get_output_port(),
                    observer.get_state_input_port())
    builder.Connect(builder.AddSystem(TrajectorySource(steps)).get_output_port(),
                    observer.get_applied_control_input_port())
    simulator = Simulator(builder.Build())
    own = observer.GetMyContextFromRoot(simulator.get_context())
    values = []
    for k in (1, 2, 3):  # the updates read the first control, then the step, then
        simulator.AdvanceTo(k * PERIOD + 1e-4)
        values.append(observer.get_estimate_output_port().Eval(own)[7:14].copy())
    return observer, values


def test_the_observer_folds_the_step_it_saw_into_its_bound():
    """The observer's bound with jumps grows, at an update, by (1 - alpha) J of the step of
    the control it read against the one before (J = jump_bound at the joints), on top of
    the same observer's without jumps, and by (1 - alpha)^2 J an update later; the first
    control is not a step (the initial bound covers it): a fixed state, rate 0, the
    control stepping once after the first period."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    error = PayloadError(LINK7, mass_max=4.0)
    x = np.concatenate([[0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0], np.zeros(7)])
    first, then = np.linspace(1.0, 7.0, 7), np.linspace(-3.0, 4.0, 7)
    bounds = {}
    for jumps in (None, error):
        observer, bounds[jumps is None] = observed_bounds(mb, x, (first, then), jumps=jumps)
        assert observer.jumps is jumps
    state = mb.model.state_at(x)
    M = state.mass_and_forces()[0]
    J = jump_bound(*jump_terms(state, error, payload_frame(mb.model, error), M), then - first)
    alpha = 1.0 - np.exp(-50.0 * PERIOD)
    assert J.min() > 0.0
    assert bounds[False][0] == pytest.approx(bounds[True][0], rel=1e-12)
    assert bounds[False][1] - bounds[True][1] == pytest.approx((1.0 - alpha) * J, rel=1e-9)
    assert bounds[False][2] - bounds[True][2] == pytest.approx((1.0 - alpha) ** 2 * J,
                                                               rel=1e-9)


def test_bad_jumps_are_refused_by_name():
    mb = MultibodyModel(plant=iiwa14_control_plant())
    with pytest.raises(ValueError, match=r"jumps=1.5 must be a PayloadError"):
        EstimatedTorqueError(jumps=1.5)
    for age in (2, -1, True):
        with pytest.raises(ValueError, match=rf"age={age!r} must be 0 or 1"):
            EstimatedTorqueError(age=age)
    with pytest.raises(ValueError, match=r"jumps='iiwa_link_7' must be a PayloadError"):
        MomentumObserver(model=mb.model, period=0.005, gain=50.0, rate_bound=0.0,
                         initial_bound=1.0, jumps="iiwa_link_7")
    with pytest.raises(ValueError, match=r"frame='gripper'"):
        MomentumObserver(model=mb.model, period=0.005, gain=50.0, rate_bound=0.0,
                         initial_bound=1.0, jumps=PayloadError("gripper", mass_max=1.0))
    with pytest.raises(ValueError, match=r"frame='gripper'"):
        HocbfClfController(model=mb.model, hocbfs=arm_barriers(mb), dt=0.005,
                           use_nominal_control=True,
                           model_error=[EstimatedTorqueError(jumps=PayloadError(
                               "gripper", mass_max=1.0))])
