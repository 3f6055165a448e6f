"""LeafSystems: the HOCBF-CLF controller, the plant, sensing, the map, the planner, the speed
target, waypoints, Meshcat view, the momentum observer, a run monitor."""

from hocbf_drake.systems.controller import (
    Diagnostics,
    DiagnosticsLayout,
    HocbfClfController,
    InfeasibleQpError,
)
from hocbf_drake.systems.momentum_observer import (
    MomentumObserver,
    bound_optimal_gains,
    filter_horizon,
)
from hocbf_drake.systems.monitor import RunMonitor
from hocbf_drake.systems.obstacle_map import ObstacleMap
from hocbf_drake.systems.planner import PathPlanner
from hocbf_drake.systems.plant import ControlAffinePlant
from hocbf_drake.systems.sensor import ObstacleSensor
from hocbf_drake.systems.speed_target import SpeedTarget
from hocbf_drake.systems.visualizer import NavigationVisualizer
from hocbf_drake.systems.waypoints import WaypointSequencer

__all__ = [
    "ControlAffinePlant",
    "Diagnostics",
    "DiagnosticsLayout",
    "HocbfClfController",
    "InfeasibleQpError",
    "MomentumObserver",
    "NavigationVisualizer",
    "ObstacleMap",
    "ObstacleSensor",
    "PathPlanner",
    "RunMonitor",
    "SpeedTarget",
    "WaypointSequencer",
    "bound_optimal_gains",
    "filter_horizon",
]
