"""Diagram builders: the closed loop of a plant and the HOCBF-CLF controller."""

from hocbf_drake.diagrams.acc import make_acc_diagram
from hocbf_drake.diagrams.closed_loop import ClosedLoop, make_closed_loop_diagram
from hocbf_drake.diagrams.safety_filter import (
    SafetyFilterLoggers,
    SafetyFilterRun,
    add_safety_filter,
    add_safety_filter_loggers,
    simulate_safety_filter,
)

__all__ = [
    "ClosedLoop",
    "SafetyFilterLoggers",
    "SafetyFilterRun",
    "add_safety_filter",
    "add_safety_filter_loggers",
    "make_acc_diagram",
    "make_closed_loop_diagram",
    "simulate_safety_filter",
]
