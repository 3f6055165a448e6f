"""The exact active-set step and the checks before any solver (issue 12).

Every answer the step gives is a KKT point (tests/exact_qp.py certifies it
independently) and equals the exact reference (every active set tried);
a wrong warm start, an infeasible QP, duplicated rows, rows parallel to a
bound and rows scaled over twelve orders of magnitude never give a wrong
answer. A feasible ACC state that Clarabel's raw answer misses by 1e-7 is
solved; a huge finite state is reported before any solver sees it (no
solver prints); an infeasible QP's message comes with its proof.
"""

import itertools

import numpy as np
import pytest
from pydrake.symbolic import Variable

from hocbf_drake import CLF, HOCBF, ClassK, ControlAffineModel, InfeasibleQpError, QpStatus
from hocbf_drake.active_set import ActiveSetQp, ManyRowsActiveSetQp
from hocbf_drake.diagrams.acc import acc_clf, acc_hocbf, acc_model
from hocbf_drake.qp import HocbfClfQp, QpSolver, all_finite, unit_rows
from hocbf_drake.scenarios.acc import AccConfig
from hocbf_drake.systems.controller import HocbfClfController
from tests.exact_qp import kkt_certificate, solve_exactly
from tests.updates import filter_update

FEASIBLE_ACC = [18.666059007562545, 69.90253414843107]  # issue 12: a false SOLVER_FAILED


def acc_controller(**kwargs):
    config = AccConfig()
    model = acc_model(config)
    return HocbfClfController(model=model, hocbfs=[acc_hocbf(config, model)],
                              clfs=[acc_clf(config, model)], dt=config.dt, **kwargs)


def answer(result):
    return np.concatenate([result.u, result.slacks])


# ------------------------------------------------------------- the step itself
def box_problem(rng, q=2, nb=3, nc=1):
    """A random QP of the controller's shape (unit rows, a box), as HocbfClfQp writes it."""
    qp = HocbfClfQp(num_controls=q, num_barriers=nb, slack_weights=rng.uniform(0.5, 5.0, nc),
                    u_min=-rng.uniform(0.2, 2.0, q), u_max=rng.uniform(0.2, 2.0, q))
    G, h = unit_rows(rng.normal(size=(nb, q)), rng.normal(size=nb),
                     rng.normal(size=(nc, q)), rng.normal(size=nc))
    return qp, G, h


def assert_every_start_is_exact(qp, G, h, reference):
    """From every start set of up to 3 rows, the step alone certifies the reference
    optimum (and a KKT point); returns the starts tried and those holding a bound row."""
    Q, b, G_all, h_all = qp.problem()
    nr = G.shape[0]
    step = ActiveSetQp(Q, nr, [(j, G_all[i, j], h_all[i]) for i in range(nr, len(h_all))
                               for j in np.flatnonzero(G_all[i])])
    z0 = (-np.linalg.solve(Q, b)).tolist()
    tried = with_bounds = 0
    for start in itertools.chain.from_iterable(
            itertools.combinations(range(len(h_all)), k) for k in range(4)):
        certificate = step.solve(G.ravel().tolist(), h.tolist(), z0, start)
        assert certificate is not None, start
        np.testing.assert_allclose(certificate.z, reference, rtol=1e-9, atol=1e-9)
        primal, stationarity = kkt_certificate(Q, b, G_all, h_all, np.array(certificate.z))
        assert primal <= 1e-9 and stationarity <= 1e-9, start
        tried += 1
        with_bounds += any(i >= nr for i in start)
    return tried, with_bounds


def test_every_wrong_warm_start_gives_the_exact_optimum():
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(40):
        qp, G, h = box_problem(rng)
        u_nominal = rng.normal(size=2)
        first = qp.solve_rows(G, h, u_nominal)
        reference = solve_exactly(*qp.problem())
        if reference is None:
            assert first.status == QpStatus.INFEASIBLE
            continue
        checked += assert_every_start_is_exact(qp, G, h, reference)[0]
        # the same through the QP, its warm set overwritten with a wrong one
        qp._warm = [0, 1, 2]
        result = qp.solve_rows(G, h, u_nominal)
        assert result.status == QpStatus.SOLVED and result.solver == "active_set"
        np.testing.assert_allclose(answer(result), reference, rtol=1e-9, atol=1e-9)
    assert checked > 1000


def test_bound_rows_in_the_set_with_a_coupled_cost_give_the_exact_optimum():
    # A non-diagonal H couples the variables a bound row fixes with the free ones
    # (the step's y_F = z0_F + Q_FF^-1 Q_FB (z0_B - z_B)); sets hold both bounds of
    # one variable too (the second depends on the first).
    rng = np.random.default_rng(7)
    checked = bounds_in_start = 0
    for _ in range(12):
        q = 3
        A = rng.normal(size=(q, q))
        H = A @ A.T + 0.3 * np.eye(q)
        assert np.abs(H - np.diag(np.diag(H))).max() > 0.1
        qp = HocbfClfQp(num_controls=q, num_barriers=2, slack_weights=[2.0],
                        u_min=-rng.uniform(0.1, 1.0, q), u_max=rng.uniform(0.1, 1.0, q),
                        control_weight=H)
        G, h = unit_rows(rng.normal(size=(2, q)), rng.normal(size=2), rng.normal(size=(1, q)),
                         rng.normal(size=1))
        u_nominal = rng.normal(size=q)
        first = qp.solve_rows(G, h, u_nominal)
        Q, b, G_all, h_all = qp.problem()
        reference = solve_exactly(Q, b, G_all, h_all)
        if reference is None:
            assert first.status == QpStatus.INFEASIBLE
            continue
        assert first.status == QpStatus.SOLVED
        np.testing.assert_allclose(answer(first), reference, rtol=1e-9, atol=1e-9)
        tried, with_bounds = assert_every_start_is_exact(qp, G, h, reference)
        checked += tried
        bounds_in_start += with_bounds
    assert checked == 1040 and bounds_in_start == 976  # 8 feasible QPs x 130 starts


def box_rows(rng, rows, n, low, high, margin):
    """`rows` unit rows that the point clip(z0) of the box keeps by `margin` or more."""
    G = rng.normal(size=(rows, n))
    G /= np.linalg.norm(G, axis=1)[:, None]
    return G, G @ rng.uniform(low, high) - rng.uniform(margin, 2.0 * margin, rows)


def bound_rows(low, high):
    """ActiveSetQp's bound rows of the box low <= z <= high: (column, sign, value)."""
    return ([(j, 1.0, float(v)) for j, v in enumerate(low)]
            + [(j, -1.0, -float(v)) for j, v in enumerate(high)])


def test_many_rows_the_clipped_nominal_is_certified_in_one_step_where_it_keeps_every_row():
    # Q diagonal, bound rows a box: z0 clipped to the box is the optimum wherever it keeps
    # every row; its active set is the clipped bounds, each multiplier sign Q_cc (z_c - z0_c)
    rng = np.random.default_rng(3)
    n, rows = 4, 60
    low, high = -np.ones(n), np.ones(n)
    Q = np.diag(rng.uniform(0.5, 4.0, n))
    step = ManyRowsActiveSetQp(Q, rows, bound_rows(low, high))
    z0 = np.array([2.5, -0.3, -1.7, 0.9])  # above the box in z_0, below it in z_2
    G, h = box_rows(rng, rows, n, low, high, margin=3.0)
    clipped = np.clip(z0, low, high)
    assert (G @ clipped - h).min() > 0.0
    certificate = step.solve(G, h, z0, [])
    assert certificate.steps == 1
    np.testing.assert_array_equal(certificate.z, clipped)
    assert certificate.active == [rows + 2, rows + n + 0]  # z_2 >= -1 and z_0 <= 1
    np.testing.assert_allclose(certificate.multipliers,
                               [Q[2, 2] * (-1.0 + 1.7), -Q[0, 0] * (1.0 - 2.5)], rtol=1e-15)
    b = -Q @ z0
    G_all = np.vstack([G, np.eye(n), -np.eye(n)])
    h_all = np.concatenate([h, low, -high])
    primal, stationarity = kkt_certificate(Q, b, G_all, h_all, np.array(certificate.z))
    assert primal == 0.0 and stationarity <= 1e-12
    # whatever the warm start (here a given row and a bound that do not bind): the same one step
    again = step.solve(G, h, z0, [5, rows + 1])
    assert again.steps == 1 and again.active == certificate.active
    np.testing.assert_array_equal(again.z, clipped)


def test_many_rows_a_row_the_clip_breaks_and_a_coupled_cost_are_stepped_to_the_exact_optimum():
    rng = np.random.default_rng(4)
    n = 3
    low, high = -np.ones(n), np.ones(n)
    z0 = np.array([1.8, -0.2, 0.4])
    # a row the clipped point (1, -0.2, 0.4) breaks: z_1 >= 0.5
    G = np.vstack([box_rows(rng, 2, n, low, high, margin=3.0)[0], [[0.0, 1.0, 0.0]]])
    h = np.concatenate([box_rows(rng, 2, n, low, high, margin=3.0)[1] - 10.0, [0.5]])
    A = rng.normal(size=(n, n))
    for Q in (np.diag([1.0, 2.0, 3.0]), A @ A.T + 0.5 * np.eye(n)):  # diagonal, coupled
        step = ManyRowsActiveSetQp(Q, len(h), bound_rows(low, high))
        b = -Q @ z0
        reference = solve_exactly(Q, b, np.vstack([G, np.eye(n), -np.eye(n)]),
                                  np.concatenate([h, low, -high]))
        certificate = step.solve(G, h, z0, [])
        np.testing.assert_allclose(certificate.z, reference, rtol=0.0, atol=1e-12)
        assert not np.allclose(reference, np.clip(z0, low, high))
    # coupled, with no given row binding: the clip is not the optimum, and is not taken
    G_far, h_far = G[:2], h[:2]
    certificate = step.solve(G_far, h_far, z0, [])
    reference = solve_exactly(Q, -Q @ z0, np.vstack([G_far, np.eye(n), -np.eye(n)]),
                              np.concatenate([h_far, low, -high]))
    np.testing.assert_allclose(certificate.z, reference, rtol=0.0, atol=1e-12)
    assert np.abs(reference - np.clip(z0, low, high)).max() > 0.05


def test_the_compiled_step_of_a_set_equals_its_kkt_system_solved_by_numpy():
    """active_set_kernel's step against numpy's solve of the same KKT system, over random
    sets of 40 rows in 4 variables (coupled Q): its multipliers (to 1e-14 times the system's
    condition number), z and residuals (1e-12),
    each code where it applies (2: the most negative multiplier; 3: the most violated row
    outside S; 0: certified), a row that repeats one of S (1: its index in S), and a set
    whose point misses a row of S (4)."""
    from hocbf_drake.active_set_kernel import active_set_step

    rng = np.random.default_rng(8)
    n, rows = 4, 40
    A = rng.normal(size=(n, n))
    Q_inv = np.linalg.inv(A @ A.T + np.eye(n))
    codes = set()
    for _ in range(300):
        G = rng.normal(size=(rows, n))
        G /= np.linalg.norm(G, axis=1)[:, None]
        h, z0 = rng.normal(size=rows) - rng.choice([0.0, 3.0]), rng.normal(size=n)
        S = np.sort(rng.choice(rows, rng.integers(0, n + 1), replace=False))
        code, i, r_i, lam, z, r = active_set_step(G, h, z0, S, Q_inv, 1e-10, 1e-10)
        GS = G[S]
        K = GS @ Q_inv @ GS.T
        expected = np.linalg.solve(K, h[S] - GS @ z0) if S.size else lam
        condition = np.linalg.cond(K) if S.size else 1.0  # rounding grows with it
        np.testing.assert_allclose(lam, expected, rtol=0.0, atol=1e-14 * condition * (
            1.0 + abs(expected).max(initial=0.0)))
        codes.add(code)
        if S.size and expected.min() < -1e-10:
            assert code == 2 and i == int(np.argmin(expected))
            continue
        np.testing.assert_allclose(z, z0 + Q_inv @ GS.T @ lam, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(r, G @ z - h, rtol=0.0, atol=1e-12)
        outside = np.setdiff1d(np.arange(rows), S)
        worst = outside[np.argmin(r[outside])]
        if r[worst] < 0.0:
            assert (code, i, r_i) == (3, worst, r[worst])
        else:
            assert code == 0
    assert codes == {0, 2, 3}
    G = rng.normal(size=(rows, n))
    G[7] = G[3]  # row 7 repeats row 3: its pivot vanishes
    code, i, *_ = active_set_step(G, rng.normal(size=rows), np.zeros(n), np.array([1, 3, 7]),
                                  Q_inv, 1e-10, 1e-10)
    assert (code, i) == (1, 2)
    code, *_ = active_set_step(G, np.zeros(rows), np.zeros(n), np.array([2]),  # exact: r_2 = 0
                               Q_inv, -1.0, 1e-10)  # a negative tolerance: every row misses
    assert code == 4


def test_many_rows_that_contradict_are_never_certified_and_the_qp_says_infeasible():
    # 58 rows the clipped nominal keeps, and z_0 >= 0.5 beside -z_0 >= 0.5
    rng = np.random.default_rng(5)
    n, low, high = 3, -np.ones(3), np.ones(3)
    G, h = box_rows(rng, 58, n, low, high, margin=3.0)
    G = np.vstack([G, [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    h = np.concatenate([h, [0.5, 0.5]])
    step = ManyRowsActiveSetQp(np.diag([2.0, 2.0, 2.0]), len(h), bound_rows(low, high))
    for start in ([], [58], [59, 60 + 1]):
        assert step.solve(G, h, np.array([0.2, 0.1, -0.3]), start) is None
    qp = HocbfClfQp(num_controls=n, num_barriers=len(h), slack_weights=[], u_min=low,
                    u_max=high)
    assert qp._many
    result = qp.solve_arrays(G, h, [0.2, 0.1, -0.3])
    assert result.status == QpStatus.INFEASIBLE and not np.isfinite(result.residual).any()


@pytest.mark.parametrize("generated", [True, False])
def test_a_slightly_negative_multiplier_is_not_certified_and_the_answer_stays_exact(generated):
    """A start set holding a row that is slack by 1e-8 at the optimum: its multiplier is
    -1e-8 / (g Q^-1 g) = -2e-8, below the dual tolerance (-1e-10), so the step must drop it
    and certify the unconstrained optimum itself, not the row's projection 1e-8 away."""
    Q = 2.0 * np.eye(2)
    step = ActiveSetQp(Q, 1, max_cached=4096 if generated else 0)
    z0 = [0.3, -0.2]
    g, h = [1.0, 0.0], [0.3 - 1e-8]
    certificate = step.solve(g, h, z0, start=[0])
    assert certificate.active == [] and certificate.multipliers == []
    assert certificate.z == z0  # exactly
    assert certificate.residual[0] == pytest.approx(1e-8, rel=1e-6)
    # With the row 1e-8 past z0 the row is active: its multiplier +2e-8 is certified.
    certificate = step.solve(g, [0.3 + 1e-8], z0, start=[0])
    assert certificate.active == [0]
    assert certificate.multipliers[0] == pytest.approx(2e-8, rel=1e-6)  # Q z - b = lam g
    assert certificate.z[0] == pytest.approx(0.3 + 1e-8, rel=0.0, abs=1e-16)


def test_the_filter_lets_a_row_go_when_the_nominal_control_clears_it_by_1e_8():
    """The warm start holds the row that shaped the last answer; now the nominal control
    clears it by 1e-8: the answer is u_nom exactly (a step taking -1e-8 multipliers as
    optimal would return the row's edge instead)."""
    qp = HocbfClfQp(num_controls=2, num_barriers=1, slack_weights=[], u_min=[-5.0, -5.0],
                    u_max=[5.0, 5.0])
    u_nominal = [1.0, 0.5]
    first = qp.solve([[1.0, 0.0]], [-2.0], np.zeros((0, 2)), [], u_nominal)  # u0 >= 2
    assert first.solver == "active_set" and first.active.tolist() == [True]
    np.testing.assert_array_equal(first.u, [2.0, 0.5])
    second = qp.solve([[1.0, 0.0]], [-(1.0 - 1e-8)], np.zeros((0, 2)), [], u_nominal)
    assert second.status == QpStatus.SOLVED and second.solver == "active_set"
    np.testing.assert_array_equal(second.u, u_nominal)
    assert second.active.tolist() == [False]


def test_a_qp_with_no_solution_is_never_certified():
    # u1 - u2 >= 0.5 and u1 - u2 <= 0.45: each row holds somewhere in the box, not both
    qp = HocbfClfQp(num_controls=2, num_barriers=2, slack_weights=[3.0], u_min=[-1.0, -1.0],
                    u_max=[1.0, 1.0])
    G, h = unit_rows(np.array([[1.0, -1.0], [-1.0, 1.0]]), [-0.5, 0.45],
                     np.array([[0.3, 0.2]]), [1.0])
    Q, *_ = qp.problem()
    step = ActiveSetQp(Q, 3, [(0, 1.0, -1.0), (1, 1.0, -1.0), (0, -1.0, -1.0),
                              (1, -1.0, -1.0)])
    for k in range(4):
        for start in itertools.combinations(range(7), k):
            assert step.solve(G.ravel().tolist(), h.tolist(), [0.0] * 3, start) is None
    result = qp.solve_rows(G, h)
    assert result.status == QpStatus.INFEASIBLE and result.solver == ""


# ------------------------------------------------------------- random hard QPs
def hard_qp(rng):
    """A random QP with rows scaled by 1e-6..1e6, duplicates and rows parallel to a bound."""
    q = int(rng.integers(1, 3))
    nb = int(rng.integers(1, 5))
    nc = int(rng.integers(0, 2))
    a = rng.normal(size=(nb, q))
    c = rng.normal(size=nb)
    for i in range(nb):
        kind = rng.integers(0, 4)
        if kind == 1 and i > 0:  # a duplicate of an earlier row (scaled)
            j = int(rng.integers(0, i))
            a[i], c[i] = a[j], c[j]
        elif kind == 2:  # parallel to a bound: +-e_k . u + c >= 0, c near the bound
            k = int(rng.integers(0, q))
            a[i] = 0.0
            a[i, k] = rng.choice([-1.0, 1.0])
            c[i] = rng.choice([1.0, 0.5, 1.0 + 1e-9])
    scale = 10.0 ** rng.uniform(-6, 6, nb)
    a *= scale[:, None]
    c *= scale
    u_max = rng.choice([1.0, np.inf], size=q, p=[0.8, 0.2])
    u_min = -rng.choice([1.0, 0.5, np.inf], size=q, p=[0.5, 0.3, 0.2])
    weights = 10.0 ** rng.uniform(-2, 2, nc)
    H = np.diag(10.0 ** rng.uniform(-1, 1, q))
    clf_a = rng.normal(size=(nc, q)) * 10.0 ** rng.uniform(-3, 3, (nc, 1))
    clf_c = rng.normal(size=nc)
    u_nominal = rng.normal(size=q) * 2.0
    return dict(q=q, nb=nb, weights=weights, u_min=u_min, u_max=u_max, H=H), \
        (a, c, clf_a, clf_c, u_nominal)


def test_random_hard_qps_give_no_wrong_answer():
    rng = np.random.default_rng(20260612)
    counts = {"active_set": 0, "clarabel": 0, "osqp": 0, "infeasible": 0, "failed": 0}
    wrong = []
    qp, shape = None, None
    for k in range(400):
        spec, rows = hard_qp(rng)
        key = (spec["q"], spec["nb"], spec["weights"].size)
        if qp is None or key != shape or k % 7 == 0:  # keep some warm sequences
            qp = HocbfClfQp(num_controls=spec["q"], num_barriers=spec["nb"],
                            slack_weights=spec["weights"], u_min=spec["u_min"],
                            u_max=spec["u_max"], control_weight=spec["H"])
            shape = key
        else:  # the same shape with new bounds is another QP: build it, keep the warm set
            warm = qp._warm
            qp = HocbfClfQp(num_controls=spec["q"], num_barriers=spec["nb"],
                            slack_weights=spec["weights"], u_min=spec["u_min"],
                            u_max=spec["u_max"], control_weight=spec["H"])
            qp._warm = [i for i in warm if i < len(qp.problem()[3])]
        result = qp.solve(*rows)
        Q, b, G, h = qp.problem()
        on = np.isfinite(h)
        reference = solve_exactly(Q, b, G[on], h[on])
        if result.status == QpStatus.SOLVED:
            counts[result.solver] += 1
            primal, stationarity = kkt_certificate(Q, b, G, h, answer(result))
            if primal > 1e-7 or stationarity > 1e-7 or reference is None or not np.allclose(
                    answer(result), reference, rtol=1e-6, atol=1e-7):
                wrong.append((k, result, reference, primal, stationarity))
        elif result.status == QpStatus.INFEASIBLE:
            counts["infeasible"] += 1
            if reference is not None:
                wrong.append((k, "reported infeasible", reference))
        else:
            counts["failed"] += 1
    print(counts)
    assert wrong == []
    assert counts["active_set"] > 250 and counts["infeasible"] > 10


# ------------------------------------------------------------- the two cases of the issue
def test_a_feasible_acc_state_is_solved_not_a_false_conflict():
    # With Clarabel alone its raw answer misses the 1e-7 check by 1.01e-7; polished
    # before the check it is the exact optimum.
    x = np.array(FEASIBLE_ACC)
    for active_set, solver in ((True, "active_set"), (False, "clarabel")):
        controller = acc_controller(solver="clarabel", fallback=None, active_set=active_set)
        u, diag = filter_update(controller, x)
        assert diag.status == QpStatus.SOLVED and diag.solver == solver
        qp = controller.qp
        Q, b, G, h = qp.problem()
        np.testing.assert_allclose(np.concatenate([u, list(diag.slacks.values())]),
                                   solve_exactly(Q, b, G, h), rtol=1e-12, atol=1e-12)
    _, clarabel, options = qp.solvers[0]
    raw = clarabel.Solve(qp.prog, None, options)  # the premise
    assert raw.is_success() and -2e-7 < (G @ raw.get_x_val() - h).min() < -1e-7


@pytest.mark.parametrize("x, status", [
    ([20.0, -1e300], QpStatus.INFEASIBLE),  # the row -u >= 1e300 cannot hold in the bound
    ([1e150, 100.0], QpStatus.INFEASIBLE),
    ([1e300, 100.0], QpStatus.NON_FINITE),  # the CLF row overflows
    ([20.0, 1e300], QpStatus.SOLVED),  # b = 1e300: the row holds everywhere
])
def test_a_huge_finite_state_never_reaches_a_solver(capfd, x, status):
    for active_set in (True, False):
        controller = acc_controller(infeasibility_policy="hold", check_initial_state=False,
                                    active_set=active_set)
        _, diag = filter_update(controller, np.array(x))
        assert diag.status == status
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # Clarabel and OSQP print on such data


def test_a_bound_out_of_range_is_non_finite_before_a_solver(capfd):
    # no control bound: a row needing u >= 1e25 holds somewhere, but no solver can say so
    rows, bounds = np.array([[1.0], [-1.0]]), np.array([1e25, -2e25])
    qp = HocbfClfQp(num_controls=1, num_barriers=2, slack_weights=[], u_min=[-np.inf],
                    u_max=[np.inf], active_set=False)
    result = qp.solve_rows(rows, bounds)
    assert result.status == QpStatus.NON_FINITE and "range" in result.reason
    # the exact step needs no solver: its KKT point u = 1e25 is certified
    exact = HocbfClfQp(num_controls=1, num_barriers=2, slack_weights=[], u_min=[-np.inf],
                       u_max=[np.inf]).solve_rows(rows, bounds)
    assert exact.status == QpStatus.SOLVED and exact.u.tolist() == [1e25]
    out, err = capfd.readouterr()
    assert out == "" and err == ""


@pytest.mark.parametrize("values, finite", [
    ([], True), ([0.0, -2.5, 1e300], True),
    ([1e308, 1e308], True),  # finite terms whose sum overflows: each term decides
    ([-1e308, -1e308, 1.0], True),
    ([1.0, np.nan], False), ([np.inf, 1.0], False), ([-np.inf], False),
    ([np.inf, -np.inf], False),  # a NaN sum
    ([1e308, 1e308, np.nan], False),
])
def test_all_finite_is_every_term_finite_whatever_the_sum(values, finite):
    assert all_finite(values) is finite
    assert finite == bool(np.isfinite(values).all())


@pytest.mark.parametrize("entry, nominal, status", [
    ((3, 1, np.nan), [0.0, 0.0], QpStatus.NON_FINITE),  # a NaN coefficient
    ((5, 0, np.inf), [0.0, 0.0], QpStatus.NON_FINITE),
    ((7, None, np.nan), [0.0, 0.0], QpStatus.NON_FINITE),  # a NaN bound
    ((7, None, np.inf), [0.0, 0.0], QpStatus.NON_FINITE),  # a bound no control can meet
    ((7, None, -np.inf), [0.0, 0.0], QpStatus.SOLVED),  # -inf switches the row off
    (None, [np.nan, 0.0], QpStatus.NON_FINITE),
    (None, [0.0, -np.inf], QpStatus.NON_FINITE),
    ((0, 0, 1e308), [0.0, 0.0], QpStatus.SOLVED),  # finite rows whose sum overflows
    (None, [1e308, 1e308], QpStatus.SOLVED),  # a finite nominal whose sum overflows
])
def test_many_rows_are_checked_finite_entry_by_entry(entry, nominal, status):
    # more than MANY_ROWS rows take the array path; its checks are one reduction each, and
    # an overflowing sum of finite entries is decided entry by entry
    n = 60
    angles = np.linspace(0.0, np.pi, n)
    rows = np.column_stack([np.cos(angles), np.sin(angles)])  # unit rows: u . r >= -1 - i
    bounds = -1.0 - np.arange(n, dtype=float)
    bounds[0] = -np.inf  # (switched off: a huge entry there leaves u_nom the answer)
    if entry is None:  # the nominal alone: every row off
        bounds[:] = -np.inf
    else:
        i, j, value = entry
        if j is None:
            bounds[i] = value
        else:
            rows[i, j] = value
            if value == 1e308:
                rows[i, 1] = value
    qp = HocbfClfQp(num_controls=2, num_barriers=n, slack_weights=[], u_min=[-1e309] * 2,
                    u_max=[1e309] * 2)
    result = qp.solve_arrays(rows, bounds, nominal)
    assert result.status == status
    if status == QpStatus.SOLVED:
        assert result.u.tolist() == list(map(float, nominal))  # every row on holds at u_nom
        assert result.solver == "active_set"


# ------------------------------------------------------------- diagnostics and messages
def test_diagnostics_name_who_answered_and_the_blocks_match_the_indices():
    _, diag = filter_update(acc_controller(), np.array(FEASIBLE_ACC))
    assert diag.solver == "active_set"
    _, diag = filter_update(acc_controller(active_set=False, solver="osqp"), np.array(FEASIBLE_ACC))
    assert diag.solver == "osqp"
    layout = acc_controller().layout
    assert layout.solver == layout.size - 1
    for block, indices in ((layout.slack_block, layout.slack_indices),
                           (layout.psi_block, layout.psi_indices),
                           (layout.active_block, layout.active_indices),
                           (layout.margin_block, layout.margin_indices)):
        assert list(range(layout.size)[block]) == indices.tolist()
    assert [code.label for code in QpSolver] == ["", "active_set", "clarabel", "osqp"]


def two_row_controller(**kwargs):
    """b1 = x1 - x2 - 1 and b2 = x2 - x1 - 1 (x' = u): b1 + b2 = -2, so at x = 0 the rows
    u1 - u2 - p >= 0 and u2 - u1 - p >= 0 cannot both hold, though each can in the box."""
    x = [Variable("x1"), Variable("x2")]
    model = ControlAffineModel(state=x, f=[0.0, 0.0], g=[[1.0, 0.0], [0.0, 1.0]],
                               u_min=[-10.0, -10.0], u_max=[10.0, 10.0])
    k = [ClassK.linear(1.0)]
    hocbfs = [HOCBF(model, x[0] - x[1] - 1.0, class_k=k, name="left"),
              HOCBF(model, x[1] - x[0] - 1.0, class_k=k, name="right")]
    clfs = [CLF(model, x[0] * x[0], rate=1.0, slack_weight=1.0, name="home")]
    return HocbfClfController(model=model, hocbfs=hocbfs, clfs=clfs, dt=0.1,
                              check_initial_state=False, **kwargs)


def test_an_infeasible_qp_is_named_with_its_proof():
    controller = two_row_controller()
    with pytest.raises(InfeasibleQpError) as info:
        filter_update(controller, np.zeros(2))
    error = info.value
    assert error.status == QpStatus.INFEASIBLE
    (sentence,) = error.conflicts
    assert "a proof" in sentence and "'left'" in sentence and "'right'" in sentence
    assert "0.5 x the HOCBF 'left' row + 0.5 x the HOCBF 'right' row" in sentence
    _, gap = controller.qp.infeasibility_proof()
    assert gap == pytest.approx(1.0 / np.sqrt(2.0), rel=1e-12)  # (p + p) / (2 sqrt 2)


def test_a_solver_failure_names_no_conflict():
    controller = acc_controller(active_set=False)
    for _, solver, options in controller.qp.solvers:
        options.SetOption(solver.id(), "max_iter", 1)
    with pytest.raises(InfeasibleQpError) as info:
        filter_update(controller, np.array(FEASIBLE_ACC))
    error = info.value
    assert error.status == QpStatus.SOLVER_FAILED
    assert "conflict" not in str(error) and "none proved" in str(error)


def test_list_steps_when_not_generating_then_generated_later():
    """generate=False (a proxy's hot path): a new set is solved by its list step, nothing is
    compiled, the set is recorded; each answer is the exact optimum (every active set tried);
    generate_steps then compiles exactly those sets, with the same answers."""
    rng = np.random.default_rng(21)
    A = rng.normal(size=(3, 3))
    Q = A @ A.T + 3.0 * np.eye(3)  # its own signature: no other test's steps
    bounds = [(c, s, -2.0) for c in range(3) for s in (1.0, -1.0)]  # |z_c| <= 2
    step = ActiveSetQp(Q, 4, bounds)
    step.generate = False
    problems = []
    for _ in range(40):
        G = rng.normal(size=(4, 3))
        G /= np.linalg.norm(G, axis=1)[:, None]
        h = rng.normal(size=4) - 0.3
        b = rng.normal(size=3) * 3.0
        reference = solve_exactly(Q, b, np.vstack([G] + [s * np.eye(3)[c] for c, s, _ in bounds]),
                                  np.concatenate([h, [v for _, _, v in bounds]]))
        if reference is not None:
            problems.append((G, h, b, reference))
    assert len(problems) >= 20
    answers = []
    for G, h, b, reference in problems:
        certificate = step.solve(G.ravel().tolist(), h.tolist(), (-np.linalg.solve(Q, b)).tolist())
        np.testing.assert_allclose(certificate.z, reference, atol=1e-9)
        answers.append(certificate.z)
    assert step.num_generated == 0 and len(step.missing) >= 2
    missing = set(step.missing)
    assert step.generate_steps(missing) == len(missing)
    assert step.num_generated == len(missing) and not step.missing
    step.generate = True
    for (G, h, b, _), z in zip(problems, answers, strict=True):
        certificate = step.solve(G.ravel().tolist(), h.tolist(), (-np.linalg.solve(Q, b)).tolist())
        np.testing.assert_allclose(certificate.z, z, atol=1e-12)
