"""HOCBFs of a MultibodyPlant whose rows come from the plant's kinematics at x (numeric route).

A barrier b(q) of the configuration has relative degree 2 where
`L_g L_f b = J_b M^-1 B != 0`, with `J_b = (db/dq) N(q)` (w.r.t. v). Then
`bdot = J_b v`, `bddot = J_b vdot + Jdot_b v`, and with psi_1 = bdot + alpha_1(b)
(eq. 10) the row (eq. 18) is

    J_b M^-1 B u + J_b vdot_0 + Jdot_b v + alpha_1'(b) bdot + alpha_2(psi_1) >= 0,

vdot_0 = M^-1 (tau_g + tau_other - C v). A barrier b(q, v) that involves v
has relative degree 1: `(db/dv) M^-1 B u + (db/dq) N v + (db/dv) vdot_0 + alpha_1(b) >= 0`.
Each barrier here supplies `b`, its gradients and (degree 2) `Jdot_b v`
from Drake's kinematics; the chain and the row are the same for all. A
time-varying barrier (a moving obstacle, Definition 8) adds `db/dt` to bdot
and its second-order time terms to `Jdot_b v`.
"""

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue

from hocbf_drake.aliases import ParameterValues, Vector
from hocbf_drake.barrier import _VANISH_TOL, HocbfRow, check_in_safe_sets
from hocbf_drake.class_k import (
    ClassK,
    ClassKChain,
    _power_jet_0,
    _power_jet_1,
    power_arrays,
    power_jet_arrays,
)
from hocbf_drake.multibody.numeric import PlantModel, PlantState

__all__ = ["PlantHOCBF"]


class PlantHOCBF:
    """An HOCBF of a numeric MultibodyModel (see `MultibodyModel`'s barrier methods).

    Args:
        model: the PlantModel.
        kinematics: `fn(state) -> (b, J_b, Jdot_b v)` for relative degree 2
            (J_b w.r.t. v, nv values; `bdot = J_b v`, `bddot = J_b vdot +
            Jdot_b v`), or `(b, J_b, Jdot_b v, b_t, kappa_t)` for a
            time-varying one (`bdot = J_b v + b_t`, `bddot = J_b vdot +
            Jdot_b v + kappa_t`), or `fn(state) -> (b, (db/dq) N v, db/dv)`
            for relative degree 1; None where a row slot is off. `state` is
            a PlantState.
        relative_degree: 1 or 2.
        class_k: alpha_1..alpha_m (ClassK), penalties and powers run-time
            parameters as for HOCBF.
        name: the barrier's name.
        switchable: a row slot, on only while `kinematics` gives a row.
        extra: `(names, fn(state) -> values)` of extra diagnostics, or None.
        value: `fn(state) -> b` (None where a slot is off) where b alone is
            cheaper than `kinematics` (the logs' b at every step); default
            the first entry of `kinematics`.
        bias_slopes: `fn(state) ->` the one-sided differences of `Jdot_b v +
            kappa_t` in each v_j with the steps of `PlantState.velocity_sweep`
            (nv values; `PlantState.point_slopes` gives a point's), of a
            relative degree 2 barrier; 0 where `Jdot_b v + kappa_t` does not
            depend on v (a joint's limit); or None: then the row has no
            `velocity_slopes`.

    Raises:
        ValueError: not m class-K functions; or (not a slot) `L_g L_f^{m-1} b`
            vanishes at every sampled state: no control moves the barrier.
    """

    def __init__(self, model: PlantModel, kinematics: Callable[[PlantState], Any], *,
                 relative_degree: int, class_k: Sequence[ClassK], name: str,
                 switchable: bool = False,
                 extra: tuple[Sequence[str], Callable[[PlantState], Sequence[float]]] | None = None,
                 value: Callable[[PlantState], float | None] | None = None,
                 bias_slopes: Callable[[PlantState], np.ndarray] | int | None = None):
        self.model = model
        self.name = name
        self.relative_degree = relative_degree
        self._kinematics = kinematics
        chain = ClassKChain(class_k, relative_degree, name)
        self._class_k_chain = chain
        self.class_k = chain.functions
        self.class_k_parameter_names = chain.parameter_names
        self.class_k_defaults = chain.defaults
        self.enabled = None
        self.switchable = switchable
        self._value = value
        # {port name: model value} the kinematics read
        self.abstract_inputs: dict[str, AbstractValue] = {}
        self.extra_names: Sequence[str]
        self._extra: Callable[[Any], Sequence[float]]
        self.extra_names, self._extra = extra if extra is not None else ((), lambda state: ())
        order = relative_degree - 1
        self._jets = [alpha.jet(order - i) for i, alpha in enumerate(chain.functions)]
        if not (bias_slopes is None or callable(bias_slopes) or (
                isinstance(bias_slopes, (int, float)) and bias_slopes == 0)):
            raise ValueError(f"bias_slopes={bias_slopes!r} must be a function, 0 or None")
        self._bias_slopes = bias_slopes if relative_degree == 2 else None
        self._offsets = chain.offsets
        if not switchable:
            self._check_relative_degree()

    def _check_relative_degree(self, samples=8, seed=0):
        """Raises ValueError if a = L_g L_f^{m-1} b vanishes at seeded states (eq. 13)."""
        model = self.model
        plant = model.plant
        low = np.clip(plant.GetPositionLowerLimits()[model._positions], -np.pi, np.pi)
        high = np.clip(plant.GetPositionUpperLimits()[model._positions], -np.pi, np.pi)
        rng = np.random.default_rng(seed)
        theta = np.tile([1e3, 1e3, 1e3, 1.0] + [0.0] * 15, len(model.moving_bodies))
        theta = np.concatenate([theta, np.zeros(model.parameter_variables.size - theta.size)])
        for _ in range(samples):
            x = np.concatenate([rng.uniform(low, high), rng.uniform(-1.0, 1.0,
                                                                    model.num_velocities)])
            row = self.row_at(model.state_at(x, 0.0, theta), self.class_k_defaults)
            if row is not None and np.max(np.abs(row[1])) > _VANISH_TOL:
                return
        raise ValueError(
            f"the relative degree of the barrier {self.name!r} is not "
            f"{self.relative_degree}: L_g L_f^{self.relative_degree - 1} b = 0 at {samples} "
            "sampled states, so no control moves it (a frame welded to the world or of "
            "another model instance, or a barrier that does not depend on q)")

    def check_class_k_parameters(self, values: Vector) -> np.ndarray:
        """Validates a flat vector (p1, q1, p2, q2, ...); returns it as floats."""
        return self._class_k_chain.check(values)

    @property
    def batchable(self) -> bool:
        """True if `batch` may compute this row with others': degree 2, always on, no extras."""
        return self.relative_degree == 2 and not self.switchable and not self.extra_names

    @staticmethod
    def batch(hocbfs: Sequence["PlantHOCBF"]) -> Callable[..., tuple]:
        """fn(state, ks) -> (psi, A, c, W): `row_at` of several batchable HOCBFs at once.

        Each barrier's kinematics as in `row_at`, then one product with v,
        vdot_0 and M^-1 B for all their J_b (eq. 18): psi a list of (b,
        psi_1) per row, A (m x q), c (m), W = J_b (m x nv). ks: the class-K
        parameters of each, as lists.
        """
        chains = [(h._kinematics, h._jets[0], h._jets[1], h._offsets) for h in hocbfs]
        kinematics = [chain[0] for chain in chains]
        if all(jet1 is _power_jet_1 and jet2 is _power_jet_0 for _, jet1, jet2, _ in chains):
            def power_rows(state, ks):  # the power family (eq. 21, 22): the chain on arrays
                outs = [fn(state) for fn in kinematics]
                J = np.array([out[1] for out in outs])
                b = np.array([out[0] for out in outs])
                terms = np.array([out[2:] + (0.0,) * (5 - len(out)) for out in outs]).T
                bdot = J @ state.v + terms[1]  # + b_t
                p1, q1, p2, q2 = np.array(ks).T
                alpha1, dalpha1 = power_jet_arrays(b, p1, q1)
                psi1 = bdot + alpha1  # eq. (10)
                c = (J @ state.vdot_drift + terms[0] + terms[2] + dalpha1 * bdot
                     + power_arrays(psi1, p2, q2))  # eq. (18): + Jdot_b v + kappa_t
                return np.column_stack([b, psi1]), J @ state.Minv_B, c, J

            return power_rows

        def rows(state, ks):
            outs = [fn(state) for fn in kinematics]
            J = np.array([out[1] for out in outs])
            bdots, drifts = (J @ state.v).tolist(), (J @ state.vdot_drift).tolist()
            psi, c = [], []
            for (_, jet1, jet2, o), out, k, bdot, drift in zip(chains, outs, ks, bdots, drifts,
                                                                  strict=True):
                b, _, Jdot_v, *time_terms = out
                b_t, kappa_t = time_terms or (0.0, 0.0)
                bdot += b_t
                alpha1, dalpha1 = jet1(b, *k[o[0]:o[1]])
                psi1 = bdot + alpha1  # eq. (10)
                (alpha2,) = jet2(psi1, *k[o[1]:o[2]])
                psi.append((b, psi1))
                c.append(drift + Jdot_v + kappa_t + dalpha1 * bdot + alpha2)  # eq. (18)
            return psi, J @ state.Minv_B, c, J

        return rows

    def value_at(self, state: PlantState) -> float:
        """b at a PlantState (NaN where a slot is off)."""
        if self._value is not None:
            b = self._value(state)
            return np.nan if b is None else float(b)
        out = self._kinematics(state)
        return np.nan if out is None else float(out[0])

    def extra_at(self, state: PlantState) -> Sequence[float]:
        """The extra diagnostics values at a PlantState."""
        return self._extra(state)

    def row_at(self, state: PlantState, k: Vector) -> tuple | None:
        """(psi, a, c, w) of the row `a . u + c >= 0` at a PlantState, class-K parameters k.

        w = d psi_{m-1} / dv (nv values): what an acceleration error d adds to
        the row, `w . d` (hocbf_drake.robust). None where a row slot is off.
        """
        o = self._offsets
        out = self._kinematics(state)
        if out is None:
            return None
        if self.relative_degree == 2:
            b, J, Jdot_v, *time_terms = out
            b_t, kappa_t = time_terms or (0.0, 0.0)
            bdot = float(J @ state.v) + b_t
            alpha1, dalpha1 = self._jets[0](b, *k[o[0]:o[1]])
            psi1 = bdot + alpha1  # eq. (10)
            (alpha2,) = self._jets[1](psi1, *k[o[1]:o[2]])
            a = J @ state.Minv_B
            c = (float(J @ state.vdot_drift) + Jdot_v + kappa_t + dalpha1 * bdot
                 + alpha2)  # eq. (18)
            return (b, psi1), a, c, J
        b, drift_q, db_dv = out
        (alpha1,) = self._jets[0](b, *k[o[0]:o[1]])
        a = db_dv @ state.Minv_B
        c = drift_q + float(db_dv @ state.vdot_drift) + alpha1  # eq. (18), m = 1
        return (b,), a, c, db_dv

    @property
    def has_velocity_slopes(self) -> bool:
        """True if `velocity_slopes` gives the row's dc/dv (degree 2, with bias_slopes)."""
        return self._bias_slopes is not None

    @property
    def power_chain(self) -> bool:
        """True for degree 2 with power-family alpha_1, alpha_2 (k = p1, q1, p2, q2)."""
        return (self.relative_degree == 2 and self._jets[0] is _power_jet_1
                and self._jets[1] is _power_jet_0)

    @property
    def bias_slopes(self) -> Callable[[PlantState], np.ndarray] | int | None:
        """What the constructor was given as bias_slopes (a function; 0, none in v; or
        None, unknown)."""
        return self._bias_slopes

    def velocity_slopes(self, state: PlantState, k: Vector, psi: Sequence[float],
                        w: np.ndarray) -> np.ndarray | None:
        """The one-sided differences of the row's c in each v_j (nv) at a PlantState, with
        the steps h of `PlantState.velocity_sweep`, from its `row_at`'s psi and w = J_b;
        None without bias_slopes (and at relative degree 1).

        The row's a = J_b M^-1 B does not depend on v. By eq. (18) c = J_b vdot_0 + Jdot_b
        v + kappa_t + alpha_1'(b) bdot + alpha_2(psi_1): vdot_0 from the sweep, Jdot_b v +
        kappa_t from bias_slopes, alpha_1'(b) J_b exact (bdot is linear in v) and
        `(alpha_2(psi_1 + h_j J_bj) - alpha_2(psi_1)) / h_j`: each within `h_j / 2 |d^2 c
        / dv_j^2|` of dc/dv_j, none for a quadratic c (PlantRows computes the power-family
        rows' together, on arrays).
        """
        if self._bias_slopes is None:
            return None
        o = self._offsets
        b, psi1 = psi
        drift, _, h = state.velocity_sweep()
        _, dalpha1 = self._jets[0](b, *k[o[0]:o[1]])
        k2 = k[o[1]:o[2]]
        (alpha2,) = self._jets[1](psi1, *k2)
        dalpha2 = np.array([(self._jets[1](psi1 + h_j * w_j, *k2)[0] - alpha2) / h_j
                            for h_j, w_j in zip(h, w, strict=True)])
        g = w @ drift + dalpha1 * w + dalpha2
        return g + self._bias_slopes(state) if callable(self._bias_slopes) else g

    def evaluate(self, x: Vector, t: float = 0.0, parameters: ParameterValues = None,
                 class_k_parameters: Vector | None = None) -> HocbfRow:
        """The row `a . u + c >= 0` and the chain values at one state (a HocbfRow).

        A row slot that is off gives a = 0, c = 0 and psi NaN.
        """
        k = (self.class_k_defaults if class_k_parameters is None
             else self.check_class_k_parameters(class_k_parameters))
        x, _, theta = self.model.numeric_arguments(x, t, parameters)
        if not (np.isfinite(x).all() and np.isfinite(theta).all()):  # NaN, as symbolic rows
            return HocbfRow(a=np.full(self.model.num_controls, np.nan), c=np.nan,
                            psi=np.full(self.relative_degree, np.nan))
        row = self.row_at(self.model.state_at(x, t, theta), k)
        if row is None:
            return HocbfRow(a=np.zeros(self.model.num_controls), c=0.0,
                            psi=np.full(self.relative_degree, np.nan))
        psi, a, c, _ = row
        return HocbfRow(a=np.asarray(a, dtype=float), c=float(c), psi=np.array(psi))

    def check_initial_state(self, x: Vector, t: float = 0.0, parameters: ParameterValues = None,
                            class_k_parameters: Vector | None = None) -> None:
        """Raises ValueError unless x lies in C_1 ∩ ... ∩ C_m (all psi_i >= 0).

        A row slot that is off is not checked.
        """
        row = self.evaluate(x, t, parameters, class_k_parameters)
        if not (self.switchable and np.isfinite(row.c) and np.isnan(row.psi).all()):
            check_in_safe_sets(self.name, x, row.psi)
