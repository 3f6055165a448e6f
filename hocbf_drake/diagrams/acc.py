"""The ACC model, barrier, CLF and closed-loop Diagram (paper Section V-A).

State x = (v, z): the ego speed and the gap to the preceding vehicle, with
`vdot = u`, `zdot = v0 - v` (eq. 7). Safety `b = z - delta >= 0` (eq. 8) has
relative degree 2; the CLF `V = (v - vd)^2` asks for the desired speed. The
functions take any object with AccConfig's fields.
"""

import numpy as np
from pydrake.symbolic import Variable

from hocbf_drake.barrier import HOCBF
from hocbf_drake.class_k import ClassK
from hocbf_drake.clf import CLF
from hocbf_drake.diagrams.closed_loop import make_closed_loop_diagram
from hocbf_drake.model import ControlAffineModel
from hocbf_drake.systems.controller import HocbfClfController

__all__ = ["FAMILIES", "acc_clf", "acc_hocbf", "acc_model", "make_acc_diagram"]

FAMILIES = {"sqrt": ClassK.sqrt, "linear": ClassK.linear, "quadratic": ClassK.quadratic}


def acc_model(config):
    """The ControlAffineModel of eq. (7), x = (v, z)."""
    v, z = Variable("v"), Variable("z")
    bound = config.u_max if config.control_bound else np.inf
    return ControlAffineModel(state=[v, z], f=[0.0, config.v0 - v], g=[[1.0], [0.0]],
                              u_min=[-bound], u_max=[bound], name="acc")


def acc_hocbf(config, model):
    """The HOCBF b = z - delta (eq. 8), m = 2, alpha_1 = alpha_2 of the chosen family."""
    family = FAMILIES[config.class_k]
    return HOCBF(model, model.state[1] - config.delta,
                 class_k=[family(config.p), family(config.p)], name="distance")


def acc_clf(config, model):
    """The CLF V = (v - vd)^2 with rate c3 and its slack weight."""
    return CLF(model, (model.state[0] - config.vd) ** 2, rate=config.clf_rate,
               slack_weight=config.slack_weight, name="speed")


def make_acc_diagram(config, *, infeasibility_policy="stop"):
    """Builds the ACC closed loop for an AccConfig; returns a ClosedLoop."""
    model = acc_model(config)
    controller = HocbfClfController(
        model=model, hocbfs=[acc_hocbf(config, model)], clfs=[acc_clf(config, model)],
        dt=config.dt, infeasibility_policy=infeasibility_policy)
    return make_closed_loop_diagram(controller=controller, name="acc")
