"""The payload's mass bounded online from the estimate (issue 19): payload_mass_bound against
the plant's own dynamics with sampled payloads, its load_error by value, the observer's
bound along runs with and without a payload, the rows that read it, and bad input; and the
two terms of the observer's bound that the lighter jumps' bounds no longer hid: g's error
under the velocity noise, and a discrete plant's step."""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.tree import SpatialInertia

from hocbf_drake import MultibodyModel
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.multibody.numeric import payload_frame
from hocbf_drake.robust import (
    CONTROL_HISTORY,
    AdditiveError,
    EstimatedTorqueError,
    PayloadError,
    payload_mass_bound,
)
from hocbf_drake.systems.momentum_observer import MomentumObserver
from tests.test_payload_jumps import PERIOD, observed_bounds
from tests.test_robust_arm import (
    LINK7,
    _at,
    _in_ball,
    _rotational,
    accelerations,
    arm_barriers,
    payload_plant,
    states,
)

CENTRE, RADIUS = np.array([0.0, 0.0, 0.15]), 0.1
ERROR = PayloadError(LINK7, mass_max=6.0, com_lower=CENTRE - RADIUS, com_upper=CENTRE + RADIUS,
                     com_radius=RADIUS)


def near_waypoints(count, seed):
    """States about the arm scenario's waypoints: q within 0.2 rad, v within 0.5 rad/s."""
    from hocbf_drake.scenarios.arm import ArmConfig

    rng = np.random.default_rng(seed)
    waypoints = np.asarray(ArmConfig().waypoints, dtype=float)
    return [np.concatenate([waypoints[i % len(waypoints)] + rng.uniform(-0.2, 0.2, 7),
                            rng.uniform(-0.5, 0.5, 7)]) for i in range(count)]


def test_every_sampled_payload_is_within_the_mass_bound_its_torque_gives():
    """240 point masses of the set (to 6 kg, centre within 0.1 m of (0, 0, 0.15)) at 3 states
    about the arm scenario's waypoints and 2 controls each, and 80 at 2 states anywhere in
    the joints' range: the true torque error the payload puts on the arm (the plant with
    it against the model without, M (vdot_P - vdot_0)) bounds its mass at no less than
    the mass; where finite the bound is within a factor of it (not vacuous); a
    torque of 0 allows no mass, a large one any, and the bound grows with the torque (inf
    where the state tells nothing: a hand Jacobian whose least singular value is below
    the centre's uncertainty times |J_r|)."""
    model_plant = iiwa14_control_plant()
    model = MultibodyModel(plant=model_plant).model
    frame = payload_frame(model, ERROR)
    plant, body = payload_plant()
    context, model_context = plant.CreateDefaultContext(), model_plant.CreateDefaultContext()
    rng = np.random.default_rng(4)
    ratios = []
    for n, x in enumerate(near_waypoints(3, seed=9) + states(model_plant, 2, seed=9)):
        state = model.state_at(x)
        M = state.mass_matrix
        for u in (-model_plant.CalcGravityGeneralizedForces(_at(model_plant, x)),
                  rng.uniform(-20.0, 20.0, 7)):
            assert payload_mass_bound(state, ERROR, frame, u, 1e4) == np.inf
            bounds = [payload_mass_bound(state, ERROR, frame, u, b) for b in (0.1, 0.2, 0.4)]
            finite = [b for b in bounds if np.isfinite(b)]
            assert finite == sorted(set(finite)) and bounds[:len(finite)] == finite
            assert n >= 3 or finite  # about the waypoints the state tells something
            assert payload_mass_bound(state, ERROR, frame, u, 0.0) == (0.0 if finite
                                                                          else np.inf)
            model_vdot = accelerations(model_plant, model_context, x, u)
            for _ in range(40 if n < 3 else 20):
                mass = 6.0 * rng.uniform() ** 3  # light payloads too, whose bound is finite
                body.SetSpatialInertiaInBodyFrame(context, SpatialInertia.MakeFromCentralInertia(
                    mass, CENTRE + _in_ball(rng, RADIUS), _rotational(rng, 0.0)))
                tau = M @ (accelerations(plant, context, x, u) - model_vdot)
                bound = payload_mass_bound(state, ERROR, frame, u, float(np.linalg.norm(tau)))
                assert bound >= mass * (1.0 - 1e-9), (mass, bound)
                if mass > 0.05 and np.isfinite(bound):
                    ratios.append(mass / bound)
    # measured: the closest sample reaches 0.29 of its bound, the median 0.11 (the norms and
    # the centre's ball); finite for 65 payloads above 0.05 kg (heavier ones load the arm
    # more than s e / a: their bound is inf, which holds)
    assert max(ratios) > 0.2 and len(ratios) > 50, (max(ratios), len(ratios))


def test_load_error_takes_that_fraction_off_the_load_by_value():
    """m(b) = b / (L - a b): two torques give L and a at a state, and load_error eta gives b
    / ((1 - eta) L - a b), to 1e-9."""
    model_plant = iiwa14_control_plant()
    model = MultibodyModel(plant=model_plant).model
    frame = payload_frame(model, ERROR)
    x = states(model_plant, 1, seed=2)[0]
    state = model.state_at(x)
    u = -model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
    inverse = [1.0 / payload_mass_bound(state, ERROR, frame, u, b) for b in (0.5, 1.0)]
    load = (inverse[0] - inverse[1]) / (1.0 / 0.5 - 1.0)  # 1/m = L / b - a
    a = load / 1.0 - inverse[1]
    assert load > 0.0 and a > 0.0
    for eta in (0.01, 0.2):
        assert payload_mass_bound(state, ERROR, frame, u, 0.7, eta) == pytest.approx(
            0.7 / ((1.0 - eta) * load - a * 0.7), rel=1e-9)


def test_the_observer_s_mass_bound_frees_a_payload_free_run_and_keeps_a_payload():
    """benchmarks/rate_bound_cost.py's finding on 2 s runs of the campaign's delayed noisy
    draws: payload-free (case 3, 0+[0,4] kg) the observer's mass bound falls from 4 kg
    (never rising) to below 0.3 kg (measured 0.24; below 1 kg after 0.035 s) and the
    estimator's tracking over the nominal filter's falls from 1.69 without it to 1.25, every
    barrier and both bounds holding; with the payload drawn (case 7, 3.36 kg of 4+[0,4])
    the bound never falls below the payload."""
    from benchmarks.rate_bound_cost import estimator_config, tracking
    from hocbf_drake.scenarios.arm import outcome, run
    from hocbf_drake.scenarios.robust_campaign import draw_cases

    free = draw_cases(4, payload_scale=0.0)[3]
    fixed, bounded = tracking(free, "fixed", 2.0), tracking(free, 1.0, 2.0)
    assert fixed[2] > 1.5 and bounded[2] < 1.3 and bounded[2] > 1.0, (fixed, bounded)
    assert fixed[3] > -1e-3 and bounded[3] > -1e-3 and fixed[4] == bounded[4] == 0
    _, parts, _ = run(estimator_config(free, 1.0, 2.0), nominal_margins=False)
    masses = parts["estimate"][1][:, 14]
    assert masses[0] == 4.0 and (np.diff(masses) <= 0.0).all() and masses[-1] < 0.3
    assert parts["filter"].GetInputPort("torque_error_estimate").size() == 15
    loaded = draw_cases(8)[7]
    assert loaded.payload_mass > 3.0
    check = outcome(*run(estimator_config(loaded, 1.0, 2.0), nominal_margins=False))
    assert check["mass_bound_failures"] == 0 and check["estimate_bound_failures"] == 0
    assert loaded.payload_mass <= check["mass_bound_end"] <= 4.0


def test_the_rows_take_the_jumps_set_up_to_the_port_s_mass_bound():
    """EstimatedTorqueError(mass_bound=True): a port of 2 nv + 1 values whose last is mbar
    gives the cones of the set with mass_max = mbar (a bound above the set's own mass_max
    is the set's), and the estimate's own margin as without it."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    hocbfs = arm_barriers(mb)
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    x = states(mb.plant, 1, seed=3)[0]
    estimate = np.concatenate([np.full(7, 0.2), np.full(7, 0.5)])
    made = np.array([np.full(7, 1.0), np.linspace(-2.0, 2.0, 7)])

    def rows(error, value):
        source = mb.model.row_source(hocbfs, [], model_error=[error])
        return source(x, 0.0, np.zeros(0), k, {"torque_error_estimate": value,
                                               CONTROL_HISTORY: made})

    bounded = EstimatedTorqueError(jumps=ERROR, mass_bound=True)
    assert bounded.port_size(7) == 15 and EstimatedTorqueError(jumps=ERROR).port_size(7) == 14
    for mbar, expected in ((1.5, 1.5), (9.0, 6.0)):
        with_bound = rows(bounded, np.append(estimate, mbar))
        fixed = rows(EstimatedTorqueError(jumps=dataclasses.replace(ERROR, mass_max=expected)),
                     estimate)
        assert with_bound.model_error == pytest.approx(fixed.model_error, rel=1e-12)
        assert with_bound.cones()[0] == pytest.approx(fixed.cones()[0], rel=1e-12)
    small, full = (rows(bounded, np.append(estimate, m)).cones()[0] for m in (0.5, 6.0))
    assert (small < 0.5 * full).all()  # a lighter set, smaller jumps


def test_bad_mass_bound_input_is_named():
    model = MultibodyModel(plant=iiwa14_control_plant()).model
    base = dict(model=model, period=0.005, gain=50.0, rate_bound=1.0, initial_bound=10.0)
    damping = AdditiveError(0.0, on="torque", velocity_gain=0.1)
    with pytest.raises(ValueError, match=r"other_error=.* must be an AdditiveError on the "
                                         r"torque, beside jumps of a point mass"):
        MomentumObserver(**base, other_error=damping)  # no jumps
    with pytest.raises(ValueError, match=r"other_error=.*on='acceleration'"):
        MomentumObserver(**base, jumps=ERROR, other_error=AdditiveError(0.1))
    with pytest.raises(ValueError, match=r"jumps=.*inertia_max=0.01"):
        MomentumObserver(**base, jumps=dataclasses.replace(ERROR, inertia_max=0.01),
                         other_error=damping)
    for bad in (1.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ValueError, match=r"load_error=.* must be a number in \[0, 1\)"):
            MomentumObserver(**base, jumps=ERROR, other_error=damping, load_error=bad)
    for bad in (-1e-3, 0.01, float("nan")):
        with pytest.raises(ValueError, match=r"plant_step=.* must be a number of seconds in "
                                             r"\[0, period=0.005\]"):
            MomentumObserver(**base, plant_step=bad)
    with pytest.raises(ValueError, match=r"mass_bound=True bounds the mass of jumps' payload"):
        EstimatedTorqueError(mass_bound=True)
    observer = MomentumObserver(**base, jumps=ERROR, other_error=damping)
    assert observer.bounds_mass and observer.get_estimate_output_port().size() == 15
    assert not MomentumObserver(**base, jumps=ERROR).bounds_mass


def test_a_discrete_plant_s_step_adds_its_share_of_each_control_step():
    """plant_step h: at the update that reads a control step Delta u the bound grows by
    alpha (h / Delta) |B Delta u| over the same observer's without it (B = I: the iiwa's
    torques; h / 2 from the positions), by (1 - alpha) times that an update later, and not
    at the first control."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    x = np.concatenate([[0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0], np.zeros(7)])
    first, then = np.linspace(1.0, 7.0, 7), np.linspace(-3.0, 4.0, 7)
    alpha = 1.0 - np.exp(-50.0 * PERIOD)
    for form, shift in (("velocity", 0.2), ("positions", 0.1)):
        share = alpha * shift * np.abs(then - first)
        _, plain = observed_bounds(mb, x, (first, then), momentum_from=form)
        _, shifted = observed_bounds(mb, x, (first, then), momentum_from=form,
                                     plant_step=PERIOD / 5)
        assert shifted[0] == pytest.approx(plain[0], rel=1e-12)
        assert shifted[1] - plain[1] == pytest.approx(share, rel=1e-9)
        assert shifted[2] - plain[2] == pytest.approx((1.0 - alpha) * share, rel=1e-9)


def test_gamma_bounds_g_s_error_under_the_velocity_noise_and_joins_the_bound():
    """Gamma at a state bounds |g(q, v + d) - g(q, v)| for every d in the noise box (the
    corners and random points, 3 states), each joint's worst sample reaching half of it
    (the first-order part dominates: not vacuous); from the positions it adds alpha Gamma to
    the bound at the second update (the first estimate) at a fixed state, and nothing
    without noise."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    dv = 0.02
    observer = MomentumObserver(model=mb.model, period=PERIOD, gain=50.0, rate_bound=0.0,
                                initial_bound=1.0, velocity_noise_bound=dv)
    rng = np.random.default_rng(6)
    for x in states(mb.plant, 3, seed=12):
        gamma = observer._terms(x)[5]
        g = observer.momentum_terms(x)[1]
        reached = np.zeros(7)
        for _ in range(60):
            y = x.copy()
            y[7:] += dv * rng.choice([-1.0, 1.0], 7) * rng.uniform(0.5, 1.0, 7) ** 0.1
            moved = np.abs(observer.momentum_terms(y)[1] - g)
            assert np.all(moved <= gamma + 1e-12)
            reached = np.maximum(reached, moved / gamma)
        assert reached.min() > 0.5, reached
    x = np.concatenate([[0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0], np.full(7, 0.8)])
    u = np.zeros(7)
    _, plain = observed_bounds(mb, x, (u, u), momentum_from="positions")
    noisy, with_noise = observed_bounds(mb, x, (u, u), momentum_from="positions",
                                        velocity_noise_bound=dv)
    alpha = 1.0 - np.exp(-50.0 * PERIOD)
    assert with_noise[0] == pytest.approx(plain[0], rel=1e-12)
    assert with_noise[1] - plain[1] == pytest.approx(alpha * noisy._terms(x)[5],
                                                     rel=1e-9)


def test_with_the_jumps_light_the_two_terms_keep_the_bound(monkeypatch):
    """Payload-free, noisy, 11 kg known (case 13 of the payload-free draws, 2 s): with the
    mass bound the stated bound holds at every plant step (least slack +0.033 N m, the
    mass bound at 0.26 kg); without Gamma and the plant step's share (both zero) it fails
    (measured at 615 plant steps, by up to 0.12 N m; what the first payload-free campaign
    with the mass bound found: 19 of 48 runs), the mass bound having freed the jumps'
    bounds that hid them."""
    from benchmarks.rate_bound_cost import estimator_config
    from hocbf_drake.scenarios.arm import outcome, run
    from hocbf_drake.scenarios.robust_campaign import draw_cases

    case = draw_cases(14, payload_scale=0.0)[13]
    assert case.known == 11.0 and case.velocity_noise > 0 and case.delay_steps == 0
    config = estimator_config(case, 1.0, 2.0)
    kept = outcome(*run(config, nominal_margins=False))
    assert kept["estimate_bound_failures"] == 0 and kept["mass_bound_end"] < 0.5
    monkeypatch.setattr(MomentumObserver, "_step_shift", lambda self, B, step: 0.0 * step)
    kinetic = MomentumObserver._kinetic_terms  # dT/dq kept, Gamma zero
    monkeypatch.setattr(MomentumObserver, "_kinetic_terms",
                        lambda self, x: (kinetic(self, x)[0], np.zeros(7)))
    broken = outcome(*run(config, nominal_margins=False))
    assert broken["estimate_bound_failures"] > 50, broken["estimate_bound_failures"]
    assert broken["estimate_bound_slack"] < -0.05
