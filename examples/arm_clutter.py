"""A Franka Panda among 25 obstacle spheres and a table, 546 exact HOCBF rows at 1 kHz.
====================================================================================

The problem of OSCBF's cluttered tabletop (benchmarks/many_rows.py): the
Panda's 21 link spheres (PANDA_LINK_SPHERES) against the 25 seeded obstacle
spheres and the table top z >= 0.1 m (hocbf_drake.scenarios.tabletop), every
pair a distance HOCBF `phi - d_safe >= 0` (`sphere_collision_hocbfs`: all 546
rows computed in one batched call), plus the 14 joint position limits and
the 14 joint speed limits of Franka's datasheet (574 rows in all); linear
class-K, the torque bound. (Without the limits the filter's pushes drive
the wrist into its joint stop, whose force no row knows of.)

A pair's row enters the QP while its spheres are within `max_distance`
(0.2 m) of each other (distance culling: every pair's distance is computed
each step, the rows of those in range). This keeps the guarantee of the rows
if a pair enters with psi_1 = phidot + p1 (phi - d_safe) >= 0 (eq. 10), i.e.
closing at less than p1 (max_distance - d_safe) = 1.9 m/s: the run reports
the least psi_1 of the pairs as they enter (`least_psi1_at_entry`, >= 0).

The simulated plant is a discrete (1 ms) Panda without contact geometry (the
spheres are drawn, not simulated: a collision is measured, not prevented by
contact). The nominal controller is Drake's `InverseDynamicsController`
tracking joint-space waypoints that sweep the hand down into the clutter
and across it; the safety filter (`add_safety_filter`, dt = 1 ms) sits
between it and the plant. Logged: the plant state every step, the filter's
status per QP.

Writes into --out (default figures/): arm_clutter.json (rows: every row of
the filter, sphere_rows, rows_in_qp_median and rows_in_qp_max: the rows in
the QP per step, least_psi1_at_entry, min_distance_filtered,
min_distance_nominal over every simulated step, infeasible_qps,
update_median_us (the filter's update, replayed at the run's own sampled
states and nominal torques), real_time_factor (simulated time / wall time
of the filtered run), config) and
arm_clutter.png (the least distance, filtered and nominal); --meshcat shows
the run. ::

    python examples/arm_clutter.py [--out DIR] [--duration 4] [--meshcat]
"""

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from pydrake.geometry import Box, MeshcatVisualizer, StartMeshcat
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, LogVectorOutput

from hocbf_drake.class_k import ClassK
from hocbf_drake.diagrams.nominal import add_waypoint_tracking
from hocbf_drake.diagrams.safety_filter import add_safety_filter
from hocbf_drake.multibody import MultibodyModel
from hocbf_drake.multibody.arms import (
    PANDA_HOME,
    PANDA_LINK_SPHERES,
    add_panda,
    panda_control_plant,
)
from hocbf_drake.qp import QpStatus
from hocbf_drake.scenarios.tabletop import TABLE_HEIGHT, tabletop_obstacles


@dataclass(frozen=True)
class ClutterConfig:
    """The scenario (lengths in m, angles in rad, times in s).

    Attributes:
        obstacles: how many of the tabletop's seeded spheres.
        waypoints, waypoint_times: the nominal's joint-space targets (from
            PANDA_HOME down into the clutter on the +y side, across to -y).
        d_safe: the distance every pair keeps.
        max_distance: a pair's row is in the QP while phi < this (None: always).
        p1, p2: linear class-K penalties of every pair.
        dt: the filter's period; time_step: the simulated plant's step.
        duration: the simulated time.
        replay: how many of the run's samples replay the update for its median.
    """

    obstacles: int = 25
    waypoints: tuple = (
        PANDA_HOME,
        (0.6, 0.4, 0.0, -2.1, 0.0, 2.5, 0.785),
        (-0.6, 0.4, 0.0, -2.1, 0.0, 2.5, 0.785),
    )
    waypoint_times: tuple = (0.0, 1.5, 3.0)
    d_safe: float = 0.01
    max_distance: float | None = 0.2
    p1: float = 10.0
    p2: float = 10.0
    dt: float = 0.001
    time_step: float = 0.001
    duration: float = 4.0
    replay: int = 1000


def build(config, *, filtered=True, meshcat=None):
    """The Diagram: the simulated Panda, the nominal IDC, (the filter), loggers."""
    start = time.perf_counter()
    mb = MultibodyModel(plant=panda_control_plant())
    world = tabletop_obstacles(config.obstacles)
    k = [ClassK.linear(config.p1), ClassK.linear(config.p2)]
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES, obstacles=world,
                                         d_safe=config.d_safe, class_k=k,
                                         max_distance=config.max_distance)
    joints = [f"panda_joint{i}" for i in range(1, 8)]
    limits = [h for j in joints for h in mb.joint_limit_hocbfs(j, class_k=k, margin=0.02)]
    limits += [h for j in joints for h in mb.joint_velocity_hocbfs(
        j, class_k=[ClassK.linear(config.p1)])]
    model_seconds = time.perf_counter() - start

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=config.time_step)
    arm = add_panda(plant, visual=True)  # drawn spheres, no contact
    for name, shape, pose in world[:-1]:
        plant.RegisterVisualGeometry(plant.world_body(), RigidTransform(pose), shape, name,
                                     [0.8, 0.3, 0.2, 0.9])
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform(
        [0.5, 0.0, TABLE_HEIGHT - 0.01]), Box(1.2, 1.2, 0.02), "table", [0.6, 0.5, 0.4, 0.6])
    plant.Finalize()
    state_port = plant.get_state_output_port(arm)
    actuation_port = plant.get_actuation_input_port(arm)
    nominal = add_waypoint_tracking(builder, control_plant=panda_control_plant(),
                                    waypoints=config.waypoints, times=config.waypoint_times,
                                    state_port=state_port, actuation_port=actuation_port)
    parts = {"plant": plant, "arm": arm, "model": mb, "spheres": spheres,
             "hocbfs": spheres.hocbfs + limits}
    parts["state_logger"] = LogVectorOutput(state_port, builder)
    if filtered:
        filter_ = add_safety_filter(builder, model=mb.model, hocbfs=parts["hocbfs"],
                                    dt=config.dt, plant_state_port=state_port,
                                    plant_actuation_port=actuation_port,
                                    infeasibility_policy="hold")
        layout = filter_.layout
        # the status alone is logged (the diagnostics vector holds 4 values per row)
        split = builder.AddNamedSystem("diagnostics_split", Demultiplexer(
            [layout.status, 1, layout.size - layout.status - 1]))
        builder.Connect(filter_.get_diagnostics_output_port(), split.get_input_port())
        parts["status_logger"] = LogVectorOutput(split.get_output_port(1), builder,
                                                 publish_period=config.dt)
        parts["nominal_logger"] = LogVectorOutput(nominal.get_output_port_control(), builder,
                                                  publish_period=config.dt)
        parts["filter"] = filter_
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    parts["diagram"] = builder.Build()
    parts["build_seconds"] = model_seconds
    return parts


def simulate(parts, config):
    """(t, x, wall seconds) of one run from PANDA_HOME at rest."""
    context = parts["diagram"].CreateDefaultContext()
    plant = parts["plant"]
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), parts["arm"],
                       np.array(PANDA_HOME))
    simulator = Simulator(parts["diagram"], context)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(config.duration)
    wall = time.perf_counter() - start
    log = parts["state_logger"].FindLog(context)
    parts["context"] = context
    return log.sample_times(), log.data().T, wall


def replay_updates(parts, x, u_nominal):
    """The filter's update (µs) at the given states and nominal torques, one by one."""
    controller = parts["filter"]
    context = controller.CreateDefaultContext()
    times = []
    for xk, uk in zip(x, u_nominal, strict=True):
        controller.get_state_input_port().FixValue(context, xk)
        controller.get_nominal_control_input_port().FixValue(context, uk)
        t0 = time.perf_counter()
        controller.EvalUniquePeriodicDiscreteUpdate(context)
        times.append(time.perf_counter() - t0)
    return np.array(times) * 1e6


def figure(t, d, t_nominal, d_nominal, config, path):
    fig = Figure(figsize=(9, 6.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot(t_nominal, d_nominal, color="0.6", label="nominal alone")
    ax.plot(t, d, color="C0", label=f"safety filter (574 rows, those within "
            f"{config.max_distance} m in the QP, 1 kHz)")
    ax.axhline(config.d_safe, color="C3", ls="--", label=f"d_safe = {config.d_safe} m")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("least distance, robot spheres to obstacles and table (m)")
    ax.set_title("Panda among 25 spheres and a table")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)


def rows_in_range(spheres, x, config, limits):
    """(rows in the QP per state, least psi_1 of the pairs as they come within range);
    `limits` the number of the other rows, always in the QP (the joint limits).

    psi_1 = phidot + p1 (phi - d_safe) (eq. 10) at the first state where a
    pair is in range (phi <= max_distance) after one where it was not (+inf
    if none enters).
    """
    model = spheres.model
    phi = np.array([spheres.distances(model.state_at(xk)) for xk in x])
    if config.max_distance is None:
        return np.full(len(x), phi.shape[1] + limits), np.inf
    near = phi <= config.max_distance
    entering = near[1:] & ~near[:-1]
    least = np.inf
    for k in np.flatnonzero(entering.any(axis=1)):
        index = np.flatnonzero(entering[k])
        k_rows = np.tile([config.p1, 1.0, config.p2, 1.0], (index.size, 1))
        psi = spheres.rows_of(model.state_at(x[k + 1]), index, k_rows)[0]
        least = min(least, float(psi[:, 1].min()))
    return near.sum(axis=1) + limits, least


def run_filtered(config=ClutterConfig(), meshcat=None):
    parts = build(config, meshcat=meshcat)
    return (*simulate(parts, config), parts)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.partition("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("figures"))
    parser.add_argument("--duration", type=float, default=ClutterConfig.duration)
    parser.add_argument("--meshcat", action="store_true", help="show the run in Meshcat")
    args = parser.parse_args(argv)
    config = ClutterConfig(duration=args.duration)
    meshcat = StartMeshcat() if args.meshcat else None
    t, x, wall, parts = run_filtered(config, meshcat=meshcat)
    nominal_parts = build(config, filtered=False)
    t_nom, x_nom, _ = simulate(nominal_parts, config)
    spheres = parts["spheres"]
    d_filtered = spheres.least_distances(x)
    d_nominal = spheres.least_distances(x_nom)
    context = parts["context"]
    status = parts["status_logger"].FindLog(context).data()[0]
    nominal = parts["nominal_logger"].FindLog(context).data().T
    sampled = x[np.searchsorted(t, parts["status_logger"].FindLog(context).sample_times())]
    count = min(config.replay, len(sampled))
    update = replay_updates(parts, sampled[:count], nominal[:count])
    in_qp, least_psi1 = rows_in_range(spheres, x, config,
                                      len(parts["hocbfs"]) - len(spheres.hocbfs))
    result = {
        "rows": len(parts["hocbfs"]),
        "sphere_rows": len(spheres.hocbfs),
        "rows_in_qp_median": float(np.median(in_qp)),
        "rows_in_qp_max": int(in_qp.max()),
        "least_psi1_at_entry": least_psi1,
        "min_distance_filtered": float(d_filtered.min()),
        "min_distance_nominal": float(d_nominal.min()),
        "qps": int(status.size),
        "infeasible_qps": int(np.count_nonzero(status != QpStatus.SOLVED)),
        "update_median_us": float(np.median(update)),
        "update_p90_us": float(np.percentile(update, 90)),
        "real_time_factor": float(t[-1] / wall),
        "wall_s": wall,
        "build_s": parts["build_seconds"],
        "config": asdict(config),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    figure(t, d_filtered, t_nom, d_nominal, config, args.out / "arm_clutter.png")
    (args.out / "arm_clutter.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"filtered: least distance {result['min_distance_filtered']:+.4f} m (d_safe "
          f"{config.d_safe}), {result['qps']} QPs of {result['rows']} rows (in the QP: median "
          f"{result['rows_in_qp_median']:.0f}, max {result['rows_in_qp_max']}; least psi_1 of a "
          f"pair entering {least_psi1:.2f} m/s), {result['infeasible_qps']} infeasible; "
          "update median "
          f"{result['update_median_us']:.0f} µs; real-time factor "
          f"{result['real_time_factor']:.2f}")
    print(f"nominal alone: least distance {result['min_distance_nominal']:+.4f} m "
          "(< 0: in collision)")
    return result


if __name__ == "__main__":
    main()
