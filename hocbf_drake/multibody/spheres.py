"""Collision HOCBFs for many sphere pairs at once: a robot described by spheres on its links.

A robot sphere a (centre c_a fixed in a link, radius r_a) against an obstacle
or another robot sphere b gives the barrier (relative degree 2)::

    b = phi_ab(q) - d_safe,

phi the signed distance. For two spheres, with `n = (c_a - c_b)/|c_a - c_b|`
and w = cdot_a - cdot_b (DESIGN.md, "Many rows"), exactly::

    phi = |c_a - c_b| - r_a - r_b,   phidot = n . w,
    phiddot = n . (cddot_a - cddot_b) + (|w|^2 - phidot^2) / |c_a - c_b|.

Against a box or a capsule, the distance is to the closest point of the
solid: in the obstacle's frame the centre is clamped to the box (the
capsule's segment), and with P the projection on the clamped axes, `phi = |P
(c - clamp(c))| - r`, and `phiddot = n . cddot + (|P w|^2 - phidot^2) / (phi + r)`:
a face (one axis clamped: the second term is 0), an edge or a capsule's side
(distance to a line), a corner or a capsule's end (to a point), each exact
where it holds. Inside a box phi is minus the depth to the nearest face. A
half-space (Drake's HalfSpace: its frame's +z is the outward normal) gives
phi = n . c - r exactly, phiddot = n . cddot.

With cddot = J vdot + Jdot v and vdot = vdot_0 + M^-1 B u, every pair's row
(eq. 18) is `n^T J M^-1 B u + phiddot_0 + alpha_1'(b) phidot + alpha_2(psi_1)
>= 0`, psi_1 = phidot + alpha_1(b) (eq. 10): per link one
`CalcJacobianTranslationalVelocity` and one `CalcBiasTranslationalAcceleration`
with the 3 x k matrix of its sphere centres, then every pair's distance,
normal and row in one compiled loop over the pairs each
(`hocbf_drake.multibody.pair_kernels`; `rows_at`).

Each pair is one PlantHOCBF (named "<name>[<sphere>|<other>]"), so the rows
share the controller's diagnostics with every other barrier; a row source
that sees their `group` computes them all in one call. With `max_distance`
only pairs within it (phi <= max_distance) enter the QP (the others are
switched off, as SceneGraph's slots are): every pair's distance and normal
are computed, the rows and the links' Jacobians only of the pairs in range
(`rows_of`).
"""

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pydrake.geometry import Box, Capsule, HalfSpace, Shape, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable

from hocbf_drake.aliases import Vector, Vectors
from hocbf_drake.class_k import ClassK, power_arrays, power_jet_arrays
from hocbf_drake.multibody.barriers import PlantHOCBF
from hocbf_drake.multibody.numeric import PlantState

__all__ = ["SphereCollision", "SpherePairHOCBF"]


def _kernels():
    """hocbf_drake.multibody.pair_kernels, imported by the first SphereCollision: numba's
    start-up and the loops' loading (a second or two) only where sphere rows are used."""
    from hocbf_drake.multibody import pair_kernels

    return pair_kernels


_NO_ROTATIONS = np.zeros((0, 3, 3))  # `pair_rates` without boxes and capsules: P = I
_NO_MASK = np.zeros((3, 0), dtype=bool)


class SpherePairHOCBF(PlantHOCBF):
    """One pair's HOCBF `phi - d_safe >= 0` of a SphereCollision (its row: `group.rows_at`).

    Attributes:
        group: the SphereCollision; group_index: the pair's index in it.
    """

    def __init__(self, group, index, **kwargs):
        self.group, self.group_index = group, index
        super().__init__(group.model, self._pair, relative_degree=2, **kwargs)

    def _check_relative_degree(self, samples=8, seed=0):
        """The group checks every pair at once (SphereCollision._check_relative_degree)."""

    def _pair(self, state):
        return self.group.pair_kinematics(state, self.group_index)


class SphereCollision:
    """HOCBF rows `phi - d_safe >= 0` of robot spheres against obstacles and each other.

    Build it with `MultibodyModel.sphere_collision_hocbfs`.

    Args:
        mb: the MultibodyModel (numeric route).
        spheres: {link name: [(centre in the link's frame, radius), ...]} (m).
        obstacles: [(name, shape, pose)]: shape a pydrake.geometry Sphere, Box,
            Capsule or HalfSpace; pose a RigidTransform X_WG or a position.
        d_safe: the distance kept (m), >= 0.
        class_k: (alpha_1, alpha_2) of every pair: power-family ClassK.
        self_collision: False; True (every pair of spheres on links that no
            joint connects, less `exclude`); or [(link, link), ...]: the pairs
            of links whose spheres are paired (adjacent links allowed where
            their spheres do not overlap at the model's default state).
        exclude: [(link, link), ...] never paired (with self_collision=True).
        max_distance: None (every pair always in the QP) or the distance
            (m, > d_safe) within which a pair's row enters the QP.
        name: the pairs' names are "<name>[<sphere>|<obstacle or sphere>]".

    Attributes:
        hocbfs: one SpherePairHOCBF per pair, for the controller.
        pairs: [(sphere name, obstacle or sphere name)] in row order.
        sphere_names: "<link>:<i>" of every robot sphere.

    Raises:
        ValueError: a link that is not a body of the model, a radius that is
            not finite and >= 0, a non-finite centre or pose, an unknown
            shape, self-collision pairs whose spheres overlap at the default
            state, or class-K functions that are not of the power family.
    """

    def __init__(self, mb: Any, *, spheres: Mapping[str, Sequence[tuple[Vector, float]]],
                 obstacles: Sequence[tuple[str, Shape, Any]] = (), d_safe: float,
                 class_k: Sequence[ClassK],
                 self_collision: bool | Sequence[tuple[str, str]] = False,
                 exclude: Sequence[tuple[str, str]] = (), max_distance: float | None = None,
                 name: str = "spheres"):
        self._mb = mb
        self._kernels = _kernels()
        self.model = model = mb.model
        plant = mb.plant
        self._plant, self._world = plant, plant.world_frame()
        d_safe = float(d_safe)
        if not (np.isfinite(d_safe) and d_safe >= 0.0):
            raise ValueError(f"d_safe={d_safe!r} must be finite and >= 0")
        if max_distance is not None and not (np.isfinite(max_distance)
                                             and max_distance > d_safe):
            raise ValueError(f"max_distance={max_distance!r} must be finite and exceed "
                             f"d_safe={d_safe!r}: a pair must enter the QP before its barrier "
                             "reaches zero")
        class_k = list(class_k)
        for alpha in class_k:
            if not (isinstance(alpha, ClassK) and alpha.name == "power"):
                raise ValueError(f"the sphere rows are computed for all pairs at once with "
                                 f"power-family class-K functions (ClassK.power, linear, "
                                 f"quadratic, sqrt); got {alpha!r}")
        self._d_safe, self._max_distance = d_safe, max_distance
        self._links, centres, radii, self.sphere_names = self._robot_spheres(spheres)
        self._radii = radii
        # per link: its frame and the 3 x k centres, and where its spheres sit in the stack
        self._frames = [(plant.GetBodyByName(link, *mb._scope()).body_frame(),
                         np.array(centres[at]).T, at) for link, at in self._link_slices()]
        columns = model._velocities  # the model's v in the plant's v (None: all of them)
        self._columns = (None if np.array_equal(columns, np.arange(
            plant.num_velocities())) else columns)
        kinds = self._obstacles(obstacles)
        self_pairs = self._self_pairs(self_collision, exclude)
        pairs: list[tuple[str, str]] = []  # (sphere, obstacle or sphere) names
        ia: list[int] = []
        ib: list[int] = []
        kind_blocks = []
        for kind, names, data in kinds:
            start = len(pairs)
            for obstacle in names:
                for i, sphere in enumerate(self.sphere_names):
                    pairs.append((sphere, obstacle))
                    ia.append(i)
                    ib.append(-1)
            kind_blocks.append((kind, slice(start, len(pairs)), data))
        self._self_start = len(pairs)
        for a, b in self_pairs:
            pairs.append((self.sphere_names[a], self.sphere_names[b]))
            ia.append(a)
            ib.append(b)
        self.pairs = pairs
        self._kind_blocks = kind_blocks
        # every block of pairs, self pairs last
        self._blocks = kind_blocks + ([("self", slice(self._self_start, len(pairs)), None)]
                                      if self_pairs else [])
        self._ia, self._ib = np.array(ia, dtype=np.int64), np.array(ib, dtype=np.int64)
        self._all_pairs = np.arange(len(pairs), dtype=np.int64)
        self._self_a, self._self_b = self._ia[self._self_start:], self._ib[self._self_start:]
        # per pair the radii to subtract from the centres' distance: r_a + r_b of two spheres
        self._r_pair = radii[self._ia] + np.where(self._ib >= 0, radii[np.maximum(self._ib, 0)],
                                                  0.0)
        for kind, block, data in kind_blocks:
            if kind == "sphere":
                self._r_pair[block] += np.repeat(data[1].ravel(), len(radii))
        # per block of two-sphere pairs (by its start): the other side's centres (3 x O; None:
        # the robot's own, self pairs), per pair the indices of its two centres, r_a + r_b
        self._sides = {block.start: (
            np.ascontiguousarray(data[0][:, :, 0]) if kind == "sphere" else None, self._ia[block],
            np.repeat(np.arange(data[0].shape[1]), len(radii)) if kind == "sphere"
            else self._ib[block], self._r_pair[block])
            for kind, block, data in self._blocks if kind in ("sphere", "self")}
        self._pair_R = self._pair_rotations()
        # (n, inv, phi) of `_geometry` before its blocks are written: the half-spaces' outward
        # normals, inv 0
        self._geometry_start = np.zeros((5, len(pairs)))
        for kind, block, data in kind_blocks:
            if kind == "half_space":
                self._geometry_start[:3, block] = data[2].reshape(3, -1)
        link_index = np.repeat(np.arange(len(self._frames)),
                               [len(range(len(self._links))[at]) for _, _, at in self._frames])
        # per pair: the links of its spheres (both sides where b is a robot sphere) as bits
        self._pair_links = (np.left_shift(1, link_index[self._ia])
                            | np.where(self._ib >= 0, np.left_shift(1, link_index[
                                np.maximum(self._ib, 0)]), 0))
        self._links_by_bits: dict[int, list[int]] = {}  # _links_of's answers
        # `_products`' W before v, vdot_0 and M^-1 B are written: its last row adds Jdot v to
        # cddot_0 alone
        self._W_start = np.zeros((model.num_velocities + 1, 2 + model.num_controls))
        self._W_start[-1, 1] = 1.0
        self._name = name
        switchable = max_distance is not None
        self.hocbfs = [SpherePairHOCBF(self, i, class_k=class_k, name=f"{name}[{a}|{b}]",
                                       switchable=switchable, value=self._value(i))
                       for i, (a, b) in enumerate(pairs)]
        if self_pairs:
            self._check_self_pairs()
        if self.hocbfs:
            self._check_relative_degree()

    # -- construction -------------------------------------------------------------------
    def _robot_spheres(self, spheres):
        """(links in order, centres, radii, names) of the robot's spheres, validated."""
        mb, plant = self._mb, self._plant
        links, centres, radii, names = [], [], [], []
        for link, entries in dict(spheres).items():
            if not plant.HasBodyNamed(link, *mb._scope()):
                raise ValueError(f"the plant {plant.get_name()!r} has no body named {link!r} "
                                 "(in the model's instance) for the sphere model")
            for i, (centre, radius) in enumerate(entries):
                centre = np.asarray(centre, dtype=float).reshape(-1)
                if centre.size != 3 or not np.isfinite(centre).all():
                    raise ValueError(f"the sphere {link}:{i} has centre {centre.tolist()}: it "
                                     "needs 3 finite coordinates")
                if not (np.isfinite(radius) and radius >= 0.0):
                    raise ValueError(f"the sphere {link}:{i} has radius {radius!r}: it must be "
                                     "finite and >= 0")
                links.append(link)
                centres.append(centre)
                radii.append(float(radius))
                names.append(f"{link}:{i}")
        return links, np.array(centres).reshape(-1, 3), np.array(radii), names

    def _link_slices(self):
        """[(link, slice of its spheres)]: each link's spheres are consecutive."""
        out, start = [], 0
        for link in dict.fromkeys(self._links):
            count = self._links.count(link)
            out.append((link, slice(start, start + count)))
            start += count
        return out

    def _obstacles(self, obstacles):
        """[(kind, obstacle names, arrays)] for kinds "sphere", "half_space", "clamped"."""
        spheres, half_spaces, clamped = [], [], []
        names = set()
        for entry in obstacles:
            obstacle, shape, pose = entry
            if obstacle in names:
                raise ValueError(f"two obstacles are named {obstacle!r}")
            names.add(obstacle)
            X = pose if isinstance(pose, RigidTransform) else RigidTransform(
                np.asarray(pose, dtype=float).reshape(3))
            p, R = X.translation(), X.rotation().matrix()
            if not (np.isfinite(p).all() and np.isfinite(R).all()):
                raise ValueError(f"the obstacle {obstacle!r} has a non-finite pose "
                                 f"{p.tolist()}")
            if isinstance(shape, Sphere):
                spheres.append((obstacle, p, shape.radius()))
            elif isinstance(shape, HalfSpace):
                half_spaces.append((obstacle, p, R[:, 2]))
            elif isinstance(shape, Box):
                half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
                clamped.append((obstacle, p, R, -half, half, np.zeros(3, dtype=bool), 0.0))
            elif isinstance(shape, Capsule):
                end = np.array([0.0, 0.0, 0.5 * shape.length()])
                clamped.append((obstacle, p, R, -end, end, np.array([True, True, False]),
                                shape.radius()))
            else:
                raise ValueError(
                    f"the obstacle {obstacle!r} is a {type(shape).__name__}: the sphere rows "
                    "take Sphere, Box, Capsule and HalfSpace (give other shapes to "
                    "collision_hocbfs, SceneGraph's distances)")
        S = len(self._links)
        kinds: list[tuple[str, list[str], Any]] = []  # (kind, names, its arrays)
        if spheres:  # centres 3 x O x 1, radii O x 1
            kinds.append(("sphere", [e[0] for e in spheres], (
                np.array([e[1] for e in spheres]).T[:, :, None].copy(),
                np.array([e[2] for e in spheres])[:, None])))
        if half_spaces:  # normals H x 3, offsets n . p + r (H x S), normals 3 x H x S
            normal = np.array([e[2] for e in half_spaces])
            offset = (normal * np.array([e[1] for e in half_spaces])).sum(axis=1)[:, None]
            kinds.append(("half_space", [e[0] for e in half_spaces], (
                normal, offset + self._radii, np.repeat(normal.T[:, :, None], S, axis=2))))
        if clamped:  # per obstacle: p (3 x 1), R, low, high, always (3 x 1), radius
            kinds.append(("clamped", [e[0] for e in clamped], [
                (p[:, None], R, low[:, None], high[:, None], always[:, None], radius)
                for _, p, R, low, high, always, radius in clamped]))
        return kinds

    def _self_pairs(self, self_collision, exclude):
        """[(sphere a, sphere b)] of the self-collision pairs."""
        if self_collision is False or self_collision is None:
            return []
        plant, scope = self._plant, self._mb._scope()
        known = set(self._links)
        for pair in list(exclude) + ([] if self_collision is True else list(self_collision)):
            for link in pair:
                if link not in known:
                    raise ValueError(f"the self-collision pair {tuple(pair)!r} names {link!r}, "
                                     f"which has no spheres; links with spheres: "
                                     f"{sorted(known)}")
        if self_collision is True:
            excluded = {frozenset(p) for p in exclude}
            links = list(dict.fromkeys(self._links))
            wanted = {frozenset((a, b)) for i, a in enumerate(links) for b in links[i + 1:]
                      if not self._adjacent(plant, scope, a, b)} - excluded
        else:
            wanted = {frozenset(p) for p in self_collision}
            for pair in wanted:
                if len(pair) != 2:
                    raise ValueError(f"a self-collision pair needs two links, got {pair!r}")
        return [(a, b) for a in range(len(self._links)) for b in range(a + 1, len(self._links))
                if frozenset((self._links[a], self._links[b])) in wanted]

    def _pair_rotations(self):
        """Per pair the rotation R_WO of its obstacle (P's axes), or None: all identity."""
        blocks = [(block, data) for kind, block, data in self._kind_blocks if kind == "clamped"]
        if not blocks:
            return None
        R = np.tile(np.eye(3), (len(self.pairs), 1, 1))
        S = len(self._links)
        for block, data in blocks:
            R[block] = np.repeat(np.array([entry[1] for entry in data]), S, axis=0)
        return R

    @staticmethod
    def _adjacent(plant, scope, a, b):
        """Whether a joint connects the links a and b."""
        ia = plant.GetBodyByName(a, *scope).index()
        ib = plant.GetBodyByName(b, *scope).index()
        return any({j.parent_body().index(), j.child_body().index()} == {ia, ib}
                   for j in (plant.get_joint(i) for i in plant.GetJointIndices()))

    def _check_self_pairs(self):
        """Raises ValueError if spheres of adjacent links paired overlap at the default state.

        Spheres of two links that a joint connects overlap at the joint in
        every posture where they overlap in one near it: such a barrier starts
        violated and cannot be kept.
        """
        plant, scope = self._plant, self._mb._scope()
        state = self.model.state_at(self._default_state())
        phi = self._geometry(state)[0]
        for i in range(self._self_start, len(self.pairs)):
            a, b = self._links[self._ia[i]], self._links[self._ib[i]]
            if phi[i] < self._d_safe and self._adjacent(plant, scope, a, b):
                raise ValueError(
                    f"the self-collision spheres {self.pairs[i][0]} and {self.pairs[i][1]} of "
                    f"the adjacent links {a!r} and {b!r} are {phi[i]:.4g} m apart at the "
                    f"model's default state (d_safe={self._d_safe!r}): they overlap at the "
                    "joint, a barrier that starts violated; leave that pair of links out")

    def _default_state(self):
        """The model's default x: the plant's default positions, zero velocity."""
        mb = self._mb
        q = self._plant.GetDefaultPositions()[mb._q_index]
        return np.concatenate([q, np.zeros(self.model.num_velocities)])

    def _check_relative_degree(self, samples=8, seed=0):
        """Raises ValueError if a link's spheres never move with u at seeded states (eq. 13).

        A sphere on a joint's axis (the base spheres of an arm) keeps its place
        under every u: its rows are constant, `0 . u + c >= 0` holds while it
        is clear of the obstacle (b > 0); a link that no control moves at all
        is a mistake (welded to the world, or of another model instance).
        """
        model, plant = self.model, self._plant
        low = np.clip(plant.GetPositionLowerLimits()[model._positions], -np.pi, np.pi)
        high = np.clip(plant.GetPositionUpperLimits()[model._positions], -np.pi, np.pi)
        rng = np.random.default_rng(seed)
        moved = np.zeros(len(self._links), dtype=bool)
        for _ in range(samples):
            x = np.concatenate([rng.uniform(low, high),
                                rng.uniform(-1.0, 1.0, model.num_velocities)])
            JMB = self._spheres_at(model.state_at(x))[5]
            moved |= np.abs(JMB).max(axis=(1, 2)) > 1e-12
        for link, at in self._link_slices():
            if not moved[at].any():
                raise ValueError(
                    f"the relative degree of the sphere rows of {link!r} is not 2: J M^-1 B = 0 "
                    f"at {samples} sampled states, so no control moves the link (welded to "
                    "the world, or of another model instance)")

    # -- per state ----------------------------------------------------------------------
    # The loops over pairs are compiled (pair_kernels): numpy's cost on these short arrays
    # is per call. What stays numpy is laid out by coordinate (3 x S): a sum over a
    # trailing axis of 3 costs more than three products of long arrays, np.einsum's more
    # than the arithmetic; gathers are `take` (a fancy index costs several times more).
    def _spheres_at(self, state):
        """(C, cdot, cddot_0, J, Jdot v, J M^-1 B) of every robot sphere: views of `_products`.

        C, cdot, cddot_0 = J vdot_0 + Jdot v and Jdot v are 3 x S; J is 3 x S x nv;
        J M^-1 B is S x 3 x q (the layout of a batched product n^T J M^-1 B).
        """
        K, J, Jdv = self._products(state)
        return (self._centres(state), K[:, :, 0].T, K[:, :, 1].T, J.transpose(1, 0, 2), Jdv.T,
                K[:, :, 2:])

    def _products(self, state, links=None):
        """(K, J, Jdot v) of the robot spheres, cached per state.

        K (S x 3 x (2 + q)) holds per sphere and axis (cdot, cddot_0, J M^-1 B);
        J is S x 3 x nv, Jdot v S x 3. links: the links (indices) whose spheres
        are needed (default all): the Jacobians of the others are not computed
        (zero here) until asked for.
        """
        key = ("spheres", id(self))
        entry = state.cache.get(key)
        if entry is None:  # per sphere and axis its row of J beside its Jdot v
            S, nv = len(self._links), self.model.num_velocities
            entry = state.cache[key] = [np.zeros((S, 3, nv + 1)), [False] * len(self._frames),
                                        None]
        JJ, done, out = entry
        todo = [i for i in (range(len(self._frames)) if links is None else links)
                if not done[i]]
        if todo or out is None:
            plant, world, context = self._plant, self._world, state.context()
            columns, nv = self._columns, JJ.shape[2] - 1
            for i in todo:
                frame, P, at = self._frames[i]
                Jp = plant.CalcJacobianTranslationalVelocity(
                    context, JacobianWrtVariable.kV, frame, P, world, world)
                JJ[at, :, :nv] = (Jp if columns is None else Jp[:, columns]).reshape(-1, 3, nv)
                JJ[at, :, nv] = plant.CalcBiasTranslationalAcceleration(
                    context, JacobianWrtVariable.kV, frame, P, world, world).T
                done[i] = True
            S = JJ.shape[0]
            # one product: every sphere's (J v, J vdot_0 + Jdot v, J M^-1 B)
            W = self._W_start.copy()
            W[:nv, 0], W[:nv, 1], W[:nv, 2:] = state.v, state.vdot_drift, state.Minv_B
            K = JJ.reshape(3 * S, nv + 1) @ W
            out = entry[2] = (K.reshape(S, 3, -1), JJ[:, :, :nv], JJ[:, :, nv])
        return out

    def _centres(self, state):
        """The 3 x S world centres of the robot spheres, cached per state."""
        key = ("sphere centres", id(self))
        C = state.cache.get(key)
        if C is None:  # the links' spheres are consecutive, in link order: one concatenation
            plant, context, world = self._plant, state.context(), self._world
            C = state.cache[key] = np.concatenate(
                [plant.CalcPointsPositions(context, frame, P, world) for frame, P, _ in
                 self._frames], axis=1)
        return C

    def _geometry(self, state):
        """(phi, n, inv, mask) of every pair, cached per state (positions only).

        phi the signed distance (N), n the unit normal from b to a (3 x N); for
        the rate term kappa = (|P w|^2 - phidot^2) inv of phiddot: inv = 1 /
        the distance to the closest point (0 where kappa is 0: a half-space,
        inside a box) and mask (3 x N) the axes of P in the obstacle's frame
        (`_pair_R`; None without boxes and capsules: all axes).
        """
        cache = state.cache
        key = ("sphere geometry", id(self))
        out = cache.get(key)
        if out is not None:
            return out
        C = self._centres(state)
        N = len(self.pairs)
        start = self._geometry_start.copy()
        n, inv, phi = start[:3], start[3], start[4]
        mask = None  # all axes, but for the boxes and capsules (one block)
        for kind, block, data in self._blocks:
            if kind == "half_space":  # n . c - (n . p + r)
                np.subtract(data[0] @ C, data[1], out=phi[block].reshape(data[1].shape))
            elif kind == "clamped":  # boxes and capsules
                phi_b, n_b, inv_b, mask_b = self._clamped(C, data)
                phi[block], n[:, block], inv[block] = (phi_b.ravel(), n_b.reshape(3, -1),
                                                       inv_b.ravel())
                mask = np.ones((3, N), dtype=bool)
                mask[:, block] = mask_b.reshape(3, -1)
            else:  # two spheres: phi = |c_a - c_b| - r_a - r_b, n = (c_a - c_b) / |c_a - c_b|
                B, ia, ib, r = self._sides[block.start]
                self._kernels.sphere_pair_geometry(C, C if B is None else B, ia, ib, r,
                                                   phi[block], n[:, block], inv[block])
        out = cache[key] = (phi, n, inv, mask)
        return out

    def _distances(self, state):
        """phi of every pair (N), cached per state (`_geometry`)."""
        return self._geometry(state)[0]

    def _clamped(self, C, data):
        """Against boxes and capsules, B x S: the distance to the clamped centre (module doc)."""
        outs = [self._clamped_one(C, entry) for entry in data]
        return (np.array([o[0] for o in outs]), np.stack([o[1] for o in outs], axis=1),
                np.array([o[2] for o in outs]), np.stack([o[3] for o in outs], axis=1))

    def _clamped_one(self, C, entry):
        p, R, low, high, always, radius = entry
        c = R.T @ (C - p)  # 3 x S in the obstacle's frame
        diff = c - np.clip(c, low, high)
        clamped = (c < low) | (c > high) | always
        outside = clamped.any(axis=0)
        dist = np.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
        depth = np.where(always, np.inf, high - np.abs(c))  # inside: to each face
        face = np.argmin(depth, axis=0)
        columns = np.arange(c.shape[1])
        n_in = np.zeros_like(c)
        n_in[face, columns] = np.where(c[face, columns] >= 0.0, 1.0, -1.0)
        safe = np.where(outside, dist, 1.0)
        n_local = np.where(outside, diff / safe, n_in)
        phi = np.where(outside, dist, -depth[face, columns]) - radius - self._radii
        return phi, R @ n_local, np.where(outside, 1.0 / safe, 0.0), clamped

    def _rates(self, state):
        """(phidot, kappa) of every pair, cached per state: for one pair's PlantHOCBF row
        (`pair_kinematics`), array expressions apart from the rows' compiled loop."""
        key = ("sphere rates", id(self))
        if key in state.cache:
            return state.cache[key]
        _, n, inv, mask = self._geometry(state)
        cdot = self._spheres_at(state)[1]
        w = cdot.take(self._ia, axis=1)
        if self._self_a.size:
            w[:, self._self_start:] -= cdot.take(self._self_b, axis=1)
        phidot = np.einsum("ip,ip->p", n, w)
        if self._pair_R is None:  # every pair's P is the identity, or kappa 0 (half-spaces)
            across = np.einsum("ip,ip->p", w, w)
        else:
            local = np.einsum("pji,jp->ip", self._pair_R, w) * mask  # P w, obstacle's frame
            across = np.einsum("ip,ip->p", local, local)
        state.cache[key] = phidot, (across - phidot * phidot) * inv
        return state.cache[key]

    def _links_of(self, pick):
        """The links (indices) of the spheres of the pairs `pick` (kept per set of links)."""
        bits = int(np.bitwise_or.reduce(self._pair_links.take(pick)))
        links = self._links_by_bits.get(bits)
        if links is None:
            links = self._links_by_bits[bits] = [i for i in range(len(self._frames))
                                                 if bits >> i & 1]
        return links

    def rows_at(self, state: PlantState, k: np.ndarray, where: np.ndarray | None = None,
                index: Sequence[int] | np.ndarray | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(psi, a, c) of the pairs' rows `a . u + c >= 0` (eq. 18) at a PlantState.

        Args:
            state: a PlantState.
            k: class-K parameters (p1, q1, p2, q2), one row per pair asked for.
            where: None, or a mask over those pairs: only these rows are
                computed (the others are left at a = 0, c = 0, psi = 0).
            index: the pairs asked for (default all, in row order).

        Returns:
            psi (n x 2: psi_0 = b, psi_1), a (n x q), c (n), n the pairs asked for.
        """
        pick = self._all_pairs if index is None else np.asarray(index, dtype=np.int64)
        if where is None:
            return self.rows_of(state, pick, k)
        psi = np.zeros((len(k), 2))
        a = np.zeros((len(k), self.model.num_controls))
        c = np.zeros(len(k))
        psi[where], a[where], c[where] = self.rows_of(state, pick[where], k[where])
        return psi, a, c

    def rows_of(self, state: PlantState, pick: Sequence[int] | np.ndarray,
                k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(psi, a, c) of the pairs `pick` alone (indices: the pairs in range, say), each
        row as `rows_at` gives it; only their links' Jacobians are computed.

        Per sphere and axis its cdot, cddot_0 and J M^-1 B are one row of K
        (`_products`), so a pair's phidot, n . cddot_0 and the row's a are one
        product of its normal with its two spheres' rows (`pair_rates`).
        """
        pick = np.asarray(pick, dtype=np.int64)
        K = self._products(state, self._links_of(pick) if pick.size else [])[0]
        phi, n, inv, mask = self._geometry(state)  # every pair's: fewer calls than a few pairs'
        out = np.empty((pick.size, K.shape[2]))  # (phidot, phiddot_0, a) per pair
        self._kernels.pair_rates(K, pick, self._ia, self._ib, n, inv,
                                 _NO_ROTATIONS if self._pair_R is None else self._pair_R,
                                 _NO_MASK if mask is None else mask, out)
        psi, c = self._chain(phi.take(pick), out[:, 0], out[:, 1], k)
        return psi, out[:, 2:], c

    def _chain(self, phi, phidot, phiddot0, k):
        """(psi, c) of the rows from phi, its rate and phiddot at u = 0 (eq. 10, 18)."""
        psi = np.empty((phi.size, 2))
        b = np.subtract(phi, self._d_safe, out=psi[:, 0])
        if (k[:, 1::2] == 1.0).all():  # linear: p s
            p1 = k[:, 0]
            psi1 = psi[:, 1]
            np.multiply(p1, b, out=psi1)
            psi1 += phidot  # eq. (10)
            return psi, phiddot0 + p1 * phidot + k[:, 2] * psi1  # eq. (18)
        alpha1, dalpha1 = power_jet_arrays(b, k[:, 0], k[:, 1])
        psi[:, 1] = psi1 = phidot + alpha1  # eq. (10)
        c = phiddot0 + dalpha1 * phidot + power_arrays(psi1, k[:, 2], k[:, 3])  # eq. (18)
        return psi, c

    def enabled_at(self, state: PlantState) -> np.ndarray:
        """Per pair, whether its row is in the QP (phi <= max_distance; all without one)."""
        if self._max_distance is None:
            return np.ones(len(self.pairs), dtype=bool)
        return self._distances(state) <= self._max_distance

    def pair_kinematics(self, state: PlantState,
                        i: int) -> tuple[float, np.ndarray, float] | None:
        """(b, J_b, Jdot_b v) of pair i (None when switched off): one pair's PlantHOCBF row."""
        if self._max_distance is not None and not self.enabled_at(state)[i]:
            return None
        _, _, _, J, Jdv, _ = self._spheres_at(state)
        phi, n, _, _ = self._geometry(state)
        kappa = self._rates(state)[1][i:i + 1]
        a, b = self._ia[i], self._ib[i]
        J_b = n[:, i] @ (J[:, a] - (J[:, b] if b >= 0 else 0.0))
        Jdot_v = float(n[:, i] @ (Jdv[:, a] - (Jdv[:, b] if b >= 0 else 0.0))) + float(kappa[0])
        return float(phi[i]) - self._d_safe, J_b, Jdot_v

    def _value(self, i):
        def value(state):
            if self._max_distance is not None and not self.enabled_at(state)[i]:
                return None
            return float(self._distances(state)[i]) - self._d_safe
        return value

    def distances(self, state: PlantState) -> np.ndarray:
        """phi of every pair at a PlantState (m), in row order."""
        with np.errstate(divide="ignore", invalid="ignore"):  # the normals of coincident centres
            return self._distances(state).copy()

    def least_distances(self, states: Vectors) -> np.ndarray:
        """The least phi over every pair at each model state (m), in range or not."""
        model = self.model
        with np.errstate(divide="ignore", invalid="ignore"):  # as `distances`
            return np.array([self._distances(model.state_at(x)).min(initial=np.inf)
                             for x in np.asarray(states, dtype=float)])
