"""Model error the filter must tolerate: statements of it, and the worst case it takes off each row.

Write the true dynamics as `xdot = f + g u + E d` with d unknown in a set D
(DESIGN.md, "Robust rows"). For an HOCBF of relative degree m only psi_{m-1}'s
derivative sees d when the error is matched (it enters where u does: a
mechanical system's accelerations): the true derivative is the nominal one
plus `w . d`, `w = (d psi_{m-1} / dx) E`, and the robust row is the nominal
row (eq. 18) tightened by the support function of D at -w:

    a . u + c - max_{d in D} (-w . d) >= 0.

The forms here:

- `AdditiveError`: `|d_j| <= D_j + k_j |v_j|` per coordinate (a box, with an
  optional viscous part) or `|d|_2 <= D`, on the generalised acceleration or
  the joint torque (numeric route: `w = d psi_{m-1} / dv`, times M^-1 for a
  torque) or on the state derivative (a symbolic ControlAffineModel: `w = d
  psi_{m-1} / dx`, refused where it reaches a lower psi). The margin is the
  dual norm: `sum_j |w_j| (D_j + k_j |v_j|)`, or `|w|_2 D`. Exact.
- `PayloadError`: a payload of unknown mass in [0, mass_max] fixed to a named
  frame, its centre of mass in a box, its rotational inertia about it of
  norm <= inertia_max (numeric route). It changes M and the bias, so the
  error depends on u; the robust row is a second-order cone in u (see
  `payload_cones`): certified for every payload of the set, not tight. A
  point mass at a known point (a box of one point, no inertia: only the mass
  unknown) gets the exact robust row instead (`payload_mass_terms`): two
  small cones per row, the row then holding for every mass and at the
  answer attained by one of them.
- `ParameterBox`: bounded run-time parameters of a ControlAffineModel (the
  ACC's mass and rolling resistance): the row holds at every vertex of the
  box, which is every value in it where the row is affine in each parameter
  (checked when built, as is that no lower psi depends on them). The
  symbolic route's two forms are in hocbf_drake.robust_symbolic.
- `EstimatedTorqueError`: the joint torque error is an estimate r plus
  `|tau - r|_j <= E_j`, both read from an input port each step (a
  `hocbf_drake.systems.MomentumObserver`'s output): margin `-w M^-1 r +
  sum_j |(w M^-1)_j| E_j`.
- `SampledDataError` (numeric route): the control is held over a period
  Delta (and with a one-sample delay applied a period late) while the state
  moves, and the state is measured with an error. Over the time the control
  acts the state stays within `|q(t) - q_k| <= dq`, `|v(t) - v_k| <= dv` per
  coordinate, with `dv = T a_max + e_v`, `dq = T (|v_k| + T a_max) + e_q`,
  T = (1 + delay) Delta, and a_max either the accelerations the user states
  the robot keeps to (`acceleration_bound`: an assumption, which the
  campaign checks) or, by default, `a_max(x_k)_j = |vdot_0_j| + sum_k
  |(M^-1 B)_jk| max(|u_min_k|, |u_max_k|)`, the largest acceleration any
  control in the bound gives (at x_k; its change over the period is second
  order in Delta): a bound, and a large one where the effort limits allow
  large accelerations (an arm's). The row's margin is `L_q . dq +
  L_v . dv` with L the row's Lipschitz constants in each coordinate (DESIGN.md,
  "Sampled data on the numeric route"): stated, or estimated from sampled
  states when the controller is built (an estimate, not a bound: the margin
  is then as good as the sample). With `velocity_slopes="state"` the v part
  is the row's own: at fixed q the row of a barrier b(q) of relative degree 2
  is c(v) + a(q) u, and over `|v - v_k| <= dv` it falls by at most `|g| . dv
  + dv^T H dv / 2`, g = dc/dv at x_k and H a bound on `|d^2 c / dv^2|`
  estimated with L (for linear class-K functions c is a quadratic in v: H
  depends on q alone). g comes from one-sided differences of c in each v_j
  (`PlantHOCBF.velocity_slopes`: the plant's forces and bias accelerations
  swept, `PlantState.velocity_sweep`), within `h_j H_jj / 2`, which is
  added. Rows whose barrier gives no slopes keep `L_v . dv`.
  It plays the part the symbolic route's
  interval margin (hocbf_drake.intersample) plays there: that one encloses
  the states reachable in a period by interval arithmetic on the model's
  expressions and bounds the row's fall over them at every step, certified;
  this one multiplies a per-row constant by a per-step bound of the motion.
"""

from dataclasses import dataclass, replace
from math import sqrt
from typing import NamedTuple

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.symbolic import Variable

__all__ = [
    "CONTROL_HISTORY",
    "AdditiveError",
    "EstimatedTorqueError",
    "ModelErrorCheck",
    "ParameterBox",
    "PayloadError",
    "SampledDataError",
    "as_model_errors",
    "best_robust_row",
    "check_model_error",
    "effort_factor",
    "jump_bound",
    "jump_terms",
    "lukacs_cones",
    "mass_cubics",
    "mass_polynomials",
    "mass_worst_case",
    "payload_cones",
    "payload_mass_bound",
    "payload_mass_terms",
    "sampled_data_margin",
    "torque_reach",
]


def _nonnegative(value, label, size=None):
    """A float array >= 0, finite, of `size` entries (a scalar is broadcast)."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if size is not None:
        if arr.size == 1:
            arr = np.full(size, arr[0])
        if arr.size != size:
            raise ValueError(f"{label}={np.asarray(value).tolist()} has {arr.size} entries; "
                             f"the model has {size}")
    if arr.size == 0 or not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"{label}={np.asarray(value).tolist()} must be finite values >= 0")
    return arr


@dataclass(frozen=True)
class AdditiveError:
    """An additive error d of the dynamics, `|d_j| <= bound_j + velocity_gain_j |v_j|`.

    Args:
        bound: D, one value per coordinate (or one for all); with
            norm="2" one value, `|d|_2 <= D`.
        on: where d enters: "acceleration" (vdot = vdot_model + d, numeric
            route, one value per velocity), "torque" (M vdot = ... + d, numeric
            route: `d psi / dv` times M^-1), or "state" (xdot = f + g u + d,
            a symbolic ControlAffineModel, one value per state).
        norm: "box" (per coordinate; the margin is the 1-norm of w weighted by
            D) or "2" (a ball; the margin is `|w|_2 D`).
        velocity_gain: k_j >= 0, a viscous part `k_j |v_j|` of each bound
            (friction `(c_true - c_model) v` with `|c_true - c_model| <= k`);
            box only, numeric route.
    """

    bound: object
    on: str = "acceleration"
    norm: str = "box"
    velocity_gain: object = None

    def __post_init__(self):
        if self.on not in ("acceleration", "torque", "state"):
            raise ValueError(f"AdditiveError on={self.on!r} must be 'acceleration', 'torque' "
                             "or 'state'")
        if self.norm not in ("box", "2"):
            raise ValueError(f"AdditiveError norm={self.norm!r} must be 'box' or '2'")
        _nonnegative(self.bound, "AdditiveError bound")
        if self.norm == "2" and np.asarray(self.bound).size != 1:
            raise ValueError(f"AdditiveError bound={np.asarray(self.bound).tolist()}: a 2-norm "
                             "bound is one value")
        if self.velocity_gain is not None:
            if self.norm != "box" or self.on == "state":
                raise ValueError("AdditiveError velocity_gain needs norm='box' and an error on "
                                 "the acceleration or the torque (numeric route)")
            _nonnegative(self.velocity_gain, "AdditiveError velocity_gain")

    def sized(self, size):
        """(D, k) as arrays of `size` entries (k zeros without a viscous part)."""
        bound = _nonnegative(self.bound, "AdditiveError bound",
                             None if self.norm == "2" else size)
        gain = np.zeros(size) if self.velocity_gain is None else _nonnegative(
            self.velocity_gain, "AdditiveError velocity_gain", size)
        return bound, gain


#: The row source's input of the controller's last outputs, newest first (1 + age +
#: actuation_delay of them, k x q; the last the control the estimate's period held): what
#: an EstimatedTorqueError with jumps reads.
CONTROL_HISTORY = "previous_controls"


@dataclass(frozen=True)
class EstimatedTorqueError:
    """A joint-torque error known as an estimate r and a bound E of its error, per step.

    The controller gets an input port `port` of 2 nv values (r, then E);
    the row is tightened by `-w M^-1 r + sum_j |(w M^-1)_j| E_j`. Numeric route.

    With `jumps`, E covers the torque error's smooth motion only and its
    jumps at the control's steps are bounded apart (an observer with the
    same `jumps`, hocbf_drake.systems.MomentumObserver): for a payload of
    the set the torque error is affine in the control at a state, so a step
    Delta u of the control moves it by what `payload_cones` bounds with
    `Delta u` in place of u's affine terms (`jump_terms`). The steps since
    the control the estimate's period held (`age + actuation_delay` the
    controller already made, and the one it is choosing) then move it by
    that map of their sum, `u - u_held` (the map taken at the row's state,
    as the payload's cones are), and the row adds the cones `t >= |E_k (u -
    u_held)|` (a cone program), at most the sum of the steps' own bounds.

    Args:
        port: the name of the controller's input port.
        jumps: the PayloadError whose torque error jumps with the control, or None.
        age: the periods from the estimate's sample to the controller's update
            that reads it (1: an observer updating with the filter, Drake's
            simultaneous discrete updates; 0: `MomentumObserver(current=True)`),
            which with the actuation delay makes the number of steps made since.
        mass_bound: the port ends with a bound of the payload's mass (2 nv + 1
            values: an observer with `other_error`), which the jumps' map
            takes as the set's mass_max.
    """

    port: str = "torque_error_estimate"
    jumps: "PayloadError | None" = None
    age: int = 1
    mass_bound: bool = False

    def __post_init__(self):
        if self.jumps is not None and not isinstance(self.jumps, PayloadError):
            raise ValueError(f"EstimatedTorqueError jumps={self.jumps!r} must be a "
                             "PayloadError or None")
        if self.age not in (0, 1) or isinstance(self.age, bool):
            raise ValueError(f"EstimatedTorqueError age={self.age!r} must be 0 or 1 (periods)")
        if self.mass_bound and self.jumps is None:
            raise ValueError("EstimatedTorqueError mass_bound=True bounds the mass of jumps' "
                             "payload: give jumps")

    def port_size(self, nv):
        """The port's size: (r, E), or (r, E, mbar) with mass_bound."""
        return 2 * nv + int(self.mass_bound)

    def payload(self, estimate):
        """The jumps' payload set at a port's value: mass_max the value's mbar with
        mass_bound."""
        jumps = self.jumps
        if not self.mass_bound or jumps is None:
            return jumps
        return jumps.up_to(float(estimate[-1]))


@dataclass(frozen=True)
class PayloadError:
    """A payload of unknown mass fixed to a frame of the plant (numeric route).

    The set: mass m in [0, mass_max], centre of mass c in the box
    [com_lower, com_upper] of the frame (its coordinates), and within
    `com_radius` of the box's centre if given, rotational inertia about c of
    spectral norm <= inertia_max (0: a point mass). See `payload_cones` for
    the row it gives (it takes c in the ball about the box's centre that
    holds the box, or of com_radius if smaller): certified, not tight. A
    point mass at a known point (com_lower == com_upper, inertia_max 0) gets
    the exact row instead (`payload_mass_terms`), unless a torque error is
    stated beside it (which acts through the payload's mass matrix: the
    certified cones take it) or a second payload.

    Args:
        frame: the frame (name or Frame) the payload is fixed to.
        mass_max: the largest mass (kg), >= 0.
        com_lower, com_upper: the box of the centre of mass in the frame (m).
        inertia_max: the largest rotational inertia about c (kg m^2), >= 0.
        com_radius: c is also within this of the box's centre (m), or None.
    """

    frame: object
    mass_max: float
    com_lower: tuple = (0.0, 0.0, 0.0)
    com_upper: tuple = (0.0, 0.0, 0.0)
    inertia_max: float = 0.0
    com_radius: float | None = None

    def __post_init__(self):
        _nonnegative(self.mass_max, "PayloadError mass_max", 1)
        if self.com_radius is not None:
            _nonnegative(self.com_radius, "PayloadError com_radius", 1)
        _nonnegative(self.inertia_max, "PayloadError inertia_max", 1)
        low, high = (np.asarray(v, dtype=float).reshape(-1) for v in (self.com_lower,
                                                                      self.com_upper))
        if low.size != 3 or high.size != 3 or not np.isfinite([*low, *high]).all():
            raise ValueError(f"PayloadError com_lower={np.asarray(self.com_lower).tolist()} "
                             f"and com_upper={np.asarray(self.com_upper).tolist()} must be 3 "
                             "finite numbers each")
        if (low > high).any():
            raise ValueError(f"PayloadError com_lower={low.tolist()} lies above "
                             f"com_upper={high.tolist()}: an inverted box")

    @property
    def center(self):
        """The centre of the box (in the frame)."""
        return 0.5 * (np.asarray(self.com_lower, float) + np.asarray(self.com_upper, float))

    @property
    def is_point_mass(self):
        """Whether only the mass is unknown (a box of one point and no inertia), which
        makes the rows exact (`payload_mass_terms`)."""
        return self.inertia_max == 0.0 and tuple(self.com_lower) == tuple(self.com_upper)

    def up_to(self, mass):
        """The set of these payloads of mass at most `mass` (kg): itself where mass >=
        mass_max (an online mass bound's set)."""
        return self if mass >= self.mass_max else replace(self, mass_max=float(mass))

    @property
    def radius(self):
        """The radius of the ball about `center` that holds the set of c."""
        box = 0.5 * float(np.linalg.norm(np.asarray(self.com_upper, float)
                                         - np.asarray(self.com_lower, float)))
        return box if self.com_radius is None else min(box, float(self.com_radius))


@dataclass(frozen=True)
class ParameterBox:
    """Run-time parameters of a ControlAffineModel known only to lie in a box.

    The values on the controller's parameter ports are the nominal model
    (the CLF rows and the diagnostics' nominal row use them); every HOCBF
    row whose derivation uses a boxed parameter holds for every value in the
    box instead (hocbf_drake.robust_symbolic).

    Args:
        bounds: {parameter Variable or its name: (low, high)}; the rows hold
            for every value in the box (at each of its 2^p vertices).
    """

    bounds: dict

    def __post_init__(self):
        if not isinstance(self.bounds, dict) or not self.bounds:
            raise ValueError(f"ParameterBox bounds={self.bounds!r} must be a non-empty dict "
                             "{parameter: (low, high)}")
        for key in self.bounds:
            self.interval(key)

    def interval(self, key):
        """(low, high) of one key, validated: two finite numbers, low <= high."""
        pair = np.asarray(self.bounds[key], dtype=float).reshape(-1)
        if pair.size != 2:
            raise ValueError(f"ParameterBox bounds of {key}: {pair.tolist()} must be one pair "
                             "(low, high)")
        low, high = (float(v) for v in pair)
        if not (np.isfinite(low) and np.isfinite(high)):
            raise ValueError(f"ParameterBox bounds of {key}: ({low!r}, {high!r}) must be "
                             "finite")
        if low > high:
            raise ValueError(f"ParameterBox bounds of {key}: low={low!r} > high={high!r}: "
                             "an inverted box")
        return low, high

    def resolve(self, parameters, model_name="model"):
        """{Variable: (low, high)}: each key matched to one of the model's parameters.

        Args:
            parameters: the model's run-time parameter Variables.
            model_name: the model's name, for messages.

        Raises:
            ValueError: a key names no parameter of the model, or a name two.
        """
        parameters = list(parameters)
        names = [str(v) for v in parameters]
        out = {}
        for key in self.bounds:
            label = str(key) if isinstance(key, Variable) else repr(key)
            if isinstance(key, Variable):
                found = [v for v in parameters if v.get_id() == key.get_id()]
            elif isinstance(key, str):
                found = [v for v in parameters if v.get_name() == key]
            else:
                raise ValueError(f"ParameterBox key {label} must be a parameter Variable or "
                                 "its name")
            if not found:
                raise ValueError(f"ParameterBox key {label} is not a run-time parameter of the "
                                 f"model {model_name!r}; it has {names}")
            if len(found) > 1:
                raise ValueError(f"ParameterBox key {label} names {len(found)} parameters of "
                                 f"the model {model_name!r}; give the Variable instead")
            out[found[0]] = self.interval(key)
        return out


@dataclass(frozen=True)
class SampledDataError:
    """The state's motion while a control is held, and its measurement error (numeric route).

    Args:
        period: Delta, the period the control is held (the filter's dt).
        delay_steps: 0, or 1 for a control applied one period late.
        position_error, velocity_error: bounds on the measured q and v's
            errors (one value or one per coordinate), >= 0.
        acceleration_bound: `|vdot_j|` the robot keeps to (one value or nv),
            stated; None: the largest any control in the bound gives.
        lipschitz: {HOCBF name: (L_q, L_v)} (nq and nv values) or None: then
            estimated when the controller is built, as the largest `|d row /
            dx_j|` by central differences at `samples` seeded states inside
            the joint and velocity limits (speeds up to 3), with the control
            that holds the arm still there plus up to `control_fraction` of
            the bound, times `safety`.
        samples, seed, safety, control_fraction: that estimate's states, seed,
            factor (>= 1) and spread of controls (in (0, 1]).
        velocity_slopes: "lipschitz" (the v part of the margin `L_v . dv`)
            or "state" (each row's own slopes in v at the measured state x_k,
            and a bound on its curvature in v: see the module).
        curvature: with velocity_slopes="state", {HOCBF name: nv x nv} bounds
            on `|d^2 c / dv_i dv_j|` of its row, or None: estimated when the
            controller is built, as the largest at the same sampled states
            as L, times `safety`.
    """

    period: float
    delay_steps: int = 0
    position_error: object = 0.0
    velocity_error: object = 0.0
    acceleration_bound: object = None
    lipschitz: dict | None = None
    samples: int = 48
    seed: int = 0
    safety: float = 1.5
    control_fraction: float = 0.25
    velocity_slopes: str = "lipschitz"
    curvature: dict | None = None

    def __post_init__(self):
        if not (np.isfinite(self.period) and self.period > 0):
            raise ValueError(f"SampledDataError period={self.period!r} must be finite and > 0")
        if self.delay_steps not in (0, 1):
            raise ValueError(f"SampledDataError delay_steps={self.delay_steps!r} must be 0 or 1")
        _nonnegative(self.position_error, "SampledDataError position_error")
        _nonnegative(self.velocity_error, "SampledDataError velocity_error")
        if self.acceleration_bound is not None:
            _nonnegative(self.acceleration_bound, "SampledDataError acceleration_bound")
        if int(self.samples) < 1 or not (np.isfinite(self.safety) and self.safety >= 1.0):
            raise ValueError(f"SampledDataError samples={self.samples!r} must be >= 1 and "
                             f"safety={self.safety!r} >= 1")
        if not 0.0 < self.control_fraction <= 1.0:
            raise ValueError(f"SampledDataError control_fraction={self.control_fraction!r} "
                             "must be in (0, 1]")
        if self.velocity_slopes not in ("lipschitz", "state"):
            raise ValueError(f"SampledDataError velocity_slopes={self.velocity_slopes!r} must "
                             "be 'lipschitz' or 'state'")
        if self.curvature is not None and self.velocity_slopes != "state":
            raise ValueError("SampledDataError curvature= is read only with "
                             f"velocity_slopes='state' (not {self.velocity_slopes!r})")

    def motion_bounds(self, nq, nv):
        """(T, a_max or None, e_q, e_v) for nq positions and nv velocities: T = (1 + delay)
        period and the stated bounds as arrays (None: a_max from the control bound at x)."""
        a_max = None if self.acceleration_bound is None else _nonnegative(
            self.acceleration_bound, "acceleration_bound", nv)
        return ((1 + self.delay_steps) * self.period, a_max,
                _nonnegative(self.position_error, "position_error", nq),
                _nonnegative(self.velocity_error, "velocity_error", nv))


def as_model_errors(model_error):
    """The list of model-error statements of a `model_error=` argument (None, one, or a list)."""
    if model_error is None:
        return []
    errors = list(model_error) if isinstance(model_error, (list, tuple)) else [model_error]
    kinds = (AdditiveError, PayloadError, ParameterBox, EstimatedTorqueError, SampledDataError)
    for e in errors:
        if not isinstance(e, kinds):
            raise ValueError(
                f"model_error={e!r} must be an AdditiveError, PayloadError, "
                "ParameterBox, EstimatedTorqueError or SampledDataError")
    return errors


# --- the numeric route ---------------------------------------------------------------------


def additive_margin(w, error, v):
    """The support-function margin of each row for an additive error (w: rows x nv)."""
    bound, gain = error.sized(w.shape[1])
    if error.norm == "2":
        return np.sqrt((w * w).sum(axis=1)) * bound[0]  # |w|_2 D
    return np.abs(w) @ (bound + gain * np.abs(v))  # sum_j |w_j| (D_j + k_j |v_j|)


def sampled_data_margin(state, error, lipschitz, slopes=None, bounds=None):
    """Each row's sampled-data margin `L_q . dq + L_v . dv` at a PlantState (see the module).

    lipschitz: (L_q, L_v), rows x nq and rows x nv. slopes: None, or (G, H,
    h) of `velocity_slopes="state"`: G (rows x nv) each row's one-sided
    differences of c in v at the state, with steps h (nv): within `h_j / 2
    |d^2 c / dv_j^2|` of dc/dv (a NaN row: none, L_v is used), H (rows x nv x
    nv) the bound of its `|d^2 c / dv^2|`. bounds: the
    error's `motion_bounds` for the model (default: found here).
    """
    model = state.model
    T, a_max, e_q, e_v = bounds or error.motion_bounds(model.num_positions,
                                                       model.num_velocities)
    if a_max is None:
        reach = np.maximum(np.abs(model.u_min), np.abs(model.u_max))
        a_max = np.abs(state.vdot_drift) + np.abs(state.Minv_B) @ reach
    dv = T * a_max + e_v
    dq = T * (np.abs(state.v) + T * a_max) + e_q
    L_q, L_v = lipschitz
    if slopes is None:
        return L_q @ dq + L_v @ dv
    G, H, h = slopes
    # the fall of c(q_k, v) over |v - v_k| <= dv: |g| . dv + dv^T H dv / 2, g within h H_jj / 2
    fall = (np.abs(G) + 0.5 * h * np.diagonal(H, axis1=1, axis2=2)) @ dv + 0.5 * (H @ dv) @ dv
    return L_q @ dq + np.where(np.isnan(fall), L_v @ dv, fall)


def payload_cones(state, error, frame, w, torque=None):
    """The second-order cone form of a payload's worst case at a PlantState.

    With M the model's mass matrix (M = L L^T) and vdot_0(u) = M^-1 (B u +
    tau) the model's acceleration, a point mass m at c changes the
    acceleration to vdot_P = vdot_0 + M^-1 J_c^T F: the force it puts on the
    arm is `F = -Lambda (e_c(u))`, e_c the acceleration of c under vdot_0
    less gravity, `Lambda = (I / m + A)^-1`, A = J_c M^-1 J_c^T (so Lambda <=
    m I and <= A^-1). A row `w_i . vdot + ...` then moves by `-beta_i .
    Lambda e_c`, beta_i = J_c M^-1 w_i, and, two bounds of it taken per row
    (both hold; the smaller is used)::

        |beta_i| m / (1 + m a_lo) |e_c(u)|     (a_lo <= the least eigenvalue of A),
        |L^-1 w_i| m sqrt(a / (1 + m a)) |e_c(u)|     (Cauchy-Schwarz in the
                                                       M_P^-1 product; a >= the largest),

    both increasing in m: m = m_max is the worst. With c within rho of the
    centre c0, `|e_c| <= |e_c0(u)| + rho (|alpha(u)| + |omega|^2)` and
    `|beta_i(c)| <= |J_c0 M^-1 w_i| + rho |J_r M^-1 w_i|` (J_r the frame's
    angular-velocity Jacobian, alpha its angular acceleration under vdot_0).
    A rotational inertia I about c (`|I| <= inertia_max`) adds the couple `I
    alpha + omega x I omega` to the load: the Cauchy-Schwarz bound alone then,
    plus `|L^-1 w_i| sigma_r inertia_max (|alpha(u)| + |omega|^2)`, sigma_r =
    `|L^-1 J_r^T|`. `|e_c0(u)|` and `|alpha(u)|` are norms of affine functions of
    u: the cones `t1 >= |E1 u + e1|`, `t2 >= |E2 u + e2|`. Certified for every
    payload of the set; not tight (the tests measure how far from the worst
    sampled payload).

    A torque error d beside the payload (`torque`, see `torque_reach`) acts
    through the mass matrix with the payload in it: `M vdot = ... + d + J_c^T
    F` gives `F = -Lambda (e_c(u) + J_c M^-1 d)` (and alpha moves by `J_r
    M^-1 d`), so the norms take `|J_c M^-1 d|` and `|J_r M^-1 d|` on top, at
    their largest over the d stated (the row's own `w M^-1 d` is the torque
    error's margin).

    Returns:
        (coef, const, cones): per row the coefficients (of t1, t2) and the
        constant of its margin `coef . t + const`; cones [(E1, e1), (E2, e2)].
    """
    load = _payload_load(state, error, frame, w)
    J_r, J_c, Minv_J, Minv_w, sigma_r = load.J_r, load.J_c, load.Minv_J, load.Minv_w, load.sigma_r
    rho, m, iota = error.radius, float(error.mass_max), float(error.inertia_max)
    a = load.a
    s = np.sqrt(np.maximum((w.T * Minv_w).sum(axis=0), 0.0))  # |L^-1 w_i|
    k = s * m * sqrt(a / (1.0 + m * a))  # the Cauchy-Schwarz bound
    if iota == 0.0:  # a point mass: the force bound too, per row
        beta = np.linalg.norm(J_c @ Minv_w, axis=0) + rho * np.linalg.norm(J_r @ Minv_w, axis=0)
        k = np.minimum(k, beta * m / (1.0 + m * load.a_lo))
    spin = float(load.omega @ load.omega)
    c2 = k * rho + s * sigma_r * iota
    const = c2 * spin
    if torque is not None:  # |e_c + J_c M^-1 d| <= |e_c| + max |J_c M^-1 d|, alpha alike
        const = const + k * torque_reach(Minv_J[:, 3:].T, *torque) + c2 * torque_reach(
            Minv_J[:, :3].T, *torque)
    return np.column_stack([k, c2]), const, [(load.E1, load.e1), (load.E2, load.e2)]


class _Load(NamedTuple):
    """A payload set's point at a PlantState, in `payload_cones`' notation: the Jacobians,
    M^-1 [J^T, w^T], sigma_r = |L^-1 J_r^T|, A's eigenvalue bounds over the ball (a >= the
    largest, a_lo <= the least), e_c(u) = E1 u + e1, alpha(u) = E2 u + e2 (e1 and e2 from
    the point's bias acceleration, rotational and translational, and gravity), omega."""

    J_r: np.ndarray
    J_c: np.ndarray
    Minv_J: np.ndarray
    Minv_w: np.ndarray
    sigma_r: float
    a: float
    a_lo: float
    E1: np.ndarray
    e1: np.ndarray
    E2: np.ndarray
    e2: np.ndarray
    omega: np.ndarray
    bias_r: np.ndarray
    bias_t: np.ndarray
    gravity: np.ndarray


def _payload_load(state, error, frame, w):
    """`_Load` of the set `error` at a PlantState, with the rows' w (rows x nv; 0 rows: none)."""
    J, bias = _point_kinematics(state, frame, error.center)
    J_r, J_c = J[:3], J[3:]
    # |L^-1 X^T| and its least singular value from X M^-1 X^T; |L^-1 w_i|^2 = w_i M^-1 w_i
    Minv = state.solve_mass(np.hstack([J.T, w.T]))  # M^-1 [J^T, w^T], one solve
    Minv_J = Minv[:, :6]  # nv x 6
    sigma_r = sqrt(max(np.linalg.eigvalsh(J_r @ Minv_J[:, :3])[-1], 0.0))
    low, high = (sqrt(max(v, 0.0)) for v in np.linalg.eigvalsh(J_c @ Minv_J[:, 3:])[[0, -1]])
    rho = error.radius
    gravity = state.model.plant.gravity_field().gravity_vector()
    bias_r, bias_t = bias.rotational(), bias.translational()
    return _Load(J_r=J_r, J_c=J_c, Minv_J=Minv_J, Minv_w=Minv[:, 6:], sigma_r=sigma_r,
                 a=(high + rho * sigma_r) ** 2, a_lo=max(low - rho * sigma_r, 0.0) ** 2,
                 E1=J_c @ state.Minv_B, e1=J_c @ state.vdot_drift + bias_t - gravity,
                 E2=J_r @ state.Minv_B, e2=J_r @ state.vdot_drift + bias_r,
                 omega=J_r @ state.v, bias_r=bias_r, bias_t=bias_t, gravity=gravity)


def jump_terms(state, error, frame, w):
    """How far a step of the control moves each row through a payload's torque error.

    For one payload of the set the torque error at a state is affine in u
    (`payload_cones`: `-beta_i . Lambda e_c(u)` and the couple `I alpha(u)`,
    e_c and alpha affine in u, the spin terms free of it), so a step `Delta
    u` moves row i by at most `coef_i . (|E1 Delta u|, |E2 Delta u|)`: the
    cones' own bound, with their matrices and coefficients and without the
    constant. (With `w` = M's rows, the rows are the joint torques
    themselves: `w M^-1 = I`.)

    Returns:
        (coef, E1, E2): coef rows x 2; E1, E2 3 x q.
    """
    coef, _, ((E1, _), (E2, _)) = payload_cones(state, error, frame, w)
    return coef, E1, E2


def jump_bound(coef, E1, E2, steps):
    """Each row's bound on its move over k steps of the control (`jump_terms`' terms).

    The sum over the steps s (k x q, or one step of q) of `coef (|E1 s|, |E2 s|)`.
    """
    steps = np.asarray(steps, dtype=float).reshape(-1, E1.shape[1])
    norms = np.column_stack([np.linalg.norm(steps @ E1.T, axis=1),
                             np.linalg.norm(steps @ E2.T, axis=1)])
    return coef @ norms.sum(axis=0)


def payload_mass_bound(state, error, frame, u, torque_bound, load_error=0.0):
    """The largest mass of a point payload of the set that a torque error within
    `torque_bound` allows, at a PlantState under the control u (set membership).

    With `payload_cones`' notation the payload puts `tau_P = J_c^T F`, `F = -Lambda
    e_c(u)`, on the arm, and over the ball of c (radius rho about c0, A's largest
    eigenvalue there at most a)::

        |tau_P| >= m / (1 + m a) s e,   s = sigma_min(J_c0) - rho |J_r|,
                                        e = |e_c0(u)| - rho (|alpha(u)| + |omega|^2),

    (`|J_c^T F| >= sigma_min(J_c) |F|`, `Lambda >= m / (1 + m a) I`), times `1 -
    load_error` (the state's own error: a measured velocity's effect on e). So `|tau_P|
    <= torque_bound` (a 2-norm) gives `m <= b / (s e - a b)` where `s e > a b`, inf
    elsewhere (the state then tells nothing). A point mass only (inertia_max 0).
    """
    terms = _payload_load(state, error, frame, np.zeros((0, state.model.num_velocities)))
    rho, a = error.radius, terms.a
    s = np.linalg.svd(terms.J_c, compute_uv=False)[-1] - rho * np.linalg.norm(terms.J_r, 2)
    vdot = state.Minv_B @ u + state.vdot_drift  # e_c and alpha at u, as the cones' terms
    e_c = terms.J_c @ vdot + terms.bias_t - terms.gravity
    alpha = terms.J_r @ vdot + terms.bias_r
    e = float(np.linalg.norm(e_c)) - rho * (float(np.linalg.norm(alpha))
                                            + float(terms.omega @ terms.omega))
    load = (1.0 - load_error) * max(s, 0.0) * max(e, 0.0)  # |tau_P| >= m / (1 + m a) load
    b = float(torque_bound)
    return b / (load - a * b) if load > a * b else np.inf


def _point_kinematics(state, frame, point):
    """(J, bias) of a point fixed in a frame at a PlantState: its spatial velocity Jacobian
    (6 x nv, angular rows first) and bias acceleration (a SpatialAcceleration), in world."""
    plant, context = state.model.plant, state.context()
    world = plant.world_frame()
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, point,
                                          world, world)[:, state.model._velocities]
    return J, plant.CalcBiasSpatialAcceleration(context, JacobianWrtVariable.kV, frame, point,
                                                world, world)


def torque_reach(X, center, box, ball):
    """An upper bound of the largest 2-norm of X d over the torques d stated.

    d = center + b + e with `|b_j| <= box_j` and `|e|_2 <= ball`: the bound is
    the triangle inequality over the columns of X.
    """
    return (float(np.linalg.norm(X @ center)) + float(np.linalg.norm(X, axis=0) @ box)
            + float(np.linalg.norm(X, 2)) * ball)


def payload_mass_terms(state, error, frame, w):
    """The exact worst case of a point mass of unknown mass at a known point, per row.

    With `payload_cones`' notation at the point c (A = J_c M^-1 J_c^T = V
    diag(lambda) V^T, beta_i = J_c M^-1 w_i, e_c(u) = E1 u + e1), a mass m
    moves row i by `-beta_i . m (I + m A)^-1 e_c(u)`, which with s = m /
    mass_max in [0, 1] and k_l = mass_max lambda_l is::

        -f_i(s, u),   f_i(s, u) = sum_l g_il(u) s / (1 + k_l s),
        g_il(u) = mass_max (V^T beta_i)_l (V^T e_c(u))_l    (affine in u).

    The robust row is `a . u + c - f_i(s, u) >= 0` for every s in [0, 1]
    (`mass_worst_case` gives the worst s at a u, `mass_polynomials` the
    cubic that two cones keep >= 0).

    Returns:
        (k, G, g0): k (3), G (rows x 3 x q) and g0 (rows x 3) with g_i(u) =
        G_i u + g0_i.
    """
    plant = state.model.plant
    J, bias = _point_kinematics(state, frame, error.center)
    J_c = J[3:]
    Minv = state.solve_mass(np.hstack([J_c.T, w.T]))  # M^-1 [J_c^T, w^T], one solve
    lam, V = np.linalg.eigh(J_c @ Minv[:, :3])
    m = float(error.mass_max)
    gravity = plant.gravity_field().gravity_vector()
    beta = m * (V.T @ (J_c @ Minv[:, 3:])).T  # rows x 3
    G = beta[:, :, None] * (V.T @ (J_c @ state.Minv_B))[None]
    g0 = beta * (V.T @ (J_c @ state.vdot_drift + bias.translational() - gravity))[None]
    return m * np.maximum(lam, 0.0), G, g0


def mass_polynomials(k, G, g0):
    """(D, P, p): `f_i(s, u) = N_i(s, u) / D(s)` (`payload_mass_terms`) as polynomials in s.

    `D(s) = prod_l (1 + k_l s)` (> 0 on [0, 1]) and `N_i(s, u) = sum_l g_il(u) s
    prod_{j != l} (1 + k_j s)`, a cubic affine in u: D (4), the coefficients of
    1, s, s^2, s^3; P (rows x 4 x q) and p (rows x 4), N_i = P_i u + p_i.
    """
    pairs = np.array([k[1] * k[2], k[0] * k[2], k[0] * k[1]])  # the other two's product
    D = np.array([1.0, k.sum(), pairs.sum(), k.prod()])
    S = np.column_stack([np.zeros(3), np.ones(3), k.sum() - k, pairs])  # s prod_{j != l}
    return D, np.matmul(S.T, G), g0 @ S


def mass_cubics(a, c, k, G, g0):
    """(F, h, D): each row's cubic `(a_i . u + c_i) D(s) - N_i(s, u) = F_i u + h_i` (its
    coefficients of 1, s, s^2, s^3; rows x 4 x q and rows x 4), >= 0 on [0, 1] exactly
    where the robust row holds for every mass (`mass_polynomials`), and D."""
    D, P, p = mass_polynomials(k, G, g0)
    return a[:, None, :] * D[None, :, None] - P, c[:, None] * D[None, :] - p, D


# Q_1's entries (p_1 + p_0 - 2 y1, p_3 + y2, (p_2 - y2) / 2 + y1), then Q_2's (p_0, y2, y1)
_LUKACS_P = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.5, 0.0],
                      [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
_LUKACS_Y = np.array([[-2.0, 0.0], [0.0, 1.0], [1.0, -0.5], [0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])


def lukacs_cones(G, h, y):
    """Rotated Lorentz cones in z that hold iff each cubic p_i(s) = sum_k (G_ik z + h_ik) s^k
    is >= 0 on [0, 1], for some value of z at the indices y_i = (y_i1, y_i2).

    Markov-Lukacs: a polynomial of degree <= 3 is >= 0 on [0, 1] iff p = s
    sigma_1 + (1 - s) sigma_2 with sigma_k = [1 s] Q_k [1 s]^T, Q_k >= 0 (2 x 2).
    Matching coefficients, Q_2 = [[p_0, y1], [y1, y2]] and Q_1 = [[p_1 + p_0 -
    2 y1, (p_2 - y2 + 2 y1) / 2], [., p_3 + y2]]; a 2 x 2 matrix [[x0, x2], [x2,
    x1]] is >= 0 iff x0 x1 >= x2^2, x0, x1 >= 0 (a rotated Lorentz cone).

    Args:
        G: rows x 4 x n, h: rows x 4 (the coefficients of 1, s, s^2, s^3); y:
            rows x 2 indices of z.

    Returns:
        (A, b), rows x 2 x 3 x n and rows x 2 x 3: `A_ik z + b_ik` in the
        rotated cone, k = 0 for Q_1, 1 for Q_2.
    """
    G, h = np.asarray(G, dtype=float), np.asarray(h, dtype=float)
    A = _LUKACS_P @ G  # rows x 6 x n: the p part of each cone's three entries
    rows = np.arange(len(G))[:, None]
    y = np.asarray(y, dtype=int)
    A[rows, :, y[:, :1]] += _LUKACS_Y[:, 0]
    A[rows, :, y[:, 1:]] += _LUKACS_Y[:, 1]
    A = A.reshape(len(G), 2, 3, G.shape[2])
    b = (h @ _LUKACS_P.T).reshape(len(G), 2, 3)
    return A, b


def mass_worst_case(k, g):
    """max over s in [0, 1] of `f_i(s) = sum_l g_il s / (1 + k_l s)` per row, and the s.

    k: 3 values >= 0, g: rows x 3 (`payload_mass_terms` at a u). f_i(0) = 0,
    so the maximum is >= 0; it is at 0, 1 or a real root in (0, 1) of
    `f_i'(s) prod_l (1 + k_l s)^2 = sum_l g_il prod_{j != l} (1 + k_j s)^2`
    (degree <= 4), the roots the eigenvalues of companion matrices, every
    row in one call. Every candidate (the real part of every root, clipped
    to [0, 1]) is a mass of the set, so a spurious one cannot raise the
    maximum.
    """
    g = np.asarray(g, dtype=float).reshape(-1, 3)
    n = len(g)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    a, b = k[[1, 0, 0]], k[[2, 2, 1]]  # the other two k of each term
    # (1 + a s)^2 (1 + b s)^2, per term: the numerator of f' is g . these, s^0..s^4
    R = g @ np.column_stack([np.ones(3), 2.0 * (a + b), a * a + b * b + 4.0 * a * b,
                             2.0 * a * b * (a + b), (a * b) ** 2])
    lead = R[:, 4]
    regular = np.abs(lead) > 1e-12 * np.abs(R).max(axis=1)
    companion = np.zeros((n, 4, 4))
    companion[:, 1:, :3] = np.eye(3)
    companion[:, :, 3] = -R[:, :4] / np.where(regular, lead, 1.0)[:, None]
    s = np.ones((n, 6))  # the candidates: 1, 0 and the roots
    s[:, 1] = 0.0
    s[:, 2:] = np.linalg.eigvals(companion).real
    for row in np.flatnonzero(~regular):  # a numerator of degree < 4 (or none)
        found = (np.polynomial.polynomial.polyroots(R[row]).real if R[row].any()
                 else np.zeros(0))
        s[row, 2:] = 0.0
        s[row, 2:2 + len(found)] = found
    np.clip(s, 0.0, 1.0, out=s)
    values = (s[:, :, None] / (1.0 + s[:, :, None] * k) * g[:, None, :]).sum(axis=2)
    best = values.argmax(axis=1)
    rows = np.arange(n)
    return values[rows, best], s[rows, best]


def effort_factor(a, c, u_min, u_max):
    """The least s with some u in s [u_min, u_max] meeting `a . u + c >= 0` (inf: none does).

    `max_{u in s U} a . u = s m`, m = max over U of a . u (U holds 0): so
    s = -c / m where c < 0 (0 where the row holds at u = 0).
    """
    a = np.asarray(a, dtype=float).reshape(-1)
    with np.errstate(invalid="ignore"):
        best = float(np.where(a > 0, a * u_max, np.where(a < 0, a * u_min, 0.0)).sum())
    if c >= 0:
        return 0.0
    return -float(c) / best if best > 0 else np.inf


@dataclass(frozen=True)
class ModelErrorCheck:
    """The outcome of `check_model_error`.

    Attributes:
        holds: True if every row can keep its margin within the control bound at
            every state checked.
        failures: one dict per (state, row) that cannot: {"state" (its index),
            "x", "hocbf", "best" (the largest value of the robust row over the
            control bound, < 0), "margin" (the model-error margin at the u that
            attains it), "effort" (the factor on the control bound the row would
            need; inf: no control helps), "vertex" (the parameter-box vertex of
            the row, "" if none)}.
        states: how many states were checked.
    """

    holds: bool
    failures: list
    states: int


def check_model_error(model, hocbfs, model_error, states, *, times=None, parameters=None,
                      class_k_parameters=None):
    """Can each HOCBF row keep its model-error margin with some control in the bound?

    In the spirit of Theorem 5 (U_max <= F_min for the nominal rows): at each
    state, each robust row alone is maximised over u in the control bound,
    `max_u a . u + c - margin(u)`; a negative best means the bound on the model
    error is too large for the control bound there (the QP must fail at that
    state, whatever the other rows). Linear margins are maximised in closed
    form; a payload's cone margin by a small cone program (Clarabel), a point mass's
    exact one by its two cones per row (`lukacs_cones`).

    Args:
        model, hocbfs: the model and the HOCBFs of the filter.
        model_error: the statement(s) of the model error.
        states: N model states; times: N times (default 0); parameters: N
            flat run-time parameter vectors (default none).
        class_k_parameters: the flat class-K parameters (default the HOCBFs').

    Returns:
        A ModelErrorCheck.
    """
    errors = as_model_errors(model_error)
    source = model.row_source(hocbfs, [], model_error=errors)
    k = (np.concatenate([h.class_k_defaults for h in hocbfs]) if class_k_parameters is None
         else np.asarray(class_k_parameters, dtype=float))
    states = np.atleast_2d(np.asarray(states, dtype=float))
    times = np.zeros(len(states)) if times is None else np.asarray(times, dtype=float)
    thetas = model.parameters_per_state(None, parameters, len(states))
    u_min, u_max = model.u_min, model.u_max
    failures = []
    for index, (x, t, theta) in enumerate(zip(states, times, thetas, strict=True)):
        rows = source(x, float(t), np.asarray(theta, dtype=float), k)
        owner = rows.layout.row_owner  # several rows per HOCBF: a ParameterBox's vertices
        for i in range(len(rows.barrier_c)):  # each QP row (cones: one per HOCBF)
            h = hocbfs[i if owner is None else owner[i]]
            a, c = rows.barrier_a[i], rows.barrier_c[i]
            best, margin = best_robust_row(rows, i, u_min, u_max)
            if best < 0.0:
                failures.append({"state": index, "x": x.tolist(), "hocbf": h.name,
                                 "best": best, "margin": margin,
                                 "effort": effort_factor(a, c, u_min, u_max),
                                 "vertex": "" if owner is None else source.row_labels[i]})
    return ModelErrorCheck(holds=not failures, failures=failures, states=len(states))


def best_robust_row(rows, i, u_min, u_max):
    """(best, margin): the largest value over u in [u_min, u_max] of QP row i of `rows`
    (a RowValues) with its whole model-error margin, and that margin at the u attaining it.

    The row is `a . u + c - margin_u(u)` (c with the margin that does not
    depend on u taken off): linear (maximised at the box's best vertex), a
    payload's cones (a small cone program, Clarabel) or a point mass's worst
    mass (`_best_over_masses`).
    """
    a, c, mu = rows.barrier_a[i], rows.barrier_c[i], float(rows.model_error[i])
    if rows.layout.point_mass:
        k, G, g0 = rows.mass()
        u = _best_over_masses(a, c, k, G[i], g0[i], u_min, u_max)
        worst = float(mass_worst_case(k, G[i] @ u + g0[i])[0][0])
        return float(a @ u + c - worst), mu + worst
    if not rows.layout.cone_dims:
        u = np.where(a > 0, u_max, np.where(a < 0, u_min, 0.0))
        return float(a @ u + c), mu
    coef, cones = rows.cones()
    prog = MathematicalProgram()
    u_var = prog.NewContinuousVariables(len(a), "u")
    t_var = prog.NewContinuousVariables(len(cones), "t")
    prog.AddBoundingBoxConstraint(u_min, u_max, u_var)
    for j, (E, e) in enumerate(cones):
        prog.AddLorentzConeConstraint(
            np.vstack([np.eye(1, len(a) + len(cones), len(a) + j),
                       np.hstack([E, np.zeros((len(e), len(cones)))])]),
            np.concatenate([[0.0], e]), np.concatenate([u_var, t_var]))
    prog.AddLinearCost(np.concatenate([-a, coef[i]]), 0.0, np.concatenate([u_var, t_var]))
    u = np.clip(ClarabelSolver().Solve(prog).GetSolution(u_var), u_min, u_max)
    extra = float(coef[i] @ [np.linalg.norm(E @ u + e) for E, e in cones])
    return float(a @ u + c - extra), mu + extra


def _best_over_masses(a, c, k, G, g0, u_min, u_max):
    """The u in the bound that makes a row's least value over the masses largest: the
    largest tau with `(a . u + c - tau) D(s) - N(s, u) >= 0` on [0, 1] (lukacs_cones;
    the row's terms k, G (3 x q), g0 (3) of `payload_mass_terms`)."""
    F, h, D = mass_cubics(a[None], np.array([c]), k, G[None], g0[None])
    q = len(a)
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(q + 3, "z")  # u, tau, y1, y2
    prog.AddBoundingBoxConstraint(u_min, u_max, z[:q])
    cubic = np.zeros((1, 4, q + 3))  # (a . u + c - tau) D(s) - N(s, u)
    cubic[0, :, :q], cubic[0, :, q] = F[0], -D
    A, b = lukacs_cones(cubic, h, [[q + 1, q + 2]])
    for A_k, b_k in zip(A[0], b[0], strict=True):
        prog.AddRotatedLorentzConeConstraint(A_k, b_k, z)
    prog.AddLinearCost(-np.eye(1, q + 3, q)[0], 0.0, z)
    return np.clip(ClarabelSolver().Solve(prog).GetSolution(z[:q]), u_min, u_max)
