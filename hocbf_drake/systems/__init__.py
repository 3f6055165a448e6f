"""LeafSystems: the HOCBF-CLF controller and the plant built from a model."""

from hocbf_drake.systems.controller import (
    Diagnostics,
    DiagnosticsLayout,
    HocbfClfController,
    InfeasibleQpError,
)
from hocbf_drake.systems.plant import ControlAffinePlant

__all__ = [
    "ControlAffinePlant",
    "Diagnostics",
    "DiagnosticsLayout",
    "HocbfClfController",
    "InfeasibleQpError",
]
