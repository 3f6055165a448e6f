"""Diagram builders: the closed loop of a plant and the HOCBF-CLF controller."""

from hocbf_drake.diagrams.acc import make_acc_diagram
from hocbf_drake.diagrams.closed_loop import ClosedLoop, make_closed_loop_diagram

__all__ = ["ClosedLoop", "make_acc_diagram", "make_closed_loop_diagram"]
