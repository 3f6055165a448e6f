"""LeafSystems: the HOCBF-CLF controller, the plant, sensing, waypoints, Meshcat view."""

from hocbf_drake.systems.controller import (
    Diagnostics,
    DiagnosticsLayout,
    HocbfClfController,
    InfeasibleQpError,
)
from hocbf_drake.systems.plant import ControlAffinePlant
from hocbf_drake.systems.sensor import ObstacleSensor
from hocbf_drake.systems.visualizer import NavigationVisualizer
from hocbf_drake.systems.waypoints import WaypointSequencer

__all__ = [
    "ControlAffinePlant",
    "Diagnostics",
    "DiagnosticsLayout",
    "HocbfClfController",
    "InfeasibleQpError",
    "NavigationVisualizer",
    "ObstacleSensor",
    "WaypointSequencer",
]
