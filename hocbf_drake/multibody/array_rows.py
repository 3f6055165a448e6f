"""The rows of numeric plant HOCBFs as arrays, for hundreds of rows (the controller's row source).

`PlantRows` computes each HOCBF's row in turn and hands the controller flat
lists: the fast form for a few dozen rows. A barrier that belongs to a
`group` (a SphereCollision's pairs) has its row computed with every other
row of the group in one call (`group.rows_at`, arrays over the pairs); with
such barriers the model's row source is this one, and the controller and
the QP take its arrays as they are (HocbfClfQp.solve_arrays: one
matrix-vector product checks every row). Joint position and speed limits
(`MultibodyModel.joint_limit_hocbfs`, `joint_velocity_hocbfs`, power-family
class-K) are batched here too: their rows are a row of M^-1 B and an entry
of vdot_0 each.
"""

import numpy as np

from hocbf_drake.class_k import power_arrays, power_jet_arrays
from hocbf_drake.multibody.barriers import PlantHOCBF
from hocbf_drake.multibody.numeric import PlantRows
from hocbf_drake.multibody.pair_kernels import write_rows_in_range
from hocbf_drake.multibody.spheres import SpherePairHOCBF

__all__ = ["PlantArrayRows", "RowArrays"]


class RowArrays:
    """Every row of the QP at one state as arrays (RowValues' attributes, without `values`).

    A switchable row that is off is a zero row with the bound -inf (G = 0, h =
    -inf: it holds for every u) and psi NaN, as the QP takes it.

    Attributes:
        G, h: the unit-norm rows (nb x q) and their bounds (nb).
        psi: every HOCBF's psi_0..psi_{m-1}, barrier after barrier.
        off: a mask over the HOCBFs of the rows switched off, or None (none is).
        psi_off: the number of psi entries of the rows switched off (each NaN).
        enabled: 1.0 or 0.0 per switchable HOCBF (its row applies where > 0.5).
        barrier_a, barrier_c: the rows `a . u + c >= 0` as derived.
        extra: the extra diagnostics values.
        layout: the RowLayout (sizes).
    """

    __slots__ = ("G", "_switchable", "barrier_a", "barrier_c", "extra", "h", "layout", "off",
                 "psi", "psi_off")

    def __init__(self, layout, *, G, h, psi, off, psi_off, switchable, barrier_a, barrier_c,
                 extra):
        self.layout = layout
        self.G, self.h, self.psi = G, h, psi
        self.off, self.psi_off, self._switchable = off, psi_off, switchable
        self.barrier_a, self.barrier_c, self.extra = barrier_a, barrier_c, extra

    @property
    def enabled(self) -> np.ndarray:
        if self.off is None:
            return np.ones(self._switchable.size)
        return (~self.off.take(self._switchable)).astype(float)


class _Group:
    """Where a group's pairs sit among the controller's HOCBFs, psi and class-K parameters."""

    def __init__(self, group, members, slices, psi_starts):
        positions = np.array([i for i, _ in members])
        self.group = group
        self.index = np.array([h.group_index for _, h in members])
        self.all = (len(members) == len(group.pairs)
                    and np.array_equal(self.index, np.arange(len(group.pairs))))
        contiguous = np.array_equal(positions, np.arange(positions[0], positions[0]
                                                         + positions.size))
        self.rows = (slice(int(positions[0]), int(positions[-1]) + 1) if contiguous
                     else positions)
        k = np.array([np.arange(slices[i].start, slices[i].stop) for i in positions])
        # each pair's (p1, q1, p2, q2) in the flat class-K parameters: a block, or N x 4 indices
        self.k = (slice(int(k[0, 0]), int(k[-1, -1]) + 1) if np.array_equal(
            k.ravel(), np.arange(k[0, 0], k[0, 0] + k.size)) else k)
        psi = np.array([[psi_starts[i], psi_starts[i] + 1] for i in positions]).ravel()
        self.psi = (slice(int(psi[0]), int(psi[-1]) + 1) if np.array_equal(
            psi, np.arange(psi[0], psi[0] + psi.size)) else psi)
        self.culled = members[0][1].switchable  # only pairs within max_distance in the QP
        # per member its row and its two psi entries (`write_rows_in_range`)
        self.member_rows = positions.astype(np.int64)
        self.member_psi = psi.reshape(-1, 2).astype(np.int64)

    def class_k(self, k):
        """The N x 4 class-K parameters of the group's pairs in the flat parameters k."""
        return k[self.k].reshape(-1, 4) if isinstance(self.k, slice) else k.take(self.k)


class _LimitRows:
    """Joint limits of one relative degree, batched: `b = sign (q_i - edge)` (degree 2) or
    `b = sign (v_i - edge)` (degree 1), rows `sign (M^-1 B)_i u + ... >= 0` (eq. 18)."""

    def __init__(self, members, slices, psi_starts, degree):
        self.rows = np.array([i for i, _ in members])
        limits = [h.joint_limit for _, h in members]
        self.q_index = np.array([iq if iq is not None else 0 for iq, *_ in limits])
        self.v_index = np.array([iv for _, iv, *_ in limits])
        self.sign = np.array([sign for *_, sign, _ in limits])
        self.edge = np.array([edge for *_, edge in limits])
        self.k = np.array([np.arange(slices[i].start, slices[i].stop) for i in self.rows])
        self.psi = np.array([psi_starts[i] + j for i in self.rows for j in range(degree)])
        self.degree = degree

    def write(self, state, k, a, c, psi):
        sign, i = self.sign, self.v_index
        k = k[self.k]
        a[self.rows] = sign[:, None] * state.Minv_B[i]
        drift = sign * state.vdot_drift[i]
        if self.degree == 1:
            b = sign * (state.v[i] - self.edge)
            c[self.rows] = drift + power_arrays(b, k[:, 0], k[:, 1])  # eq. (18), m = 1
            psi[self.psi] = b
            return
        b = sign * (state.q[self.q_index] - self.edge)
        bdot = sign * state.v[i]
        alpha1, dalpha1 = power_jet_arrays(b, k[:, 0], k[:, 1])
        psi1 = bdot + alpha1  # eq. (10)
        c[self.rows] = drift + dalpha1 * bdot + power_arrays(psi1, k[:, 2], k[:, 3])
        psi[self.psi] = np.column_stack([b, psi1]).ravel()


def _batchable_limit(h):
    """Whether h is a joint limit of a numeric model with power-family class-K functions."""
    return (getattr(h, "joint_limit", None) is not None and not h.switchable
            and all(alpha.name == "power" for alpha in h.class_k))


class PlantArrayRows(PlantRows):
    """The rows of numeric plant HOCBFs, grouped barriers computed together, as arrays.

    Attributes:
        arrays: True (the controller passes the arrays on to the QP as they are).
        psi_owner, switchable, extra_names, abstract_inputs, layout: as PlantRows.
    """

    arrays = True

    def __init__(self, model, hocbfs):
        super().__init__(model, hocbfs)
        starts = np.cumsum([0] + [h.relative_degree for h in self._hocbfs])
        members: dict[int, list[tuple[int, SpherePairHOCBF]]] = {}
        limits: dict[int, list[tuple[int, PlantHOCBF]]] = {1: [], 2: []}
        self._singles = []
        for i, h in enumerate(self._hocbfs):
            group = getattr(h, "group", None)
            if group is not None:
                members.setdefault(id(group), []).append((i, h))
            elif _batchable_limit(h):
                limits[h.relative_degree].append((i, h))
            else:
                self._singles.append((i, h, starts[i]))
        self._groups = [_Group(m[0][1].group, m, self._slices, starts)
                        for m in members.values()]
        self._limits = [_LimitRows(m, self._slices, starts, degree)
                        for degree, m in limits.items() if m]
        self._with_extra = [h for h in self._hocbfs if h.extra_names]
        # the rows scaled at the end (a culled group scales its rows in range itself)
        culled = np.zeros(self._nb, dtype=bool)
        for g in self._groups:
            if g.culled:
                culled[g.rows] = True
        self._scaled_last = np.flatnonzero(~culled) if culled.any() else None

    def __call__(self, x, t, theta, k, inputs=None):
        nb, q = self._nb, self._q
        a, c = np.zeros((nb, q)), np.zeros(nb)
        G, h = np.zeros((nb, q)), np.zeros(nb)
        psi = np.empty(self.psi_owner.size)
        off = np.zeros(nb, dtype=bool) if self.switchable.size else None
        psi_off = 0
        extra = []
        with np.errstate(all="ignore"):
            try:
                state = self._state(x, t, theta, inputs)
                k = np.asarray(k, dtype=float)
                for g in self._groups:
                    psi_off += self._group_rows(g, state, k, a, c, psi, off, G, h)
                for rows in self._limits:
                    rows.write(state, k, a, c, psi)
                for i, single, start in self._singles:
                    row = single.row_at(state, k[self._slices[i]])
                    m = single.relative_degree
                    if row is None:  # a slot with nothing assigned (switchable: off is kept)
                        assert off is not None
                        off[i] = True
                        psi[start:start + m] = np.nan
                        psi_off += m
                        continue
                    psi_i, a[i], c[i], _ = row  # (w: no model error on array rows)
                    psi[start:start + m] = psi_i
                for barrier in self._with_extra:
                    extra.extend(barrier.extra_at(state))
            except (OverflowError, ZeroDivisionError):  # no finite row: NON_FINITE
                a[:], c[:], psi[:], G[:], h[:] = np.nan, np.nan, np.nan, np.nan, np.nan
                extra = [np.nan] * len(self.extra_names)
            rest = self._scaled_last
            if rest is None:
                G, h = _unit_rows(a, c)
            elif rest.size:
                G[rest], h[rest] = _unit_rows(a.take(rest, axis=0), c.take(rest))
            if psi_off:  # the rows switched off (out of range, an empty slot): bound -inf
                h[off] = -np.inf
        return RowArrays(self.layout, G=G, h=h, psi=psi, off=off if psi_off else None,
                         psi_off=psi_off, switchable=self.switchable, barrier_a=a, barrier_c=c,
                         extra=np.array(extra, dtype=float) if extra else _NO_EXTRA)

    @staticmethod
    def _group_rows(g, state, k, a, c, psi, off, G, h):
        """Writes one group's rows and psi into the arrays; a culled group its unit rows G,
        h too (of its pairs in range: the others stay zero rows and get psi NaN and their
        `off` flag). Returns the number of psi entries switched off."""
        group = g.group
        if not g.culled:  # every pair in the QP
            psi_g, a_g, c_g = group.rows_at(state, g.class_k(k),
                                            index=None if g.all else g.index)
            psi[g.psi] = psi_g.ravel()
            a[g.rows], c[g.rows] = a_g, c_g
            return 0
        where = group.enabled_at(state)
        if not g.all:
            where = where.take(g.index)
        local = where.nonzero()[0]  # the members in range
        pairs = local if g.all else g.index.take(local)
        psi_g, a_g, c_g = group.rows_of(state, pairs, g.class_k(k).take(local, axis=0))
        write_rows_in_range(local, a_g, c_g, psi_g, g.member_rows, g.member_psi, a, c, G, h,
                            off, psi)
        return 2 * (where.size - local.size)


_NO_EXTRA = np.empty(0)  # a source without extra diagnostics values
_NO_EXTRA.flags.writeable = False


def _unit_rows(a, c):
    """hocbf_drake.qp.unit_rows of HOCBF rows alone, in fewer array passes: `a u / |a| >=
    -c / |a|`, |a| = 1 where a = 0."""
    norm = np.sqrt(np.vecdot(a, a))
    norm[norm == 0.0] = 1.0
    return a / norm[:, None], -c / norm
