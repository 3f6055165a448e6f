"""The ACC case study closed loop (paper Section V-A, Figs. 1 and 2)."""

import numpy as np
import pytest

from hocbf_drake import QpStatus
from hocbf_drake.scenarios.acc import AccConfig, run

G = 9.81


@pytest.mark.parametrize("family, p", [("linear", 1.0), ("quadratic", 0.02)])
def test_forward_invariance_and_control_bound(family, p):
    result = run(AccConfig(class_k=family, p=p))
    assert result.feasible and np.all(result.status == QpStatus.SOLVED)
    assert result.t[-1] == pytest.approx(29.9) and len(result.t) == 300
    assert result.b.min() >= 0.0 and result.psi[1].min() >= 0.0  # C_1 ∩ C_2 (Fig. 2)
    assert np.all(np.abs(result.u) <= 0.4 * G + 1e-9)
    # it speeds up towards vd = 24 m/s first, then the barrier slows it towards v0
    assert result.x[:, 0].max() > 23.0
    assert 13.89 - 1e-6 < result.x[-1, 0] < 13.89 + 0.25


def test_linear_p1_reaches_the_boundary_quadratic_keeps_a_margin():
    linear = run(AccConfig(class_k="linear", p=1.0))
    quadratic = run(AccConfig(class_k="quadratic", p=0.02))
    assert linear.b.min() < 0.01  # converges to z = delta
    assert quadratic.b.min() > 5.0  # the quadratic HOCBF brakes early (Fig. 2)


def test_min_control_rises_as_p_falls_quadratic():
    # Fig. 1 (control bound left off): the most negative u rises as p decreases
    minima = [run(AccConfig(class_k="quadratic", p=p, control_bound=False)).u.min()
              for p in (1.0, 0.1, 0.02)]
    assert minima[0] < minima[1] < minima[2]
    assert minima[0] < -0.4 * G < minima[2]  # only the small penalty respects the bound


def test_logs_are_aligned_on_the_qp_times():
    result = run(AccConfig(duration=1.0))
    np.testing.assert_allclose(result.t, np.arange(10) * 0.1, atol=1e-12)
    np.testing.assert_allclose(result.b, result.x[:, 1] - 10.0, rtol=1e-12)
    psi1 = (13.89 - result.x[:, 0]) + result.b  # linear, p = 1
    np.testing.assert_allclose(result.psi[1], psi1, rtol=1e-12)
