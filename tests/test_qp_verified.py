"""Every QP answer the controller took as a success is the exact optimum.

tests/data/qps.npz holds the QPs of closed-loop runs of the ACC, the robot
and the unknown-environment navigation (regenerate: tools/record_qps.py),
each with the controller's answer z = (u, slacks) and status. Every
reported success is checked two ways:

* a KKT certificate: z satisfies every row (to 1e-7, the library's
  feasibility tolerance), and non-negative multipliers on the rows that
  hold with equality (found by NNLS) make the gradient vanish; for a convex
  QP with Q > 0 that point is the unique optimum;
* the exact reference (every active set tried, tests/exact_qp.py): z equals
  its optimum, on every 5th success (the certificate already pins the
  optimum down; this cross-checks the certificate itself).

A reported infeasibility is checked against the exact reference (every one):
no active set may give a KKT point.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import nnls

from hocbf_drake import QpStatus
from tests.exact_qp import solve_exactly

DATA = Path(__file__).parent / "data" / "qps.npz"
FEASIBILITY_TOL = 1e-7  # HocbfClfQp's feasibility_tolerance
ACTIVE_TOL = 1e-7


def groups():
    with np.load(DATA) as data:
        names = sorted({key.split("/")[0] for key in data.files if "/" in key})
        return {g: {f: data[f"{g}/{f}"] for f in ("Q", "b", "G", "h", "z", "status", "run")}
                for g in names}, json.loads(str(data["run_names"]))


def kkt_certificate(Q, b, G, h, z):
    """Largest violation of primal feasibility and stationarity with lambda >= 0."""
    on = np.isfinite(h)
    G, h = G[on], h[on]
    residual = G @ z - h
    primal = max(0.0, -residual.min(initial=0.0))
    active = residual <= ACTIVE_TOL * (1.0 + np.abs(h))
    gradient = Q @ z + b
    if active.any():
        lam, _ = nnls(G[active].T, gradient)
        stationarity = np.abs(G[active].T @ lam - gradient).max()
    else:
        stationarity = np.abs(gradient).max()
    return primal, stationarity / (1.0 + np.abs(gradient).max())


def exact(Q, b, G, h):
    on = np.isfinite(h)
    return solve_exactly(Q, b, G[on], h[on])


def test_recorded_set_is_large_and_small():
    data, runs = groups()
    total = sum(len(g["status"]) for g in data.values())
    solved = sum(int((g["status"] == QpStatus.SOLVED).sum()) for g in data.values())
    assert total >= 10_000 and DATA.stat().st_size < 5e6
    assert {"acc", "robot", "explore", "explore_open"} <= set(data)
    assert any(r.startswith("acc") for r in runs) and any(r.startswith("explore") for r in runs)
    assert solved >= 10_000
    assert (total - solved) > 0  # infeasible QPs are in the set too


@pytest.mark.parametrize("group", ["acc", "acc_unbounded", "robot", "robot_open", "explore",
                                   "explore_open"])
def test_every_success_is_the_exact_optimum(group):
    data, runs = groups()
    g = data[group]
    Q = g["Q"]
    wrong, infeasible_checked, checked, compared = [], 0, 0, 0
    for k in range(len(g["status"])):
        b, G, h, z, status = g["b"][k], g["G"][k], g["h"][k], g["z"][k], g["status"][k]
        if status == QpStatus.SOLVED:
            primal, stationarity = kkt_certificate(Q, b, G, h, z)
            close = True
            if checked % 5 == 0:
                reference = exact(Q, b, G, h)
                close = reference is not None and np.allclose(z, reference, rtol=1e-6,
                                                              atol=1e-7)
                compared += 1
            checked += 1
            if primal > FEASIBILITY_TOL or stationarity > 1e-7 or not close:
                wrong.append((k, runs[g["run"][k]], primal, stationarity, z))
        elif status == QpStatus.INFEASIBLE:
            infeasible_checked += 1
            reference = exact(Q, b, G, h)
            if reference is not None:  # the reference found an optimum: a wrong verdict
                wrong.append((k, runs[g["run"][k]], "reported infeasible", reference))
    print(f"{group}: {len(g['status'])} QPs, {checked} successes KKT-certified "
          f"({compared} also against the exact reference), {infeasible_checked} "
          f"infeasible verdicts checked, {len(wrong)} wrong")
    assert checked > 0
    assert wrong == []


def test_a_repeated_row_does_not_stop_polishing():
    # Found by the check above (explore, Fig. 4 as the authors ran it): the speed
    # limit row u2 <= 2 - v = 0.5 repeats the bound u2 <= 0.5, the KKT system of
    # the active set was singular, polishing gave up and Clarabel's answer, off
    # by 0.027 in the heading slack (cost ~ 2e5), was taken as a success.
    from hocbf_drake.qp import HocbfClfQp

    qp = HocbfClfQp(num_controls=2, num_barriers=5, slack_weights=[1.0, 1.0],
                    u_min=[-0.2, -np.inf], u_max=[0.2, 0.5])
    rows = np.zeros((7, 4))
    bounds = np.array([-np.inf, -np.inf, -np.inf, -0.5, -1.5, 0.0, 35.067])
    rows[3, 1], rows[4, 1], rows[5, 2] = -1.0, 1.0, 1.0  # speed_max, speed_min, heading CLF
    rows[6, 1], rows[6, 3] = 0.997523, 0.070339  # speed CLF: delta_2 large
    result = qp.solve_rows(rows, bounds)
    assert result.status == QpStatus.SOLVED and result.polished
    expected = [0.0, 0.5, 0.0, (35.067 - 0.997523 * 0.5) / 0.070339]
    np.testing.assert_allclose([*result.u, *result.slacks], expected, rtol=1e-12, atol=1e-12)
