"""The arm-among-clutter example (examples/arm_clutter.py): 574 rows at 1 kHz keep the Panda
clear of 25 spheres and the table while the nominal alone collides, as its summary claims."""

import json

import numpy as np
import pytest

from tests.examples import run_main_keeping_the_filtered_run
from tests.test_examples_filter import _check_figure


@pytest.fixture(scope="module")
def clutter(tmp_path_factory):
    """One `main` run (filtered and nominal, 4 s simulated each); its filtered run kept."""
    out = tmp_path_factory.mktemp("arm_clutter")
    module, result, (t, x, wall, parts) = run_main_keeping_the_filtered_run("arm_clutter", out)
    return {"module": module, "config": module.ClutterConfig(), "out": out, "result": result,
            "json": json.loads((out / "arm_clutter.json").read_text()), "t": t, "x": x,
            "wall": wall, "parts": parts}


def test_summary_json(clutter):
    summary, config, parts = clutter["json"], clutter["config"], clutter["parts"]
    assert summary == json.loads(json.dumps(clutter["result"]))  # the file holds main's result
    assert summary["sphere_rows"] == 21 * 26 == 546  # 21 spheres x (25 obstacles + table)
    assert summary["rows"] == 546 + 14 + 14 == len(parts["filter"].hocbfs)
    assert summary["qps"] == round(config.duration / config.dt) + 1  # t = 0, 1 ms, ..., 4 s
    assert summary["infeasible_qps"] == 0
    assert summary["real_time_factor"] == pytest.approx(clutter["t"][-1] / clutter["wall"])
    assert summary["update_median_us"] > 0.0 and summary["config"]["dt"] == 0.001


def test_the_filter_keeps_the_distance_and_the_nominal_collides(clutter):
    summary, config = clutter["json"], clutter["config"]
    spheres = clutter["parts"]["spheres"]
    # the least distance over every 1 ms plant step, from the spheres' positions recomputed
    # here with Drake's kinematics (not the rows): the summary's figure
    gaps = pair_gaps(clutter)
    least = gaps.min()
    assert least >= summary["min_distance_filtered"] - 1e-12
    # the rows in the QP at those steps: the pairs within max_distance and the 28 limits
    others = len(clutter["parts"]["filter"].hocbfs) - len(spheres.hocbfs)  # as main counts
    counted = clutter["module"].rows_in_range(spheres, clutter["x"][::5], config, others)[0]
    assert np.array_equal(counted, 28 + (gaps <= config.max_distance).sum(axis=1))
    assert least <= summary["min_distance_filtered"] + 0.01  # every 5th step: close to it
    assert summary["min_distance_filtered"] == pytest.approx(
        spheres.least_distances(clutter["x"]).min(), abs=1e-12)
    assert summary["min_distance_filtered"] >= config.d_safe - 1e-3
    assert summary["min_distance_nominal"] < 0.0  # the nominal alone runs into the spheres


def pair_gaps(clutter):
    """Every 5th step: the distance of each robot sphere to each obstacle sphere and to the
    table (steps x pairs), from Drake's sphere centres, not the module's rows."""
    plant, world = clutter["parts"]["plant"], clutter["module"].tabletop_obstacles(25)
    context = plant.CreateDefaultContext()
    centres = np.array([o[2] for o in world[:-1]])
    radii = np.array([o[1].radius() for o in world[:-1]])
    out = []
    for xk in clutter["x"][::5]:
        plant.SetPositions(context, xk[:7])
        gaps = []
        for link, entries in clutter["module"].PANDA_LINK_SPHERES.items():
            frame = plant.GetFrameByName(link)
            for centre, r in entries:
                c = plant.CalcPointsPositions(context, frame, np.array(centre),
                                              plant.world_frame()).ravel()
                gaps += [*(np.linalg.norm(centres - c, axis=1) - radii - r), c[2] - 0.1 - r]
        out.append(gaps)
    return np.array(out)


def test_culling_keeps_the_guarantee_of_the_rows(clutter):
    """A pair enters the QP with psi_1 >= 0 (closing slower than p1 (max_distance - d_safe)),
    and the run's rows in the QP are fewer than all."""
    summary = clutter["json"]
    assert summary["config"]["max_distance"] == 0.2
    assert 0.0 <= summary["least_psi1_at_entry"] < 10.0 * (0.2 - 0.01)
    assert 28 < summary["rows_in_qp_median"] <= summary["rows_in_qp_max"] < summary["rows"]


def test_the_filter_acts_and_the_arm_moves_into_the_clutter(clutter):
    spheres, x = clutter["parts"]["spheres"], clutter["x"]
    d = np.array([spheres.distances(spheres.model.state_at(xk)) for xk in x[::20]])
    assert (d.min(axis=1) < 0.03).mean() > 0.3  # a third of the run within 3 cm of something
    assert np.ptp(x[:, 0]) > 0.5  # the base joint sweeps


def test_figure(clutter):
    _check_figure(clutter["out"] / "arm_clutter.png")
