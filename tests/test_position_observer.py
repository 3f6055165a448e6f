"""The momentum observer with its momentum from the positions (MomentumObserver(momentum_from=
"positions")): no velocity in the momentum, so velocity noise leaves the estimate alone; the
bound's noise term is an encoder's, `4 alpha |M| dq / Delta^2` (issue 19)."""

import numpy as np
import pytest
from pydrake.common import RandomDistribution
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    RandomSource,
)

from hocbf_drake import MultibodyModel
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.systems.momentum_observer import MomentumObserver, bound_optimal_gains
from tests.test_robust_arm import _at

PERIOD = 2.0**-8  # binary: the observer's samples and the square wave's steps coincide exactly
Q0 = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0])
TAU_EXT = np.array([3.0, -5.0, 2.0, 4.0, -1.0, 0.5, 0.2])


class SquareWave(LeafSystem):
    """A torque held over each period, `hold + step` and `hold - step` in turn (a discrete
    state: its steps fall exactly on the observer's samples)."""

    def __init__(self, hold, step):
        super().__init__()
        self._hold, self._step = np.asarray(hold, float), np.asarray(step, float)
        state = self.DeclareDiscreteState(BasicVector(np.concatenate([self._hold + self._step,
                                                                      [1.0]])))
        self.DeclareVectorOutputPort("u", 7, lambda c, out: out.SetFromVector(
            c.get_discrete_state(state).value()[:7]))
        self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._flip)
        self._state = state

    def _flip(self, context, discrete_state):
        sign = -context.get_discrete_state(self._state).value()[7]
        discrete_state.set_value(self._state, np.concatenate(
            [self._hold + sign * self._step, [sign]]))


def observed(momentum_from, *, gain=np.inf, position_noise=0.0, duration=0.4, step=20.0):
    """The continuous iiwa under a square-wave torque (+-step N m about what holds it) and a
    constant external torque, an observer at PERIOD watching q (with uniform noise in
    +-position_noise) and v: (t, r, E)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(iiwa14_control_plant())
    mb = MultibodyModel(plant=iiwa14_control_plant())
    builder.Connect(builder.AddSystem(ConstantVectorSource(TAU_EXT)).get_output_port(),
                    plant.get_applied_generalized_force_input_port())
    held = -plant.CalcGravityGeneralizedForces(_at(plant, np.concatenate([Q0, np.zeros(7)])))
    source = builder.AddSystem(SquareWave(held, np.full(7, step) * [1, 1, 1, 1, 0.5, 0.2,
                                                                   0.2]))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    observer = builder.AddSystem(MomentumObserver(
        model=mb.model, period=PERIOD, gain=gain, rate_bound=0.0, initial_bound=10.0,
        quadrature_bound=1e-2, momentum_from=momentum_from,
        position_noise_bound=position_noise))
    state = plant.get_state_output_port()
    if position_noise:
        noise = builder.AddSystem(RandomSource(RandomDistribution.kUniform, 7, PERIOD))
        scale = np.vstack([2.0 * position_noise * np.eye(7), np.zeros((7, 7))])
        gain_block = builder.AddSystem(MatrixGain(scale))
        offset = builder.AddSystem(Adder(3, 14))
        builder.Connect(noise.get_output_port(), gain_block.get_input_port())
        builder.Connect(state, offset.get_input_port(0))
        builder.Connect(gain_block.get_output_port(), offset.get_input_port(1))
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.concatenate(
            [np.full(7, -position_noise), np.zeros(7)]))).get_output_port(),
            offset.get_input_port(2))
        state = offset.get_output_port()
    builder.Connect(state, observer.get_state_input_port())
    builder.Connect(source.get_output_port(), observer.get_applied_control_input_port())
    log = LogVectorOutput(observer.get_estimate_output_port(), builder, publish_period=PERIOD)
    simulator = Simulator(builder.Build())
    plant.SetPositions(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()), Q0)
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()[:7].T, data.data()[7:].T


def test_the_estimate_from_the_positions_meets_a_constant_torque_under_a_switching_control():
    """A square-wave torque (+-20 N m, switching every period) and a constant external torque:
    from the positions, the estimate is within 0.01 N m (the quadrature bound) of the torque
    from the third sample on and |tau - r| <= E throughout; from the velocity too (the same
    plant), so the two agree."""
    for momentum_from in ("positions", "velocity"):
        t, r, E = observed(momentum_from)
        error = np.abs(r - TAU_EXT)
        assert np.all(error <= E + 1e-12), momentum_from
        assert error[t >= 3 * PERIOD].max() < 1e-2, momentum_from


def test_an_encoders_error_enters_the_bound_as_stated_and_the_bound_holds():
    """q read with uniform noise in +-1e-6 rad: the bound holds at every sample, and its noise
    part is `alpha 4 |M| dq / Delta^2` (alpha = 1 at gain inf): the last E less the
    noise-free run's equals it to 2 % (M at the start: the arm barely moves). The noise is
    felt: the error is more than 10 times the noise-free run's."""
    dq = 1e-6
    t, r, E = observed("positions", position_noise=dq, duration=0.2)
    _, r_clean, E_clean = observed("positions", duration=0.2)
    assert np.all(np.abs(r - TAU_EXT) <= E + 1e-12)
    plant = iiwa14_control_plant()
    M = plant.CalcMassMatrix(_at(plant, np.concatenate([Q0, np.zeros(7)])))
    stated = 4.0 * np.abs(M).sum(axis=1) * dq / PERIOD**2
    np.testing.assert_allclose(E[-1] - E_clean[-1], stated, rtol=0.02)
    late = t >= 3 * PERIOD
    assert np.abs(r - TAU_EXT)[late].max() > 10 * np.abs(r_clean - TAU_EXT)[late].max()


def test_the_bound_optimal_gains_from_the_positions_are_the_closed_form():
    """sqrt(rho Delta / c), c = 4 |M| dq / Delta^2, as K_O = -ln(1 - alpha) / Delta; inf
    without noise; a negative bound is refused by name; so is a momentum source that is not
    one of the two."""
    plant = iiwa14_control_plant()
    M = plant.CalcMassMatrix(_at(plant, np.concatenate([Q0, np.zeros(7)])))
    rho, dq, dt = 50.0, 1e-5, 0.005
    gains = bound_optimal_gains(M, period=dt, rate_bound=rho, position_noise_bound=dq)
    alpha = np.sqrt(rho * dt / (4.0 * np.abs(M).sum(axis=1) * dq / dt**2))
    assert (alpha < 1.0).all()
    np.testing.assert_allclose(gains, -np.log(1.0 - alpha) / dt, rtol=1e-12)
    assert np.isinf(bound_optimal_gains(M, period=dt, rate_bound=rho)).all()
    with pytest.raises(ValueError, match=r"position_noise_bound=-1e-05 must be one value"):
        bound_optimal_gains(M, period=dt, rate_bound=rho, position_noise_bound=-dq)
    model = MultibodyModel(plant=iiwa14_control_plant()).model
    with pytest.raises(ValueError, match=r"momentum_from='velocities' must be 'velocity' or "
                       "'positions'"):
        MomentumObserver(model=model, period=dt, gain=50.0, rate_bound=rho, initial_bound=1.0,
                         momentum_from="velocities")
    with pytest.raises(ValueError, match=r"position_noise_bound=\[-1.0\] must be one value"):
        MomentumObserver(model=model, period=dt, gain=50.0, rate_bound=rho, initial_bound=1.0,
                         momentum_from="positions", position_noise_bound=[-1.0])
