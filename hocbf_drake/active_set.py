"""An exact active-set step for small dense QPs, certified by the KKT conditions.

    min  0.5 z^T Q z + b^T z   s.t.   G z >= h        (Q > 0; eq. 20 as HocbfClfQp writes it)

For an active set S (rows held with equality), the equality-constrained
optimum is

    lam = (G_S Q^-1 G_S^T)^-1 (h_S - G_S z0),    z = z0 + Q^-1 G_S^T lam,

with z0 = -Q^-1 b the unconstrained optimum. If every row holds at z
(G z >= h), every multiplier is non-negative (lam >= 0) and the rows of S
hold with equality (to 1e-10), z is a KKT point: stationary (Q z + b = G_S^T lam, by
construction), primal and dual feasible, complementary. The QP is convex, so
z is its optimum, the unique one as Q > 0. No solver is needed to know it.

From a starting set (the last step's active set: consecutive QPs of a
controller share it almost always), each step solves that system, drops the
row of most negative multiplier, or adds the most violated row (any
violation, however small, of a row outside the set: a row that barely binds
still shapes the answer, e.g. a heading CLF 1e-7 off its target), until the
point is certified, at most `max_steps` steps. A row that depends linearly on
rows already in the set is left out of it (its multiplier is carried by the
others). Where no certified point is reached (an infeasible QP, a cycle, an
ill-conditioned set), `solve` returns None and the caller asks a solver.

Plain Python floats on lists: for the QPs of a controller (n <= ~10
variables, a dozen rows) this is several times faster than numpy calls on
2 x 2 arrays. For hundreds of rows with few active (a collision filter),
`ManyRowsActiveSetQp` takes the same steps on arrays, each one compiled call
(hocbf_drake.active_set_kernel): only the rows of S enter the KKT system, and
one matrix-vector product checks every row.
"""

from bisect import insort
from collections.abc import Callable
from math import inf
from operator import mul
from typing import Any

import numpy as np

__all__ = ["ActiveSetQp", "Certificate", "ManyRowsActiveSetQp"]

# the generated steps, per problem signature, per active set
_STEPS: dict[tuple, dict[tuple, Callable]] = {}


class Certificate:
    """A certified optimum: z, the active set, its multipliers and every row's residual.

    Attributes:
        z: the optimum, a list of n floats.
        active: the row indices held with equality (the final active set).
        multipliers: one multiplier >= 0 per row of `active`.
        residual: `G z - h` of every row (+inf for a row switched off).
        steps: the number of equality-constrained solves it took.
    """

    __slots__ = ("active", "multipliers", "residual", "steps", "z")

    def __init__(self, z, active, multipliers, residual, steps):
        self.z = z
        self.active = active
        self.multipliers = multipliers
        self.residual = residual
        self.steps = steps


class ActiveSetQp:
    """Equality-constrained KKT steps for one fixed Q and fixed bound rows.

    The rows are `num_rows` rows given per solve (a flat row-major list),
    then the fixed bound rows `sign * z_c >= value`. The step of each active
    set is one straight-line Python function, generated on first use for that
    set (the inverse of Q and the bound rows written in as constants, as
    hocbf_drake.compile does for the rows) and kept; past `max_cached` sets,
    or while `generate` is False, a generic list version takes over (the same
    steps, a few times slower, but no code is compiled: a first use costs
    microseconds, not the milliseconds of generating a step).

    Attributes:
        compiles: True: a step is compiled code (a subclass whose steps are
            closures over arrays, cheap to make, says False).
        generate: generate the step of a set met for the first time (True),
            or take the list version for it (False: a hot path that must
            not stall; `generate_steps` fills in the sets met meanwhile;
            no effect where steps are not compiled).
        missing: the sets solved by the list version because `generate`
            was False (their steps can be generated later).

    Args:
        Q: the n x n cost matrix, symmetric positive definite.
        num_rows: the rows given per solve.
        bounds: the fixed bound rows, (column c, sign +1 or -1, value).
        primal_tolerance: the largest row violation of a certified point
            (rows are expected unit-norm, so it means the same on each).
        dual_tolerance: the most negative multiplier of a certified point.
        max_steps: the number of equality-constrained solves before giving up.
        max_cached: the number of active sets whose step is generated.
        zeros: positions in the flat given rows that are always 0.0 (the
            caller checks): the generated steps leave them out.
    """

    compiles = True

    def __init__(self, Q, num_rows, bounds=(), *, primal_tolerance=1e-10,
                 dual_tolerance=1e-10, max_steps=None, max_cached=4096, zeros=()):
        Q = np.asarray(Q, dtype=float)
        n = Q.shape[0]
        Q_inv = np.linalg.inv(Q)
        nv = int(num_rows)
        self._n, self._nv = n, nv
        self._bounds = [(int(c), float(sign), float(value)) for c, sign, value in bounds]
        off_diagonal = Q_inv - np.diag(np.diag(Q_inv))
        self._diagonal = not off_diagonal.any()
        self._Q = Q.tolist()
        self._q_inv = Q_inv.tolist()
        self._q_diag = np.diag(Q_inv).tolist()
        self._primal_tol = float(primal_tolerance)
        self._dual_tol = float(dual_tolerance)
        self._max_steps = int(max_steps) if max_steps is not None else 2 * n + 6
        self._max_cached = int(max_cached)
        self._zeros = frozenset(int(i) for i in zeros)
        # Steps are shared by every ActiveSetQp of the same data (a controller built
        # again, a search worker's next run): generated once per process.
        signature = (type(self).__name__, n, nv, tuple(self._bounds), self._diagonal,
                     tuple(Q_inv.ravel()), self._zeros, self._primal_tol, self._dual_tol)
        self._steps = _STEPS.setdefault(signature, {})
        bound_rows = []
        for c, sign, _ in self._bounds:
            row = [0.0] * n
            row[c] = sign
            bound_rows.append(row)
        self._bound_rows = bound_rows
        # the other bound of the same variable, for each bound row that has one
        self._opposite = {
            nv + a: nv + b for a, (ca, sa, _) in enumerate(self._bounds)
            for b, (cb, sb, _) in enumerate(self._bounds) if ca == cb and sa == -sb}
        self._bound_h = [value for _, _, value in self._bounds]
        self.generate = True
        self.missing = set()
        self._list_steps = {}  # the list version of each set met with generate False

    @property
    def num_generated(self):
        """How many active sets have a generated step so far."""
        return len(self._steps)

    def generate_steps(self, sets):
        """Generates (now) the step of each active set given (sorted row indices) not yet generated.

        Returns:
            The number of steps generated.
        """
        count = 0
        for S in sets:
            key = tuple(sorted(int(i) for i in S))
            if key not in self._steps and len(self._steps) < self._max_cached:
                self._steps[key] = self._generate(key)
                count += 1
            self.missing.discard(key)
            self._list_steps.pop(key, None)
        return count

    def solve(self, G, h, z0, start=()):
        """The certified optimum from a starting active set, or None.

        Args:
            G: the given rows, num_rows * n floats row after row (finite).
            h: their bounds, num_rows floats; -inf switches a row off.
            z0: the unconstrained optimum -Q^-1 b, n floats.
            start: row indices to start from (given rows, then bound rows;
                rows switched off are skipped).

        Returns:
            A Certificate (residuals of the given rows, then the bound rows),
            or None if no certified point was reached.
        """
        nv = self._nv
        S = sorted({i for i in start if i >= nv or h[i] > -inf})
        steps = self._steps
        added = None  # (the row just added, the set before it, that set's step output)
        opposite = self._opposite
        swapped: set[int] = set()  # bounds that brought theirs in
        for count in range(1, self._max_steps + 1):
            key = tuple(S)
            step = steps.get(key)
            if step is None:
                if (self.generate or not self.compiles) and len(steps) < self._max_cached:
                    step = steps[key] = self._generate(key)
                else:
                    step = self._list_steps.get(key)
                    if step is None:
                        step = self._list_steps[key] = self._generic(key)
                        if len(steps) < self._max_cached:
                            self.missing.add(key)
            out = step(G, h, z0)
            code = out[0]
            if code == 0:
                return Certificate(out[1], list(key), out[2], out[3], count)
            if code == 3:  # add the most violated row
                i = out[1]
                if i in S:
                    return None  # a row of S violated: rounding beyond the tolerance
                added = (i, key, out)
                insort(S, i)
                continue
            if code == 1 and added is not None:
                i, before, last = added
                if last[3] >= -self._primal_tol:
                    # it repeats rows of the set, which hold it to rounding: the point
                    # before it is certified (every row within the tolerance)
                    return Certificate(last[4], list(before), last[5], last[6], count - 1)
                # The row just added depends on the set (a speed limit parallel to a
                # bound, say): it replaces the row its multiplier would push to zero
                # first (the dual step of Goldfarb & Idnani), or none: infeasible.
                S = self._exchange(G, i, before, last[2])
                if S is None:
                    return None
            elif code == 2 and (j := S[out[1]]) in opposite and j not in swapped \
                    and opposite[j] not in S:
                # a bound let go: the control most often runs to its other bound (a
                # turn rate from -max to +max), so that bound comes in, once per
                # variable (let go in turn, it just leaves: the control is in between)
                del S[out[1]]
                swapped.update((j, opposite[j]))
                insort(S, opposite[j])
            elif code in (1, 2):  # a dependent row, or the most negative multiplier
                del S[out[1]]
            else:
                return None
            added = None
        return None

    def _exchange(self, G, i, S, lam):
        """S with row i in, and out the row j of S that first reaches lam_j = 0, or None.

        With g_i = sum_j r_j g_j (g_i in the span of S), raising the multiplier
        of row i by t lowers lam_j by t r_j; the first j to reach zero leaves.
        If no r_j > 0, no multipliers >= 0 can carry row i: infeasible.
        """
        rows = [self._row_values(j, G) for j in S]
        g = self._row_values(i, G)
        gg = sum(map(mul, g, g))
        for j, row in enumerate(rows):  # the common case: g_i parallel to one row of S
            d = sum(map(mul, g, row))
            rr = sum(map(mul, row, row))
            if d > 0.0 and abs(d * d - gg * rr) <= 1e-12 * gg * rr:
                return sorted([*S[:j], *S[j + 1:], i])
        # the normal equations (G_S G_S^T) r = G_S g_i, by elimination with pivoting
        k = len(rows)
        A = [[sum(map(mul, ra, rb)) for rb in rows] + [sum(map(mul, ra, g))] for ra in rows]
        for c in range(k):
            p = max(range(c, k), key=lambda a: abs(A[a][c]))
            if not abs(A[p][c]) > 1e-12:
                return None
            A[c], A[p] = A[p], A[c]
            for a in range(c + 1, k):
                f = A[a][c] / A[c][c]
                A[a] = [va - f * vc for va, vc in zip(A[a], A[c], strict=True)]
        r = [0.0] * k
        for c in range(k - 1, -1, -1):
            r[c] = (A[c][k] - sum(A[c][j] * r[j] for j in range(c + 1, k))) / A[c][c]
        back = [sum(rj * row[col] for rj, row in zip(r, rows, strict=True))
                for col in range(self._n)]
        if max(abs(a - b) for a, b in zip(back, g, strict=True)) > 1e-9 * (1.0 + max(map(abs, g))):
            return None  # not in the span after all: leave it to a solver
        best, out = inf, None
        for j, (rj, lj) in enumerate(zip(r, lam, strict=True)):
            if rj > 1e-12 and lj / rj < best:
                best, out = lj / rj, j
        if out is None:
            return None
        return sorted([*S[:out], *S[out + 1:], i])

    def _row_values(self, i, G):
        if i < self._nv:
            return G[i * self._n:(i + 1) * self._n]
        return self._bound_rows[i - self._nv]

    # -- the step of one active set -----------------------------------------------------
    # Each returns (0, z, multipliers, residuals) for a certified point; (1, a): the a-th
    # row of S depends on those before it; (2, a): the a-th multiplier is the most
    # negative; (3, i, multipliers, r_i, z, multipliers >= 0, residuals): row i is the
    # most violated (the rest: this set's point, in case row i only repeats the set's
    # rows); (4,): a row of S misses equality by more than the tolerance.

    def _row(self, i, names):
        """Row i as n entries, names (given rows) or constants (bound rows)."""
        if i < self._nv:
            n, zeros = self._n, self._zeros
            return [0.0 if i * n + c in zeros else names[i * n + c] for c in range(n)]
        return list(self._bound_rows[i - self._nv])

    def _generate(self, S):
        """The step of S, with its bound rows eliminated: they fix their variables.

        With B the bound rows of S (z_c = sign_c value_c) and R its given
        rows over the free variables F, the step is the KKT system of R on
        F alone: y_F = z0_F + Q_FF^-1 Q_FB (z0_B - z_B) (the unconstrained
        optimum over F), lam_R = (G_RF Q_FF^-1 G_RF^T)^-1 (h_R - G_RB z_B -
        G_RF y_F) by Cholesky, z_F = y_F + Q_FF^-1 G_RF^T lam_R; then each
        bound's multiplier from stationarity, lam_c = sign_c ((Q (z -
        z0))_c - (G_R^T lam_R)_c). Q_FF^-1 and z_B are constants of S.
        """
        n, nv = self._n, self._nv
        code = _Code()
        G_names = [f"g{j}" for j in range(nv * n)]
        lines = code.lines
        if G_names:
            lines.append(f"    {', '.join(G_names)}, = G")
        h_names = [f"h{j}" for j in range(nv)]
        if h_names:
            lines.append(f"    {', '.join(h_names)}, = h")
        y = [f"y{c}" for c in range(n)]
        lines.append(f"    {', '.join(y)}, = z0")
        name = "step_" + "_".join(map(str, S))
        R = [i for i in S if i < nv]
        fixed = {}  # column -> its value, from the bound rows of S (after R in S)
        for a, i in enumerate(S[len(R):], start=len(R)):
            c, sign, value = self._bounds[i - nv]
            if c in fixed:  # both bounds of one variable: the second depends on the first
                return self._compiled(name, [*lines, f"    return (1, {a})"])
            fixed[c] = sign * value
        free = [c for c in range(n) if c not in fixed]
        Q, bound_cols = np.array(self._Q), sorted(fixed)
        inverse = np.linalg.inv(Q[np.ix_(free, free)]) if free else np.zeros((0, 0))
        Q_ff_inv = inverse.tolist()
        coupling = (inverse @ Q[np.ix_(free, bound_cols)]).tolist() if free and fixed else []
        # y_F: the unconstrained optimum over F with z_B fixed
        yF = [code.let(_sum([y[c]] + [_mul(coupling[f][b], _sum([y[cb], -fixed[cb]]))
                                      for b, cb in enumerate(bound_cols)]))
              for f, c in enumerate(free)]
        rows = [self._row(i, G_names) for i in R]
        k = len(R)
        P = [[code.let(_sum([_mul(Q_ff_inv[f][j], g[free[j]]) for j in range(len(free))]))
              for f in range(len(free))] for g in rows]  # Q_FF^-1 g_F
        L = [[None] * k for _ in range(k)]
        ptol, dtol = self._primal_tol, self._dual_tol
        for a in range(k):
            for b in range(a):
                m_ab = _sum([_mul(rows[a][c], P[b][f]) for f, c in enumerate(free)])
                s = _sum([m_ab] + [_negmul(L[a][j], L[b][j]) for j in range(b)])
                L[a][b] = code.let(_div(s, L[b][b]))
            m_aa = code.let(_sum([_mul(rows[a][c], P[a][f]) for f, c in enumerate(free)]))
            d = code.let(_sum([m_aa] + [_negmul(L[a][j], L[a][j]) for j in range(a)]))
            lines.append(f"    if not {_text(d)} > 1e-12 * {_text(m_aa)}:")
            lines.append(f"        return (1, {a})")
            L[a][a] = code.let(f"{_text(d)} ** 0.5")
        w: list[float | str] = []  # a constant or the source of a value
        for a, i in enumerate(R):
            rhs = _sum([h_names[i]]
                       + [_negmul(rows[a][c], fixed[c]) for c in fixed]
                       + [_negmul(rows[a][c], yF[f]) for f, c in enumerate(free)])
            s = _sum([rhs] + [_negmul(L[a][j], w[j]) for j in range(a)])
            w.append(code.let(_div(s, L[a][a])))
        lam = [None] * k
        for a in range(k - 1, -1, -1):
            s = _sum([w[a]] + [_negmul(L[j][a], lam[j]) for j in range(a + 1, k)])
            lam[a] = code.let(_div(s, L[a][a]))
        z = [None] * n
        for f, c in enumerate(free):
            z[c] = code.let(_sum([yF[f]] + [_mul(lam[a], P[a][f]) for a in range(k)]))
        for c, value in fixed.items():
            z[c] = value
        for i in S[k:]:  # each bound's multiplier, from stationarity
            c, sign, _ = self._bounds[i - nv]
            moved = _sum([_mul(float(Q[c, j]), _sum([z[j], _neg(y[j])])) for j in range(n)])
            pushed = _sum([moved] + [_negmul(lam[a], rows[a][c]) for a in range(k)])
            lam.append(code.let(_mul(sign, pushed)))
        lam_text = [_text(v) for v in lam]
        if len(lam) == 1:
            lines.append(f"    if {lam_text[0]} < {-dtol!r}:")
            lines.append("        return (2, 0)")
        elif lam:
            lines.append(f"    _m = min({', '.join(lam_text)})")
            lines.append(f"    if _m < {-dtol!r}:")
            lines.append(f"        return (2, [{', '.join(lam_text)}].index(_m))")
        residual = []
        for i in range(nv + len(self._bounds)):
            g = self._row(i, G_names)
            h_i = h_names[i] if i < nv else self._bound_h[i - nv]
            residual.append(code.let(_sum([_mul(g[c], z[c]) for c in range(n)] + [_neg(h_i)])))
        r_text = [_text(v) for v in residual]
        lines.append(f"    _r = [{', '.join(r_text)}]")
        for i in R:  # the bound rows of S hold exactly: their variables are fixed
            lines.append(f"    if {r_text[i]} > {ptol!r} or {r_text[i]} < {-ptol!r}:")
            lines.append("        return (4,)")
        clipped = ", ".join(f"max({t}, 0.0)" for t in lam_text)
        z_text = f"[{', '.join(_text(v) for v in z)}]"
        others = [i for i in range(len(residual)) if i not in S]
        if others:  # any violation of a row outside S, however small, brings it in
            lines.append(f"    _o = [{', '.join(r_text[i] for i in others)}]")
            lines.append("    _w = min(_o)")
            lines.append("    if _w < 0.0:")
            lines.append(f"        return (3, {others!r}[_o.index(_w)], [{', '.join(lam_text)}],"
                         f" _w, {z_text}, [{clipped}], _r)")
        lines.append(f"    return (0, {z_text}, [{clipped}], _r)")
        return self._compiled(name, lines)

    @staticmethod
    def _compiled(name, lines):
        source = "\n".join([f"def {name}(G, h, z0):", *lines])
        namespace: dict[str, Any] = {}
        exec(compile(source, f"<hocbf_drake:active_set:{name}>", "exec"), namespace)
        fn = namespace[name]
        fn.source = source
        return fn

    def _generic(self, S):
        """The step of S on lists, for sets past `max_cached` (the same steps, not generated)."""

        def step(G, h, z0):
            n, nv = self._n, self._nv
            rows = [G[i * n:(i + 1) * n] for i in range(nv)] + self._bound_rows
            hh = list(h) + self._bound_h
            return _generic_step(self, rows, hh, z0, list(S))

        return step


def _generic_step(qp, rows, h, z0, S):
    if qp._diagonal:
        P = [list(map(mul, qp._q_diag, rows[i])) for i in S]
    else:
        P = [[sum(map(mul, r, rows[i])) for r in qp._q_inv] for i in S]
    k = len(S)
    L: list[list[float]] = []
    for a in range(k):
        ga = rows[S[a]]
        La: list[float] = []
        for c in range(a):
            s = sum(map(mul, ga, P[c])) - sum(La[j] * L[c][j] for j in range(c))
            La.append(s / L[c][c])
        m_aa = sum(map(mul, ga, P[a]))
        d = m_aa - sum(v * v for v in La)
        if not d > 1e-12 * m_aa:
            return (1, a)
        La.append(d ** 0.5)
        L.append(La)
    w: list[float] = []
    for a in range(k):
        s = h[S[a]] - sum(map(mul, rows[S[a]], z0)) - sum(L[a][j] * w[j] for j in range(a))
        w.append(s / L[a][a])
    lam = [0.0] * k
    for a in range(k - 1, -1, -1):
        s = w[a] - sum(L[j][a] * lam[j] for j in range(a + 1, k))
        lam[a] = s / L[a][a]
    if lam and min(lam) < -qp._dual_tol:
        return (2, lam.index(min(lam)))
    z = list(z0)
    for weight, p in zip(lam, P, strict=True):
        z = [zi + weight * pi for zi, pi in zip(z, p, strict=True)]
    r = [sum(map(mul, g, z)) - hi for g, hi in zip(rows, h, strict=True)]
    for i in S:
        if abs(r[i]) > qp._primal_tol:
            return (4,)
    clipped = [max(v, 0.0) for v in lam]
    others = [i for i in range(len(r)) if i not in S]
    if others:
        worst = min(others, key=r.__getitem__)
        if r[worst] < 0.0:
            return (3, worst, lam, r[worst], z, clipped, r)
    return (0, z, clipped, r)


def _kernel():
    """hocbf_drake.active_set_kernel's step, imported by the first ManyRowsActiveSetQp:
    numba's start-up (1.4 s here; 2.9 s in a fresh checkout, which compiles the step once
    and caches it) is paid only where many rows are solved."""
    from hocbf_drake.active_set_kernel import active_set_step

    return active_set_step


class ManyRowsActiveSetQp(ActiveSetQp):
    """The steps of ActiveSetQp on arrays, for many rows (hundreds) of which few are active.

    `solve` takes G as a num_rows x n array and h as an array (-inf switches a
    row off); each step solves the KKT system of the active rows alone (a k x
    k Cholesky, k the size of S) and checks every row with one product G z,
    in one compiled call (hocbf_drake.active_set_kernel: a few microseconds,
    where a dozen numpy calls on short arrays took about 15). Nothing is
    generated; the same codes, tolerances and certificate.

    With Q diagonal, the point the bound rows clip z0 to is the optimum
    wherever it keeps every given row (KKT: the clipped bounds' multipliers
    are `sign Q_cc (z_c - z0_c) > 0`, the rest 0): that one product is tried
    before any step (the answer wherever no given row binds: the filter
    idle, or only at a bound). Where it breaks a row the steps start from the
    start given if that holds a given row (the last answer's, in a control
    loop), else from the clipped bounds and the row the clip breaks most.
    """

    compiles = False  # a set's step is a closure over the kernel: made on first use, always

    def __init__(self, Q, num_rows, bounds=(), *, max_steps=None, **kwargs):
        n = np.asarray(Q).shape[0]
        # from a wrong start a set of k rows takes about 2k steps; among hundreds of rows
        # the path is longer than among a dozen, and a step costs microseconds
        super().__init__(Q, num_rows, bounds, max_steps=max_steps or 8 * n + 6, **kwargs)
        self._Q_inv_array = np.array(self._q_inv)
        self._bound_matrix = np.array(self._bound_rows, dtype=float).reshape(-1, n)
        self._bound_values = np.array(self._bound_h, dtype=float)
        self._box = self._bound_box(n) if self._diagonal else None
        self._kernel = _kernel()

    def _bound_box(self, n):
        """(low, high) of the box the bound rows make, or None (empty)."""
        low, high = np.full(n, -np.inf), np.full(n, np.inf)
        for c, sign, value in self._bounds:  # sign z_c >= value
            if sign > 0:
                low[c] = max(low[c], value)
            else:
                high[c] = min(high[c], -value)
        return (low, high) if (low <= high).all() else None

    def _clipped(self, G, h, z0, box):
        """(the Certificate of z0 clipped to the bound box, None), or where it breaks a given
        row (None, the start that continues from it: the bounds it holds and the row the
        clip breaks most)."""
        z = np.minimum(np.maximum(z0, box[0]), box[1])
        r = G @ z - h
        worst = int(r.argmin()) if r.size else 0
        z_list, z0_list, Q, nv = z.tolist(), z0.tolist(), self._Q, self._nv
        bound_residuals, active, multipliers = [], [], []
        for j, (c, sign, value) in enumerate(self._bounds):
            residual = sign * z_list[c] - value
            bound_residuals.append(residual)
            if residual == 0.0 and z_list[c] != z0_list[c]:  # a bound the clip moved z_c to
                active.append(nv + j)
                multipliers.append(sign * Q[c][c] * (z_list[c] - z0_list[c]))
        if not r.size or r[worst] >= 0.0:  # every given row kept (a NaN row is not)
            return Certificate(z_list, active, multipliers,
                               np.concatenate([r, bound_residuals]), 1), None
        return None, [worst, *active]

    def solve(self, G, h, z0, start=()):
        """As ActiveSetQp.solve, G a num_rows x n array, h and z0 arrays (see the class)."""
        z0 = np.asarray(z0, dtype=float)
        box = self._box
        if box is not None:
            clipped, onward = self._clipped(G, h, z0, box)
            if clipped is not None:
                return clipped
            if not any(i < self._nv for i in start):  # the start held no given row: go on
                start = onward
        rows = np.concatenate([G, self._bound_matrix])
        bounds = np.concatenate([h, self._bound_values])
        out = super().solve(rows, bounds, z0, start)
        if out is not None:
            out.z = out.z.tolist()
        return out

    def _row_values(self, i, G):
        return G[i]

    def _generate(self, S):
        index = np.array(S, dtype=np.int64)
        Q_inv, ptol, dtol, kernel = self._Q_inv_array, self._primal_tol, self._dual_tol, \
            self._kernel

        def step(G, h, z0):
            code, i, r_i, lam, z, r = kernel(G, h, z0, index, Q_inv, ptol, dtol)
            if code == 0:
                return (0, z, np.maximum(lam, 0.0).tolist(), r)
            if code == 3:
                return (3, i, lam.tolist(), r_i, z, np.maximum(lam, 0.0).tolist(), r)
            return (4,) if code == 4 else (code, i)

        return step


# -- straight-line code with constants folded: a value is a float or a name -------------
class _Code:
    def __init__(self):
        self.lines = []
        self._count = 0

    def let(self, value):
        """A name for value (constants stay constants)."""
        if isinstance(value, float) or value.isidentifier():
            return value
        name = f"t{self._count}"
        self._count += 1
        self.lines.append(f"    {name} = {value}")
        return name


def _text(v):
    return f"({v!r})" if isinstance(v, float) else v


def _mul(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a * b
    if isinstance(b, float):
        a, b = b, a
    if isinstance(a, float):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return _neg(b)
    return f"{_text(a)} * {_text(b)}"


def _negmul(a, b):
    """-(a * b), a constant's sign folded in."""
    if isinstance(a, float):
        return _mul(-a, b)
    if isinstance(b, float):
        return _mul(a, -b)
    return _neg(_mul(a, b))


class _Negated(str):
    """The source `(-inner)`, which a sum writes as a subtraction."""

    inner: str

    def __new__(cls, inner: str) -> "_Negated":
        text = super().__new__(cls, f"(-{inner})")
        text.inner = inner
        return text


def _neg(a):
    if isinstance(a, float):
        return -a
    return a.inner if isinstance(a, _Negated) else _Negated(a)


def _div(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a / b
    if isinstance(a, float) and a == 0.0:
        return 0.0
    return f"{_text(a)} / {_text(b)}"


def _sum(terms):
    constant = 0.0
    names = []
    for t in terms:
        if isinstance(t, float):
            constant += t
        else:
            names.append(t)
    if not names:
        return constant
    if constant != 0.0:
        names.append(repr(constant))
    if len(names) == 1:
        return names[0]
    text = "".join(f" - {t.inner}" if isinstance(t, _Negated) else f" + {t}" for t in names)
    return f"({text[3:] if text[1] == '+' else '-' + text[3:]})"
