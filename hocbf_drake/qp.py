"""The HOCBF-CLF quadratic program (eq. 20), built once and updated per step.

Decision variables z = (u, delta), one slack delta_j per CLF::

    min  (u - u_nom)^T H (u - u_nom) + sum_j w_j delta_j^2      (u_nom = 0 by default)
    s.t. a_i . u + c_i >= 0                 every HOCBF row (eq. 18)
         a_j . u + c_j <= delta_j           every relaxed CLF row
         u_min <= u <= u_max                the control bound (eq. 19)

Every row is written `G_i z >= h_i` and scaled to unit norm in u (so
tolerances mean the same on every row). One MathematicalProgram is built at
construction and is what a solver is handed; only `UpdateCoefficients` and
the bounds change per step.

Each solve first tries an exact active-set step (hocbf_drake.active_set)
warm-started from the previous solve's active set: the equality-constrained
KKT system of that set is solved, rows are dropped or added until the point
satisfies every row (to 1e-10) with non-negative multipliers, and that KKT
point is the optimum (the QP is convex, Q > 0). It needs no solver; the
program's coefficients are then written only when someone reads `prog`.

Where that step does not reach a certified point, the primary solver is
called on the program; its answer is polished from the rows it holds near
equality by the same active-set steps (an answer that misses a row by a
rounding error comes out exact) and, if polishing does not certify it,
checked against every row and bound (1e-7); if it fails or does not check,
the fallback solver is tried the same way. A QP is reported infeasible only
with a proof: one row that cannot hold anywhere in the control bound, or a
solver's infeasibility certificate. A row whose bound is out of a solver's
range (`|h| > 1e20` after the presolve) is reported NON_FINITE before any
solver sees it. Interior-point answers are accurate to about
sqrt(tolerance) where a row is active with a zero multiplier (a robot at its
speed limit, say); polishing makes them exact.
"""

from collections.abc import Sequence
from enum import IntEnum
from math import inf, isfinite, nan
from operator import itemgetter

import numpy as np
import scipy.sparse
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolutionResult,
    SolverInterface,
    SolverOptions,
)

from hocbf_drake.active_set import ActiveSetQp, ManyRowsActiveSetQp
from hocbf_drake.aliases import Matrix, Vector

__all__ = ["MANY_ROWS", "HocbfClfQp", "QpResult", "QpSolver", "QpStatus", "all_finite", "unit_rows"]

#: Past this many HOCBF and CLF rows the exact step runs on arrays (ManyRowsActiveSetQp),
#: not in code generated per active set over every row.
MANY_ROWS = 40

# A bound beyond this on a row the solver would see cannot be solved in double
# precision (and Clarabel and OSQP print errors on it): NON_FINITE instead.
OUT_OF_RANGE = 1e20


class QpStatus(IntEnum):
    """What happened to one QP."""

    SOLVED = 0
    INFEASIBLE = 1  # proven infeasible by a solver
    SOLVER_FAILED = 2  # no solver returned a checked answer, none proved infeasibility
    NON_FINITE = 3  # a row or input was NaN, infinite or out of range; no QP was solved


class QpSolver(IntEnum):
    """Which method's answer was taken (`QpResult.solver`, the diagnostics' `solver`)."""

    NONE = 0  # no answer (status not SOLVED)
    ACTIVE_SET = 1  # the exact warm-started active-set step, KKT-certified, no solver call
    CLARABEL = 2
    OSQP = 3

    @property
    def label(self) -> str:
        """The name `QpResult.solver` uses: "active_set", "clarabel", "osqp" or ""."""
        return "" if self is QpSolver.NONE else self.name.lower()


class QpResult:
    """The answer to one QP.

    `z` and `residual` are what the solve computed, lists of floats (the
    controller's hot path reads them as they are); the array attributes are
    made from them at each access.

    Attributes:
        z: the answer (u, delta), q + nc floats (zeros when not SOLVED).
        residual: `G z - h` of every HOCBF and CLF row of `problem()`, then
            of every bound row (+inf for a row switched off; NaN when not SOLVED).
        status: a QpStatus.
        solver: whose answer was taken: "active_set" (the exact warm-started
            step, certified by KKT before any solver call), "clarabel",
            "osqp", or "" if none (see QpSolver).
        polished: True if the answer is the exact KKT point of its active set.
        reason: why no answer, when status is not SOLVED ("" otherwise).
        u: the control, an array (zeros when status is not SOLVED).
        slacks: one slack per CLF.
        margins: per HOCBF row, `(a . u + c) / |a|` at the answer (NaN if none).
        active: one flag per HOCBF row, True where the row holds with
            equality (`margins <= active_tolerance`).
        active_tolerance: 1e-9 for a polished answer, the QP's
            `active_tolerance` for a solver's answer taken as it is.
        steps: the equality-constrained solves of the exact step that
            certified the answer from the warm start (0: a solver's answer,
            or none).
        violation: the largest violation of a (unit-norm) row or bound by
            the answer (inf when not SOLVED).
    """

    __slots__ = (
        "active_tolerance",
        "num_barriers",
        "num_controls",
        "polished",
        "reason",
        "residual",
        "solver",
        "status",
        "steps",
        "z",
    )

    def __init__(self, *, z: Sequence[float], residual: Sequence[float], status: "QpStatus",
                 solver: str, polished: bool, reason: str, num_controls: int,
                 num_barriers: int, active_tolerance: float, steps: int = 0):
        self.z, self.residual, self.status = z, residual, status
        self.solver, self.polished, self.reason = solver, polished, reason
        self.num_controls, self.num_barriers = num_controls, num_barriers
        self.active_tolerance = active_tolerance
        self.steps = steps

    @property
    def u(self) -> np.ndarray:
        return np.array(self.z[:self.num_controls], dtype=float)

    @property
    def slacks(self) -> np.ndarray:
        return np.array(self.z[self.num_controls:], dtype=float)

    @property
    def margins(self) -> np.ndarray:
        return np.array(self.residual[:self.num_barriers], dtype=float)

    @property
    def active(self) -> np.ndarray:
        return self.margins <= self.active_tolerance

    @property
    def violation(self) -> float:
        if self.status != QpStatus.SOLVED:
            return np.inf
        return max(0.0, -min(self.residual, default=0.0))


def _clarabel() -> tuple[SolverInterface, SolverOptions]:
    # Default tolerances (1e-8): tighter ones end in InsufficientProgress on
    # some steps, and polishing makes the answer exact anyway.
    return ClarabelSolver(), SolverOptions()


def _osqp() -> tuple[SolverInterface, SolverOptions]:
    # No polishing: OSQP's C code then prints to stdout whenever no row is
    # active, whatever `verbose` says. At 1e-9 ADMM alone is accurate to ~1e-8.
    solver = OsqpSolver()
    options = SolverOptions()
    for key, value in (
        ("verbose", 0),
        ("eps_abs", 1e-9),
        ("eps_rel", 1e-9),
        ("max_iter", 4000),
        ("polishing", 0),
    ):
        options.SetOption(solver.id(), key, value)
    return solver, options


_SOLVERS = {"clarabel": _clarabel, "osqp": _osqp}


class HocbfClfQp:
    """The QP of eq. (20) for a fixed number of HOCBF and CLF rows.

    Args:
        num_controls: q.
        num_barriers: the number of HOCBF rows.
        slack_weights: one weight w_j > 0 per CLF.
        u_min: the q lower control bounds (-inf allowed).
        u_max: the q upper control bounds (+inf allowed).
        control_weight: H, a q x q symmetric positive definite matrix
            (default the identity: cost u^T u).
        solver: "clarabel" (default, interior point) or "osqp" (ADMM at
            1e-9, at most 4000 iterations, no polishing of its own).
        fallback: the solver tried when the first fails, or None.
        feasibility_tolerance: the largest row or bound violation accepted.
        active_tolerance: a HOCBF row within this of equality is active
            (an answer polished to its KKT point is held to 1e-9 instead).
        active_set: try the exact warm-started active-set step before any
            solver (default True); False calls the solvers on every QP.
    """

    def __init__(self, *, num_controls: int, num_barriers: int, slack_weights: Vector,
                 u_min: Vector, u_max: Vector, control_weight: Matrix | None = None,
                 solver: str = "clarabel", fallback: str | None = "osqp",
                 feasibility_tolerance: float = 1e-7, active_tolerance: float = 1e-6,
                 active_set: bool = True):
        q, nb = int(num_controls), int(num_barriers)
        w = np.asarray(slack_weights, dtype=float).reshape(-1)
        nc = w.size
        if np.any(~(w > 0)) or not np.all(np.isfinite(w)):
            raise ValueError(f"slack_weights={w.tolist()} must be finite and > 0")
        H = np.eye(q) if control_weight is None else np.asarray(control_weight, dtype=float)
        if H.shape != (q, q) or not np.allclose(H, H.T):
            raise ValueError(f"control_weight must be a symmetric {q}x{q} matrix, got {H!r}")
        if np.linalg.eigvalsh(H).min() <= 0:
            raise ValueError(f"control_weight={H.tolist()} must be positive definite")
        for name in (solver, fallback):
            if name is not None and name not in _SOLVERS:
                raise ValueError(f"solver {name!r} is not one of {sorted(_SOLVERS)}")
        self._q, self._nb, self._nc = q, nb, nc
        self._H = H
        self._u_min = np.asarray(u_min, dtype=float).reshape(q)
        self._u_max = np.asarray(u_max, dtype=float).reshape(q)
        self._tol = float(feasibility_tolerance)
        self._active_tol = float(active_tolerance)

        n = q + nc
        Q = np.zeros((n, n))
        Q[:q, :q] = 2.0 * H
        Q[q:, q:] = 2.0 * np.diag(w)
        self._Q = Q
        # G z >= h: the HOCBF and CLF rows (updated per step), then the finite bounds.
        lower = np.flatnonzero(np.isfinite(self._u_min))
        upper = np.flatnonzero(np.isfinite(self._u_max))
        rows = nb + nc
        self._G = np.zeros((rows + lower.size + upper.size, n), order="F")
        self._h = np.zeros(self._G.shape[0])
        self._G[rows + np.arange(lower.size), lower] = 1.0
        self._h[rows:rows + lower.size] = self._u_min[lower]
        self._G[rows + lower.size + np.arange(upper.size), upper] = -1.0
        self._h[rows + lower.size:] = -self._u_max[upper]
        self._rows = rows

        self._prog = prog = MathematicalProgram()
        u = prog.NewContinuousVariables(q, "u")
        delta = prog.NewContinuousVariables(nc, "delta")
        z = np.concatenate([u, delta])
        self._cost = prog.AddQuadraticCost(Q, np.zeros(n), z, is_convex=True).evaluator()
        self._constraint = None
        self._many = rows > MANY_ROWS
        if rows:
            A = scipy.sparse.csc_matrix(self._G[:rows]) if self._many else self._G[:rows]
            self._constraint = prog.AddLinearConstraint(
                A, self._h[:rows], np.full(rows, np.inf), z).evaluator()
        prog.AddBoundingBoxConstraint(self._u_min, self._u_max, u)
        self._upper = np.full(rows, np.inf)
        self._solvers: list[tuple[str, SolverInterface, SolverOptions]] = [
            (name, *_SOLVERS[name]()) for name in (solver, fallback) if name]
        # The exact step on lists: the bound rows are fixed, z0 = -Q^-1 b.
        bounds = [(int(c), 1.0, float(self._u_min[c])) for c in lower]
        bounds += [(int(c), -1.0, -float(self._u_max[c])) for c in upper]
        # eq. (20): a HOCBF row has no slack, CLF row j only its own; where the rows
        # given keep to that (checked per solve), the steps leave those zeros out.
        zeros = [i * n + q + j for i in range(nb) for j in range(nc)]
        zeros += [(nb + i) * n + q + j for i in range(nc) for j in range(nc) if j != i]
        self._zeros = itemgetter(*zeros) if len(zeros) > 1 else (
            (lambda values, i=zeros[0]: (values[i],)) if zeros else (lambda values: ()))
        self._general: ActiveSetQp | ManyRowsActiveSetQp
        self._exact: ActiveSetQp | ManyRowsActiveSetQp | None
        if self._many:  # on arrays: no generated code, no zeros to leave out
            self._general = ManyRowsActiveSetQp(Q, rows, bounds)
            self._exact = self._general if active_set else None
        else:
            self._exact = ActiveSetQp(Q, rows, bounds, zeros=zeros) if active_set else None
            self._general = ActiveSetQp(Q, rows, bounds)  # any rows: the polish, other layouts
        self._z0 = [0.0] * n
        self._warm: list[int] = []
        # the last rows and bounds, flat lists (solve_flat)
        self._given: tuple[Sequence[float] | np.ndarray, Sequence[float] | np.ndarray] = ([], [])
        self._arrays_stale = False  # True when G and h lag behind the last rows
        self._stale = False  # True when the program lags behind the last rows

    @property
    def prog(self) -> MathematicalProgram:
        """The MathematicalProgram of the QP last solved (or about to be).

        Hand it to any Drake solver: `solver.Solve(qp.prog)`. Its rows are
        the unit-norm rows of `problem()`, less the HOCBF rows the presolve
        drops (those that hold for every u in the control bound).
        """
        if self._stale:
            self._write_program()
        return self._prog

    def problem(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The data of the QP last solved (or about to be), as copies.

        Returns:
            (Q, b, G, h) of `min 0.5 z^T Q z + b^T z  s.t.  G z >= h` over
            z = (u, delta), every row (HOCBF, CLF, bounds) unit-norm scaled
            as solved; a row switched off has h = -inf. The constant of the
            cost is dropped.
        """
        self._sync_arrays()
        return self._Q.copy(), self._linear_cost(), self._G.copy(), self._h.copy()

    @property
    def solvers(self) -> list[tuple[str, SolverInterface, SolverOptions]]:
        """[(name, solver, SolverOptions)] in the order they are tried (after the exact step)."""
        return list(self._solvers)

    @property
    def warm_start(self) -> list[int]:
        """The active set the next exact step starts from, as row indices of `problem()`.

        Each solve leaves its answer's set here. Setting it (a list of row
        indices, as read here) makes the next solve start where another one
        left off: what a run that replays a recorded one needs.
        """
        return list(self._warm)

    @warm_start.setter
    def warm_start(self, rows: Sequence[int]) -> None:
        rows = [int(r) for r in rows]
        bad = [r for r in rows if not 0 <= r < self._G.shape[0]]
        if bad:
            raise ValueError(f"warm_start={rows!r}: rows {bad} are not rows of this QP "
                             f"(0 to {self._G.shape[0] - 1})")
        self._warm = rows

    @property
    def generate_steps(self) -> bool:
        """True (the default) if the exact step's code is generated for each active set met first.

        Generating a set's step takes milliseconds, once; set False where a
        solve must not stall (a safety proxy answering a robot's status): a
        set met for the first time is then solved by the list version of
        the same step (tens of microseconds slower), and recorded so that
        `generate_missing_steps` can generate it when there is time.
        """
        return self._general.generate

    @generate_steps.setter
    def generate_steps(self, value: bool) -> None:
        for step in (self._exact, self._general):
            if step is not None:
                step.generate = bool(value)

    def generate_missing_steps(self) -> int:
        """Generates the steps of the sets the list version solved meanwhile; returns how many."""
        return sum(step.generate_steps(list(step.missing))
                   for step in (self._exact, self._general) if step is not None)

    def reset(self) -> None:
        """Forgets the warm start: the next exact step starts from the empty active set.

        Answers do not depend on it (each is certified); the controller calls
        it at initialization so every run repeats bit for bit.
        """
        self._warm = []

    def solve(self, barrier_a: Matrix, barrier_c: Vector, clf_a: Matrix, clf_c: Vector,
              u_nominal: Vector | None = None) -> QpResult:
        """Solves the QP for the given rows.

        Args:
            barrier_a: nb x q, the u coefficients of the HOCBF rows.
            barrier_c: nb, their constant parts (`a . u + c >= 0`).
            clf_a: nc x q, the u coefficients of the CLF rows.
            clf_c: nc, their constant parts (`a . u + c <= delta`).
            u_nominal: q values; the cost becomes `(u - u_nom)^T H (u - u_nom)`.

        Returns:
            A QpResult.
        """
        q, nb, nc = self._q, self._nb, self._nc
        G, h = unit_rows(np.asarray(barrier_a, dtype=float).reshape(nb, q), barrier_c,
                         np.asarray(clf_a, dtype=float).reshape(nc, q), clf_c)
        return self.solve_rows(G, h, u_nominal)

    def solve_rows(self, rows: Matrix, bounds: Vector, u_nominal: Vector | None = None,
                   ) -> QpResult:
        """Solves the QP for rows already scaled: `rows @ z >= bounds`.

        For callers that compute the unit-norm rows themselves: rows is
        (nb + nc) x (q + nc), HOCBF rows first, then CLF rows, z = (u,
        delta). A bound of -inf switches a row off (its row must then be
        finite, e.g. zeros).
        """
        return self.solve_flat(np.ravel(rows).tolist(), np.ravel(bounds).tolist(), u_nominal)

    def solve_flat(self, rows: Sequence[float], bounds: Sequence[float],
                   u_nominal: Vector | None = None) -> QpResult:
        """`solve_rows` with the rows (row-major) and bounds as flat sequences of floats.

        The controller's hot path: the exact step reads them as they are, and
        the arrays of `problem()` and the program are written only when a
        solver or a reader needs them.
        """
        if self._many:
            return self.solve_arrays(np.reshape(rows, (self._rows, -1)),
                                     np.asarray(bounds, dtype=float), u_nominal)
        self._given = (rows, bounds)
        self._arrays_stale = self._stale = True
        # a sum of h below +inf has no +inf or NaN term (-inf switches a row off); otherwise
        # each bound decides (an overflow)
        if not (all_finite(rows) and (sum(bounds) < inf or all(b < inf for b in bounds))):
            return self._failed(QpStatus.NON_FINITE, "a row is not finite")
        failed = self._set_nominal(u_nominal)
        if failed is not None:
            return failed
        if self._exact is not None:
            exact = self._general if any(self._zeros(rows)) else self._exact
            certificate = exact.solve(rows, bounds, self._z0, self._warm)
            if certificate is not None:
                self._warm = certificate.active
                return self._certified(certificate, "active_set")
        return self._solve_with_solvers()

    def solve_arrays(self, rows: np.ndarray, bounds: np.ndarray,
                     u_nominal: Vector | None = None) -> QpResult:
        """`solve_rows` for many rows: rows an (nb + nc) x (q + nc) array, bounds an array.

        With more than MANY_ROWS rows the exact step takes them as they are
        (one matrix-vector product checks them all); with fewer, they are
        handed on as flat lists (`solve_flat`).
        """
        if not self._many:
            return self.solve_flat(np.ravel(rows).tolist(), np.ravel(bounds).tolist(),
                                   u_nominal)
        rows, bounds = np.asarray(rows, dtype=float), np.asarray(bounds, dtype=float)
        self._given = (rows, bounds)
        self._arrays_stale = self._stale = True
        # as solve_flat: one reduction each, the exact check on overflow (a float: no
        # warning from inf - inf)
        total = float(rows.sum())
        if not (total - total == 0.0 and np.maximum.reduce(bounds, initial=-inf) < inf) and not (
                np.isfinite(rows).all() and (bounds < inf).all()):  # NaN fails too
            return self._failed(QpStatus.NON_FINITE, "a row is not finite")
        failed = self._set_nominal(u_nominal)
        if failed is not None:
            return failed
        if self._exact is not None:
            certificate = self._exact.solve(rows, bounds, self._z0, self._warm)
            if certificate is not None:
                self._warm = certificate.active
                return self._certified(certificate, "active_set")
        return self._solve_with_solvers()

    def _set_nominal(self, u_nominal):
        """Sets the cost's nominal term (z0); a NON_FINITE result if it is not finite, else None."""
        q = self._q
        if u_nominal is not None:
            u = np.asarray(u_nominal, dtype=float).reshape(q).tolist()
            if not all_finite(u):  # NaN, inf
                return self._failed(QpStatus.NON_FINITE, "the nominal control is not finite")
            # the cost's unconstrained optimum z0 = (u_nom, 0) (b = -Q z0: `_linear_cost`)
            self._z0 = u + [0.0] * self._nc
        else:
            self._z0 = [0.0] * len(self._z0)
        return None

    def _linear_cost(self):
        """b of the cost `0.5 z^T Q z + b^T z`: -Q z0 (-2 H u_nom beside the slacks' zeros)."""
        return -(self._Q @ np.asarray(self._z0))

    def _sync_arrays(self):
        """Writes the last rows and bounds into G and h."""
        if self._arrays_stale:
            nr = self._rows
            rows, bounds = self._given
            self._G[:nr] = np.reshape(rows, (nr, self._G.shape[1]))
            self._h[:nr] = bounds
            self._arrays_stale = False

    def _solve_with_solvers(self):
        lower = self._write_program()
        G, h = self._G, self._h
        proof = self._single_row_conflict()
        if proof is not None:
            return self._failed(QpStatus.INFEASIBLE, proof)
        finite = lower[np.isfinite(lower)]
        if finite.size and np.abs(finite).max() > OUT_OF_RANGE:
            i = int(np.flatnonzero(np.isfinite(lower) & (np.abs(lower) > OUT_OF_RANGE))[0])
            return self._failed(QpStatus.NON_FINITE,
                                f"row {i} has the bound {float(lower[i])!r}, out of the "
                                f"solvers' range (|h| > {OUT_OF_RANGE:g})")
        proven_infeasible = False
        for name, solver, options in self._solvers:
            result = solver.Solve(self._prog, None, options)
            if result.is_success():
                z = result.get_x_val()
                residual = G @ z - h
                polished = self._polish(residual)  # before the check: exact if it certifies
                if polished is not None:
                    self._warm = polished.active
                    return self._certified(polished, name)
                if residual.min(initial=0.0) >= -self._tol:  # False for NaN too
                    return self._answer(z, residual, name)
            elif result.get_solution_result() in (
                    SolutionResult.kInfeasibleConstraints,
                    SolutionResult.kInfeasibleOrUnbounded):
                proven_infeasible = True
        if proven_infeasible:
            return self._failed(QpStatus.INFEASIBLE, "a solver proved the rows infeasible")
        return self._failed(QpStatus.SOLVER_FAILED,
                            f"no solver returned an answer within {self._tol:g} of every row, "
                            "and none proved the rows infeasible")

    def _write_program(self):
        """Writes the last rows and cost into the program; returns the rows' lower bounds."""
        nr = self._rows
        self._sync_arrays()
        lower = self._presolve(self._G, self._h)
        self._cost.UpdateCoefficients(self._Q, self._linear_cost())
        if self._constraint is not None:
            if self._many:  # sparse: the rows the presolve drops (and rows off) left empty
                A = np.where(np.isfinite(lower)[:, None], self._G[:nr], 0.0)
                self._constraint.UpdateCoefficients(scipy.sparse.csc_matrix(A), lower,
                                                    self._upper)
            else:
                self._constraint.UpdateCoefficients(self._G[:nr], lower, self._upper)
        self._stale = False
        return lower

    def _presolve(self, G, h):
        """The rows' lower bounds for the solver, -inf where a HOCBF row holds for every u in U.

        Such a row cannot be active, and its bound can be enormous (alpha of a
        large b with a large power): dropping it keeps the solver's data
        well scaled. Verification and polishing still use every row.
        """
        nb = self._nb
        bounds = h[:self._rows].copy()
        if nb:
            worst = self._extreme(G[:nb, :self._q], lowest=True)
            bounds[:nb][worst >= h[:nb]] = -np.inf
        return bounds

    def _extreme(self, a, lowest):
        """Per row, the least (lowest) or greatest value of a . u over the control bound."""
        low, high = (self._u_min, self._u_max) if lowest else (self._u_max, self._u_min)
        with np.errstate(invalid="ignore"):
            terms = np.where(a > 0.0, a * low, np.where(a < 0.0, a * high, 0.0))
        return terms.sum(axis=1)

    def _single_row_conflict(self):
        """A sentence naming a HOCBF row that cannot hold anywhere in the bound, or None.

        `max over U of a . u < h - tol`: no u the QP accepts satisfies it, a proof of
        infeasibility that needs no solver.
        """
        nb = self._nb
        if not nb:
            return None
        best = self._extreme(self._G[:nb, :self._q], lowest=False)
        short = self._h[:nb] - best
        i = int(np.argmax(short))
        if short[i] > self._tol:
            return (f"HOCBF row {i} needs a . u >= {float(self._h[i])!r}, but at most "
                    f"{float(best[i])!r} is reached within the control bound")
        return None

    def infeasibility_proof(self, problem: tuple | None = None,
                            ) -> tuple[np.ndarray, float] | None:
        """Weights on the HOCBF and bound rows of the last QP that prove it infeasible.

        Weights w_i >= 0 summing to 1 whose combination of the rows has no u
        part, `sum_i w_i g_i = 0` in u, and a positive constant `gap = sum_i
        w_i h_i`: then `sum_i w_i (g_i . u - h_i) = -gap` for every u, so one
        of the weighted rows falls short by at least gap (a Farkas
        certificate; the CLF rows, relaxed by their slacks, take no part).
        The weights are the LP `max sum_i w_i h_i` over such w.

        Args:
            problem: (Q, b, G, h) of a QP of this shape, as `problem()`
                returned it (default: the last QP).

        Returns:
            (weights, gap): one weight per row of `problem()` (0 on the CLF
            rows), and gap; or None if the best gap is not above the
            feasibility tolerance.
        """
        from scipy.optimize import linprog

        q, nb, nr = self._q, self._nb, self._rows
        if problem is None:
            self._sync_arrays()
            G, h = self._G, self._h
        else:
            G, h = problem[2], problem[3]
        take = [i for i in range(G.shape[0]) if (i < nb or i >= nr) and np.isfinite(h[i])]
        if not take:
            return None
        A = np.vstack([G[take, :q].T, np.ones(len(take))])
        rhs = np.concatenate([np.zeros(q), [1.0]])
        lp = linprog(-h[take], A_eq=A, b_eq=rhs, bounds=(0.0, None), method="highs")
        if lp.status != 0 or lp.x is None:
            return None
        w = np.maximum(lp.x, 0.0)
        w /= w.sum()
        gap = float(w @ h[take])
        if np.abs(G[take, :q].T @ w).max(initial=0.0) > 1e-12 or not gap > self._tol:
            return None
        weights = np.zeros(G.shape[0])
        weights[take] = w
        return weights, gap

    def _certified(self, certificate, name):
        """The QpResult of a KKT-certified point."""
        return QpResult(z=certificate.z, residual=certificate.residual, status=QpStatus.SOLVED,
                        solver=name, polished=True, reason="", num_controls=self._q,
                        num_barriers=self._nb, active_tolerance=1e-9,
                        steps=certificate.steps if name == "active_set" else 0)

    def _answer(self, z, residual, name):
        """The QpResult of a solver's checked answer that polishing did not certify."""
        return QpResult(z=z.tolist(), residual=residual.tolist(), status=QpStatus.SOLVED,
                        solver=name, polished=False, reason="", num_controls=self._q,
                        num_barriers=self._nb, active_tolerance=self._active_tol)

    def _polish(self, residual):
        """The exact optimum by active-set steps from the rows near equality, or None.

        Starting from the rows within 1e-4 of equality in `residual`, the
        steps of hocbf_drake.active_set: solve the KKT system of the
        equality-constrained QP on the set, drop the row of most negative
        multiplier or add the most violated row, until the point satisfies
        every row with non-negative multipliers (then it is the optimum: the
        QP is convex); rows that depend linearly on others are left out.
        """
        if np.isnan(residual).any():
            return None
        start = np.flatnonzero(residual <= 1e-4).tolist()
        rows, bounds = self._given
        return self._general.solve(rows, bounds, self._z0, start)

    def _failed(self, status, reason):
        return QpResult(z=[0.0] * (self._q + self._nc), residual=[nan] * self._G.shape[0],
                        status=status, solver="", polished=False, reason=reason,
                        num_controls=self._q, num_barriers=self._nb, active_tolerance=0.0)

    def margins_within_bounds(self, barrier_a: Matrix, barrier_c: Vector) -> np.ndarray:
        """For each HOCBF row, `max over the control box of a . u + c`.

        A negative margin means the row alone conflicts with the control bound.
        """
        a = np.asarray(barrier_a, dtype=float).reshape(self._nb, self._q)
        with np.errstate(invalid="ignore"):
            best = np.where(a > 0, a * self._u_max, a * self._u_min)
        best[a == 0] = 0.0
        return np.asarray(barrier_c, dtype=float) + best.sum(axis=1)


def all_finite(values: Sequence[float]) -> bool:
    """Whether every float of a list is finite: one sum where it is (a finite sum has finite
    terms), each term checked only where the sum is not (an overflow, a NaN, an inf)."""
    total = sum(values)
    return total - total == 0.0 or all(map(isfinite, values))


def unit_rows(barrier_a, barrier_c, clf_a, clf_c):
    """The QP rows `G z >= h` over z = (u, delta), scaled to unit norm in u.

    HOCBF rows `a u >= -c` (eq. 18) divided by `|a|` (1 where a = 0); relaxed
    CLF rows `delta - a u >= c` divided by `sqrt(|a|^2 + 1)`.

    Args:
        barrier_a: nb x q; barrier_c: nb.
        clf_a: nc x q; clf_c: nc.

    Returns:
        (G, h), (nb + nc) x (q + nc) and nb + nc.
    """
    nb, q = barrier_a.shape
    nc = clf_a.shape[0]
    G = np.zeros((nb + nc, q + nc))
    h = np.zeros(nb + nc)
    if nb:
        norm = np.sqrt((barrier_a * barrier_a).sum(axis=1))
        norm[norm == 0.0] = 1.0
        G[:nb, :q] = barrier_a / norm[:, None]
        h[:nb] = -np.asarray(barrier_c, dtype=float) / norm
    if nc:
        norm = np.sqrt((clf_a * clf_a).sum(axis=1) + 1.0)
        G[nb:, :q] = -clf_a / norm[:, None]
        G[nb + np.arange(nc), q + np.arange(nc)] = 1.0 / norm
        h[nb:] = np.asarray(clf_c, dtype=float) / norm
    return G, h
