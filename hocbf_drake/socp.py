"""The safety filter's program when a model-error margin depends on u: a second-order cone program.

A payload (hocbf_drake.robust.PayloadError) tightens each HOCBF row by
`coef_i . t` with `t_k >= |E_k u + e_k|` (norms of affine functions of u),
so the filter solves (`RobustSocp`)::

    min  (u - u_nom)^T H (u - u_nom)
    s.t. a_i . u + c_i - coef_i . t >= 0      every HOCBF row (eq. 18), robust
         t_k >= |E_k u + e_k|                  every cone (a Lorentz cone)
         u_min <= u <= u_max

A point mass of unknown mass at a known point makes each row exact instead
(`MassSocp`): `a_i . u + c_i - f_i(s, u) >= 0` for every s = m / m_max in
[0, 1], that is the cubic `(a_i . u + c_i) D(s) - N_i(s, u)` >= 0 on [0, 1]
(hocbf_drake.robust.payload_mass_terms, mass_polynomials): two rotated
Lorentz cones per row and two more variables (hocbf_drake.robust.lukacs_cones).

Both run Clarabel on MathematicalPrograms built once (RobustSocp one,
MassSocp one per number of rows in play; only `UpdateCoefficients` per
step), and neither where the nominal control is inside the bound and keeps
every row with its exact margins: it is then the answer (the cost's
minimum; solver "active_set", the empty set's KKT point). Each answer is checked with the margins
themselves: each row's margin is recomputed at u (the cones' norms; the
mass's worst case over [0, 1]), so a row reported to hold holds for every
payload of the set, whatever else the solver returned.
"""

from math import inf, nan

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolutionResult, SolverOptions

from hocbf_drake.qp import QpResult, QpStatus
from hocbf_drake.robust import lukacs_cones, mass_cubics, mass_worst_case

__all__ = ["MassSocp", "RobustSocp"]


class _ConeProgram:
    """What both programs share: u and its bound, the cost, Clarabel and the answer's check.

    `extra` more variables follow u in z, each >= extra_lower; a failed solve reports
    `report_size` NaNs beside its QpResult.
    """

    def __init__(self, *, num_controls, num_barriers, extra, u_min, u_max, control_weight,
                 feasibility_tolerance, active_tolerance, extra_lower, report_size):
        q, nb = int(num_controls), int(num_barriers)
        self._q, self._nb, self._report_size = q, nb, int(report_size)
        self._H = np.eye(q) if control_weight is None else np.asarray(control_weight, float)
        self._u_min = np.asarray(u_min, dtype=float).reshape(q)
        self._u_max = np.asarray(u_max, dtype=float).reshape(q)
        self._tol, self._active_tol = float(feasibility_tolerance), float(active_tolerance)
        prog = self.prog = MathematicalProgram()
        self.z = np.concatenate([prog.NewContinuousVariables(q, "u"),
                                 prog.NewContinuousVariables(extra, "t")])
        n = self.n = q + extra
        self._Q = np.zeros((n, n))
        self._Q[:q, :q] = 2.0 * self._H
        self._cost = prog.AddQuadraticCost(self._Q, np.zeros(n), self.z,
                                           is_convex=True).evaluator()
        prog.AddBoundingBoxConstraint(np.concatenate([self._u_min, np.full(extra, extra_lower)]),
                                      np.concatenate([self._u_max, np.full(extra, inf)]),
                                      self.z)
        self._solver = ClarabelSolver()
        # Clarabel's defaults (1e-8), then, where that answer misses a row by more than
        # feasibility_tolerance with the exact margins (a few 1e-7 at rare states), 1e-10.
        tight = SolverOptions()
        for key in ("tol_feas", "tol_gap_abs", "tol_gap_rel"):
            tight.SetOption(self._solver.id(), key, 1e-10)
        self._attempts = (SolverOptions(), tight)

    def solve(self, u_nom, margins_at, play=None):
        """Clarabel's answer, checked: (QpResult, margin_at(u)'s second value).

        margins_at(u) -> (each row's margin at u (+inf where off), what the caller
        reports with it). play: the rows the program holds (default all); an answer
        that misses another row gives (None, the rows it misses)."""
        b = np.zeros(self.n)
        b[:self._q] = -2.0 * self._H @ u_nom
        self._cost.UpdateCoefficients(self._Q, b)
        for options in self._attempts:
            result = self._solver.Solve(self.prog, None, options)
            if not result.is_success():
                if result.get_solution_result() in (SolutionResult.kInfeasibleConstraints,
                                                    SolutionResult.kInfeasibleOrUnbounded):
                    return self.failed(QpStatus.INFEASIBLE, "Clarabel proved the cone "
                                       "program infeasible (its certificate)")
                return self.failed(QpStatus.SOLVER_FAILED,
                                   f"Clarabel returned {result.get_solution_result().name}")
            u = np.clip(result.GetSolution(self.z)[:self._q], self._u_min, self._u_max)
            margins, report = margins_at(u)
            if play is not None and np.any(missed := ~play & (margins < -self._tol)):
                return None, missed
            residual = np.concatenate([margins, _bound_rows(u, self._u_min, self._u_max)])
            if residual.min(initial=0.0) >= -self._tol:  # False for NaN too
                break
        else:
            return self.failed(QpStatus.SOLVER_FAILED,
                               f"Clarabel's answer misses a row by {-residual.min():.3g} "
                               f"(more than {self._tol:g}) with the exact margins")
        return QpResult(z=u.tolist(), residual=residual.tolist(), status=QpStatus.SOLVED,
                        solver="clarabel", polished=False, reason="", num_controls=self._q,
                        num_barriers=self._nb, active_tolerance=self._active_tol), report

    def failed(self, status, reason):
        return QpResult(z=[0.0] * self._q, residual=[nan] * self._nb, status=status, solver="",
                        polished=False, reason=reason, num_controls=self._q,
                        num_barriers=self._nb, active_tolerance=0.0), np.full(self._report_size,
                                                                              nan)


def _row_norms(a):
    """|a_i| of each row (1 where a_i = 0): the rows' margins are reported per unit of u."""
    norm = np.sqrt((a * a).sum(axis=1))
    norm[norm == 0.0] = 1.0
    return norm


def _bound_rows(u, u_min, u_max):
    """The residuals of the finite control bounds at u: u - u_min, then u_max - u."""
    return np.concatenate([(u - u_min)[np.isfinite(u_min)], (u_max - u)[np.isfinite(u_max)]])


class RobustSocp:
    """The cone program above for a fixed number of rows and cones.

    Args:
        num_controls: q.
        num_barriers: the number of HOCBF rows.
        cone_dims: the dimension d_k of each cone's `E_k u + e_k`.
        u_min, u_max: the control bound.
        control_weight: H (default the identity).
        feasibility_tolerance: the largest violation of a row or bound accepted.
        active_tolerance: a row within this of equality is active.
    """

    def __init__(self, *, num_controls, num_barriers, cone_dims, u_min, u_max,
                 control_weight=None, feasibility_tolerance=1e-7, active_tolerance=1e-6):
        self._dims = [int(d) for d in cone_dims]
        self._q, self._nb = int(num_controls), int(num_barriers)
        self._program = program = _ConeProgram(
            num_controls=num_controls, num_barriers=num_barriers, extra=len(self._dims),
            u_min=u_min, u_max=u_max, control_weight=control_weight, extra_lower=0.0,
            report_size=len(self._dims), feasibility_tolerance=feasibility_tolerance,
            active_tolerance=active_tolerance)
        nb, n, prog = self._nb, program.n, program.prog
        self._rows = prog.AddLinearConstraint(np.zeros((max(nb, 1), n)), np.full(max(nb, 1), -inf),
                                              np.full(max(nb, 1), inf), program.z).evaluator()
        self._cones = [prog.AddLorentzConeConstraint(np.zeros((d + 1, n)), np.zeros(d + 1),
                                                     program.z).evaluator() for d in self._dims]

    @property
    def prog(self):
        """The MathematicalProgram of the last solve."""
        return self._program.prog

    def solve(self, barrier_a, barrier_c, coef, cones, on=None, u_nominal=None):
        """Solves the program for one step.

        Args:
            barrier_a: nb x q; barrier_c: nb (the rows' constants, with every
                margin that does not depend on u already taken off).
            coef: nb x K, the coefficient of t_k in each row's margin.
            cones: [(E_k, e_k)], d_k x q and d_k.
            on: nb flags, False for a row switched off (default all on).
            u_nominal: the nominal control (default 0).

        Returns:
            (QpResult, norms): z = u; residual: each row's margin `(a . u + c -
            coef . |E u + e|) / |a|` (+inf where off), then the bound rows; and
            `|E_k u + e_k|` at the answer (NaN when not SOLVED).
        """
        q, nb, K = self._q, self._nb, len(self._dims)
        a = np.asarray(barrier_a, dtype=float).reshape(nb, q)
        c = np.asarray(barrier_c, dtype=float).reshape(nb)
        coef = np.asarray(coef, dtype=float).reshape(nb, K)
        on = np.ones(nb, dtype=bool) if on is None else np.asarray(on, dtype=bool)
        u_nom = np.zeros(q) if u_nominal is None else np.asarray(u_nominal, float).reshape(q)
        data = [a[on], c[on], coef[on], u_nom] + [v for E, e in cones for v in (E, e)]
        if not all(np.isfinite(v).all() for v in data):
            return self._program.failed(QpStatus.NON_FINITE, "a row, a cone or the nominal "
                                        "control is not finite")
        norm = _row_norms(a)
        G = np.hstack([a, -coef]) / norm[:, None]
        # A row that binds only where |u| passes 1e12 (its coefficients vanish: an arm at
        # a singular pose) is left to the check below: its bound ~ -1e18 wrecks Clarabel.
        lower = -c / norm
        lower[~on | (lower < -1e12)] = -inf
        if nb:
            self._rows.UpdateCoefficients(G, lower, np.full(nb, inf))
        for k, (E, e) in enumerate(cones):
            A = np.zeros((self._dims[k] + 1, q + K))
            A[0, q + k] = 1.0
            A[1:, :q] = E
            self._cones[k].UpdateCoefficients(np.asfortranarray(A),
                                              np.concatenate([[0.0], e]))

        def margins_at(u):
            norms = np.array([np.linalg.norm(E @ u + e) for E, e in cones])
            return np.where(on, (a @ u + c - coef @ norms) / norm, inf), norms
        margins, norms = margins_at(u_nom)
        low, high = self._program._u_min, self._program._u_max
        if margins.min(initial=inf) >= 0.0 and np.all(u_nom >= low) and np.all(u_nom <= high):
            # a nominal inside the bound that keeps every row, cones and all: the answer
            return QpResult(z=u_nom.tolist(), residual=np.concatenate(
                [margins, _bound_rows(u_nom, low, high)]).tolist(), status=QpStatus.SOLVED,
                solver="active_set", polished=True, reason="", num_controls=q,
                num_barriers=nb, active_tolerance=1e-9), norms
        return self._program.solve(u_nom, margins_at)

    def solve_rows(self, rows, on, u_nominal):
        """`solve` on a RowValues' cone data: (QpResult, each row's u-dependent margin at the
        answer, `coef . |E u + e|`)."""
        coef, cones = rows.cones()
        result, norms = self.solve(rows.barrier_a, rows.barrier_c, coef, cones, on=on,
                                   u_nominal=u_nominal)
        return result, coef @ norms


class _MassSlots(_ConeProgram):
    """The program of k row slots: two rotated cones and two variables per slot."""

    def __init__(self, slots, **program):
        super().__init__(extra=2 * slots, extra_lower=-inf,
                         report_size=program["num_barriers"], **program)
        zeros = (np.zeros((3, self.n)), np.zeros(3))
        self.cones = [self.prog.AddRotatedLorentzConeConstraint(*zeros, self.z).evaluator()
                      for _ in range(2 * slots)]  # slot j's Q_1, then its Q_2
        self.y = self._q + np.arange(2 * slots).reshape(slots, 2)  # slot j's (y1, y2)


class MassSocp:
    """The exact rows of a point mass of unknown mass (see the module), nb rows.

    Only the rows that bind take cones: the rows a safe nominal control
    meets need none (it is the answer), and the others are added while the
    answer misses one, in the order of their misses. Each step starts from
    the rows the nominal control misses and those active at the last
    answer. Adding rows only shrinks the feasible set, so an answer of the
    smaller program that keeps every row (checked, every mass: the rows'
    worst case over [0, 1] at that u) is the full program's answer, and a
    smaller program proved infeasible proves the full one infeasible. One
    program per number of rows in play, built when first needed.

    Args: as RobustSocp's, without cone_dims.
    """

    def __init__(self, *, num_controls, num_barriers, u_min, u_max, control_weight=None,
                 feasibility_tolerance=1e-7, active_tolerance=1e-6):
        self._program = dict(num_controls=num_controls, num_barriers=num_barriers,
                             u_min=u_min, u_max=u_max, control_weight=control_weight,
                             feasibility_tolerance=feasibility_tolerance,
                             active_tolerance=active_tolerance)
        self._q, self._nb = int(num_controls), int(num_barriers)
        self._u_min = np.asarray(u_min, dtype=float).reshape(self._q)
        self._u_max = np.asarray(u_max, dtype=float).reshape(self._q)
        self._active_tol = float(active_tolerance)
        self._slots = {}  # number of rows in play -> its _MassSlots
        self._last = None  # the _MassSlots of the last solve
        self._active = np.zeros(self._nb, dtype=bool)  # active at the last answer

    @property
    def prog(self):
        """The MathematicalProgram of the last solve (None before any, or if the nominal
        control was the answer)."""
        return None if self._last is None else self._last.prog

    def solve(self, barrier_a, barrier_c, k, G, g0, on=None, u_nominal=None):
        """Solves the program for one step.

        Args:
            barrier_a: nb x q; barrier_c: nb (the rows' constants, with every
                margin that does not depend on u already taken off).
            k, G, g0: the mass's terms (hocbf_drake.robust.payload_mass_terms).
            on: nb flags, False for a row switched off (default all on).
            u_nominal: the nominal control (default 0).

        Returns:
            (QpResult, worst): z = u; residual: each row's margin `(a . u + c -
            max_s f(s, u)) / |a|` (+inf where off), then the bound rows; and
            each row's `max_s f(s, u)` at the answer (NaN when not SOLVED).
        """
        q, nb = self._q, self._nb
        a = np.asarray(barrier_a, dtype=float).reshape(nb, q)
        c = np.asarray(barrier_c, dtype=float).reshape(nb)
        k = np.asarray(k, dtype=float).reshape(3)
        G = np.asarray(G, dtype=float).reshape(nb, 3, q)
        g0 = np.asarray(g0, dtype=float).reshape(nb, 3)
        on = np.ones(nb, dtype=bool) if on is None else np.asarray(on, dtype=bool)
        u_nom = np.zeros(q) if u_nominal is None else np.asarray(u_nominal, float).reshape(q)
        if not np.isfinite([a[on].sum(), c[on].sum(), k.sum(), G[on].sum(), g0[on].sum(),
                            u_nom.sum()]).all() and not all(
                np.isfinite(v).all() for v in (a[on], c[on], k, G[on], g0[on], u_nom)):
            self._last = None
            return self._slots_for(0).failed(
                QpStatus.NON_FINITE, "a row, the mass's terms or the nominal control is not "
                "finite")
        norm = _row_norms(a)

        def margins_at(u):
            worst = mass_worst_case(k, G @ u + g0)[0]
            return np.where(on, (a @ u + c - worst) / norm, inf), worst

        # At u_nom, the rows that some mass may break: f_i <= sum_l max(g_il, 0) / (1 + k_l)
        # (each term increases with s where g_il > 0), so the others hold for every mass.
        g = G @ u_nom + g0
        worst = np.maximum(g, 0.0) @ (1.0 / (1.0 + k))
        unsure = np.flatnonzero(on & (a @ u_nom + c - worst < 0.0))
        worst[unsure] = mass_worst_case(k, g[unsure])[0]
        broken = on & (a @ u_nom + c - worst < 0.0)
        inside = bool(np.all(u_nom >= self._u_min) and np.all(u_nom <= self._u_max))
        if inside and not broken.any():  # safe for every mass: the answer
            sure = np.ones(nb, dtype=bool)
            sure[unsure] = False
            worst[sure] = mass_worst_case(k, g[sure])[0]
            margins = np.where(on, (a @ u_nom + c - worst) / norm, inf)
            self._last, self._active[:] = None, False
            return QpResult(z=u_nom.tolist(), residual=np.concatenate(
                [margins, _bound_rows(u_nom, self._u_min, self._u_max)]).tolist(),
                status=QpStatus.SOLVED, solver="active_set", polished=True, reason="",
                num_controls=q, num_barriers=nb, active_tolerance=1e-9), worst
        # the cubic (a . u + c) D(s) - N(s, u) of each row, scaled: coefficients F u + h
        F, h, D = mass_cubics(a, c, k, G, g0)
        scale = norm * np.abs(D).max()
        F, h = F / scale[:, None, None], h / scale[:, None]
        play = broken | (on & self._active)
        while True:
            rows = np.flatnonzero(play)
            slots = self._last = self._slots_for(len(rows))
            z = np.zeros((len(rows), 4, slots.n))
            z[:, :, :q] = F[rows]
            A, b = lukacs_cones(z, h[rows], slots.y)
            for cone, A_k, b_k in zip(slots.cones, A.reshape(-1, 3, slots.n),
                                      b.reshape(-1, 3), strict=True):
                cone.UpdateCoefficients(A_k, b_k)
            result, report = slots.solve(u_nom, margins_at, play)
            if result is not None:
                worst = report
                break
            play |= report  # the rows the answer missed
        self._active = on & (np.asarray(result.residual[:nb]) <= self._active_tol)
        return result, worst

    def _slots_for(self, k):
        if k not in self._slots:
            self._slots[k] = _MassSlots(k, **self._program)
        return self._slots[k]

    def solve_rows(self, rows, on, u_nominal):
        """`solve` on a RowValues' mass terms: (QpResult, each row's worst move at the
        answer)."""
        k, G, g0 = rows.mass()
        return self.solve(rows.barrier_a, rows.barrier_c, k, G, g0, on=on, u_nominal=u_nominal)
