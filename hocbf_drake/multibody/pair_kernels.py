"""The per-pair arithmetic of the sphere rows, compiled (numba): one loop over the pairs.

`hocbf_drake.multibody.spheres` computes hundreds of pairs at every update;
in numpy each step of it is a call on a short array, and those calls' fixed
costs were most of the update (docs/collision.md). These loops do the same
arithmetic (DESIGN.md, "Many rows"), pair by pair: the same values to
rounding. Each is compiled for one signature of arrays of any layout, when
this module is imported (cached on disk, `cache=True`): never during an
update, whatever views it is handed.
"""

import numpy as np
from numba import njit

__all__ = ["pair_rates", "sphere_pair_geometry", "write_rows_in_range"]


# error_model="numpy": x / 0 is inf or NaN, as in numpy (coincident centres), not an exception
@njit("void(f8[:, :], f8[:, :], i8[:], i8[:], f8[:], f8[:], f8[:, :], f8[:])", cache=True,
      error_model="numpy")
def sphere_pair_geometry(C, B, ia, ib, r, phi, n, inv):
    """Per sphere pair j (centres C[:, ia_j] and B[:, ib_j], d their difference) writes
    `phi_j = |d| - r_j`, `n_j = d / |d|` and `inv_j = 1 / |d|`."""
    for j in range(ia.size):
        a, b = ia[j], ib[j]
        d0, d1, d2 = C[0, a] - B[0, b], C[1, a] - B[1, b], C[2, a] - B[2, b]
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        phi[j] = dist - r[j]
        n[0, j], n[1, j], n[2, j] = d0 / dist, d1 / dist, d2 / dist
        inv[j] = 1.0 / dist


@njit("void(f8[:, :, :], i8[:], i8[:], i8[:], f8[:, :], f8[:], f8[:, :, :], b1[:, :], "
      "f8[:, :])", cache=True, error_model="numpy")
def pair_rates(K, pick, ia, ib, n, inv, R, mask, out):
    """Per pair p = pick_j: (phidot, phiddot_0, a) into out[j] (2 + q entries).

    K[s] (3 x (2 + q)) is sphere s's (cdot, cddot_0, J M^-1 B) per axis; the
    pair's rel = K[ia_p] - K[ib_p] (ib_p < 0: an obstacle, which does not
    move), w = rel[:, 0]; n . rel gives phidot, n . cddot_0 and the row's a,
    and `phiddot_0 = n . cddot_0 + (|P w|^2 - phidot^2) inv_p`, P w =
    mask_p (R_p^T w) against a box or capsule (R of size 0: P = I).
    """
    width = K.shape[2]
    rel = np.empty((3, width))
    for j in range(pick.size):
        p = pick[j]
        a, b = ia[p], ib[p]
        for axis in range(3):
            for col in range(width):
                rel[axis, col] = K[a, axis, col] - K[b, axis, col] if b >= 0 else K[a, axis, col]
        for col in range(width):
            out[j, col] = n[0, p] * rel[0, col] + n[1, p] * rel[1, col] + n[2, p] * rel[2, col]
        if R.shape[0]:
            across = 0.0
            for i in range(3):
                if mask[i, p]:
                    Pw = R[p, 0, i] * rel[0, 0] + R[p, 1, i] * rel[1, 0] + R[p, 2, i] * rel[2, 0]
                    across += Pw * Pw
        else:
            across = rel[0, 0] * rel[0, 0] + rel[1, 0] * rel[1, 0] + rel[2, 0] * rel[2, 0]
        phidot = out[j, 0]
        out[j, 1] += (across - phidot * phidot) * inv[p]


@njit("void(i8[:], f8[:, :], f8[:], f8[:, :], i8[:], i8[:, :], f8[:, :], f8[:], f8[:, :], "
      "f8[:], b1[:], f8[:])", cache=True, error_model="numpy")
def write_rows_in_range(local, a_g, c_g, psi_g, member_rows, member_psi, a, c, G, h, off, psi):
    """A culled group's rows into the QP's arrays: every member off (psi NaN) but those in
    range, `local` (indices among the members), whose rows a, c, psi are written with their
    unit form `G = a / |a|, h = -c / |a|` (`|a| = 1` where a = 0; hocbf_drake.qp.unit_rows).

    member_rows: each member's row; member_psi: its two psi entries.
    """
    for m in range(member_rows.size):
        off[member_rows[m]] = True
        psi[member_psi[m, 0]] = np.nan
        psi[member_psi[m, 1]] = np.nan
    q = a_g.shape[1]
    for j in range(local.size):
        m = local[j]
        r = member_rows[m]
        off[r] = False
        psi[member_psi[m, 0]], psi[member_psi[m, 1]] = psi_g[j, 0], psi_g[j, 1]
        norm = 0.0
        for i in range(q):
            a[r, i] = a_g[j, i]
            norm += a_g[j, i] * a_g[j, i]
        norm = np.sqrt(norm)
        if norm == 0.0:
            norm = 1.0
        for i in range(q):
            G[r, i] = a_g[j, i] / norm
        c[r] = c_g[j]
        h[r] = -c_g[j] / norm
