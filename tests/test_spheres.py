"""Batched sphere-pair HOCBFs (hocbf_drake.multibody.spheres): the rows against today's
per-pair SceneGraph rows and against finite differences of the plant's own motion (sphere
pairs and self pairs, a half-space, box faces, edges and corners, capsules), distance culling,
the exact step with hundreds of rows against Clarabel, and bad input."""

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, HalfSpace, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from hocbf_drake import ClassK
from hocbf_drake.multibody import MultibodyModel
from hocbf_drake.multibody.arms import PANDA_HOME, PANDA_LINK_SPHERES, add_panda
from hocbf_drake.qp import MANY_ROWS, HocbfClfQp, QpStatus
from hocbf_drake.systems.controller import HocbfClfController
from tests.exact_qp import kkt_certificate
from tests.plant_motion import constant_input_motion
from tests.test_collision import H, central_differences
from tests.updates import filter_update

P1, P2 = 2.0, 3.0
K = [ClassK.linear(P1), ClassK.linear(P2)]
FRICTION = CoulombFriction(0.5, 0.5)
Z_TABLE = 0.1
# Obstacles of every kind near the Panda's hand and forearm at PANDA_HOME (the hand's
# spheres are at x ~ 0.31, z 0.49 .. 0.63; the forearm's at z ~ 0.7).
SPHERES = [("ball_0", Sphere(0.05), (0.45, 0.1, 0.5)), ("ball_1", Sphere(0.08), (0.3, -0.3, 0.7)),
           ("ball_2", Sphere(0.03), (0.1, 0.2, 0.9))]


def panda(obstacles=(), *, scene_graph=False):
    """A continuous Panda plant (with a SceneGraph holding its link spheres and the
    obstacles when scene_graph); (MultibodyModel, plant)."""
    if not scene_graph:
        plant = MultibodyPlant(time_step=0.0)
        add_panda(plant)
        plant.Finalize()
        return MultibodyModel(plant=plant), plant
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    add_panda(plant, link_spheres=True)
    for name, shape, pose in obstacles:
        plant.RegisterCollisionGeometry(plant.world_body(), pose if isinstance(
            pose, RigidTransform) else RigidTransform(list(pose)), shape, name, FRICTION)
    plant.Finalize()
    return MultibodyModel(plant=plant, diagram=builder.Build()), plant


def state_near_home(seed, spread=0.15, speed=0.6):
    rng = np.random.default_rng(seed)
    return np.concatenate([np.array(PANDA_HOME) + rng.uniform(-spread, spread, 7),
                           rng.uniform(-speed, speed, 7)])


# --- 1. the batched rows equal today's per-pair SceneGraph rows ---------------------------


def test_batched_rows_equal_the_per_pair_scene_graph_rows_and_self_pairs():
    world = [*SPHERES, ("table", HalfSpace(), (0.0, 0.0, Z_TABLE))]
    mb, _ = panda(world, scene_graph=True)
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=world,
                                         d_safe=0.01, class_k=K, self_collision=True)
    # today's route: one SceneGraph slot per pair (every pair in range), sphere rows exact
    count = len(spheres.pairs)
    collision = mb.collision_hocbfs(slots=count, max_distance=10.0, d_safe=0.01, class_k=K)
    inspector = collision._inspector
    name_of = {}  # SceneGraph geometry name -> this module's sphere or obstacle name
    for link, entries in PANDA_LINK_SPHERES.items():
        for i in range(len(entries)):
            name_of[f"panda::{link}_sphere_{i}"] = f"{link}:{i}"
    name_of.update({name: name for name, _, _ in world})
    index = {frozenset(p): i for i, p in enumerate(spheres.pairs)}
    u = np.linspace(-3.0, 3.0, 7)
    for seed in range(3):
        x = state_near_home(seed)
        state = mb.model.state_at(x)
        psi, a, c = spheres.rows_at(state, np.tile([P1, 1.0, P2, 1.0], (count, 1)))
        assigned, in_range = collision._assigned(state)
        # SceneGraph finds the same pairs: it filters adjacent links, as self_collision=True
        assert in_range == count == len(assigned)
        seen = set()
        for slot, pair in zip(collision.hocbfs, assigned, strict=True):
            names = frozenset(name_of[inspector.GetName(g)] for g in (pair.id_A, pair.id_B))
            i = index[names]
            seen.add(i)
            row = slot.evaluate(x)
            np.testing.assert_allclose(psi[i], row.psi, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(a[i] @ u + c[i], row.a @ u + row.c, rtol=1e-12,
                                       atol=1e-10)
            # SceneGraph's normal points from B to A; a pair's A may be either sphere
            np.testing.assert_allclose(a[i], row.a, rtol=0.0, atol=1e-10)
        assert len(seen) == count
    assert sum(b is not None and a.startswith("panda") and b.startswith("panda")
               for a, b in spheres.pairs) > 100  # self pairs among them


# --- 2. the rows against finite differences of the plant's own motion -------------------


@pytest.fixture(scope="module")
def motion():
    """0.3 s of the Panda under a constant torque (gravity compensation plus a push) from
    near PANDA_HOME; (plant, t, x, u)."""
    plant = MultibodyPlant(time_step=0.0)
    add_panda(plant)
    plant.Finalize()
    x0 = np.concatenate([PANDA_HOME, [0.5, -0.4, 0.3, 0.6, -0.5, 0.4, 0.3]])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x0[:7])
    u = -plant.CalcGravityGeneralizedForces(context) + np.array([6.0, -6.0, 4.0, 5.0, -0.1,
                                                                  0.1, 0.02])
    t, x = constant_input_motion(plant, x0, u, 0.3, period=H, step=H, accuracy=1e-11)
    assert np.all(x[:, :7] > plant.GetPositionLowerLimits())
    assert np.all(x[:, :7] < plant.GetPositionUpperLimits())
    return plant, t, x, u


def centres_along(plant, x):
    """The robot sphere centres (K x S x 3) along the motion, from the plant (Drake's
    kinematics, not the module under test)."""
    context = plant.CreateDefaultContext()
    out = []
    for xk in x:
        plant.SetPositions(context, xk[:7])
        out.append([plant.CalcPointsPositions(context, plant.GetFrameByName(link),
                                              np.array(centre), plant.world_frame()).ravel()
                    for link, entries in PANDA_LINK_SPHERES.items() for centre, _ in entries])
    return np.array(out)


RADII = np.array([r for entries in PANDA_LINK_SPHERES.values() for _, r in entries])
TILT = RollPitchYaw(0.3, -0.2, 0.5)


def box_distance(C, centre, half, rotation):
    """The distance from points C (K x 3) to a rotated box, by clamping: outside only."""
    local = (C - centre) @ rotation
    return np.linalg.norm(local - np.clip(local, -half, half), axis=1)


def capsule_distance(C, centre, half_length, rotation):
    local = (C - centre) @ rotation
    axis = np.zeros_like(local)
    axis[:, 2] = np.clip(local[:, 2], -half_length, half_length)
    return np.linalg.norm(local - axis, axis=1)


# (obstacle, the sphere index it is paired with, distance of that sphere's centres, region
# premise on the centres in the obstacle's frame) — regions: where the formula is smooth.
R_TILT = TILT.ToRotationMatrix().matrix()
BOX_CENTRE, BOX_HALF = np.array([0.55, 0.0, 0.55]), np.array([0.08, 0.1, 0.12])
SLAB_CENTRE, SLAB_HALF = np.array([0.3, 0.0, 0.25]), np.array([0.5, 0.5, 0.05])
FD_CASES = {
    "sphere": (("ball", Sphere(0.05), (0.5, 0.1, 0.5)), 18,
               lambda C: np.linalg.norm(C - [0.5, 0.1, 0.5], axis=1) - 0.05, None),
    "half_space": (("table", HalfSpace(), RigidTransform(TILT, [0.0, 0.0, 0.05])), 20,
                   lambda C: (C - [0.0, 0.0, 0.05]) @ R_TILT[:, 2], None),
    "box_edge_corner": (("box", Box(*(2 * BOX_HALF)), RigidTransform(TILT, BOX_CENTRE)), 20,
                        lambda C: box_distance(C, BOX_CENTRE, BOX_HALF, R_TILT),
                        lambda C: np.abs((C - BOX_CENTRE) @ R_TILT) > BOX_HALF, 2, 3),
    "box_face": (("slab", Box(1.0, 1.0, 0.1), RigidTransform(TILT, SLAB_CENTRE)), 20,
                 lambda C: box_distance(C, SLAB_CENTRE, SLAB_HALF, R_TILT),
                 lambda C: np.abs((C - SLAB_CENTRE) @ R_TILT) > SLAB_HALF, 1),
    "capsule": (("capsule", Capsule(0.04, 0.3), RigidTransform(TILT, [0.2, 0.35, 0.5])), 16,
                lambda C: capsule_distance(C, np.array([0.2, 0.35, 0.5]), 0.15, R_TILT) - 0.04,
                None),
}


def fd_check(b, bdot, bddot, what, smooth=None):
    """bdot, bddot of the rows against sixth-order differences of b (where `smooth`, a
    mask over the stencils' centres b[3:-3], says the stencil is in one region)."""
    fd_bdot, fd_bddot = central_differences(b)
    keep = np.ones(fd_bdot.size, dtype=bool) if smooth is None else smooth
    np.testing.assert_allclose(bdot[3:-3][keep], fd_bdot[keep], rtol=0.0, atol=1e-8,
                               err_msg=what)
    np.testing.assert_allclose(bddot[3:-3][keep], fd_bddot[keep], rtol=0.0, atol=1e-8,
                               err_msg=what)
    assert np.ptp(b) > 0.02, what  # it moves
    return np.abs(bddot[3:-3][keep] - fd_bddot[keep]).max()


def chain_arrays(psi, a, c, u):
    """(b, bdot, bddot) of rows under linear class-K (P1, P2) and the control u."""
    b, psi1 = psi[..., 0], psi[..., 1]
    bdot = psi1 - P1 * b
    return b, bdot, a @ u + c - P1 * bdot - P2 * psi1


@pytest.mark.parametrize("case", list(FD_CASES))
def test_batched_rows_against_finite_differences_of_the_motion(motion, case):
    plant, _, x, u = motion
    obstacle, sphere, distance, region, *region_axes = FD_CASES[case]
    mb = MultibodyModel(plant=plant)
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=[obstacle],
                                         d_safe=0.0, class_k=K)
    k = np.tile([P1, 1.0, P2, 1.0], (len(spheres.pairs), 1))
    rows = [spheres.rows_at(mb.model.state_at(xk), k) for xk in x]
    psi, a, c = (np.array([r[j][sphere] for r in rows]) for j in range(3))
    C = centres_along(plant, x)[:, sphere]
    # phi from the plant's own sphere centres: the distance the rows are of
    np.testing.assert_allclose(psi[:, 0], distance(C) - RADII[sphere], rtol=0.0, atol=1e-12)
    smooth = None
    if region is not None:  # the box: its faces, edges and corners (the axes clamped)
        axes = region(C)
        code = axes @ [1, 2, 4]
        # phi is C^1 across the regions' borders, not C^2: stencils within one region only
        smooth = np.array([np.ptp(code[k - 3:k + 4]) == 0 for k in range(3, len(code) - 3)])
        clamped = axes.sum(axis=1)[3:-3][smooth]
        counts = [int(np.sum(clamped == m)) for m in (1, 2, 3)]  # face, edge, corner
        assert all(counts[m - 1] >= 30 for m in region_axes), counts
    error = fd_check(*chain_arrays(psi, a, c, u), case, smooth)
    print(f"{case}: max |bddot_row - bddot_fd| = {error:.1e}")


def test_self_pair_rows_against_finite_differences_of_the_motion(motion):
    plant, _, x, u = motion
    mb = MultibodyModel(plant=plant)
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, d_safe=0.0, class_k=K,
                                         self_collision=True)
    i = spheres.pairs.index(("panda_link2:1", "panda_link7:5"))  # upper arm and fingertip
    k = np.tile([P1, 1.0, P2, 1.0], (len(spheres.pairs), 1))
    rows = [spheres.rows_at(mb.model.state_at(xk), k) for xk in x]
    psi, a, c = (np.array([r[j][i] for r in rows]) for j in range(3))
    C = centres_along(plant, x)
    names = [f"{link}:{j}" for link, e in PANDA_LINK_SPHERES.items() for j in range(len(e))]
    sa, sb = names.index("panda_link2:1"), names.index("panda_link7:5")
    distance = np.linalg.norm(C[:, sa] - C[:, sb], axis=1) - RADII[sa] - RADII[sb]
    np.testing.assert_allclose(psi[:, 0], distance, rtol=0.0, atol=1e-12)
    fd_check(*chain_arrays(psi, a, c, u), "self pair")


# --- 3. culling, the controller's diagnostics, and the exact step with many rows -----------


def test_culling_keeps_only_the_pairs_in_range_and_solves_their_qp():
    mb, _ = panda()
    world = [*SPHERES, ("table", HalfSpace(), (0.0, 0.0, Z_TABLE))]
    full = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=world, d_safe=0.0,
                                      class_k=K)
    culled = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=world,
                                        d_safe=0.0, class_k=K, max_distance=0.25)
    x = np.concatenate([PANDA_HOME, np.linspace(-0.5, 0.5, 7)])
    state = mb.model.state_at(x)
    phi = full.distances(state)
    near = phi <= 0.25
    assert 0 < near.sum() < len(phi) // 2  # some pairs in range, most not
    u_nom = np.array([30.0, -40.0, 20.0, -30.0, 5.0, -5.0, 4.0])
    controller = HocbfClfController(model=mb.model, hocbfs=culled.hocbfs, dt=1e-3,
                                    use_nominal_control=True, check_initial_state=False)
    u, d = filter_update(controller, x, u_nom)
    assert d.status == QpStatus.SOLVED and d.solver == "active_set"
    names = [h.name for h in culled.hocbfs]
    margins = np.array([d.margin[n] for n in names])
    assert np.array_equal(np.isfinite(margins), near)  # a row in the QP exactly when near
    psi = np.array([d.psi[n][0] for n in names])
    np.testing.assert_allclose(psi[near], phi[near], rtol=0.0, atol=1e-12)
    assert np.isnan(psi[~near]).all()
    # the reference: the QP of the full filter's rows (all pairs computed) that are near,
    # solved by Clarabel (polished)
    _, a, c = full.rows_at(state, np.tile([P1, 1.0, P2, 1.0], (len(phi), 1)))
    reference = HocbfClfQp(num_controls=7, num_barriers=int(near.sum()), slack_weights=[],
                           u_min=mb.model.u_min, u_max=mb.model.u_max, active_set=False)
    expected = reference.solve(a[near], c[near], np.zeros((0, 7)), [], u_nom)
    assert expected.solver == "clarabel" and expected.polished
    np.testing.assert_allclose(u, expected.u, rtol=0.0, atol=1e-9)
    assert np.sum([d.active[n] for n in names]) >= 2 and np.abs(u - u_nom).max() > 1.0


# Every kind of obstacle near the arm, for the culling and the rows of a few pairs.
CULL_WORLD = [*SPHERES, ("table", HalfSpace(), (0.0, 0.0, Z_TABLE)),
              ("box", Box(*(2 * BOX_HALF)), RigidTransform(TILT, BOX_CENTRE)),
              ("capsule", Capsule(0.04, 0.3), RigidTransform(TILT, [0.2, 0.35, 0.5]))]


def brute_force_distances(plant, x, pairs):
    """phi of each pair (sphere name, obstacle or sphere name), one at a time: the sphere
    centres from Drake's kinematics, each shape's own formula (boxes from outside)."""
    names = [f"{link}:{j}" for link, e in PANDA_LINK_SPHERES.items() for j in range(len(e))]
    C = centres_along(plant, [x])[0]
    shapes = {name: (shape, pose) for name, shape, pose in CULL_WORLD}
    out = []
    for a, b in pairs:
        c, r = C[names.index(a)], RADII[names.index(a)]
        if b in names:
            out.append(np.linalg.norm(c - C[names.index(b)]) - r - RADII[names.index(b)])
            continue
        shape, pose = shapes[b]
        if isinstance(shape, Sphere):
            out.append(np.linalg.norm(c - np.array(pose)) - shape.radius() - r)
        elif isinstance(shape, HalfSpace):
            out.append(c[2] - Z_TABLE - r)
        elif isinstance(shape, Box):
            out.append(box_distance(c[None], BOX_CENTRE, BOX_HALF, R_TILT)[0] - r)
        else:
            out.append(capsule_distance(c[None], np.array([0.2, 0.35, 0.5]), 0.15, R_TILT)[0]
                       - 0.04 - r)
    return np.array(out)


def test_the_culled_pairs_are_exactly_those_at_max_distance_or_beyond_by_brute_force():
    mb, plant = panda()
    culled = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=CULL_WORLD,
                                        d_safe=0.0, class_k=K, max_distance=0.2,
                                        self_collision=True)
    controller = HocbfClfController(model=mb.model, hocbfs=culled.hocbfs, dt=1e-3,
                                    use_nominal_control=True, check_initial_state=False)
    names = [h.name for h in culled.hocbfs]
    kinds = np.array([b in {n for n, _, _ in CULL_WORLD} for _, b in culled.pairs])
    for seed in range(4):
        x = state_near_home(seed, spread=0.4)
        phi = brute_force_distances(plant, x, culled.pairs)
        assert np.abs(phi - 0.2).min() > 1e-9  # "< 0.2" and "<= 0.2" are the same set here
        near = phi < 0.2
        assert near[kinds].sum() > 0 and near[~kinds].sum() > 0  # obstacles and self pairs
        state = mb.model.state_at(x)
        assert np.array_equal(culled.enabled_at(state), near)
        outside = ~np.array([b == "box" for _, b in culled.pairs]) | (phi > -RADII.min())
        np.testing.assert_allclose(culled.distances(state)[outside], phi[outside], rtol=0.0,
                                   atol=1e-12)
        _, d = filter_update(controller, x, np.zeros(7))
        margins = np.array([d.margin[n] for n in names])
        assert np.array_equal(np.isfinite(margins), near)  # in the QP exactly when near


def test_rows_of_a_few_pairs_equal_the_rows_of_all_pairs():
    mb, _ = panda()
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=CULL_WORLD,
                                         d_safe=0.01, class_k=K, self_collision=True)
    N = len(spheres.pairs)
    k = np.tile([P1, 1.0, P2, 1.0], (N, 1))
    rng = np.random.default_rng(3)
    for seed in range(3):
        state = mb.model.state_at(state_near_home(seed, spread=0.4))
        psi, a, c = spheres.rows_at(state, k)
        # a fresh state for the few pairs: their own path (only their links' Jacobians)
        few = mb.model.state_at(state.x)
        pick = rng.choice(N, size=40, replace=False)  # every kind, in no order
        psi_p, a_p, c_p = spheres.rows_of(few, pick, k[pick])
        np.testing.assert_allclose(psi_p, psi[pick], rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(a_p, a[pick], rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(c_p, c[pick], rtol=1e-12, atol=1e-9)
        assert len({b for _, b in np.array(spheres.pairs)[pick]}) > 10


def many_row_qp(seed, rows=546):
    """A feasible QP of `rows` unit rows in 7 controls: u_f (inside the torque box) keeps
    every row by a margin, the nominal u_f + a push breaks a few; (G, h, u_nom)."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(rows, 7))
    G /= np.linalg.norm(G, axis=1)[:, None]
    u_f = rng.uniform(-5.0, 5.0, 7)
    h = G @ u_f - rng.uniform(0.5, 40.0, rows)
    push = rng.normal(size=7)
    return G, h, u_f + 25.0 * push / np.linalg.norm(push)


@pytest.mark.parametrize("seed", range(4))
def test_the_exact_step_with_546_rows_is_kkt_certified_and_equals_clarabel(seed):
    G, h, u_nom = many_row_qp(seed)
    bound = np.array([87.0] * 4 + [12.0] * 3)
    exact = HocbfClfQp(num_controls=7, num_barriers=546, slack_weights=[], u_min=-bound,
                       u_max=bound, fallback=None)
    clarabel = HocbfClfQp(num_controls=7, num_barriers=546, slack_weights=[], u_min=-bound,
                          u_max=bound, fallback=None, active_set=False)
    assert MANY_ROWS < 546 and exact._many  # the array step, not generated code
    ours = exact.solve_arrays(G, h, u_nom)
    theirs = clarabel.solve_arrays(G, h, u_nom)
    assert ours.status == theirs.status == QpStatus.SOLVED
    assert ours.solver == "active_set" and theirs.solver == "clarabel" and theirs.polished
    Q, b, Gq, hq = exact.problem()
    primal, stationarity = kkt_certificate(Q, b, Gq, hq, np.array(ours.z))
    assert primal <= 1e-9 and stationarity <= 1e-9
    assert 2 <= np.sum(np.asarray(ours.residual) <= 1e-9) <= 10  # few rows active
    np.testing.assert_allclose(ours.u, theirs.u, rtol=0.0, atol=1e-9)
    # a wrong warm start (rows that are not active, and a bound) still ends exact
    exact._warm = [10, 20, 30, 546 + 2]
    again = exact.solve_arrays(G, h, u_nom)
    assert again.solver == "active_set"
    np.testing.assert_allclose(again.u, ours.u, rtol=0.0, atol=1e-12)
    # every row is checked: moving the row with the most slack just across the answer
    # makes it bind
    i = int(np.argmax(np.asarray(ours.residual[:546])))
    h2 = h.copy()
    h2[i] = G[i] @ ours.u + 0.05
    moved = exact.solve_arrays(G, h2, u_nom)
    assert moved.status == QpStatus.SOLVED and moved.solver == "active_set"
    assert abs(G[i] @ moved.u - h2[i]) <= 1e-9  # it binds now
    np.testing.assert_allclose(moved.u, clarabel.solve_arrays(G, h2, u_nom).u, rtol=0.0,
                               atol=1e-9)


def test_the_solver_path_takes_the_rows_as_a_sparse_matrix():
    G, h, u_nom = many_row_qp(7)
    h[3] = -np.inf  # a row switched off
    qp = HocbfClfQp(num_controls=7, num_barriers=546, slack_weights=[], u_min=np.full(7, -8.0),
                    u_max=np.full(7, 8.0), fallback=None, active_set=False)
    assert qp.solve_arrays(G, h, u_nom).status == QpStatus.SOLVED
    (binding,) = qp.prog.linear_constraints()
    A = binding.evaluator().get_sparse_A()
    kept = np.isfinite(binding.evaluator().lower_bound())
    # rows the presolve drops (they hold for every u in the bound) are empty, the rest whole
    assert 0 < kept.sum() < 546 and not kept[3]
    assert A.nnz == 7 * kept.sum()
    np.testing.assert_array_equal(A.toarray()[kept], G[kept])


# --- 4. bad input ---------------------------------------------------------------------


def _cubic():
    from pydrake.symbolic import Variable

    s = Variable("s")
    return s + s**3, s


BAD = {
    "no such body": (dict(spheres={"panda_link9": [((0, 0, 0), 0.05)]}), "panda_link9"),
    "negative radius": (dict(spheres={"panda_link3": [((0, 0, 0), -0.05)]}), "-0.05"),
    "NaN centre": (dict(spheres={"panda_link3": [((0, np.nan, 0), 0.05)]}), "nan"),
    "NaN obstacle": (dict(obstacles=[("ball", Sphere(0.1), (np.nan, 0.0, 0.5))]), "'ball'"),
    "unknown shape": (dict(obstacles=[("mesh", "not a shape", (0.5, 0.0, 0.5))]), "str"),
    "overlapping adjacent pair": (dict(self_collision=[("panda_link1", "panda_link2")]),
                                  "adjacent links .panda_link1. and .panda_link2."),
    "pair of a link without spheres": (dict(self_collision=[("panda_link3", "panda_hand")]),
                                       "panda_hand"),
    "max_distance below d_safe": (dict(max_distance=0.005), "max_distance=0.005"),
    "class-K not of the power family": (dict(class_k=[ClassK.from_expression(
        *_cubic()), ClassK.linear(1.0)]), "power-family"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_a_value_error_naming_it(case):
    mb, _ = panda()
    kwargs = dict(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES, d_safe=0.01, class_k=K)
    change, message = BAD[case]
    kwargs.update(change)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        mb.sphere_collision_hocbfs(**kwargs)


def test_adjacent_links_whose_spheres_are_apart_may_be_paired():
    mb, _ = panda()
    spheres = {"panda_link5": [((0.0, 0.0, -0.24), 0.06)],
               "panda_link6": [((0.085, 0.03, 0.0), 0.05)]}
    collision = mb.sphere_collision_hocbfs(spheres=spheres, d_safe=0.0, class_k=K,
                                           self_collision=[("panda_link5", "panda_link6")])
    assert collision.pairs == [("panda_link5:0", "panda_link6:0")]


def test_zero_obstacles_leave_the_filter_its_other_rows():
    mb, plant = panda()
    collision = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=(),
                                           d_safe=0.0, class_k=K)
    assert collision.hocbfs == [] and collision.pairs == []
    limits = mb.joint_limit_hocbfs("panda_joint4", class_k=K, margin=0.1)
    controller = HocbfClfController(model=mb.model, hocbfs=collision.hocbfs + limits, dt=1e-3,
                                    use_nominal_control=True)
    x = np.concatenate([PANDA_HOME, np.zeros(7)])
    x[3 + 7] = 2.0  # joint 4 runs to its upper limit -0.0698 + 0.1
    u, d = filter_update(controller, x, np.zeros(7))
    assert d.status == QpStatus.SOLVED and list(d.psi) == [h.name for h in limits]
    upper = limits[1]
    row = upper.evaluate(x)
    assert row.a @ u + row.c >= -1e-9  # the joint-limit row holds
    assert np.abs(u).max() > 0.1  # and it acts (the nominal is zero)
    del plant


@pytest.mark.parametrize("max_distance", [None, 0.3])
def test_joint_limits_batched_with_the_spheres_equal_their_own_rows(max_distance):
    mb, _ = panda()
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                         d_safe=0.0, class_k=K, max_distance=max_distance)
    power = [ClassK.power(1.5, 2.0), ClassK.power(2.5, 0.5)]
    limits = [h for i in (2, 4, 6) for h in mb.joint_limit_hocbfs(f"panda_joint{i}",
                                                                   class_k=power, margin=0.02)]
    speeds = [h for i in (1, 7) for h in mb.joint_velocity_hocbfs(
        f"panda_joint{i}", class_k=[ClassK.power(3.0, 1.5)], margin=0.1)]
    hocbfs = limits[:3] + spheres.hocbfs + limits[3:] + speeds
    source = mb.model.row_source(hocbfs, [])
    assert type(source).__name__ == "PlantArrayRows" and len(source._limits) == 2
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    x = state_near_home(5)
    rows = source(x, 0.0, np.zeros(0), k)
    psi_at = np.cumsum([0] + [h.relative_degree for h in hocbfs])
    for i, h in enumerate(hocbfs):  # each barrier's own row (PlantHOCBF.row_at)
        row = h.evaluate(x)
        np.testing.assert_allclose(rows.barrier_a[i], row.a, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(rows.barrier_c[i], row.c, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(rows.psi[psi_at[i]:psi_at[i + 1]], row.psi, rtol=0.0,
                                   atol=1e-12)
        norm = np.linalg.norm(row.a) or 1.0  # the unit rows: a / |a| u >= -c / |a|
        np.testing.assert_allclose(rows.G[i], row.a / norm, rtol=0.0, atol=1e-12)
        off = rows.off is not None and rows.off[i]  # out of range: a zero row, bound -inf
        assert off == (h.switchable and np.isnan(row.psi).all())
        np.testing.assert_allclose(rows.h[i], -np.inf if off else -row.c / norm, rtol=1e-13,
                                   atol=1e-12)
    if max_distance is not None:  # pairs in range and out of it
        assert 0 < rows.enabled.sum() < len(spheres.hocbfs)
        assert rows.psi_off == 2 * (len(spheres.hocbfs) - rows.enabled.sum())


@pytest.mark.parametrize("max_distance, in_range", [(0.08, 1), (0.03, 0)])
def test_one_pair_in_range_or_none_gives_each_barrier_its_own_row(max_distance, in_range):
    # the compiled loops take views of any layout: one pair's row views are contiguous, and
    # an empty set of pairs in range is no special case (hocbf_drake.multibody.pair_kernels)
    mb, _ = panda()
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                         d_safe=0.0, class_k=K, max_distance=max_distance)
    source = mb.model.row_source(spheres.hocbfs, [])
    x = state_near_home(1)  # the least distance 0.052 m, the next 0.104 m
    rows = source(x, 0.0, np.zeros(0), np.concatenate([h.class_k_defaults
                                                       for h in spheres.hocbfs]))
    assert rows.enabled.sum() == in_range
    for i, h in enumerate(spheres.hocbfs):  # each barrier's own row (PlantHOCBF.row_at)
        row = h.evaluate(x)
        if np.isnan(row.psi).all():  # out of range: a zero row, bound -inf, psi NaN
            assert rows.off[i] and rows.h[i] == -np.inf and not rows.G[i].any()
            assert np.isnan(rows.psi[2 * i:2 * i + 2]).all()
            continue
        assert not rows.off[i]
        norm = np.linalg.norm(row.a)
        np.testing.assert_allclose(rows.G[i], row.a / norm, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(rows.h[i], -row.c / norm, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(rows.psi[2 * i:2 * i + 2], row.psi, rtol=0.0, atol=1e-12)


def test_a_culled_group_in_any_order_gives_each_barrier_its_own_row():
    # the group's pairs reversed among the controller's barriers: not a slice of rows or psi;
    # each pair's row is computed alone, whatever the order of the pairs in range
    mb, _ = panda()
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                         d_safe=0.0, class_k=K, max_distance=0.3)
    limits = mb.joint_limit_hocbfs("panda_joint4", class_k=K, margin=0.02)
    ordered = mb.model.row_source(spheres.hocbfs + limits, [])
    shuffled = mb.model.row_source(limits[:1] + spheres.hocbfs[::-1] + limits[1:], [])
    where = {h.name: i for i, h in enumerate(limits[:1] + spheres.hocbfs[::-1] + limits[1:])}
    k_of = {h.name: h.class_k_defaults for h in spheres.hocbfs + limits}
    x = state_near_home(2)
    rows = {}
    for source, hocbfs in ((ordered, spheres.hocbfs + limits),
                           (shuffled, limits[:1] + spheres.hocbfs[::-1] + limits[1:])):
        k = np.concatenate([k_of[h.name] for h in hocbfs])
        rows[id(source)] = source(x, 0.0, np.zeros(0), k)
    a, b = rows[id(ordered)], rows[id(shuffled)]
    assert 0 < a.enabled.sum() < len(spheres.hocbfs) and a.psi_off == b.psi_off
    for i, h in enumerate(spheres.hocbfs + limits):
        j = where[h.name]
        np.testing.assert_array_equal(b.G[j], a.G[i])
        np.testing.assert_array_equal(b.h[j], a.h[i])
        np.testing.assert_array_equal(b.psi[2 * j:2 * j + 2], a.psi[2 * i:2 * i + 2])
        assert (a.off is not None and a.off[i]) == (b.off is not None and b.off[j])


def test_a_non_finite_state_is_reported_and_no_control_is_nan():
    mb, _ = panda()
    collision = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                           d_safe=0.0, class_k=K)
    controller = HocbfClfController(model=mb.model, hocbfs=collision.hocbfs, dt=1e-3,
                                    use_nominal_control=True, infeasibility_policy="hold",
                                    check_initial_state=False)
    x = np.concatenate([PANDA_HOME, np.zeros(7)])
    x[2] = np.nan
    u, d = filter_update(controller, x, np.ones(7))
    assert d.status == QpStatus.NON_FINITE and d.held
    assert np.isfinite(u).all()


def test_a_pair_in_range_with_no_normal_is_non_finite_and_pairs_out_of_range_are_off():
    # an obstacle centred on a robot sphere's centre: phi is finite, but the normal and so
    # psi_1 are 0 / 0; the source leaves every pair out of range at bound -inf, psi NaN
    mb, plant = panda()
    x = np.concatenate([PANDA_HOME, np.zeros(7)])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, PANDA_HOME)
    centre = PANDA_LINK_SPHERES["panda_link4"][0][0]
    world = plant.CalcPointsPositions(context, plant.GetFrameByName("panda_link4"),
                                      np.reshape(centre, (3, 1)), plant.world_frame()).ravel()
    statuses = {}
    for shift in (0.0, 0.3):  # on the centre; clear of the sphere by 0.3 - r - 0.02 m
        ball = ("ball", Sphere(0.02), world + np.array([0.0, shift, 0.0]))
        collision = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=[ball],
                                               d_safe=0.0, class_k=K, max_distance=0.3)
        controller = HocbfClfController(model=mb.model, hocbfs=collision.hocbfs, dt=1e-3,
                                        use_nominal_control=True, infeasibility_policy="hold",
                                        check_initial_state=False)
        u, d = filter_update(controller, x, np.ones(7))
        statuses[shift] = d.status
        assert np.isfinite(u).all()
        near = collision.distances(mb.model.state_at(x)) <= 0.3
        assert 0 < near.sum() < len(near)
        for h, in_range in zip(collision.hocbfs, near, strict=True):
            assert np.isnan(d.psi[h.name]).all() != in_range
            if d.status == QpStatus.SOLVED:
                assert np.isfinite(d.margin[h.name]) == in_range
    assert statuses == {0.0: QpStatus.NON_FINITE, 0.3: QpStatus.SOLVED}


def test_tabletop_obstacles_are_the_example_s_draw():
    from hocbf_drake.scenarios.tabletop import tabletop_obstacles

    world = tabletop_obstacles(25)
    assert len(world) == 26 and world[-1][0] == "table"
    # as OSCBF's example draws them: the global generator, seeded (the reference)
    saved = np.random.get_state()  # noqa: NPY002 (restored below)
    try:
        np.random.seed(0)  # noqa: NPY002 (the example's own draw)
        positions = np.random.uniform(  # noqa: NPY002 (the example's own draw)
            low=[0.2, -0.4, 0.1], high=[0.8, 0.4, 0.3], size=(50, 3))
        radii = np.random.uniform(low=0.01, high=0.1, size=(50,))  # noqa: NPY002 (the same)
    finally:
        np.random.set_state(saved)  # noqa: NPY002 (restores the global generator)
    np.testing.assert_array_equal([w[2] for w in world[:25]], positions[:25])
    np.testing.assert_array_equal([w[1].radius() for w in world[:25]], radii[:25])
    for count in (-1, 51, 2.5):
        with pytest.raises(ValueError, match=f"count={count!r}"):
            tabletop_obstacles(count)


def test_a_model_error_on_sphere_rows_is_refused_with_a_clear_message():
    from hocbf_drake.robust import AdditiveError

    mb, _ = panda()
    collision = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                           d_safe=0.0, class_k=K)
    with pytest.raises(ValueError, match="not supported with the batched sphere rows"):
        HocbfClfController(model=mb.model, hocbfs=collision.hocbfs, dt=1e-3,
                           use_nominal_control=True,
                           model_error=AdditiveError(bound=1.0, on="torque"))


@pytest.mark.parametrize("max_distance", [None, 0.3])
def test_scene_graph_slots_and_sphere_rows_share_one_controller_and_its_diagnostics(
        max_distance):
    """Culled or not, the sphere rows and SceneGraph's slots (and their extra diagnostics)
    in one array row source: the QP of each barrier's own row."""
    box = [("box", Box(0.1, 0.1, 0.1), (0.45, -0.1, 0.45))]
    mb, _ = panda(box + SPHERES, scene_graph=True)
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=SPHERES,
                                         d_safe=0.0, class_k=K, max_distance=max_distance)
    slots = mb.collision_hocbfs(slots=4, max_distance=0.3, d_safe=0.0, class_k=K,
                                pairs=[(f"panda::{link}_sphere_{i}", "box")
                                       for link, e in PANDA_LINK_SPHERES.items()
                                       for i in range(len(e))])
    hocbfs = spheres.hocbfs + slots.hocbfs
    controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=1e-3,
                                    use_nominal_control=True, check_initial_state=False)
    assert controller._arrays  # the array rows: the slots computed one by one within them
    x = np.concatenate([PANDA_HOME, np.linspace(-0.4, 0.4, 7)])
    u_nom = np.array([-30.0, 30.0, -10.0, 20.0, 3.0, 3.0, 2.0])
    u, d = filter_update(controller, x, u_nom)
    assert d.status == QpStatus.SOLVED
    in_range = int(d.extra["collision_0.in_range"])
    assert in_range > 0 and len(slots.active_pairs(d)) == min(4, in_range)  # nearest 4
    # each slot's row as its own HOCBF gives it, and every sphere row: one QP, solved here
    # by Clarabel alone
    rows = [h.evaluate(x) for h in hocbfs]
    on = [np.isfinite(r.psi).all() for r in rows]
    a = np.array([r.a for r, o in zip(rows, on, strict=True) if o])
    c = np.array([r.c for r, o in zip(rows, on, strict=True) if o])
    reference = HocbfClfQp(num_controls=7, num_barriers=len(a), slack_weights=[],
                           u_min=mb.model.u_min, u_max=mb.model.u_max, active_set=False)
    expected = reference.solve(a, c, np.zeros((0, 7)), [], u_nom)
    np.testing.assert_allclose(u, expected.u, rtol=0.0, atol=1e-9)
    assert any(d.active[h.name] for h in slots.hocbfs)  # the box's rows shape it
    if max_distance is not None:  # some sphere pairs culled, some in the QP
        assert 0 < sum(on[:len(spheres.hocbfs)]) < len(spheres.hocbfs)
