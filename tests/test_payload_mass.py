"""A point mass of unknown mass at a known point: the exact robust rows (issue 19).

PayloadError with a one-point box and no inertia: each row's margin is the
worst mass's move (robust.payload_mass_terms, robust.mass_worst_case), the
program keeps every row for every mass with two rotated cones per row in
play (socp.MassSocp), and check_model_error maximises each row's least value
over the masses. The plant with the payload (Drake's own dynamics) is the
judge throughout, never the rows' code.
"""

import numpy as np
import pytest
from pydrake.multibody.tree import RotationalInertia, SpatialInertia
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from hocbf_drake import MultibodyModel
from hocbf_drake.multibody.arms import iiwa14_control_plant
from hocbf_drake.robust import (
    AdditiveError,
    PayloadError,
    SampledDataError,
    check_model_error,
    lukacs_cones,
    mass_polynomials,
    mass_worst_case,
)
from hocbf_drake.socp import MassSocp, RobustSocp
from hocbf_drake.systems.controller import HocbfClfController
from tests.test_robust_arm import (
    AT_REST,
    LINK7,
    _at,
    accelerations,
    arm_barriers,
    assert_a_nan_state_is_held,
    payload_plant,
    refusal_at,
    row_gradients,
    rows_with,
    states,
)

CENTRE, MASS = np.array([0.02, -0.01, 0.12]), 6.0
POINT = PayloadError(LINK7, mass_max=MASS, com_lower=CENTRE, com_upper=CENTRE)


def moves(plant, body, x, u, masses, base):
    """Per mass, the true change of every arm_barriers row's derivative (the plant with
    the mass at CENTRE against the model without): masses x rows."""
    context = plant.CreateDefaultContext()
    w = row_gradients(iiwa14_control_plant(), x)
    out = []
    for m in masses:
        body.SetSpatialInertiaInBodyFrame(context, SpatialInertia.MakeFromCentralInertia(
            float(m), CENTRE, RotationalInertia(0.0, 0.0, 0.0)))
        out.append(w @ (accelerations(plant, context, x, u) - base))
    return np.array(out)


def test_the_margin_is_the_worst_mass_and_that_mass_attains_it():
    """3 states x 3 controls in the effort limits: no mass of 80 sampled in (0, 6] kg moves a
    row by more than its
    margin, the mass the margin names moves it by exactly the margin (1e-9), and the
    certified cone bound of the same set is never below it and above it somewhere."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    hocbfs = arm_barriers(mb)
    plant, body = payload_plant()
    model_context = model_plant.CreateDefaultContext()
    certified = PayloadError(LINK7, mass_max=MASS, com_lower=CENTRE, com_upper=CENTRE,
                             inertia_max=1e-12)  # the same set as far as any row can tell
    rng = np.random.default_rng(21)
    attained, looser = 0, 0.0
    for x in states(model_plant, 3, seed=22):
        rows = rows_with(mb, hocbfs, [POINT], x)
        assert rows.layout.point_mass and not rows.layout.cone_dims
        k, G, g0 = rows.mass()
        cone_rows = rows_with(mb, hocbfs, [certified], x)
        coef, cones = cone_rows.cones()
        gravity = -model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
        limit = model_plant.GetEffortUpperLimits()  # the plant clamps u to it
        for u in (gravity, np.clip(gravity + rng.uniform(-30, 30, 7), -limit, limit),
                  rng.uniform(-limit, limit)):
            worst, s = mass_worst_case(k, G @ u + g0)
            margin = rows.model_error + worst
            base = accelerations(model_plant, model_context, x, u)
            sampled = moves(plant, body, x, u, rng.uniform(1e-6, MASS, 80), base)
            assert np.all(sampled >= -margin - 1e-9)
            named = moves(plant, body, x, u, np.maximum(MASS * s, 1e-12), base)
            np.testing.assert_allclose(-named[np.arange(len(s)), np.arange(len(s))], margin,
                                       atol=1e-9)
            attained += int(np.count_nonzero(margin > 0.1))
            cone_margin = cone_rows.model_error + coef @ [np.linalg.norm(E @ u + e)
                                                          for E, e in cones]
            assert np.all(cone_margin >= margin - 1e-9)
            looser = max(looser, float(np.max(cone_margin - margin)))
    assert attained > 10  # margins that matter were attained, not only zeros
    assert looser > 0.5  # measured: up to 17 to 54 per row, where the worst mass keeps 0


def full_program(a, c, polynomials, u_nom, u_min, u_max):
    """The program with every row in play (each row's two cones), built here: its u."""
    D, P, p = polynomials
    nb, q = a.shape
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(q + 2 * nb, "z")
    prog.AddQuadraticCost(2.0 * np.eye(q), -2.0 * u_nom, z[:q], is_convex=True)
    prog.AddBoundingBoxConstraint(u_min, u_max, z[:q])
    G = np.zeros((nb, 4, q + 2 * nb))
    G[:, :, :q] = a[:, None, :] * D[None, :, None] - P
    A, b = lukacs_cones(G, c[:, None] * D[None, :] - p,
                        q + np.arange(2 * nb).reshape(nb, 2))
    for A_k, b_k in zip(A.reshape(-1, 3, q + 2 * nb), b.reshape(-1, 3), strict=True):
        prog.AddRotatedLorentzConeConstraint(A_k, b_k, z)
    result = ClarabelSolver().Solve(prog)
    assert result.is_success()
    return result.GetSolution(z[:q])


def test_the_filter_keeps_every_row_for_every_mass_and_binds_where_it_must():
    """The controller with the point mass solves a MassSocp: at 12 states, under nominal
    controls that some mass makes unsafe, every row holds for every sampled mass and the
    mass its margin names (1e-7); an active row is met with equality by that mass (exact:
    nothing kept beyond the worst mass); the answer is the full program's (every row's
    cones, 1e-5); a nominal control safe for every mass passes through unsolved; the
    diagnostics' margin is the worst mass's at the answer; a NaN state is NON_FINITE."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    hocbfs = arm_barriers(mb)
    controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.005,
                                    use_nominal_control=True, check_initial_state=False,
                                    model_error=POINT, infeasibility_policy="hold")
    assert isinstance(controller.socp, MassSocp)
    plant, body = payload_plant()
    model_context = model_plant.CreateDefaultContext()
    context = controller.CreateDefaultContext()
    rng = np.random.default_rng(23)
    bound = (mb.model.u_min, mb.model.u_max)
    tight, passed = 0, 0
    for x in states(model_plant, 12, seed=24):
        u_nom = np.clip(-model_plant.CalcGravityGeneralizedForces(_at(model_plant, x))
                        + rng.uniform(-50.0, 50.0, 7), 0.95 * bound[0], 0.95 * bound[1])
        controller.get_state_input_port().FixValue(context, x)
        controller.get_nominal_control_input_port().FixValue(context, u_nom)
        values = controller.EvalUniquePeriodicDiscreteUpdate(context)
        u = values.get_vector(0).value()
        diagnostics = controller.layout.unpack(values.get_vector(1).value())
        assert diagnostics.status == 0
        rows = rows_with(mb, hocbfs, [POINT], x)
        k, G, g0 = rows.mass()
        worst, s = mass_worst_case(k, G @ u + g0)
        np.testing.assert_allclose(list(diagnostics.model_error.values()),
                                   rows.model_error + worst, rtol=1e-9, atol=1e-12)
        nominal_rows = rows.barrier_a @ u + rows.barrier_c
        base = accelerations(model_plant, model_context, x, u)
        true = nominal_rows + moves(plant, body, x, u, rng.uniform(1e-6, MASS, 40), base)
        assert true.min() >= -1e-7
        named = nominal_rows + np.diag(moves(plant, body, x, u, np.maximum(MASS * s, 1e-12),
                                             base))
        assert named.min() >= -1e-7
        active = np.array(list(diagnostics.active.values()))
        if active.any():
            assert np.abs(named[active]).max() <= 1e-5 * (1 + np.abs(rows.barrier_a).max())
            tight += int(active.sum())
            np.testing.assert_allclose(u, full_program(rows.barrier_a, rows.barrier_c,
                                                       mass_polynomials(k, G, g0), u_nom,
                                                       *bound), atol=1e-5)
        else:
            np.testing.assert_allclose(u, u_nom, atol=1e-12)
            assert diagnostics.solver == "active_set"
            passed += 1
    assert tight >= 3 and passed >= 1  # measured: 6 active rows, 6 passed through
    assert_a_nan_state_is_held(controller, context, states(model_plant, 1, seed=25)[0])


def test_the_check_finds_the_best_control_for_the_worst_mass():
    """check_model_error with the point mass: 6 kg holds at three states; 400 kg fails at
    rest, each failure's best value is no worse than the best of 400 sampled controls (their
    least value over the masses, from mass_worst_case) and its margin is the worst mass's."""
    model_plant = iiwa14_control_plant()
    mb = MultibodyModel(plant=model_plant)
    hocbfs = arm_barriers(mb)
    X = [np.concatenate([[0.0, 1.1, 0.0, -1.2, 0.0, 1.2, 0.0], np.zeros(7)]),
         *states(model_plant, 2, seed=26)]
    assert check_model_error(mb.model, hocbfs, POINT, X).holds
    heavy = PayloadError(LINK7, mass_max=400.0, com_lower=CENTRE, com_upper=CENTRE)
    result = check_model_error(mb.model, hocbfs, heavy, X[:1])
    assert not result.holds
    rng = np.random.default_rng(27)
    names = [h.name for h in hocbfs]
    for failure in result.failures:
        i = names.index(failure["hocbf"])
        rows = rows_with(mb, hocbfs, [heavy], np.asarray(failure["x"]))
        k, G, g0 = rows.mass()
        a, c = rows.barrier_a[i], rows.barrier_c[i]
        U = rng.uniform(mb.model.u_min, mb.model.u_max, (400, 7))
        least = U @ a + c - mass_worst_case(k, U @ G[i].T + g0[i])[0]
        assert least.max() <= failure["best"] + 1e-6 and failure["best"] < 0.0
        assert failure["margin"] > 0.0


@pytest.mark.parametrize("others, program", [
    ([], MassSocp),
    ([SampledDataError(period=0.005, velocity_error=0.01, acceleration_bound=np.zeros(7))],
     MassSocp),
    ([AdditiveError(1.0, on="acceleration")], MassSocp),
    ([AdditiveError(1.0, on="torque")], RobustSocp),  # the torque acts through M_P
    ([PayloadError(LINK7, mass_max=1.0, com_lower=CENTRE - 0.05, com_upper=CENTRE + 0.05)],
     RobustSocp),
])
def test_the_exact_rows_are_taken_where_they_are_exact(others, program):
    """One point mass beside errors that add to its move exactly (an acceleration error, a
    sampled-data margin) gets the exact rows; beside a torque error (its effect goes
    through the payload's mass matrix) or a second payload, the certified cones."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    controller = HocbfClfController(model=mb.model, hocbfs=arm_barriers(mb), dt=0.005,
                                    use_nominal_control=True, check_initial_state=False,
                                    model_error=[POINT, *others])
    assert type(controller.socp) is program


def test_the_worst_mass_is_the_maximum_over_a_fine_grid_of_masses():
    """mass_worst_case against f on 200001 values of s in [0, 1], for rows of mixed, positive,
    negative and zero terms, with k that has zeros (a singular A) or not: equal to 1e-9 and
    never below the grid's maximum; the s it names gives that value."""
    rng = np.random.default_rng(28)
    s = np.linspace(0.0, 1.0, 200001)
    for k in (np.array([0.5, 2.0, 9.0]), np.array([0.0, 0.0, 4.0]), np.zeros(3),
              np.array([30.0, 30.0, 30.0])):
        g = np.vstack([rng.normal(size=(40, 3)), np.abs(rng.normal(size=(3, 3))),
                       -np.abs(rng.normal(size=(3, 3))), np.zeros((1, 3))])
        f = (g[:, None, :] * (s[None, :, None] / (1.0 + s[None, :, None] * k))).sum(axis=2)
        worst, where = mass_worst_case(k, g)
        grid = np.maximum(f.max(axis=1), 0.0)
        assert np.all(worst >= grid - 1e-12)
        np.testing.assert_allclose(worst, grid, atol=1e-9)
        at = (g * (where[:, None] / (1.0 + where[:, None] * k))).sum(axis=1)
        np.testing.assert_allclose(at, worst, atol=1e-12)
        assert np.all((where >= 0.0) & (where <= 1.0))


def test_the_two_cones_hold_exactly_where_the_cubic_is_nonnegative_on_0_1():
    """lukacs_cones: for 60 random cubics, some (y1, y2) meets both cones (Clarabel) exactly
    when the cubic's least value on [0, 1] (a fine grid) is >= 0; cubics within 1e-6 of 0
    are left out as the solver's tolerance."""
    rng = np.random.default_rng(29)
    s = np.linspace(0.0, 1.0, 100001)
    seen = {True: 0, False: 0}
    for _ in range(60):
        coefficients = rng.normal(size=4)
        least = np.polynomial.polynomial.polyval(s, coefficients).min()
        if abs(least) < 1e-6:
            continue
        prog = MathematicalProgram()
        y = prog.NewContinuousVariables(2, "y")
        A, b = lukacs_cones(np.zeros((1, 4, 2)), coefficients[None], [[0, 1]])
        for A_k, b_k in zip(A[0], b[0], strict=True):
            prog.AddRotatedLorentzConeConstraint(A_k, b_k, y)
        feasible = ClarabelSolver().Solve(prog).is_success()
        assert feasible == (least > 0.0)
        seen[feasible] += 1
    assert seen[True] >= 5 and seen[False] >= 5


@pytest.mark.parametrize("payload, program", [
    (PayloadError(LINK7, mass_max=400.0, com_lower=CENTRE, com_upper=CENTRE), MassSocp),
    (PayloadError(LINK7, mass_max=400.0, com_lower=CENTRE - 0.05, com_upper=CENTRE + 0.05),
     RobustSocp),
])
def test_a_payload_too_heavy_at_the_initial_state_is_refused_naming_the_row(payload, program):
    """400 kg at rest: no torque in the effort limits keeps the hand above the table for the
    worst payload. The refusal names each row the check finds (the table's, and with the
    certified cones the velocity limit's too), with its best value over the control bound
    (the check's, to 1e-9), and no other, under either policy."""
    mb = MultibodyModel(plant=iiwa14_control_plant())
    hocbfs = arm_barriers(mb)
    x = AT_REST
    failures = check_model_error(mb.model, hocbfs, payload, [x]).failures
    assert "table" in [f["hocbf"] for f in failures]
    for policy in ("stop", "hold"):
        controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=0.005,
                                        use_nominal_control=True, model_error=payload,
                                        infeasibility_policy=policy)
        assert type(controller.socp) is program
        text = refusal_at(controller, x)
        named = {h.name for h in hocbfs if f"the HOCBF {h.name!r} row cannot keep its "
                 "model-error margin with any control in the bound" in text}
        assert named == {f["hocbf"] for f in failures}
        for failure in failures:
            said = text.split(f"the HOCBF {failure['hocbf']!r} row cannot")[1]
            best = float(said.split("its best value is ")[1].split(",")[0])
            assert best == pytest.approx(failure["best"], abs=1e-9) and best < 0.0
