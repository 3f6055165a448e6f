"""The HOCBF-CLF quadratic program (eq. 20), built once and updated per step.

Decision variables z = (u, delta), one slack delta_j per CLF:

    min  (u - u_nom)^T H (u - u_nom) + sum_j w_j delta_j^2      (u_nom = 0 by default)
    s.t. a_i . u + c_i >= 0                 every HOCBF row (eq. 18)
         a_j . u + c_j <= delta_j           every relaxed CLF row
         u_min <= u <= u_max                the control bound (eq. 19)

Rows are scaled to unit norm in u (so tolerances mean the same on every
row). One MathematicalProgram is built at construction; each solve only calls
`UpdateCoefficients`. The primary solver's answer is checked against the
rows and bounds; if it fails or its answer does not check, a fallback solver
is tried, and its answer is checked too. A QP is reported infeasible only
when no solver finds a checked solution and one of them proves infeasibility.
"""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolutionResult,
    SolverOptions,
)

__all__ = ["QpResult", "QpStatus", "HocbfClfQp"]


class QpStatus(IntEnum):
    """What happened to one QP."""

    SOLVED = 0
    INFEASIBLE = 1  # proven infeasible by a solver
    SOLVER_FAILED = 2  # no solver returned a checked answer, none proved infeasibility
    NON_FINITE = 3  # a row or input was NaN or infinite; no QP was solved


@dataclass(frozen=True)
class QpResult:
    """The answer to one QP.

    Attributes:
        u: the control (NaN-free; zeros when status is not SOLVED).
        slacks: one slack per CLF.
        status: a QpStatus.
        active: one flag per HOCBF row, True where the row holds with equality.
        margins: per HOCBF row, `(a . u + c) / |a|` at the answer (NaN if none).
        solver: the name of the solver whose answer was taken ("" if none).
        violation: the largest violation of a (unit-norm) row or bound by the answer.
    """

    u: np.ndarray
    slacks: np.ndarray
    status: QpStatus
    active: np.ndarray
    margins: np.ndarray
    solver: str
    violation: float


def _clarabel():
    solver = ClarabelSolver()
    options = SolverOptions()
    for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
        options.SetOption(solver.id(), key, 1e-10)
    return solver, options


def _osqp():
    solver = OsqpSolver()
    options = SolverOptions()
    for key, value in (
        ("verbose", 0),
        ("eps_abs", 1e-9),
        ("eps_rel", 1e-9),
        ("max_iter", 50000),
        ("polishing", 1),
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
        solver: "osqp" (default) or "clarabel". OSQP runs at a tight
            tolerance (1e-9) with polishing, which solves the KKT system of
            the active set exactly; Clarabel (interior point) is accurate
            only to about the square root of its tolerance where the
            active set is degenerate (a row active with a zero multiplier).
        fallback: the solver tried when the first fails, or None.
        feasibility_tolerance: the largest row or bound violation accepted.
        active_tolerance: a HOCBF row within this of equality is active.
    """

    def __init__(self, *, num_controls, num_barriers, slack_weights, u_min, u_max,
                 control_weight=None, solver="osqp", fallback="clarabel",
                 feasibility_tolerance=1e-7, active_tolerance=1e-6):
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

        self.prog = prog = MathematicalProgram()
        u = prog.NewContinuousVariables(q, "u")
        delta = prog.NewContinuousVariables(nc, "delta")
        self._z = np.concatenate([u, delta])
        Q = np.zeros((q + nc, q + nc))
        Q[:q, :q] = 2.0 * H
        Q[q:, q:] = 2.0 * np.diag(w)
        self._Q = Q
        self._cost = prog.AddQuadraticCost(Q, np.zeros(q + nc), self._z, is_convex=True)
        rows = nb + nc
        self._A = np.zeros((rows, q + nc), order="F")
        self._lb = np.full(rows, -np.inf)
        self._ub = np.full(rows, np.inf)
        for j in range(nc):
            self._A[nb + j, q + j] = -1.0
        self._rows = None
        if rows:
            self._rows = prog.AddLinearConstraint(self._A, self._lb, self._ub, self._z).evaluator()
        prog.AddBoundingBoxConstraint(self._u_min, self._u_max, u)
        self._solvers = [(name, *_SOLVERS[name]()) for name in (solver, fallback) if name]

    @property
    def solvers(self):
        """[(name, solver, SolverOptions)] in the order they are tried."""
        return list(self._solvers)

    def solve(self, barrier_a, barrier_c, clf_a, clf_c, u_nominal=None):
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
        A, lb, ub = self._A, self._lb, self._ub
        if nb:
            a = np.asarray(barrier_a, dtype=float).reshape(nb, q)
            c = np.asarray(barrier_c, dtype=float).reshape(nb)
            norm = np.sqrt(np.einsum("ij,ij->i", a, a))
            norm[norm == 0.0] = 1.0
            A[:nb, :q] = a / norm[:, None]
            lb[:nb] = -c / norm
        if nc:
            a = np.asarray(clf_a, dtype=float).reshape(nc, q)
            c = np.asarray(clf_c, dtype=float).reshape(nc)
            norm = np.sqrt(np.einsum("ij,ij->i", a, a) + 1.0)
            A[nb:, :q] = a / norm[:, None]
            A[nb + np.arange(nc), q + np.arange(nc)] = -1.0 / norm
            ub[nb:] = -c / norm
        if not (np.isfinite(A).all() and not np.isnan(lb).any() and not np.isnan(ub).any()
                and np.all(lb < np.inf) and np.all(ub > -np.inf)):
            return self._failed(QpStatus.NON_FINITE)
        if self._rows is not None:
            self._rows.UpdateCoefficients(A, lb, ub)
        if u_nominal is not None:
            u_nominal = np.asarray(u_nominal, dtype=float).reshape(q)
            if not np.isfinite(u_nominal).all():
                return self._failed(QpStatus.NON_FINITE)
            b = np.zeros(q + nc)
            b[:q] = -2.0 * self._H @ u_nominal
            self._cost.evaluator().UpdateCoefficients(self._Q, b)

        proven_infeasible = False
        for name, solver, options in self._solvers:
            result = solver.Solve(self.prog, None, options)
            if result.is_success():
                z = result.get_x_val()
                violation = self._violation(z)
                if violation <= self._tol:
                    margins = A[:nb] @ z - lb[:nb]
                    return QpResult(u=z[:q].copy(), slacks=z[q:].copy(), status=QpStatus.SOLVED,
                                    active=margins <= self._active_tol, margins=margins,
                                    solver=name, violation=violation)
            elif result.get_solution_result() in (
                    SolutionResult.kInfeasibleConstraints,
                    SolutionResult.kInfeasibleOrUnbounded):
                proven_infeasible = True
        return self._failed(QpStatus.INFEASIBLE if proven_infeasible else QpStatus.SOLVER_FAILED)

    def _violation(self, z):
        if not np.isfinite(z).all():
            return np.inf
        u = z[:self._q]
        Az = self._A @ z
        return max(0.0, np.max(self._lb - Az, initial=0.0), np.max(Az - self._ub, initial=0.0),
                   np.max(self._u_min - u), np.max(u - self._u_max))

    def _failed(self, status):
        return QpResult(u=np.zeros(self._q), slacks=np.zeros(self._nc), status=status,
                        active=np.zeros(self._nb, dtype=bool), margins=np.full(self._nb, np.nan),
                        solver="", violation=np.inf)

    def margins_within_bounds(self, barrier_a, barrier_c):
        """For each HOCBF row, `max over the control box of a . u + c`.

        A negative margin means the row alone conflicts with the control bound.
        """
        a = np.asarray(barrier_a, dtype=float).reshape(self._nb, self._q)
        with np.errstate(invalid="ignore"):
            best = np.where(a > 0, a * self._u_max, a * self._u_min)
        best[a == 0] = 0.0
        return np.asarray(barrier_c, dtype=float) + best.sum(axis=1)
