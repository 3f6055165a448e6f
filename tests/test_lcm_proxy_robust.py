"""The safety proxy with a model error (issues 19, 21): margins by value, a payload it must hold.

The proxy's model is the arm as its driver knows it. An unknown payload on
the simulated arm breaks the nominal rows (the hand reaches the table); the
YAML's torque_error (a bound), payload (a cone program) or estimator (the
momentum observer's estimate and bound) each keep every barrier.
"""

import numpy as np
import pytest
from drake import lcmt_iiwa_command
from pydrake.lcm import DrakeLcm
from pydrake.multibody.tree import JacobianWrtVariable

from hocbf_drake.deploy import Estimator, HalfSpace, Payload, ProxyConfig, TorqueError
from hocbf_drake.deploy.proxy import build_proxy
from hocbf_drake.deploy.station import LcmBench
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.qp import QpStatus
from hocbf_drake.socp import RobustSocp

TABLE_Z, HAND_RADIUS = 0.1, 0.04
BOXES = (("table", (0.8, 1.6, 0.05), (0.75, 0.0, TABLE_Z - 0.025)),)
HOME = (0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0)
THROUGH = (HOME, (0.0, 1.9, 0.0, -0.4, 0.0, 0.8, 0.0))
PAYLOAD = ("iiwa_link_7", 3.0, (0.0, 0.0, 0.1))  # unknown to every model (kg, m)
N = 7


def _config(mode="torque_only", **kwargs):
    return ProxyConfig(control_mode=mode, lcm_url="memq://", warm_start=0, half_spaces=[
        HalfSpace(name="table", normal=[0, 0, 1], point=[0, 0, TABLE_Z + HAND_RADIUS],
                  margin=0.01)], **kwargs)


def _arm_at(x):
    """(plant, context, M^-1) of the driver's model at x (Drake's own mass matrix)."""
    plant = iiwa14_control_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    return plant, context, np.linalg.inv(plant.CalcMassMatrix(context))


def _row_weights(plant, context):
    """w = d psi_1 / dv of every barrier of _config, by hand: joint limits +-e_i (lower,
    upper of each joint in turn), the table n^T J_P of the hand (eq. 10)."""
    rows = [s * np.eye(N)[i] for i in range(N) for s in (1.0, -1.0)]
    J = plant.CalcJacobianTranslationalVelocity(
        context, JacobianWrtVariable.kV, plant.GetFrameByName("iiwa_link_ee"), [0, 0, 0],
        plant.world_frame(), plant.world_frame())
    return np.array([*rows, J[2]])


def _still_state(bench):
    proxy = bench.proxy
    return proxy.parts.guard.get_state_output_port().Eval(proxy._guard_context)


def test_torque_error_margin_and_tightened_row_by_value():
    """torque_error {bound: D, viscous: k}: each barrier's margin on the diagnostics is
    sum_j |(w M^-1)_j| (D_j + k |v_j|) at the status's state, and its row's constant is
    the nominal proxy's less exactly that; the torque rows keep none."""
    D = [2.0, 1.5, 1.5, 1.0, 1.0, 0.5, 0.5]
    config = _config(torque_error=TorqueError(bound=D, viscous=[0.3]))
    bench = LcmBench(config=config, lcm=DrakeLcm("memq://"), q0=HOME, waypoints=THROUGH,
                     times=(0.0, 1.5), boxes=BOXES)
    bench.run(0.4)  # moving: the viscous part counts
    x = _still_state(bench)
    assert np.abs(x[N:]).max() > 0.05
    plant, context, Minv = _arm_at(x)
    W = _row_weights(plant, context) @ Minv
    expected = np.abs(W) @ (np.array(D) + 0.3 * np.abs(x[N:]))
    margins = bench.proxy.diagnostics().model_error
    names = [h.name for h in bench.proxy.parts.barriers]
    np.testing.assert_allclose([margins[name] for name in names], expected, rtol=1e-9)
    assert all(margins[h.name] == 0.0 for h in bench.proxy.parts.torque_rows)
    # the rows at this state, with and without the error: c less the margin
    robust = bench.proxy.parts.filter
    nominal = build_proxy(_config(), DrakeLcm("memq://")).filter
    k = np.concatenate([h.class_k_defaults for h in robust.hocbfs])
    c_robust = robust._rows(x, 0.0, np.zeros(0), k).barrier_c[:len(names)]
    c_nominal = nominal._rows(x, 0.0, np.zeros(0), k).barrier_c[:len(names)]
    np.testing.assert_allclose(c_nominal - c_robust, expected, rtol=1e-9, atol=1e-12)


def test_estimator_estimates_the_payloads_torque_within_its_bound():
    """estimator: with a 2 kg payload the proxy's model lacks, the observer (fed the torque
    the driver commands: the command plus its gravity compensation) estimates the
    payload's gravity torque (Drake's, the simulated plant's less the model's) within its
    bound E; each row's margin is -w M^-1 r + sum_j |(w M^-1)_j| E_j."""
    config = _config(estimator=Estimator())
    bench = LcmBench(config=config, lcm=DrakeLcm("memq://"), q0=HOME, waypoints=(HOME, HOME),
                     times=(0.0, 1.0), boxes=BOXES, payload=("iiwa_link_7", 2.0, (0, 0, 0.1)))
    bench.run(1.0 - 0.005)
    proxy = bench.proxy
    estimator = proxy.parts.estimator
    assert estimator.horizon == config.period  # the rows read the status before's estimate
    used = estimator.get_estimate_output_port().Eval(proxy._estimator[0]).copy()
    bench.run(0.005)  # one more tick: its rows take `used`, then the estimator steps
    x = _still_state(bench)
    assert np.abs(x[N:]).max() < 0.1  # settled under the teleoperation's PD
    estimate = estimator.get_estimate_output_port().Eval(proxy._estimator[0])
    r, E = estimate[:N], estimate[N:]
    station = bench.station.plant
    station_context = station.CreateDefaultContext()
    station.SetPositions(station_context, bench.station.arm, x[:N])
    plant, context, Minv = _arm_at(x)
    tau_ext = (station.CalcGravityGeneralizedForces(station_context)
               - plant.CalcGravityGeneralizedForces(context))
    assert np.abs(tau_ext).max() > 5.0
    assert np.all(np.abs(tau_ext - r) <= E), (tau_ext, r, E)
    np.testing.assert_allclose(r, tau_ext, atol=0.05 * np.abs(tau_ext).max())
    # the margins the rows kept at the last tick: its state, the estimate before it
    W = _row_weights(plant, context) @ Minv
    r_used, E_used = used[:N], used[N:]
    assert not np.allclose(r_used, r)  # a step of the estimator after the rows
    expected = np.abs(W) @ E_used - W @ r_used
    margins = proxy.diagnostics().model_error
    names = [h.name for h in proxy.parts.barriers]
    np.testing.assert_allclose([margins[name] for name in names], expected, rtol=1e-9,
                               atol=1e-12)


@pytest.mark.parametrize("error", ["none", "torque_error", "estimator", "payload"])
def test_an_unknown_payload_breaks_the_nominal_proxy_and_each_model_error_holds(error):
    """3 kg at the hand that no model has, torque_only, the teleoperation through the table:
    the nominal rows let the hand below the table's barrier; a torque bound of the
    payload's weight at every joint, the observer (E_0 of that bound), or the payload set
    (up to 3.6 kg, its centre of mass within 5 cm of the true one) keep every barrier."""
    weight = 1.2 * PAYLOAD[1] * 9.81  # N m: the payload's torque, arm's reach ~1 m
    errors = {"none": {}, "torque_error": {"torque_error": TorqueError(bound=[weight])},
              "estimator": {"estimator": Estimator(initial_bound=[weight],
                                                   rate_bound=[10.0 * weight])},
              "payload": {"payload": Payload(frame="iiwa_link_7", mass_max=3.6,
                                             com_lower=[0.0, 0.0, 0.05],
                                             com_upper=[0.0, 0.0, 0.15])}}[error]
    bench = LcmBench(config=_config(**errors), lcm=DrakeLcm("memq://"), q0=HOME,
                     waypoints=THROUGH, times=(0.0, 1.5), boxes=BOXES, payload=PAYLOAD)
    bench.run(2.0)
    least = bench.min_barriers(*bench.station.log())
    statuses = np.array(bench.proxy.statuses)
    if error == "none":
        assert least["table"] < -5e-3, least
    else:
        assert min(least.values()) >= 0.0, least
        assert np.all(statuses == QpStatus.SOLVED)


def test_a_first_qp_that_fails_holds_the_braking_command():
    """A torque bound no effort limit can meet (118 N m at joint 7, whose limit is 40):
    every QP is infeasible; the proxy builds (the placeholder state before the first status
    is not checked), publishes the held braking command (the measured position, position
    mode) and flags the QP on the diagnostics."""
    config = _config("position_only", torque_error=TorqueError(bound=[118.0]))
    lcm = DrakeLcm("memq://")
    bench = LcmBench(config=config, lcm=lcm, q0=HOME, waypoints=(HOME, HOME), times=(0.0, 1.0),
                     boxes=BOXES)
    commands = []
    lcm.Subscribe(bench.proxy.parts.channels["command"],
                  lambda data: commands.append(lcmt_iiwa_command.decode(data)))
    bench.run(0.05)
    while lcm.HandleSubscriptions(0):
        pass
    assert len(commands) == bench.proxy.published >= 8
    assert set(bench.proxy.statuses) == {QpStatus.INFEASIBLE}
    first = bench.station.log()[1][0, :N]  # the arm where the first status found it
    for command in commands:
        np.testing.assert_allclose(command.joint_position, first, atol=1e-9)
    assert bench.proxy.diagnostics().held


def test_the_cone_program_drops_a_row_with_vanishing_coefficients_and_checks_it():
    """At a singular pose a row's u and cone coefficients vanish (1e-17, the table's row with
    the arm upright): left to the solver, its bound -c / |a| ~ -1e18 broke Clarabel
    (NumericalError, SOLVER_FAILED); it is checked at the answer instead."""
    socp = RobustSocp(num_controls=2, num_barriers=2, cone_dims=(2,), u_min=[-5.0, -5.0],
                      u_max=[5.0, 5.0])
    a = np.array([[1.0, 0.0], [1e-17, -2e-17]])
    c = np.array([-1.0, 37.0])  # u0 >= 1 + 0.5 t; the second holds for any bounded u, t
    coef = np.array([[0.5], [3e-17]])
    cones = [(np.eye(2), np.array([0.0, 1.0]))]  # t >= |u + (0, 1)|
    result, norms = socp.solve(a, c, coef, cones, u_nominal=[0.0, 0.0])
    assert result.status == QpStatus.SOLVED
    u = np.array(result.z)
    e = np.array([0.0, 1.0])
    assert a[0] @ u + c[0] - 0.5 * np.linalg.norm(u + e) >= -1e-7
    np.testing.assert_allclose(norms, [np.linalg.norm(u + e)])
    assert result.residual[1] > 1e15  # the dropped row, checked: it holds by far
