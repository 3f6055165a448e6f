"""How long one controller update takes on the case studies' QPs.

The paper (Section V-B): "The computation time to solve the QP at each time
step is less than 0.01 s" (MATLAB, Intel i7-8700 at 3.2 GHz). Here one
update is `HocbfClfController.EvalUniquePeriodicDiscreteUpdate`: the
compiled HOCBF/CLF rows at the state and the QP solve with its checks, the
work the controller does once per step inside a Simulator. It is timed on a
context of the controller alone, at the states (and the parameter-port
values) a closed-loop run visited, so the QPs are the run's own.
"""

import time
from dataclasses import dataclass

import numpy as np

from hocbf_drake.diagrams.acc import make_acc_diagram
from hocbf_drake.diagrams.navigation import make_navigation_diagram
from hocbf_drake.diagrams.robot import make_robot_diagram
from hocbf_drake.scenarios.acc import AccConfig
from hocbf_drake.scenarios.acc import run as run_acc
from hocbf_drake.scenarios.explore import run as run_explore
from hocbf_drake.scenarios.robot import RobotConfig
from hocbf_drake.scenarios.robot import run as run_robot

__all__ = ["UpdateTiming", "case_study_timings", "destination_at", "update_times"]


@dataclass(frozen=True)
class UpdateTiming:
    """Controller update wall times (s) at the states of one run.

    Attributes:
        label: which QP.
        times: (N,) one wall time per timed update.
        num_states: distinct states visited.
        rows: HOCBF rows and CLF rows of the QP.
    """

    label: str
    times: np.ndarray
    num_states: int
    rows: str

    @property
    def median(self):
        return float(np.median(self.times))

    @property
    def p99(self):
        return float(np.percentile(self.times, 99))

    @property
    def max(self):
        return float(np.max(self.times))


def update_times(controller, states, parameters, *, repeats=3, warmup=20):
    """Times `controller`'s discrete update at each state.

    Args:
        controller: a HocbfClfController.
        states: (N, n) states.
        parameters: {group: values} for every parameter group of the model, or
            a function `k -> {group: values}` giving the values at state k.
        repeats: how often each state is timed.
        warmup: untimed updates first.

    Returns:
        (N * repeats,) wall times in seconds.
    """
    context = controller.CreateDefaultContext()
    state_port = controller.get_state_input_port()
    groups = list(controller.model.parameters)
    values = parameters if callable(parameters) else (lambda k: parameters)

    def fix(k):
        state_port.FixValue(context, np.asarray(states[k], dtype=float))
        given = values(k)
        for group in groups:
            controller.get_parameter_input_port(group).FixValue(
                context, np.asarray(given[group], dtype=float).reshape(-1))

    states = np.asarray(states, dtype=float)
    for i in range(min(warmup, len(states))):
        fix(i)
        controller.EvalUniquePeriodicDiscreteUpdate(context)
    out = []
    for _ in range(repeats):
        for k in range(len(states)):
            fix(k)
            start = time.perf_counter()
            controller.EvalUniquePeriodicDiscreteUpdate(context)
            out.append(time.perf_counter() - start)
    return np.array(out)


def destination_at(config, result, t):
    """The destination the WaypointSequencer of an ExploreConfig run gave at time t."""
    if config.waypoints == "timetable":
        j = int(np.searchsorted(np.asarray(config.timetable), t + 1e-9, side="right"))
    else:
        done = np.asarray(result.arrival_times)
        j = int(np.sum(np.isfinite(done) & (done < t - 1e-9)))
    return config.route[min(j, len(config.route) - 1)]


def _rows(controller):
    return f"{len(controller.hocbfs)} HOCBF rows, {len(controller.clfs)} CLF rows"


def case_study_timings(*, explore_config=None, repeats=3):
    """Update times of the ACC, the robot worst case and a Fig. 4 run's QPs.

    Args:
        explore_config: the Fig. 4 setting (an ExploreConfig; default: the
            authors' setup, which completes the route).
        repeats: how often each state of each run is timed.

    Returns:
        [UpdateTiming] for ACC (linear, p = 1), the robot at the paper's
        optimum (squared barrier) and the Fig. 4 run (one HOCBF slot per
        obstacle).
    """
    from hocbf_drake.casestudies.explore import authors_config

    out = []
    acc = AccConfig()
    loop = make_acc_diagram(acc, infeasibility_policy="hold")
    result = run_acc(acc)
    out.append(UpdateTiming("ACC (Figs. 1-2)", update_times(loop.controller, result.x, {},
                                                              repeats=repeats),
                            len(result.t), _rows(loop.controller)))
    robot = RobotConfig()
    loop = make_robot_diagram(robot, infeasibility_policy="hold")
    result = run_robot(robot)
    parameters = {"obstacles": [*robot.obstacle, robot.radius, 1.0],
                  "destination": robot.destination}
    out.append(UpdateTiming("robot worst case (Fig. 3)",
                            update_times(loop.controller, result.x, parameters,
                                         repeats=repeats),
                            len(result.t), _rows(loop.controller)))
    config = explore_config or authors_config()
    loop = make_navigation_diagram(config, infeasibility_policy="hold")
    result = run_explore(config)

    def at(k):
        return {"obstacles": result.slots[k].reshape(-1),
                "destination": destination_at(config, result, result.t[k])}

    out.append(UpdateTiming("Fig. 4 run", update_times(loop.controller, result.x, at,
                                                       repeats=repeats),
                            len(result.t), _rows(loop.controller)))
    return out
