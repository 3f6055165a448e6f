"""One step of `ManyRowsActiveSetQp`, compiled (numba): the KKT system of an active set and
the check of every row in one call.

A step on hundreds of rows was a dozen numpy calls on short arrays (the rows
of S, their k x k system, G z, the argmin), about 15 µs whatever k; most of
it the calls' fixed costs (docs/collision.md). This loop does the same
arithmetic. Compiled for one signature when this module is imported (cached
on disk), by the first ManyRowsActiveSetQp: never during a solve.
"""

import numpy as np
from numba import njit

__all__ = ["active_set_step"]


@njit("Tuple((i8, i8, f8, f8[:], f8[:], f8[:]))(f8[:, :], f8[:], f8[:], i8[:], f8[:, :], "
      "f8, f8)", cache=True, error_model="numpy")
def active_set_step(G, h, z0, S, Q_inv, primal_tolerance, dual_tolerance):
    """The step of the active set S (sorted row indices of G z >= h; see active_set).

    lam = (G_S Q^-1 G_S^T)^-1 (h_S - G_S z0) by Cholesky, z = z0 + Q^-1 G_S^T lam,
    r = G z - h. Returns (code, i, r_i, lam, z, r): code 0 certified; 1 the
    i-th row of S depends on those before it (its pivot <= 1e-12 of its
    diagonal); 2 the i-th multiplier is the most negative, below
    -dual_tolerance; 3 row i, outside S, is the most violated (r_i < 0); 4 a
    row of S misses equality by more than primal_tolerance. lam, z, r are
    filled as far as the code says (lam from code 2 on, z and r from 3).
    """
    k, n, m = S.size, z0.size, G.shape[0]
    lam, z, r = np.zeros(k), z0.copy(), np.empty(m)
    if k:
        P = np.zeros((k, n))  # G_S Q^-1
        for a in range(k):
            for c in range(n):
                total = 0.0
                for d in range(n):
                    total += G[S[a], d] * Q_inv[d, c]
                P[a, c] = total
        L, rhs = np.zeros((k, k)), np.empty(k)
        for a in range(k):
            total = h[S[a]]
            for c in range(n):
                total -= G[S[a], c] * z0[c]
            rhs[a] = total
            for b in range(a + 1):  # A_ab = (G_S Q^-1 G_S^T)_ab, then L_ab of A = L L^T
                value = 0.0
                for c in range(n):
                    value += P[a, c] * G[S[b], c]
                diagonal = value
                for j in range(b):
                    value -= L[a, j] * L[b, j]
                if b < a:
                    L[a, b] = value / L[b, b]
                elif not value > 1e-12 * diagonal:
                    return 1, a, 0.0, lam, z, r
                else:
                    L[a, a] = np.sqrt(value)
        for a in range(k):  # L w = rhs, then L^T lam = w
            total = rhs[a]
            for j in range(a):
                total -= L[a, j] * lam[j]
            lam[a] = total / L[a, a]
        for a in range(k - 1, -1, -1):
            total = lam[a]
            for j in range(a + 1, k):
                total -= L[j, a] * lam[j]
            lam[a] = total / L[a, a]
        low = 0
        for a in range(1, k):
            if lam[a] < lam[low]:
                low = a
        if lam[low] < -dual_tolerance:
            return 2, low, 0.0, lam, z, r
        for c in range(n):
            total = z0[c]
            for a in range(k):
                total += lam[a] * P[a, c]
            z[c] = total
    for i in range(m):
        total = -h[i]
        for c in range(n):
            total += G[i, c] * z[c]
        r[i] = total
    for a in range(k):
        if abs(r[S[a]]) > primal_tolerance:
            return 4, -1, 0.0, lam, z, r
    worst, a = -1, 0  # the least residual outside S (the first, as argmin: a NaN first)
    for i in range(m):
        if a < k and S[a] == i:
            a += 1
        elif worst < 0 or r[i] < r[worst] or r[i] != r[i]:
            worst = i
            if r[i] != r[i]:
                break
    if worst >= 0 and r[worst] < 0.0:
        return 3, worst, r[worst], lam, z, r
    return 0, -1, 0.0, lam, z, r
