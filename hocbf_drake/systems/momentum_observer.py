"""An estimate of the external joint torque from the generalised momentum, with its error bound.

A robot's torque error tau_ext (a payload, friction, a wrong inertia) obeys
(DESIGN.md, "Robust rows")::

    p = M(q) v,    pdot = B u + tau_forces(q, v) + dT/dq + tau_ext,

T = v^T M v / 2 the kinetic energy (so dT/dq = C^T v) and tau_forces the
plant's force elements (gravity, damping). (For an arm behind its driver,
hocbf_drake.multibody.drive in torque mode, `B u` is the driver's torque `T
u + tau_0(q)`: tau_0 joins the rest.) The generalised-momentum
observer (De Luca & Mattone, ICRA 2005) filters what the measured momentum
says tau_ext was, `rdot = K_O (tau_ext - r)`, with no acceleration
measured. Here it runs at the filter's period Delta: over each period u is
held, so (trapezoid rule for the rest)::

    tau_hat_k = (p_k - p_{k-1}) / Delta - B u_{k-1} - (g_{k-1} + g_k) / 2,
    r_k = r_{k-1} + alpha (tau_hat_k - r_{k-1}),   alpha = 1 - exp(-K_O Delta),

g = tau_forces + dT/dq. With `|d tau_ext / dt| <= rho` per joint, the error
e_k = tau_ext(t_k) - r_k obeys::

    |e_k| <= (1 - alpha) (|e_{k-1}| + rho Delta) + alpha (rho Delta / 2 + eps),

eps the quadrature error of tau_hat (`quadrature_bound`); over the next
period the rows use `E_k = |e_k| + rho Delta + alpha 2 |M| dv / Delta` (tau_ext
moves by at most rho Delta; velocity noise `|dv_j| <= dv` puts `M (n_k -
n_{k-1}) / Delta` into tau_hat, and those differences telescope in the
filter, `sum_j (1 - alpha)^(k-j) (n_j - n_j-1)` staying within `2 |n|`: so
`alpha 2 |M| dv / Delta`, `|M|` the row sums of `|M_ij|` at x_k, which M barely
changes over the filter's memory 1 / K_O), so `|tau_ext(t) - r_k| <= E_k` for
t in [t_k, t_k+1]. From `|e_0| <= E_0` the bound falls as (1 - alpha)^k E_0
towards (rho Delta (1 - alpha / 2) + alpha eps) / alpha + rho Delta, about
rho / K_O. The output (r, E) feeds a controller's `EstimatedTorqueError` port.

A controller that updates at the same instants reads (r_k, E_k) at t_k+1
(Drake's simultaneous discrete updates each read the state before any of
them), and its control acts until t_k+2, a period later with
`actuation_delay=1`, and a discrete plant's step later still (its first step
of a period applies the control before). The output's bound therefore
covers a `horizon` H (s) beyond the next period: it is `E_k + rho H`, so
that `|tau_ext(t) - r_k| <= E_k` for t in [t_k, t_k+1 + H];
`add_safety_filter` requires H >= (1 + actuation_delay) Delta plus the
plant's step (`filter_horizon`). With `current=True` the observer updates
in Drake's unrestricted phase, which runs before the discrete updates at
the same instant (checked with two systems: the reader at t_k sees the
writer's value of t_k), so the filter reads (r_k, E_k) at t_k: a period
less, `H >= actuation_delay Delta` plus the plant's step.

K_O may differ per joint (the diagonal gain of De Luca and Mattone): every
line above is per joint. With noise the steady bound
`rho Delta (1 - alpha) / alpha + 2 alpha |M| dv / Delta + ...` is least at
`alpha = Delta sqrt(rho / (2 |M| dv))` (`bound_optimal_gains`).

`momentum_from="positions"` takes no velocity into the momentum: the
period's mean momentum is `pbar_k = (M_{k-1} + M_k) (q_k - q_{k-1}) / (2
Delta)` (the trapezoid rule for the integral of M(q) dq over the period),
and the difference of two of them is the mean of pdot over [t_{k-2}, t_k]
with triangle weights about t_{k-1}::

    tau_hat_k = (pbar_k - pbar_{k-1}) / Delta - B (u_{k-2} + u_{k-1}) / 2 - g_{k-1},

the mean of tau_ext with the same weights, Delta on average from t_k (so
`rho Delta + eps` in place of `rho Delta / 2 + eps` above). An encoder's
error `|dq_j| <= dq` puts `M (n_k - 2 n_{k-1} + n_{k-2}) / Delta^2` into
tau_hat; filtered, those second differences telescope to first ones, within
`4 |M| dq`: so `alpha 4 |M| dq / Delta^2` in place of the velocity noise's
term. Where positions are measured far better than velocities (an encoder
against a differentiated or filtered velocity), the bound is that much
smaller. The first update only records pbar_1 (E grows by rho Delta).

g reads v in either form: under the velocity noise `|dv_j| <= dv` its
error is at most `Gamma = |dg/dv| dv + sum_jk |dM_jk/dq| dv_j dv_k / 2` per
joint (g's v part is the joints' forces, linear in v here, and dT/dq, a
quadratic whose v-Jacobian is `(dM/dq_i) v`: one AutoDiffXd pass on (q, v)),
which joins eps (`alpha Gamma_{k-1}` from the positions, the mean of Gamma_{k-1}
and Gamma_k from the velocity).

A discrete plant (`plant_step` h) is not the continuous model the windows
assume: its position update `q_{n+1} = q_n + h v_{n+1}` makes `q_k - q_{k-1}`
a right-endpoint sum of v, the integral shifted by h/2, so the triangle's
peak falls h/2 after the control's step that the term `B (u_{k-2} +
u_{k-1}) / 2` puts there, and the estimate takes in up to `(h / 2) / Delta`
of `|B (u_{k-1} - u_{k-2})|` (the triangle's weight over h/2); the
velocity's form is given a whole step (`(h / Delta) |B Delta u|`: its
endpoints' alignment with the plant's step is not relied on). Both join
eps at the update that reads the step.

A payload's torque error is not smooth: at a state it is affine in the
control (the payload's inertia times the acceleration), so it jumps at each
of the control's steps, and a rate bound must cover the largest jump in
every period. With `jumps` (a PayloadError) the jumps are bounded apart,
`|Delta tau_ext_j| <= J_j = coef_j . (|E1 Delta u|, |E2 Delta u|)`
(robust.jump_terms with the joints as rows, at x_k), and rho bounds the
rate between them. The step of u_{k-2} to u_{k-1} at t_{k-1}, the start of
the period the estimate reads, is known at t_k, and the recursion takes it
in::

    |e_k| <= (1 - alpha) (|e_{k-1}| + rho Delta + J_{k-1}) + alpha (rho Delta / 2 + eps),

(the velocity's estimate is the mean over a period with u held), and from
the positions `alpha (rho Delta + eps + J_{k-1} / 2)` (the triangle's weight
before t_{k-1}). The output bound then leaves out the jumps after t_k: a
filter with `EstimatedTorqueError(jumps=...)` adds those of the controls it
made since and of the one it is choosing (`add_safety_filter` wires both).
The periods are the filter's: a discrete MultibodyPlant's sampled state
port shows an update at t_k the state after its own step at t_k, which
still applied u_{k-1}, so each period of states holds one control.

With `other_error` too (the torque error besides the payload, an
AdditiveError on the torque) the observer bounds the payload's mass online
(set membership): at each sample the torque error under the control held is
within `|r_k| + (E_k at t_k)` of zero per joint, the rest of it within the
stated bound (at `|v| + dv`), so the payload's own part has a 2-norm of at
most `b_k = | |r_k| + e_k + d_k |`, and `robust.payload_mass_bound` turns
that into a mass: `m <= mbar_k = min(mbar_{k-1}, b_k / (s e - a b_k))`.
Each bound holds if the one before did (e_k takes the jumps with
mbar_{k-1}), from mbar_0 = the set's mass_max. The jumps' bounds, the
observer's and a filter's (`EstimatedTorqueError(mass_bound=True)`), then
take the set with mass_max = mbar_k: a run whose arm carries less than the
set's largest payload stops paying for it once the estimate shows it. The
output is then (r, E, mbar), 2 nv + 1 values.
"""

from typing import Any

import numpy as np
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.multibody.tree import MultibodyForces, MultibodyForces_
from pydrake.systems.framework import BasicVector, InputPort, LeafSystem, OutputPort

from hocbf_drake.aliases import Vector
from hocbf_drake.multibody.numeric import payload_frame
from hocbf_drake.robust import (
    AdditiveError,
    PayloadError,
    jump_bound,
    jump_terms,
    payload_mass_bound,
)

__all__ = ["MomentumObserver", "bound_optimal_gains", "filter_horizon"]


class MomentumObserver(LeafSystem):
    """The estimate r of tau_ext and the bound E of its error, every `period` (see the module).

    .. pydrake_system::

        name: MomentumObserver
        input_ports:
        - state
        - applied_control
        output_ports:
        - estimate

    Inputs: the model's `state` x = (q, v) and the `applied_control` u held
    since the last sample (the filter's output, or what the plant got).
    Output: `estimate` (r, E), 2 nv values: the torque error estimate and
    the bound of its error over the next period and the horizon; with
    `other_error`, (r, E, mbar), mbar the payload's mass bound.

    Args:
        model: a numeric MultibodyModel's model (a PlantModel) whose q and v
            have qdot = v (an arm's joints).
        period: Delta, the sample period (the filter's dt), > 0.
        gain: K_O (1/s), > 0: one value or one per joint (inf: alpha = 1, r_k =
            tau_hat_k).
        rate_bound: rho, the largest `|d tau_ext / dt|` per joint (N m/s), >= 0
            (one value or nv).
        initial_bound: E_0, the largest `|tau_ext|` at t = 0 per joint (N m).
        velocity_noise_bound: dv, the largest error of the measured v per
            joint (rad/s), >= 0: in the momentum (momentum_from="velocity"),
            in g (Gamma, either form) and in `other_error`'s viscous part.
        quadrature_bound: eps, the trapezoid rule's error of the mean of the
            rest over a period per joint (N m), >= 0.
        momentum_from: "velocity" (p = M v, the measured v) or "positions"
            (the period's mean momentum from the measured q; see the module).
        position_noise_bound: dq, the largest error of the measured q per
            joint (rad), >= 0 (with momentum_from="positions").
        horizon: H (s), the time after the next period that the output
            bound covers, finite and >= 0 (see the module: for a filter,
            (1 + actuation_delay) periods plus the plant's step).
        jumps: a PayloadError: the torque error's jumps at the control's
            steps are bounded apart (see the module), rate_bound then bounds
            its rate between them; or None (rate_bound covers the jumps too).
        current: update at each sample before the discrete updates there
            (a Drake unrestricted update), so that a filter sampling at the
            same instants reads the estimate of that sample, not of the one
            before (`filter_horizon(current=True)`: a period shorter).
        other_error: with `jumps` (a point mass: inertia_max 0), the torque
            error besides the payload (an AdditiveError on the torque): the
            observer then bounds the payload's mass online (see the module);
            or None.
        load_error: the relative error of the payload's load computed at the
            measured state (`robust.payload_mass_bound`), in [0, 1).
        plant_step: h (s), a discrete plant's step, in [0, period]: its
            control acts up to a step off the samples (see the module).

    Raises:
        ValueError: a bad period, gain, bound or horizon; a model whose
            qdot != v; a jumps frame the plant does not have; an
            other_error without jumps, not on the torque, or beside a payload
            with inertia; a load_error outside [0, 1).
    """

    def __init__(self, *, model: Any, period: float, gain: float | Vector, rate_bound: Vector,
                 initial_bound: Vector, velocity_noise_bound: float = 0.0,
                 quadrature_bound: float = 0.0, momentum_from: str = "velocity",
                 position_noise_bound: float = 0.0, horizon: float = 0.0,
                 jumps: PayloadError | None = None, current: bool = False,
                 other_error: AdditiveError | None = None, load_error: float = 0.0,
                 plant_step: float = 0.0):
        super().__init__()
        if jumps is not None and not isinstance(jumps, PayloadError):
            raise ValueError(f"jumps={jumps!r} must be a PayloadError or None")
        if other_error is not None and not (
                isinstance(other_error, AdditiveError) and other_error.on == "torque"
                and jumps is not None and jumps.inertia_max == 0.0):
            raise ValueError(f"other_error={other_error!r} must be an AdditiveError on the "
                             "torque, beside jumps of a point mass (inertia_max 0): the "
                             f"mass bound's set (jumps={jumps!r})")
        if not (isinstance(load_error, (int, float)) and 0.0 <= load_error < 1.0):
            raise ValueError(f"load_error={load_error!r} must be a number in [0, 1)")
        if not (isinstance(plant_step, (int, float)) and 0.0 <= plant_step <= period):
            raise ValueError(f"plant_step={plant_step!r} must be a number of seconds in [0, "
                             f"period={period!r}]")
        if momentum_from not in ("velocity", "positions"):
            raise ValueError(f"momentum_from={momentum_from!r} must be 'velocity' or "
                             "'positions'")
        if not (isinstance(horizon, (int, float, np.floating)) and not isinstance(horizon, bool)
                and np.isfinite(horizon) and horizon >= 0):
            raise ValueError(f"horizon={horizon!r} must be a finite number of seconds >= 0")
        nv = model.num_velocities
        if not hasattr(model, "plant"):
            raise ValueError(f"model={model!r} must be a numeric MultibodyModel's model "
                             "(MultibodyModel(plant=...).model)")
        if model.actuation_parameters:
            raise ValueError(f"the model {model.name!r} has an actuation that reads the "
                             f"run-time parameters {list(model.actuation_parameters)} (a "
                             "driver's position mode), which the observer does not see")
        if not model.plant.IsVelocityEqualToQDot():
            raise ValueError(f"the plant {model.plant.get_name()!r} has qdot != v (a quaternion "
                             "joint): the observer needs dT/dq = C^T v")
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period={period!r} must be finite and > 0")
        gains = np.asarray(gain, dtype=float).reshape(-1)
        gains = np.full(nv, gains[0]) if gains.size == 1 else gains
        if gains.size != nv or not (gains > 0).all():  # NaN too
            raise ValueError(f"gain={np.asarray(gain).tolist()} must be one value or {nv} "
                             "values, > 0 (inf: the one-period estimate, alpha = 1)")
        self._model, self._dt = model, float(period)
        self._horizon = float(horizon)
        self._alpha = 1.0 - np.exp(-gains * self._dt)
        self._rho, self._E0, self._dv, self._eps, self._dq = (
            _per_joint(value, label, nv) for value, label in (
                (rate_bound, "rate_bound"), (initial_bound, "initial_bound"),
                (velocity_noise_bound, "velocity_noise_bound"),
                (quadrature_bound, "quadrature_bound"),
                (position_noise_bound, "position_noise_bound")))
        self._positions = momentum_from == "positions"
        self._jumps = jumps
        self._jump_frame = None if jumps is None else payload_frame(model, jumps)
        self._other: tuple[np.ndarray, np.ndarray] | None = None
        self._ball = 0.0
        if other_error is not None:
            self._other = other_error.sized(nv)
            if other_error.norm == "2":
                self._ball = float(self._other[0][0])
        self._load_error = float(load_error)
        # the window's offset at the control's step over Delta: h/2 from the positions (the
        # plant's q_{n+1} = q_n + h v_{n+1}: a right-endpoint sum), h from the velocity
        self._shift = float(plant_step) / float(period) * (0.5 if self._positions else 1.0)
        plant = model.plant
        self._forces = MultibodyForces(plant)
        self._autodiff = plant.ToAutoDiffXd()
        self._autodiff_context = self._autodiff.CreateDefaultContext()
        self._autodiff_context.SetTimeStateAndParametersFrom(model._context)
        self._autodiff_forces = MultibodyForces_[type(self._autodiff_context.get_time())](
            self._autodiff)
        self._nv = nv
        self._state_port = self.DeclareVectorInputPort("state", model.num_states)
        self._control_port = self.DeclareVectorInputPort("applied_control", model.num_controls)
        # memory: p_{k-1}, g_{k-1}, |e_k| bound, u_{k-2}, with positions q_{k-1} and
        # M_{k-1} (p is then pbar_{k-1}, NaN before the first), and the bound of g_{k-1}'s
        # error under the velocity noise; output: (r_k, E_k[, mbar_k])
        self._memory = self.DeclareDiscreteState(
            4 * nv + model.num_controls + (nv + nv * nv if self._positions else 0))
        self._estimate = self.DeclareDiscreteState(BasicVector(self._initial_estimate()))
        self._estimate_port = self.DeclareStateOutputPort("estimate", self._estimate)
        self._current = bool(current)
        if self._current:  # Drake runs unrestricted updates before the discrete ones
            self._start_time = self.DeclareDiscreteState(1)
            self.DeclareInitializationUnrestrictedUpdateEvent(self._start_current)
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                period_sec=self._dt, offset_sec=0.0, update=self._update_current)
        else:
            self.DeclareInitializationDiscreteUpdateEvent(self._start)
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self._dt, offset_sec=self._dt,
                                                    update=self._update)

    @property
    def period(self) -> float:
        """Delta, the sample period (s)."""
        return self._dt

    @property
    def horizon(self) -> float:
        """H (s), the time after the next period that the output bound covers."""
        return self._horizon

    @property
    def current(self) -> bool:
        """Whether a filter at a sample reads this sample's estimate (see `current=`)."""
        return self._current

    @property
    def jumps(self) -> PayloadError | None:
        """The payload set whose torque error's jumps at the control's steps are bounded
        apart (the output bound then leaves out those after its sample), or None."""
        return self._jumps

    @property
    def bounds_mass(self) -> bool:
        """Whether the output ends with the payload's mass bound mbar (`other_error`)."""
        return self._other is not None

    def _initial_estimate(self):
        """(r, E[, mbar]) before the first update: 0, E_0 + rho (Delta + H), mass_max."""
        mass = [float(self._jumps.mass_max)] if self.bounds_mass else []  # type: ignore[union-attr]
        return np.concatenate([np.zeros(self._nv), self._E0 + self._ahead, mass])

    def _mass_of(self, estimate):
        """mbar of an output (r, E[, mbar]): the set's mass_max without other_error."""
        if self.bounds_mass:
            return float(estimate[-1])
        return None if self._jumps is None else float(self._jumps.mass_max)

    @property
    def _ahead(self):
        """rho (Delta + H): how far tau_ext may move from t_k to the end of what the output
        bound covers."""
        return self._rho * (self._dt + self._horizon)

    def get_state_input_port(self) -> InputPort:
        return self._state_port

    def get_applied_control_input_port(self) -> InputPort:
        return self._control_port

    def get_estimate_output_port(self) -> OutputPort:
        return self._estimate_port

    def momentum_terms(self, x: Vector) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p = M v, g = tau_forces + dT/dq + tau_0, M, B) at the model's state x.

        `B u + tau_0` is the actuation (`PlantState.actuation`: tau_0 = 0 for
        the plant's own).
        """
        return self._terms(x)[:4]

    def _terms(self, x):
        """`momentum_terms`, the PlantState at x and Gamma there (`_kinetic_terms`)."""
        model = self._model
        plant = model.plant
        ix = model._velocities
        state = model.state_at(x)
        context = state.context()
        M = plant.CalcMassMatrix(context)[np.ix_(ix, ix)]
        plant.CalcForceElementsContribution(context, self._forces)
        tau = plant.CalcGeneralizedForces(context, self._forces)[ix]
        B, tau0 = state.actuation()
        gradient, gamma = self._kinetic_terms(x)
        return M @ x[model.num_positions:], tau + gradient + tau0, M, B, state, gamma

    def _step_shift(self, B, step):
        """`(h / Delta) |B Delta u|` per joint (h / 2 from the positions; see the module):
        the momentum's window is off at the control's step `Delta u` (0 at the first
        control, NaN)."""
        if self._shift == 0.0 or not np.isfinite(step).all():
            return np.zeros(self._nv)
        return self._shift * np.abs(B @ step)

    def _jump(self, state, M, step, mass):
        """J: per joint the bound on the torque error's jump at a control step `step` (0
        without `jumps`, and at the first control, NaN steps): robust.jump_terms with the
        joints as rows (w = M), the payload set's mass_max `mass` (mbar)."""
        if self._jumps is None or not np.isfinite(step).all():
            return np.zeros(self._nv)
        coef, E1, E2 = jump_terms(state, self._jumps.up_to(mass), self._jump_frame, M)
        return jump_bound(coef, E1, E2, step)

    def _mass_bound(self, state, u, r, e, mass):
        """[mbar_k] (see the module): the least of mbar_{k-1} = `mass` and what the
        estimate r with its bound e at t_k allows; [] without other_error (no mbar)."""
        if self._other is None:
            return []
        bound, gain = self._other
        rest = (bound if self._ball == 0.0 else 0.0) + gain * (np.abs(state.v) + self._dv)
        reach = float(np.linalg.norm(np.abs(r) + e + rest)) + self._ball
        return [min(mass, payload_mass_bound(state, self._jumps, self._jump_frame, u, reach,
                                             self._load_error))]

    def _kinetic_terms(self, x):
        """(dT/dq, Gamma) at x, exact: one AutoDiffXd pass seeded on the model's q, and on
        its v too under velocity noise for Gamma (see the module; zeros without noise)."""
        model, nv = self._model, self._nv
        plant, context = self._autodiff, self._autodiff_context
        noisy = bool(self._dv.any())
        full = model.plant.GetPositionsAndVelocities(model.state_at(x).context())
        seeds = np.zeros((full.size, 2 * nv if noisy else nv))
        seeds[model._positions, np.arange(model.num_positions)] = 1.0
        if noisy:
            seeds[model.plant.num_positions() + np.asarray(model._velocities),
                  nv + np.arange(nv)] = 1.0
        plant.SetPositionsAndVelocities(context, InitializeAutoDiff(full, seeds))
        gradient = plant.CalcKineticEnergy(context).derivatives()[:nv]
        gradient = gradient if gradient.size else np.zeros(nv)
        if not noisy:
            return gradient, np.zeros(nv)
        ix = model._velocities
        M = plant.CalcMassMatrix(context)[np.ix_(ix, ix)]
        plant.CalcForceElementsContribution(context, self._autodiff_forces)
        forces = ExtractGradient(plant.CalcGeneralizedForces(context, self._autodiff_forces)[ix])
        # dM[i, j, k] = d M_jk / d q_i; d (dT/dq_i) / dv_j = (dM/dq_i v)_j
        dM = np.moveaxis(ExtractGradient(M.reshape(-1)).reshape(nv, nv, 2 * nv)[:, :, :nv],
                         2, 0)
        slope = forces[:, nv:] + dM @ x[model.num_positions:]
        return gradient, np.abs(slope) @ self._dv + 0.5 * (np.abs(dM) @ self._dv) @ self._dv

    def _start(self, context, discrete_state):
        x = self._state_port.Eval(context)
        p, g, M, _, _, gamma = self._terms(x)
        nu, nv = self._model.num_controls, self._nv
        # the control before the first: none (NaN; E_0 bounds the error under the first)
        memory = [p, g, self._E0, np.full(nu, np.nan)]
        if self._positions:  # no pbar yet
            memory = [np.full(nv, np.nan), g, self._E0, np.full(nu, np.nan),
                      x[:self._model.num_positions], M.ravel()]
        memory.append(gamma)
        discrete_state.set_value(self._memory, np.concatenate(memory))
        discrete_state.set_value(self._estimate, self._initial_estimate())

    def _start_current(self, context, state):
        values = state.get_mutable_discrete_state()
        self._start(context, values)
        values.set_value(self._start_time, [context.get_time()])

    def _update_current(self, context, state):
        """The update with current=True, on the filter's clock: offset 0, the event times of
        a filter's updates (at an offset of one period they fall an ulp after them at some
        samples, which then read the estimate before); none at the start's own sample."""
        if context.get_time() - context.get_discrete_state(self._start_time).value()[0] \
                < 0.5 * self._dt:
            return
        self._update(context, state.get_mutable_discrete_state())

    def _update(self, context, discrete_state):
        if self._positions:
            return self._update_from_positions(context, discrete_state)
        nv, dt, alpha = self._nv, self._dt, self._alpha
        memory = context.get_discrete_state(self._memory).value()
        estimate = context.get_discrete_state(self._estimate).value()
        r, mass = estimate[:nv], self._mass_of(estimate)
        p_prev, g_prev, e_prev = memory[:nv], memory[nv:2 * nv], memory[2 * nv:3 * nv]
        nu = self._model.num_controls
        u_before, gamma_prev = memory[3 * nv:3 * nv + nu], memory[3 * nv + nu:]
        p, g, M, B, state, gamma = self._terms(self._state_port.Eval(context))
        u = self._control_port.Eval(context)
        jump = self._jump(state, M, u - u_before, mass)  # at t_{k-1}: the window's start
        tau_hat = (p - p_prev) / dt - B @ u - 0.5 * (g_prev + g)
        r = r + alpha * (tau_hat - r)
        e = (1.0 - alpha) * (e_prev + self._rho * dt + jump) + alpha * (
            0.5 * self._rho * dt + self._eps + 0.5 * (gamma_prev + gamma)
            + self._step_shift(B, u - u_before))
        noise = alpha * 2.0 * np.abs(M) @ self._dv / dt
        discrete_state.set_value(self._memory, np.concatenate([p, g, e, u, gamma]))
        discrete_state.set_value(self._estimate, np.concatenate(
            [r, e + self._ahead + noise, self._mass_bound(state, u, r, e + noise, mass)]))

    def _update_from_positions(self, context, discrete_state):
        """The update with momentum_from="positions" (see the module)."""
        nv, nq, nu = self._nv, self._model.num_positions, self._model.num_controls
        dt, alpha = self._dt, self._alpha
        memory = context.get_discrete_state(self._memory).value()
        estimate = context.get_discrete_state(self._estimate).value()
        r, mass = estimate[:nv], self._mass_of(estimate)
        pbar_prev, g_prev, e_prev = memory[:nv], memory[nv:2 * nv], memory[2 * nv:3 * nv]
        u_before = memory[3 * nv:3 * nv + nu]
        rest = memory[3 * nv + nu:]
        q_prev, M_prev = rest[:nq], rest[nq:nq + nv * nv].reshape(nv, nv)
        gamma_prev = rest[nq + nv * nv:]
        x = self._state_port.Eval(context)
        _, g, M, B, state, gamma = self._terms(x)
        u = self._control_port.Eval(context)
        jump = self._jump(state, M, u - u_before, mass)
        pbar = 0.5 * (M_prev + M) @ (x[:nq] - q_prev) / dt  # the period's mean momentum
        if np.isnan(pbar_prev).any():  # the first period: pbar_0 unknown, no estimate yet
            e = e_prev + self._rho * dt + jump
        else:
            tau_hat = (pbar - pbar_prev) / dt - 0.5 * B @ (u_before + u) - g_prev
            r = r + alpha * (tau_hat - r)
            # the triangle's weight before t_{k-1}, where the jump is: 1/2
            e = (1.0 - alpha) * (e_prev + self._rho * dt + jump) + alpha * (
                self._rho * dt + self._eps + 0.5 * jump + gamma_prev
                + self._step_shift(B, u - u_before))
        noise = alpha * 4.0 * np.abs(M) @ self._dq / dt**2
        discrete_state.set_value(self._memory, np.concatenate(
            [pbar, g, e, u, x[:nq], M.ravel(), gamma]))
        discrete_state.set_value(self._estimate, np.concatenate(
            [r, e + self._ahead + noise, self._mass_bound(state, u, r, e + noise, mass)]))


def filter_horizon(period: float, *, actuation_delay: int = 0, plant_step: float = 0.0,
                   current: bool = False) -> float:
    """The `horizon` (s) of an observer feeding a filter of this period: the filter reads its
    estimate a period after it is made (Drake's simultaneous discrete updates; at once with
    `current`, an observer updating before them), its control acts `actuation_delay` periods
    later, and a discrete plant's first step of each period applies the control before
    (`plant_step`): `(1 + actuation_delay - current) period + plant_step`."""
    return (1 + actuation_delay - int(current)) * period + plant_step


def _per_joint(value, label, size):
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size == 1:
        v = np.full(size, v[0])
    if v.size != size or not np.isfinite(v).all() or (v < 0).any():
        raise ValueError(f"{label}={np.asarray(value).tolist()} must be one value or {size} "
                         "values, finite and >= 0")
    return v


def bound_optimal_gains(M: np.ndarray, *, period: float, rate_bound: Vector,
                        velocity_noise_bound: float | Vector = 0.0,
                        position_noise_bound: float | Vector = 0.0) -> np.ndarray:
    """The K_O per joint that makes MomentumObserver's steady bound least at mass matrix M.

    The steady bound of joint j, `rho Delta (1 - alpha) / alpha + alpha c_j` plus terms
    free of alpha, with `c_j = 2 |M|_j dv / Delta` (momentum from the velocity) or `4 |M|_j
    dq / Delta^2` (from the positions), is least at `alpha = sqrt(rho Delta / c_j)`; so K_O
    = -ln(1 - alpha) / Delta (inf where alpha >= 1: no noise, or a noise too small to
    matter, where the one-period estimate is best). `|M|_j` is row j's sum of `|M_ij|`.

    Args:
        M: the model's mass matrix at the state the gains are for (nv x nv).
        period: Delta (s), > 0.
        rate_bound: rho (N m/s) per joint or one value, >= 0.
        velocity_noise_bound: dv (rad/s) per joint or one value, >= 0.
        position_noise_bound: dq (rad) per joint or one value, >= 0 (the observer's
            momentum from the positions; give one of the two).
    """
    M = np.asarray(M, dtype=float)
    nv = M.shape[0]
    if M.shape != (nv, nv) or not np.isfinite(M).all():
        raise ValueError(f"M of shape {M.shape} must be a finite square matrix")
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period={period!r} must be finite and > 0")
    rho = _per_joint(rate_bound, "rate_bound", nv)
    rows = np.abs(M).sum(axis=1)
    noise = (2.0 * rows * _per_joint(velocity_noise_bound, "velocity_noise_bound", nv) / period
             + 4.0 * rows * _per_joint(position_noise_bound, "position_noise_bound", nv)
             / period**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(noise > 0, np.sqrt(rho * period / noise), np.inf)
    return np.where(alpha < 1.0, -np.log1p(-np.minimum(alpha, 1.0 - 1e-16)) / period, np.inf)
