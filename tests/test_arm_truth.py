"""The arm scenario's measurements of what its model lacks (hocbf_drake.scenarios.arm): the
torque error the simulated arm truly had, against a payload's own wrench, and the check of the
estimator's stated bound along a run."""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from hocbf_drake.scenarios.arm import (
    PAYLOAD_FRAME,
    SWEEP,
    ArmConfig,
    estimate_check,
    estimate_steps,
    outcome,
    run,
    torque_error,
)

SHORT = ArmConfig(**{**SWEEP, "duration": 0.6})


def payload_torque(plant, x, vdot, mass, com):
    """The generalised force a point mass at `com` in PAYLOAD_FRAME puts on the arm moving with
    (x, vdot): `J_c^T m (g - a_c)`, a_c = J_c vdot + Jdot_c v (its own kinematics, not the
    arm's inverse dynamics)."""
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    frame, world = plant.GetFrameByName(PAYLOAD_FRAME), plant.world_frame()
    J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame, com,
                                                world, world)
    bias = plant.CalcBiasTranslationalAcceleration(context, JacobianWrtVariable.kV, frame, com,
                                                   world, world).reshape(3)
    return J.T @ (mass * (plant.gravity_field().gravity_vector() - (J @ vdot + bias)))


@pytest.mark.parametrize("delay_steps", [0, 1])
def test_the_torque_error_is_the_unknown_payloads_wrench_at_every_step(delay_steps):
    """A 3 kg payload no model has, the arm's damping as modelled: the torque error at every
    plant step equals the payload's wrench to 0.05 N m (the discrete plant's implicit damping
    and its step's kinematics); a control misaligned by one step would be off by the change
    of u between QPs. Without the payload it is below 0.05 N m."""
    com = np.array([0.03, -0.02, 0.15])
    for mass in (0.0, 3.0):
        config = dataclasses.replace(SHORT, filter="robust", payload_mass=mass,
                                     payload_com=tuple(com), payload_mass_max=4.0,
                                     delay_steps=delay_steps)
        result, parts, _ = run(config, nominal_margins=False)
        t, tau = torque_error(result, parts)
        assert t[0] == pytest.approx(0.002 + 0.005 * delay_steps)
        assert np.allclose(np.diff(t), 1e-3)
        x = result.x_fine[np.searchsorted(result.t_fine, t - 1e-9)]
        x_next = result.x_fine[np.searchsorted(result.t_fine, t + 1e-3 - 1e-9)]
        plant = parts["model"].plant
        expected = np.array([payload_torque(plant, xn, (xm[7:] - xn[7:]) / 1e-3, mass, com)
                             for xn, xm in zip(x, x_next, strict=True)])
        error = np.abs(tau - expected).max()
        assert error < 0.05
        if mass:
            assert np.abs(expected).max() > 10.0  # the payload's torque is not small
        # one step misaligned would be off by a jump of u between QPs: 10x the error here
        assert np.abs(np.diff(result.u, axis=0)).max() > 10.0 * error


def test_the_estimators_bound_holds_inside_its_statement_and_fails_outside():
    """The estimator filter with an unknown payload inside its statement (2 kg of at most 4):
    no plant step outside r +- E, a positive least slack; the same payload with the statement
    at 0.2 kg (E_0 and the rate bound ten times too small... for 2 kg): the check counts the
    steps where the bound fails."""
    inside = dataclasses.replace(SHORT, filter="estimator", payload_mass=2.0,
                                 payload_mass_max=4.0)
    result, parts, _ = run(inside, nominal_margins=False)
    check = estimate_check(result, parts)
    assert check["estimate_bound_failures"] == 0 and check["estimate_bound_slack"] > 0.0
    outside = dataclasses.replace(inside, payload_mass_max=0.2)
    result, parts, _ = run(outside, nominal_margins=False)
    check = estimate_check(result, parts)
    assert check["estimate_bound_failures"] > 10 and check["estimate_bound_slack"] < -1.0


def test_under_velocity_noise_the_estimators_bound_is_many_times_its_true_error():
    """benchmarks/noise_cost.py's finding, on a short run: with +-0.01 rad/s of velocity noise
    and an unknown 1.5 kg payload, the observer's bound holds at every step, and on the
    shoulder and elbow joints (1-4) its median is more than 5x the median of the error it
    truly makes; without noise the bound there is under 0.4 of it (0.28 to 0.34 since the
    bound covers the period the control chosen with it acts in, `MomentumObserver(horizon=)`;
    0.24 to 0.29 before)."""
    noisy = dataclasses.replace(SHORT, filter="estimator", payload_mass=1.5,
                                payload_mass_max=3.0, velocity_noise=0.01, noise_seed=3,
                                duration=1.0)
    medians = {}
    for name, config in (("noisy", noisy), ("clean", dataclasses.replace(noisy,
                                                                         velocity_noise=0.0))):
        result, parts, _ = run(config, nominal_margins=False)
        _, tau, r, bound = estimate_steps(result, parts)
        error = np.abs(tau - r)
        assert (error <= bound).all()
        medians[name] = np.median(bound, axis=0)[:4], np.median(error, axis=0)[:4]
    bound, error = medians["noisy"]
    assert (bound > 5.0 * error).all(), (bound, error)
    assert (2.5 * medians["clean"][0] < bound).all(), medians


def test_the_estimate_from_the_positions_holds_on_one_clock_and_fails_on_two():
    """The observer's momentum from the positions, under +-0.01 rad/s of velocity noise and an
    unknown 2 kg payload: with the plant's step and the filter's period binary (2^-10 s, 5
    2^-10 s: the campaign's) its bound holds at every plant step, and its bound is under 3/4
    of the velocity-based observer's (median, joints 1-4; measured 0.52 to 0.64, at twice
    the rate bound); with 1 ms and 5 ms the two
    clocks drift apart by an ulp (from t = 1 s here a sample sees the state a plant step
    late at every other period) and the bound fails."""
    base = dataclasses.replace(SHORT, filter="estimator", payload_mass=2.0,
                               payload_mass_max=3.0, velocity_noise=0.01, noise_seed=3,
                               duration=1.2, observer_momentum="positions", observer_rate=6.0)
    exact = dataclasses.replace(base, time_step=2.0**-10, dt=5 * 2.0**-10)
    result, parts, _ = run(exact, nominal_margins=False)
    check = estimate_check(result, parts)
    assert check["estimate_bound_failures"] == 0 and check["estimate_bound_slack"] > 0.0
    bound = np.median(estimate_steps(result, parts)[3], axis=0)[:4]
    velocity = dataclasses.replace(exact, observer_momentum="velocity", observer_rate=3.0)
    result, parts, _ = run(velocity, nominal_margins=False)
    assert (bound < 0.75 * np.median(estimate_steps(result, parts)[3], axis=0)[:4]).all()
    result, parts, _ = run(base, nominal_margins=False)
    check = estimate_check(result, parts)
    assert check["estimate_bound_failures"] > 10 and check["estimate_bound_slack"] < -1.0


def test_the_campaigns_gain_cap_costs_the_bound_two_fifths_and_uncapped_it_holds_too():
    """The robust campaign's noisy, delayed case (its estimator: the momentum from the
    positions, K_O at most 200 1/s): the bound holds at every plant step, capped and
    uncapped (K_O = inf, the one-period estimate, what `bound_optimal_gains` gives with no
    noise in the momentum); the cap costs its bound 1.41 times the uncapped one's (median
    per joint, t > 0.1 s; 1.14 before the jumps were bounded apart, 2026-12-21: the
    capped estimate carries each jump's bound over several periods). Before the bound
    covered the period the control chosen with it acts in (`MomentumObserver(horizon=)`),
    the uncapped bound failed here in the first periods, the first control's jump from
    rest. The campaign still caps K_O: uncapped, the bound failed in 108 of its 176 seed-0
    runs, by up to 21 N m, at the former rates; with the jumps bounded apart, by 0.005 N
    m at 5 plant steps in 2 of the first 8 noisy payload draws (seed 0, 2026-12-21)."""
    from hocbf_drake.scenarios.robust_campaign import OBSERVERS, draw_cases

    case = draw_cases(4)[3]  # 0+[0,4] kg, a one-period delay, +-0.01 rad/s of noise
    assert (case.delay_steps, case.velocity_noise) == (1, 0.01)
    assert OBSERVERS[True] == ("positions", 0.3, 200.0)
    capped = case.config("estimator", 0.3)
    assert capped.observer_gain == 200.0
    result, parts, _ = run(capped, nominal_margins=False)
    t, tau, r, bound = estimate_steps(result, parts)
    assert (np.abs(tau - r) <= bound).all()
    result, parts, _ = run(dataclasses.replace(capped, observer_gain=np.inf),
                           nominal_margins=False)
    _, tau, r, bound_inf = estimate_steps(result, parts)
    assert (np.abs(tau - r) <= bound_inf).all()  # measured: least slack 0.45 N m
    later = t > 0.1
    cost = np.median(bound[later], axis=0) / np.median(bound_inf[later], axis=0)
    assert ((cost > 1.3) & (cost < 1.5)).all()


def test_the_jumps_bounded_apart_are_the_payload_free_gain_and_a_payload_needs_them():
    """benchmarks/rate_bound_cost.py's findings, on 2 s runs of the campaign's noisy, delayed
    draws: payload-free (case 3, 0+[0,4] kg), the campaign's estimator (the jumps bounded
    apart, read at its own sample) tracks at less than half the former estimator's cost
    over the nominal filter (its rate bound covering the jumps, read a period late:
    measured 3.97 and 1.25, 1.69 without the mass bound: tests/test_mass_bound.py), both
    bounds holding; with the payload drawn (case 7, 4+[0,4]
    kg) its bound holds at every plant step, and the same observer without the jumps'
    bounds fails (at 1660 plant steps)."""
    from benchmarks.rate_bound_cost import estimator_config, tracking
    from hocbf_drake.scenarios.robust_campaign import draw_cases

    free = draw_cases(4, payload_scale=0.0)[3]
    assert free.payload_mass == 0.0 and free.delay_steps == 1 and free.velocity_noise > 0
    former, now = tracking(free, "former", 2.0), tracking(free, 1.0, 2.0)
    assert former[2] > 2.0 * now[2] and now[2] > 1.0, (former, now)
    assert former[4] == 0 and now[4] == 0
    loaded = draw_cases(8)[7]
    assert loaded.payload_mass > 0.0 and loaded.delay_steps == 1
    assert tracking(loaded, 1.0, 2.0)[4] == 0
    config = dataclasses.replace(estimator_config(loaded, 1.0, 2.0), observer_jumps=False)
    assert outcome(*run(config, nominal_margins=False))["estimate_bound_failures"] > 0
