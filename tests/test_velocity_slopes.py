"""The sampled-data margin from each row's own slopes in v (SampledDataError(velocity_slopes=
"state"), issue 19): the slopes against central differences of the rows, the margin against
every sampled velocity error in its box, a stated curvature by value, the closed loop under
velocity noise, and bad input."""

import dataclasses

import numpy as np
import pytest
from pydrake.symbolic import Variable
from pydrake.trajectories import PiecewisePolynomial

from hocbf_drake import ClassK, MultibodyModel
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.multibody.barriers import PlantHOCBF
from hocbf_drake.multibody.numeric import PlantState
from hocbf_drake.robust import SampledDataError
from tests.test_robust_arm import HAND, K, arm_barriers, rows_with, states

DT = 0.005
S = Variable("s")


def slope_barriers(mb):
    """arm_barriers (its velocity limit has no slopes: relative degree 1), a point off a
    moving sphere, a power-family chain (q = 2) and a chain of a user's class-K function."""
    path = PiecewisePolynomial.CubicHermite(
        [0.0, 1.0], np.array([[0.5, 0.6], [0.3, 0.1], [0.2, 0.3]]),
        np.array([[0.2, -0.1], [-0.3, 0.2], [0.1, 0.1]]))
    cubic = ClassK.from_expression(S + S**3, S)
    return [*arm_barriers(mb),
            mb.point_outside_sphere_hocbf(HAND, center=path, radius=0.1, class_k=K,
                                          name="moving ball"),
            mb.point_half_space_hocbf(HAND, normal=[0, -1, 0], plane_point=[0, 0.6, 0],
                                      class_k=[ClassK.power(3.0, 2.0), ClassK.power(5.0, 2.0)],
                                      name="wall, power"),
            mb.point_half_space_hocbf("iiwa_link_4", normal=[1, 0, 0], plane_point=[-0.5, 0, 0],
                                      class_k=[cubic, cubic], name="behind, cubic")]


def c_of(mb, hocbfs, x, t=0.0):
    """Each row's c at x (no model error): the rows' own code, at u = 0."""
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    return mb.model.row_source(hocbfs, [])(x, t, np.zeros(0), k).barrier_c


def slopes_at(source, model, hocbfs, x, t=0.0):
    """The source's dc/dv at x (rows x nv) from its rows' w and psi."""
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    state = model.state_at(x, t)
    rows = [h.row_at(state, k[source._slices[i]]) for i, h in enumerate(hocbfs)]
    psi = [value for row in rows for value in row[0]]
    return source._velocity_slopes(state, np.array([row[3] for row in rows]), psi, k), state


@pytest.fixture(scope="module")
def arm():
    plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=plant)
    return plant, mb, slope_barriers(mb)


def test_the_rows_slopes_in_v_equal_central_differences_of_the_rows(arm):
    """At 6 states: every row's slopes equal central differences of its c (step 1e-4 in
    each v_j) within the one-sided step's own error, h_j / 2 |d^2 c / dv_j^2| (the second
    difference; the margin adds it), and 1e-8 of the row's largest; through the arrays
    (power chains, linear or not) and the per-row route (the user's class-K); the velocity
    limit (degree 1) has none (NaN)."""
    plant, mb, hocbfs = arm
    error = SampledDataError(period=DT, velocity_slopes="state", samples=4)
    source = mb.model.row_source(hocbfs, [], model_error=[error])
    rows = [i for i, h in enumerate(hocbfs) if h.relative_degree == 2]
    assert len(rows) == len(hocbfs) - 1
    for x in states(plant, 6, seed=21):
        G, state = slopes_at(source, mb.model, hocbfs, x)
        h = state.velocity_sweep()[2]
        C, second = np.empty_like(G), np.empty_like(G)
        c0 = c_of(mb, hocbfs, x)
        for j in range(7):
            step = np.zeros(14)
            step[7 + j] = 1e-4
            up, down = c_of(mb, hocbfs, x + step), c_of(mb, hocbfs, x - step)
            C[:, j], second[:, j] = (up - down) / 2e-4, (up - 2.0 * c0 + down) / 1e-8
        assert np.isnan(G[6]).all()
        scale = np.abs(C[rows]).max(axis=1, keepdims=True)
        tolerance = 0.5 * h * np.abs(second[rows]) * 1.01 + 1e-8 * scale
        assert (np.abs(G[rows] - C[rows]) <= tolerance).all()


def test_a_force_element_that_reads_v_is_swept_with_the_rest():
    """A spring-damper from the world to link 7 besides gravity: the sweep takes the force
    elements at every step (not only the joints' damping), and the hand's row still equals
    central differences of its c (as above)."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import LinearSpringDamper

    from hocbf_drake.multibody.arms import add_iiwa14

    plant = MultibodyPlant(time_step=0.0)
    add_iiwa14(plant)
    plant.AddForceElement(LinearSpringDamper(
        plant.world_body(), [0.3, 0.0, 0.8], plant.GetBodyByName("iiwa_link_7"), [0, 0, 0],
        0.5, 200.0, 400.0))
    plant.Finalize()
    with_spring, without = MultibodyModel(plant=plant), MultibodyModel(
        plant=iiwa14_control_plant())
    assert with_spring.model._damping_slopes is None  # not gravity alone
    assert without.model._damping_slopes is not None
    G = {}
    for name, mb in (("with", with_spring), ("without", without)):
        hocbfs = [mb.point_half_space_hocbf(HAND, normal=[0, 0, 1], plane_point=[0, 0, 0.1],
                                            class_k=K, name="table")]
        source = mb.model.row_source(hocbfs, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state", samples=2)])
        G[name] = [slopes_at(source, mb.model, hocbfs, x)[0][0]
                   for x in states(plant, 3, seed=25)]
    mb = with_spring
    hocbfs = [mb.point_half_space_hocbf(HAND, normal=[0, 0, 1], plane_point=[0, 0, 0.1],
                                        class_k=K, name="table")]
    for x, g, g_without in zip(states(plant, 3, seed=25), G["with"], G["without"], strict=True):
        C = np.empty(7)
        for j in range(7):
            step = np.zeros(14)
            step[7 + j] = 1e-4
            C[j] = (c_of(mb, hocbfs, x + step)[0] - c_of(mb, hocbfs, x - step)[0]) / 2e-4
        assert np.abs(g - C).max() <= 1e-6 * np.abs(C).max()
        assert np.abs(g_without - C).max() > 1e-2 * np.abs(C).max()  # the spring's part


def test_the_sweep_of_one_arm_of_two_moves_that_arm_s_velocities():
    """Two iiwas in one plant, the model the second's (its v at 7..13 of the plant's): the
    sweep steps that arm's velocities, and its hand's and joint's rows' slopes equal central
    differences of their c (as above); the first arm's velocities are left as they were."""
    from tests.test_multibody_numeric import two_arms

    plant, second = two_arms()
    mb = MultibodyModel(plant=plant, model_instance=second)
    hocbfs = [*mb.joint_limit_hocbfs("iiwa_joint_2", class_k=K),
              mb.point_half_space_hocbf(HAND, normal=[0, 0, 1], plane_point=[0, 0, 0.1],
                                        class_k=K, name="table")]
    source = mb.model.row_source(hocbfs, [], model_error=[SampledDataError(
        period=DT, velocity_slopes="state", samples=2)])
    first = plant.GetModelInstanceByName("iiwa14")
    context = mb.model._context
    plant.SetVelocities(context, first, np.full(7, 0.3))
    for x in states(iiwa14_control_plant(), 3, seed=27):
        G, _ = slopes_at(source, mb.model, hocbfs, x)
        C = np.empty_like(G)
        for j in range(7):
            step = np.zeros(14)
            step[7 + j] = 1e-4
            C[:, j] = (c_of(mb, hocbfs, x + step) - c_of(mb, hocbfs, x - step)) / 2e-4
        assert np.abs(G - C).max() <= 1e-6 * np.abs(C).max()
        assert np.array_equal(plant.GetVelocities(context, first), np.full(7, 0.3))


def test_the_state_margin_covers_every_sampled_velocity_error_and_is_nearly_attained(arm):
    """Over |dv_j| <= T a_j + e_v (2000 draws and every vertex): no row falls by more than its
    v part, which the worst vertex reaches to within dv^T H dv + the steps' term; the
    velocity limit keeps L_v . dv (stated L_q = 0, so the margin is the v part alone)."""
    plant, mb, hocbfs = arm
    names = [h.name for h in hocbfs]
    L = {name: (np.zeros(7), np.full(7, 50.0)) for name in names}
    a, e_v = np.linspace(1.0, 3.0, 7), 0.01
    error = SampledDataError(period=DT, velocity_error=e_v, acceleration_bound=a, lipschitz=L,
                             velocity_slopes="state", samples=8)
    source = mb.model.row_source(hocbfs, [], model_error=[error])
    H = source.curvature(error)
    dv = DT * a + e_v
    rng = np.random.default_rng(4)
    vertices = np.array(list(np.ndindex(*(2,) * 7))) * 2.0 - 1.0
    for x in states(plant, 2, seed=22):
        margin = rows_with(mb, hocbfs, [error], x).model_error
        _, state = slopes_at(source, mb.model, hocbfs, x)
        h = state.velocity_sweep()[2]
        c0 = c_of(mb, hocbfs, x)
        draws = np.vstack([rng.uniform(-1.0, 1.0, (2000, 7)), vertices]) * dv
        falls = np.array([c0 - c_of(mb, hocbfs, np.concatenate([x[:7], x[7:] + d]))
                          for d in draws])
        rows = [i for i in range(len(hocbfs)) if i != 6]
        assert (falls[:, rows] <= margin[rows] + 1e-9).all()
        slack = margin[rows] - falls[-len(vertices):, rows].max(axis=0)
        second = np.einsum("rij,i,j->r", H[rows], dv, dv) + 0.5 * (
            h * np.diagonal(H[rows], axis1=1, axis2=2)) @ dv
        assert (slack <= second + 1e-9).all()
        assert margin[6] == pytest.approx(50.0 * dv.sum(), rel=1e-12)


def test_a_stated_curvature_is_the_margin_s_second_order_term(arm):
    """curvature = 0: the v part is sum_j |dc/dv_j| dv_j (central differences of the rows);
    curvature = 3 everywhere: it grows by exactly 3/2 (sum dv)^2 + 3/2 h . dv."""
    plant, mb, hocbfs = arm
    names = [h.name for h in hocbfs]
    L = {name: (np.zeros(7), np.zeros(7)) for name in names}
    dv = 0.02

    def margin(value):
        error = SampledDataError(period=DT, velocity_error=dv, acceleration_bound=0.0,
                                 lipschitz=L, velocity_slopes="state",
                                 curvature={name: np.full((7, 7), value) for name in names})
        return rows_with(mb, hocbfs, [error], x).model_error

    x = states(plant, 1, seed=23)[0]
    C = np.empty((len(hocbfs), 7))
    for j in range(7):
        step = np.zeros(14)
        step[7 + j] = 1e-4
        C[:, j] = (c_of(mb, hocbfs, x + step) - c_of(mb, hocbfs, x - step)) / 2e-4
    rows = [i for i in range(len(hocbfs)) if i != 6]
    flat, curved = margin(0.0), margin(3.0)
    np.testing.assert_allclose(flat[rows], np.abs(C[rows]).sum(axis=1) * dv, rtol=1e-6)
    h = PlantState.SLOPE_STEP * np.maximum(1.0, np.abs(x[7:]))
    np.testing.assert_allclose(curved[rows] - flat[rows],
                               1.5 * (7 * dv) ** 2 + 1.5 * h.sum() * dv, rtol=1e-9)
    assert flat[6] == curved[6] == 0.0  # the velocity limit: L_v . dv with L_v = 0


def test_without_velocity_error_or_acceleration_there_is_no_sweep_and_no_v_part(arm,
                                                                                monkeypatch):
    """dv = T a + e_v = 0 (no noise, acceleration_bound 0): the margin is L_q . dq alone, by
    hand, and the state's velocities are not swept (what the update does not pay)."""
    plant, mb, hocbfs = arm
    names = [h.name for h in hocbfs]
    L = {name: (np.full(7, 2.0 + i), np.full(7, 40.0)) for i, name in enumerate(names)}
    error = SampledDataError(period=DT, acceleration_bound=0.0, lipschitz=L,
                             velocity_slopes="state",
                             curvature={name: np.ones((7, 7)) for name in names})
    source = mb.model.row_source(hocbfs, [], model_error=[error])
    x = states(plant, 1, seed=26)[0]
    swept = []
    original = PlantState.velocity_sweep
    monkeypatch.setattr(PlantState, "velocity_sweep",
                        lambda state: swept.append(state) or original(state))
    k = np.concatenate([h.class_k_defaults for h in hocbfs])
    margin = source(x, 0.0, np.zeros(0), k).model_error
    assert swept == []
    dq = DT * np.abs(x[7:])
    np.testing.assert_allclose(margin, [L[name][0] @ dq for name in names], rtol=1e-12)
    # nor is its curvature estimated when the source is built (it would be unused)
    mb.model.row_source(hocbfs, [], model_error=[dataclasses.replace(error, curvature=None)])
    assert swept == []


def test_the_estimated_curvature_covers_the_rows_second_derivatives_elsewhere(arm):
    """Estimated from the default 48 states: |d^2 c / dv_i dv_j| by second central
    differences of the rows at 2 other states is within it (an estimate, checked out of its
    sample: measured at most 0.91 of it; from 8 states it falls short, up to 3.4x)."""
    plant, mb, hocbfs = arm
    error = SampledDataError(period=DT, velocity_slopes="state")
    H = mb.model.row_source(hocbfs, [], model_error=[error]).curvature(error)
    e = 1e-3 * np.eye(14)[7:]
    for x in states(plant, 2, seed=24):
        for i in range(7):
            for j in range(i, 7):
                second = (c_of(mb, hocbfs, x + e[i] + e[j]) - c_of(mb, hocbfs, x + e[i] - e[j])
                          - c_of(mb, hocbfs, x - e[i] + e[j])
                          + c_of(mb, hocbfs, x - e[i] - e[j])) / 4e-6
                rows = [r for r in range(len(hocbfs)) if r != 6]
                assert (np.abs(second[rows]) <= H[rows, i, j] + 1e-6).all()


def test_under_velocity_noise_the_state_slopes_track_as_the_nominal_filter_and_stay_safe():
    """The campaign's noisy case 1 with its payload known (noise-only rows), 3 s: the rows'
    own slopes track at 1.02x the nominal filter (L_v: 1.75x), and neither leaves the set."""
    from benchmarks.noise_cost import noise_only
    from hocbf_drake.scenarios.arm import outcome, run
    from hocbf_drake.scenarios.robust_campaign import draw_cases

    case = draw_cases(2)[1]
    assert case.velocity_noise == 0.01 and case.delay_steps == 0
    tracking = {}
    for name, slopes in (("nominal", "state"), ("robust", "lipschitz"), ("robust", "state")):
        config = dataclasses.replace(noise_only(case.config(name, 3.0), case),
                                     velocity_slopes=slopes)
        result = outcome(*run(config, nominal_margins=False))
        assert result["violations"] == 0 and result["min_barrier"] > 0.0
        tracking[name, slopes] = result["tracking_rms"]
    nominal = tracking["nominal", "state"]
    assert tracking["robust", "state"] / nominal < 1.1  # measured 1.024
    assert tracking["robust", "lipschitz"] / nominal > 1.5  # measured 1.754


BAD = {
    "an unknown slopes mode": (lambda mb, h: SampledDataError(period=DT, velocity_slopes="v"),
                               "velocity_slopes='v' must be"),
    "a curvature without the state's slopes": (
        lambda mb, h: SampledDataError(period=DT, curvature={}), "curvature= is read only"),
    "a curvature of no row": (
        lambda mb, h: mb.model.row_source(h, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state",
            curvature={**{r.name: np.zeros((7, 7)) for r in h}, "elbow": np.zeros((7, 7))})]),
        r"curvature names \['elbow'\]"),
    "a row without a curvature": (
        lambda mb, h: mb.model.row_source(h, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state", curvature={h[0].name: np.zeros((7, 7))})]),
        "curvature has no entry for"),
    "a negative curvature": (
        lambda mb, h: mb.model.row_source(h, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state",
            curvature={r.name: -np.ones((7, 7)) for r in h})]), "must be finite values >= 0"),
    "a curvature of the wrong size": (
        lambda mb, h: mb.model.row_source(h, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state", curvature={r.name: np.ones(7) for r in h})]),
        "has 7 entries; the model has 49"),
    "bias slopes that are not a function": (
        lambda mb, h: PlantHOCBF(mb.model, lambda state: (0.0, np.zeros(7), 0.0),
                                 relative_degree=2, class_k=K, name="b", bias_slopes=[0.0]),
        r"bias_slopes=\[0.0\] must be a function, 0 or None"),
}


def test_an_arm_behind_its_driver_is_refused_the_state_slopes_and_the_estimates():
    """The sweep takes the plant's own forces, not a driver's torque (its damping gains read
    v), so the source refuses the state slopes when built, naming the model's state; and a
    driver whose torque reads run-time parameters (its 'driver' group) cannot be sampled
    for the constants' estimate: it is told to state them."""
    from hocbf_drake.multibody.drive import DrivenMultibodyModel

    mb = DrivenMultibodyModel(plant=iiwa14_control_plant(), mode="position")
    hocbfs = mb.joint_limit_hocbfs("iiwa_joint_2", class_k=K, margin=0.01)
    stated = {"lipschitz": {h.name: (np.ones(7), np.ones(7)) for h in hocbfs},
              "curvature": {h.name: np.ones((7, 7)) for h in hocbfs}}
    with pytest.raises(ValueError, match="velocity_slopes='state' sweeps the plant's own "
                       r"forces in v; the model .* adds its own \(DrivenPlantState\)"):
        mb.model.row_source(hocbfs, [], model_error=[SampledDataError(
            period=DT, velocity_slopes="state", **stated)])
    with pytest.raises(ValueError, match=r"reads the run-time parameters \['driver'\]: state "
                       "lipschitz="):
        mb.model.row_source(hocbfs, [], model_error=[SampledDataError(period=DT)])


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_slope_statements_are_refused_by_name(case, arm):
    _, mb, hocbfs = arm
    build, message = BAD[case]
    with pytest.raises(ValueError, match=message):
        build(mb, hocbfs[:5])


def test_an_arm_config_s_slopes_mode_is_checked():
    from hocbf_drake.scenarios.arm import ArmConfig

    with pytest.raises(ValueError, match=r"ArmConfig\.velocity_slopes='exact' must be"):
        ArmConfig(velocity_slopes="exact")
