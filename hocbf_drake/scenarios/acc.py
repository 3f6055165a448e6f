"""Adaptive cruise control (paper Section V-A; parameters from DESIGN.md).

State x = (v, z): the ego speed and the gap to the preceding vehicle, with
`vdot = u`, `zdot = v0 - v` (eq. 7). Safety `b = z - delta >= 0` (eq. 8) has
relative degree 2; the CLF `V = (v - vd)^2` asks for the desired speed.
"""

from dataclasses import dataclass

import numpy as np

from hocbf_drake.diagrams.acc import FAMILIES, make_acc_diagram
from hocbf_drake.simulation import SimulationResult, simulate

__all__ = ["AccConfig", "AccResult", "run"]


@dataclass
class AccConfig:
    """The ACC case study; defaults are the paper's values.

    Attributes:
        class_k: "sqrt", "linear" or "quadratic", used for alpha_1 and alpha_2.
        p: the penalty, p1 = p2 = p.
        v0: the preceding vehicle's speed (m/s).
        vd: the desired speed (m/s).
        v_init, z_init: the initial speed (m/s) and gap (m).
        delta: the minimum gap (m); b = z - delta.
        gravity: g (m/s^2).
        braking_factor: the control bound is +-braking_factor * gravity.
        control_bound: impose the control bound (False: as in Fig. 1).
        clf_rate: c3 of the CLF.
        slack_weight: the weight of the CLF slack in the cost.
        dt: the QP period (s).
        duration: the simulated time (s).
    """

    class_k: str = "linear"
    p: float = 1.0
    v0: float = 13.89
    vd: float = 24.0
    v_init: float = 20.0
    z_init: float = 100.0
    delta: float = 10.0
    gravity: float = 9.81
    braking_factor: float = 0.4
    control_bound: bool = True
    clf_rate: float = 10.0
    slack_weight: float = 1.0
    dt: float = 0.1
    duration: float = 30.0

    def __post_init__(self):
        if self.class_k not in FAMILIES:
            raise ValueError(f"class_k={self.class_k!r} must be one of {sorted(FAMILIES)}")
        for name in ("p", "delta", "gravity", "braking_factor", "dt", "duration"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"AccConfig.{name}={value!r} must be finite and > 0")

    @property
    def u_max(self):
        return self.braking_factor * self.gravity


@dataclass
class AccResult(SimulationResult):
    """A simulated ACC run (see SimulationResult); `u` is the scalar control."""


def run(config=None):
    """Simulates the ACC closed loop with Drake's Simulator.

    Args:
        config: an AccConfig (default: the paper's linear, p = 1).

    Returns:
        An AccResult: arrays t, x (N x 2), u (N), b (N), psi (m x N), active
        (N), status (N), and feasible / infeasible_time / message.
    """
    config = config or AccConfig()
    loop = make_acc_diagram(config)
    result = simulate(loop, x0=[config.v_init, config.z_init], duration=config.duration,
                      barrier="distance")
    return AccResult(**{k: getattr(result, k) for k in result.__dataclass_fields__})
