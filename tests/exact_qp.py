"""An exact reference for small QPs: every active set is tried (tests only).

    min 0.5 z^T Q z + b^T z   s.t.   G z >= h

For each candidate active set S (at most n rows), the KKT system
[Q -G_S^T; G_S 0] [z; lam] = [-b; h_S] is solved; a solution with G z >= h
and lam >= 0 is optimal (the problem is convex), and among those the least
cost wins. Exponential in the number of rows, exact to rounding.
"""

import itertools

import numpy as np


def solve_exactly(Q, b, G, h, tol=1e-9):
    """Returns the optimal z, or None if no active set gives a KKT point."""
    Q, b, G, h = (np.asarray(v, dtype=float) for v in (Q, b, G, h))
    n = Q.shape[0]
    best = None
    for k in range(min(n, len(h)) + 1):
        for S in itertools.combinations(range(len(h)), k):
            S = list(S)
            K = np.zeros((n + k, n + k))
            K[:n, :n] = Q
            K[:n, n:] = -G[S].T
            K[n:, :n] = G[S]
            try:
                sol = np.linalg.solve(K, np.concatenate([-b, h[S]]))
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:n], sol[n:]
            if np.all(G @ z >= h - tol) and np.all(lam >= -tol):
                cost = 0.5 * z @ Q @ z + b @ z
                if best is None or cost < best[0] - 1e-12:
                    best = (cost, z)
    return None if best is None else best[1]
