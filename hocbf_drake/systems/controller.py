"""The HOCBF-CLF QP controller: a QP solved at every zero-order-hold step."""

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from math import inf, isnan, nan, sqrt
from operator import mul
from typing import Any, cast

import numpy as np
from pydrake.systems.framework import BasicVector, Context, InputPort, LeafSystem, OutputPort

from hocbf_drake.aliases import Matrix, Vector
from hocbf_drake.barrier import Barrier
from hocbf_drake.clf import CLF
from hocbf_drake.intersample import IntersampleMargin
from hocbf_drake.model import ControlAffineModel, ModelBase
from hocbf_drake.qp import HocbfClfQp, QpResult, QpSolver, QpStatus, all_finite
from hocbf_drake.robust import (
    CONTROL_HISTORY,
    EstimatedTorqueError,
    as_model_errors,
    best_robust_row,
    effort_factor,
)
from hocbf_drake.rows import RowSource
from hocbf_drake.socp import MassSocp, RobustSocp
from hocbf_drake.systems.contexts import own_context

__all__ = ["Diagnostics", "DiagnosticsLayout", "HocbfClfController", "InfeasibleQpError"]


class InfeasibleQpError(RuntimeError):
    """The controller's QP had no solution (policy "stop").

    The sentences naming the conflict are worked out when first read (the
    message, `conflicts`), from the rows as they were when the QP failed: a
    run that only needs the verdict (a search) does not pay for them.

    Attributes:
        time: the sample time of the QP.
        state: the state the QP was solved at.
        status: the QpStatus.
        conflicts: a list of sentences naming the constraints in conflict.
        headline: the message's first part: the status, time and state.
    """

    def __init__(self, headline: str, *, time: float, state: np.ndarray, status: QpStatus,
                 conflicts: list[str] | Callable[[], list[str]]):
        """conflicts: the sentences, or a function of no argument returning them."""
        super().__init__(headline)
        self.headline = headline
        self.time = time
        self.state = state
        self.status = status
        self._conflicts = conflicts

    @property
    def conflicts(self) -> list[str]:
        if callable(self._conflicts):
            self._conflicts = list(self._conflicts())
        return self._conflicts

    def __str__(self):
        return f"{self.headline}: " + "; ".join(self.conflicts)

    def __reduce__(self):  # pickled (from a worker process) with its sentences worked out
        return (_infeasible_qp_error, (self.headline, self.time, self.state, self.status,
                                       self.conflicts))


def _infeasible_qp_error(headline, time, state, status, conflicts):
    return InfeasibleQpError(headline, time=time, state=state, status=status,
                             conflicts=conflicts)


@dataclass(frozen=True)
class Diagnostics:
    """One sample of the `diagnostics` port, unpacked.

    Attributes:
        time: the sample time of the QP these values belong to.
        status: the QpStatus of that QP.
        held: True if the control is the last good one, held (policy "hold").
        slacks: {CLF name: slack delta}.
        psi: {HOCBF name: array psi_0..psi_{m-1}}.
        active: {HOCBF name: True where its row holds with equality}.
        margin: {HOCBF name: `(a . u + c) / |a|` at the control taken; NaN if none}.
        solver: whose answer was taken: "active_set" (the exact warm-started
            step, certified by KKT, no solver call), "clarabel", "osqp", or ""
            (none; see QpSolver).
        extra: {name: value} of the row source's extra values (e.g. the
            geometry pair in each collision slot), empty for symbolic rows.
        model_error: {HOCBF name: the margin its row kept for the model
            error at the control taken} (controller option `model_error`;
            empty without one; NaN for a row switched off). With a
            ParameterBox: its nominal row's value less its worst vertex row's.
    """

    time: float
    status: QpStatus
    held: bool
    slacks: dict
    psi: dict
    active: dict
    margin: dict
    solver: str = ""
    extra: dict = field(default_factory=dict)
    model_error: dict = field(default_factory=dict)


class DiagnosticsLayout:
    """Where each value sits in the `diagnostics` vector.

    The vector is `[time, status, held, slacks..., psi of each HOCBF...,
    active flag of each HOCBF..., margin of each HOCBF..., solver, extra
    values..., model-error margin of each HOCBF...]` (solver: a QpSolver
    code; the last block only with a model error); use the indices here (or
    `unpack`) rather than raw numbers.
    """

    def __init__(self, hocbfs: Sequence[Barrier], clfs: Sequence[CLF],
                 extra_names: Sequence[str] = (), model_error: bool = False):
        self.time = 0
        self.status = 1
        self.held = 2
        start = 3
        self.slack = {clf.name: start + j for j, clf in enumerate(clfs)}
        start += len(clfs)
        self.psi = {}
        for h in hocbfs:
            self.psi[h.name] = slice(start, start + h.relative_degree)
            start += h.relative_degree
        self.active = {h.name: start + i for i, h in enumerate(hocbfs)}
        start += len(hocbfs)
        self.margin = {h.name: start + i for i, h in enumerate(hocbfs)}
        self.solver = start + len(hocbfs)  # the QpSolver whose answer was taken
        start = self.solver + 1
        self.extra = {name: start + i for i, name in enumerate(extra_names)}
        start += len(self.extra)
        self.model_error = {h.name: start + i for i, h in enumerate(hocbfs)} if model_error \
            else {}
        self.size = start + len(self.model_error)
        # The same positions as index arrays, in barrier (CLF) order.
        self.psi_indices = np.array(
            [i for h in hocbfs for i in range(self.psi[h.name].start, self.psi[h.name].stop)],
            dtype=int)
        self.active_indices = np.array(list(self.active.values()), dtype=int)
        self.margin_indices = np.array(list(self.margin.values()), dtype=int)
        self.slack_indices = np.array(list(self.slack.values()), dtype=int)
        # Each group is contiguous: the same positions as slices (the controller's writes).
        self.slack_block = slice(3, 3 + len(clfs))
        self.psi_block = slice(self.slack_block.stop, self.slack_block.stop + sum(
            h.relative_degree for h in hocbfs))
        self.active_block = slice(self.psi_block.stop, self.psi_block.stop + len(hocbfs))
        self.margin_block = slice(self.active_block.stop, self.active_block.stop + len(hocbfs))
        self.extra_block = slice(self.solver + 1, self.solver + 1 + len(self.extra))
        self.model_error_block = slice(self.extra_block.stop, self.size)

    def unpack(self, vector: Vector) -> "Diagnostics":
        """A Diagnostics from one diagnostics vector."""
        v = np.asarray(vector, dtype=float)
        return Diagnostics(
            time=float(v[self.time]),
            status=QpStatus(int(v[self.status])),
            held=bool(v[self.held]),
            slacks={k: float(v[i]) for k, i in self.slack.items()},
            psi={k: v[s].copy() for k, s in self.psi.items()},
            active={k: bool(v[i]) for k, i in self.active.items()},
            margin={k: float(v[i]) for k, i in self.margin.items()},
            solver=QpSolver(int(v[self.solver])).label,
            extra={k: float(v[i]) for k, i in self.extra.items()},
            model_error={k: float(v[i]) for k, i in self.model_error.items()},
        )


def _estimate(value):
    """r of an estimate port's (r, E) or (r, E, mbar)."""
    return value[:value.size // 2]


class HocbfClfController(LeafSystem):
    """Solves the HOCBF-CLF QP (eq. 20) every dt and holds u in between.

    .. pydrake_system::

        name: HocbfClfController
        input_ports:
        - state
        - <one port per run-time parameter group of the model>
        - nominal_control (only with use_nominal_control=True)
        output_ports:
        - control
        - diagnostics

    The QP is solved in a periodic discrete update (period dt, first at
    t = 0) and in an initialization event, so the first output is already a
    solution; `control` and `diagnostics` are discrete state (no direct
    feedthrough). The class-K parameters of each HOCBF are numeric
    parameters of the Context (`set_class_k_parameters`), so one controller
    serves any penalties and powers.

    Args:
        model: the ControlAffineModel.
        hocbfs: the HOCBF objects (rows `a . u + c >= 0`).
        clfs: the CLF objects (relaxed rows, one slack each).
        dt: the sample period, > 0.
        control_weight: H in the cost `u^T H u` (default identity).
        use_nominal_control: declare a `nominal_control` input; the cost
            becomes `(u - u_nom)^T H (u - u_nom)` (a safety filter).
        infeasibility_policy: "stop" raises InfeasibleQpError from the
            Simulator, naming the time, state and conflicting constraints;
            "hold" keeps the last control and flags it on `diagnostics`.
        check_initial_state: at initialization, raise ValueError unless the
            state lies in C_1 ∩ ... ∩ C_m of every HOCBF (and, with a
            model_error, unless the QP can meet its bound there); False: the
            initial state is a placeholder (a proxy before its first status),
            its QP follows the policy as any other.
        solver: the QP solver, "clarabel" or "osqp" (see HocbfClfQp).
        fallback: the solver tried when the first fails ("osqp", "clarabel", None).
        active_set: try the exact warm-started active-set step (KKT-certified)
            before any solver (default True; see HocbfClfQp).
        intersample: None (the paper's sampled rows, safe at the sample times)
            or "interval": every HOCBF row must hold with a margin mu_k that
            bounds how much the row can fall over one period (an interval
            enclosure of the states reachable under any held u in U, see
            hocbf_drake.intersample), so it holds between samples too
            (Remark 8). Needs finite control bounds and power-family class-K.
        model_error: how wrong the model may be (hocbf_drake.robust: an
            AdditiveError, PayloadError, ParameterBox, EstimatedTorqueError,
            or a list of them): every HOCBF row is tightened by the worst case
            of that error, so it holds for the true plant whenever the error
            is inside the bound. The margin each row kept is on `diagnostics`
            (`Diagnostics.model_error`). A PayloadError makes the QP a cone
            program (hocbf_drake.socp, Clarabel): exact for a point mass of
            unknown mass at a known point, certified otherwise; the other
            forms keep it a QP.
            A ParameterBox gives an HOCBF whose row uses a boxed parameter one
            QP row per vertex (hocbf_drake.robust_symbolic); its diagnostics
            stay one per HOCBF (active if any row is, margin the least, model
            error its nominal row less its worst vertex row). An error too
            large for the control bound at the initial state is refused
            (ValueError), later it is an infeasible QP named as such. Not with
            `intersample` (its enclosure is the nominal model's).
        actuation_delay: 0, or 1 if the plant applies each control one period
            late (a sample of actuation delay): each QP is then solved at the
            state predicted one period ahead under the control already sent
            (Heun's rule on the model, `x + dt (k1 + k2) / 2`, with the
            estimate r of an EstimatedTorqueError's port in: `vdot + M^-1
            r`), where the control it chooses will start to act.

    Raises:
        ValueError: bad dt, policy, duplicate names, barriers of another model,
            an `intersample` choice the model or barriers do not support, or
            a model error the model cannot take.
    """

    def __init__(self, *, model: ModelBase, hocbfs: Sequence[Barrier], clfs: Sequence[CLF] = (),
                 dt: float, control_weight: Matrix | None = None,
                 use_nominal_control: bool = False, infeasibility_policy: str = "stop",
                 check_initial_state: bool = True, solver: str = "clarabel",
                 fallback: str | None = "osqp", intersample: str | None = None,
                 active_set: bool = True, model_error: Any = None, actuation_delay: int = 0):
        super().__init__()
        hocbfs, clfs = list(hocbfs), list(clfs)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r} must be finite and > 0")
        if infeasibility_policy not in ("stop", "hold"):
            raise ValueError(
                f"infeasibility_policy={infeasibility_policy!r} must be 'stop' or 'hold'")
        names = [c.name for c in hocbfs + clfs]
        if len(set(names)) != len(names):
            raise ValueError(f"HOCBF and CLF names must be unique, got {names}")
        for c in hocbfs + clfs:
            if c.model is not model:
                raise ValueError(f"{c.name!r} was built on another model than {model.name!r}")
        if intersample not in (None, "interval"):
            raise ValueError(f"intersample={intersample!r} must be None or 'interval'")
        if intersample is not None and not isinstance(model, ControlAffineModel):
            raise ValueError(f"intersample={intersample!r} needs a symbolic ControlAffineModel "
                             f"(interval arithmetic on its expressions), got {model!r}")
        self._model = model
        self._hocbfs = hocbfs
        self._clfs = clfs
        self._dt = float(dt)
        self._policy = infeasibility_policy
        self._check_initial = check_initial_state
        q = model.num_controls
        if actuation_delay not in (0, 1):
            raise ValueError(f"actuation_delay={actuation_delay!r} must be 0 or 1 (periods)")
        self._delay = int(actuation_delay)
        self._model_errors = as_model_errors(model_error)
        for error in self._model_errors:
            if getattr(error, "period", self._dt) != self._dt:
                raise ValueError(f"SampledDataError period={error.period!r} is not the "
                                 f"controller's dt={self._dt!r}: the control is held for dt")
        if intersample is not None and self._model_errors:
            raise ValueError(f"intersample={intersample!r} takes no model_error yet: its "
                             "enclosure of the states reachable in one period is the nominal "
                             "model's, not that of every plant the robust rows allow for")
        # a, c, psi at x (symbolic or numeric), tightened by the model error
        self._rows = model.row_source(hocbfs, clfs, model_error=self._model_errors)
        # the torque error estimates the delay's prediction takes in
        self._estimate_ports = [e.port for e in self._model_errors
                                if isinstance(e, EstimatedTorqueError)]
        owner = self._rows.layout.row_owner  # None: one QP row per HOCBF
        self._row_owner = None if owner is None else owner.tolist()
        self._owner = list(range(len(hocbfs))) if self._row_owner is None else self._row_owner
        self._rows_of = [[r for r, i in enumerate(self._owner) if i == j]
                         for j in range(len(hocbfs))]
        self._qp = HocbfClfQp(
            num_controls=q, num_barriers=len(self._owner),
            slack_weights=[c.slack_weight for c in clfs],
            u_min=model.u_min, u_max=model.u_max, control_weight=control_weight,
            solver=solver, fallback=fallback, active_set=active_set)
        self._arrays = getattr(self._rows, "arrays", False)  # rows as arrays (many rows)
        cone_dims = self._rows.layout.cone_dims
        bounds = dict(num_controls=q, num_barriers=len(hocbfs), u_min=model.u_min,
                      u_max=model.u_max, control_weight=control_weight)
        self._socp = (MassSocp(**bounds) if self._rows.layout.point_mass else
                      RobustSocp(cone_dims=cone_dims, **bounds) if cone_dims else None)
        if self._socp is not None and (clfs or intersample is not None):
            raise ValueError("a PayloadError's cone rows take no CLF and no intersample "
                             "option (a safety filter's program)")
        self._num_barriers, self._num_controls = len(hocbfs), q
        self._switchable = self._rows.switchable.tolist()
        self._psi_owner = self._rows.psi_owner.tolist()
        self._psi_of = {i: slice(self._psi_owner.index(i), self._psi_owner.index(i)
                                 + hocbfs[i].relative_degree) for i in self._switchable}
        self.layout = DiagnosticsLayout(hocbfs, clfs, self._rows.extra_names,
                                        model_error=bool(self._model_errors))
        self._solver_codes = {code.label: float(code) for code in QpSolver}
        self._no_parameters = np.zeros(0)

        self._state_port = self.DeclareVectorInputPort("state", model.num_states)
        self._parameter_ports = [self.DeclareVectorInputPort(group, variables.size)
                                 for group, variables in model.parameters.items()]
        self._nominal_port = (self.DeclareVectorInputPort("nominal_control", q)
                              if use_nominal_control else None)
        # what a row source reads besides x (a simulated SceneGraph's query, an estimate)
        self._abstract_ports = {name: self.DeclareAbstractInputPort(name, value)
                                for name, value in self._rows.abstract_inputs.items()}
        self._abstract_ports.update({
            name: self.DeclareVectorInputPort(name, size)
            for name, size in self._rows.vector_inputs.items()})
        # All class-K parameters in one numeric parameter, barrier after barrier.
        sizes = [h.class_k_defaults.size for h in hocbfs]
        starts = np.cumsum([0, *sizes])
        self._class_k_slices = {h.name: slice(starts[i], starts[i + 1])
                                for i, h in enumerate(hocbfs)}
        self._class_k_index = self.DeclareNumericParameter(BasicVector(
            np.concatenate([h.class_k_defaults for h in hocbfs]) if hocbfs else np.zeros(0)))
        self._control_state = self.DeclareDiscreteState(q)
        self._diagnostics_state = self.DeclareDiscreteState(self.layout.size)
        # the outputs before the last (an estimate's age + actuation_delay), newest first:
        # the steps an estimate with jumps has not seen (robust.EstimatedTorqueError)
        age = getattr(self._rows, "control_history", None)
        self._older = None if age is None else age + self._delay
        self._history = (self.DeclareDiscreteState(BasicVector(np.full(self._older * q, nan)))
                         if self._older else None)
        self._control_port = self.DeclareStateOutputPort("control", self._control_state)
        self._diagnostics_port = self.DeclareStateOutputPort(
            "diagnostics", self._diagnostics_state)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._dt, offset_sec=0.0, update=self._update)

        self._intersample = None
        if intersample == "interval" and hocbfs:
            self._intersample = IntersampleMargin(model=model, hocbfs=hocbfs, dt=self._dt)

    # Ports and parameters.
    def get_state_input_port(self) -> InputPort:
        return self._state_port

    def get_parameter_input_port(self, group: str) -> InputPort:
        return self.GetInputPort(group)

    def get_nominal_control_input_port(self) -> InputPort:
        if self._nominal_port is None:
            raise RuntimeError("this controller was built with use_nominal_control=False")
        return self._nominal_port

    def get_control_output_port(self) -> OutputPort:
        return self._control_port

    def get_diagnostics_output_port(self) -> OutputPort:
        return self._diagnostics_port

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def model(self) -> ModelBase:
        return self._model

    @property
    def actuation_delay(self) -> int:
        """The periods from choosing a control to the plant applying it (0 or 1)."""
        return self._delay

    @property
    def intersample(self) -> IntersampleMargin | None:
        """The IntersampleMargin of option intersample="interval", or None."""
        return self._intersample

    @property
    def uses_nominal_control(self) -> bool:
        return self._nominal_port is not None

    @property
    def qp(self) -> HocbfClfQp:
        """The HocbfClfQp this controller updates and solves each step."""
        return self._qp

    @property
    def socp(self) -> RobustSocp | MassSocp | None:
        """The cone program solved instead of the QP with a PayloadError (a MassSocp for a
        point mass of unknown mass), or None."""
        return self._socp

    @property
    def model_errors(self) -> list:
        """The model-error statements the rows are robust to (a list)."""
        return list(self._model_errors)

    @property
    def hocbfs(self) -> tuple[Barrier, ...]:
        return tuple(self._hocbfs)

    @property
    def clfs(self) -> tuple[CLF, ...]:
        return tuple(self._clfs)

    @property
    def row_source(self) -> RowSource:
        """What the update computes its rows with; `source(x, t, parameters, class_k,
        inputs)` returns a RowValues (hocbf_drake.rows)."""
        return self._rows

    @property
    def class_k_layout(self) -> dict[str, slice]:
        """The slice of each HOCBF's class-K parameters (a dict by HOCBF name) in the flat
        vector of all of them (the Context's numeric parameter; `solve_at`'s
        class_k_parameters)."""
        return dict(self._class_k_slices)

    def set_class_k_parameters(self, context: Context, name: str, values: Vector) -> None:
        """Sets the flat class-K parameters (p1, q1, p2, q2, ...) of one HOCBF.

        Args:
            context: this controller's context, or a root context holding it.
            name: the HOCBF's name.
            values: its flat class-K parameters.
        """
        if name not in self._class_k_slices:
            raise ValueError(f"no HOCBF named {name!r}; have {list(self._class_k_slices)}")
        hocbf = next(h for h in self._hocbfs if h.name == name)
        values = hocbf.check_class_k_parameters(values)
        parameter = own_context(self, context, mutable=True).get_mutable_numeric_parameter(
            self._class_k_index)
        parameter.get_mutable_value()[self._class_k_slices[name]] = values

    def set_sample_state(self, context: Context, *, control: Vector,
                         diagnostics: Vector) -> None:
        """Sets the controller's two states, what its update last wrote.

        With `qp.warm_start`, this puts the controller back where a run left
        it at a sample time (to continue that run: `hocbf_drake.simulation.resume`).

        Args:
            context: this controller's context, or a root context holding it.
            control: the control held (q values).
            diagnostics: the diagnostics vector (`layout.size` values).
        """
        own = own_context(self, context, mutable=True)
        own.get_mutable_discrete_state(self._control_state).SetFromVector(
            np.asarray(control, dtype=float))
        own.get_mutable_discrete_state(self._diagnostics_state).SetFromVector(
            np.asarray(diagnostics, dtype=float))

    def get_class_k_parameters(self, context: Context, name: str) -> np.ndarray:
        """The flat class-K parameters of one HOCBF (own or root context)."""
        if name not in self._class_k_slices:
            raise ValueError(f"no HOCBF named {name!r}; have {list(self._class_k_slices)}")
        return own_context(self, context, mutable=True).get_numeric_parameter(
            self._class_k_index).CopyToVector()[self._class_k_slices[name]]

    # The QP step.
    def _inputs(self, context):
        x = self._state_port.Eval(context)
        theta = (np.concatenate([p.Eval(context) for p in self._parameter_ports])
                 if self._parameter_ports else self._no_parameters)
        return x, theta

    def _initialize(self, context, discrete_state):
        if self._check_initial:
            x, theta = self._inputs(context)
            t = context.get_time()
            for h in self._hocbfs:
                h.check_initial_state(x, t, theta, self.get_class_k_parameters(context, h.name))
        self._qp.reset()  # every run starts the exact step from the same (empty) set
        if not (self._model_errors and self._check_initial):
            return self._update(context, discrete_state, first=True)
        try:  # whatever the policy: a model-error bound the QP cannot meet at x0 is bad input
            return self._update(context, discrete_state, strict=True, first=True)
        except InfeasibleQpError as error:
            raise ValueError("the model_error bound makes the QP infeasible at the initial "
                             f"state: {error}") from None

    def _update(self, context, discrete_state, strict=False, first=False):
        """The periodic update (first: the initialization's, before any output)."""
        x, theta = self._inputs(context)
        t = context.get_time()
        t_row = t
        inputs = ({name: port.Eval(context) for name, port in self._abstract_ports.items()}
                  if self._abstract_ports else None)
        if self._delay:  # solve where the control will act: one period ahead
            torque = (sum(_estimate(inputs[port]) for port in self._estimate_ports)
                      if inputs and self._estimate_ports else None)
            x = self._predicted(x, t, theta, context.get_discrete_state(
                self._control_state).value(), torque)
            t_row = t + self._dt
        k = context.get_numeric_parameter(self._class_k_index).value()
        if self._older is not None:  # the last outputs, newest first (NaN: none yet)
            last = context.get_discrete_state(self._control_state).value()
            last = np.full(last.size, nan) if first else last
            older = (context.get_discrete_state(self._history).value() if self._history
                     is not None else last[:0])
            inputs = {**(inputs or {}), CONTROL_HISTORY: np.concatenate(
                [last, older]).reshape(-1, last.size)}
        control, diagnostics, _ = self._step(
            x, t, t_row, theta, k, inputs,
            self._nominal_port.Eval(context) if self._nominal_port is not None else None,
            strict)
        if control is not None:  # None: policy "hold" keeps the last control
            discrete_state.set_value(self._control_state, control)
        if self._history is not None:
            discrete_state.set_value(self._history, np.concatenate([last, older])[:older.size])
        discrete_state.set_value(self._diagnostics_state, diagnostics)

    def solve_at(self, x: np.ndarray, t: float, *, parameters: np.ndarray,
                 class_k_parameters: np.ndarray, inputs: Mapping[str, Any] | None = None,
                 nominal_control: Vector | None = None,
                 ) -> tuple[np.ndarray | None, np.ndarray, QpResult]:
        """The periodic update's arithmetic at one state, without a Context.

        The same computation the update runs at a sample time (rows, QP,
        policy), from the values its ports and parameters would hold; it
        changes nothing but the QP's warm start (`qp.warm_start`), as the
        update does. Without actuation delay (x is the state the QP is solved
        at).

        Args:
            x: the state (n floats, an array).
            t: the sample time.
            parameters: the run-time parameters, one flat array in group order.
            class_k_parameters: every HOCBF's flat class-K parameters, one
                array barrier after barrier as the Context holds them
                (`class_k_layout`; not checked here).
            inputs: {port name: value} of the row source's other inputs, if any
                (with an EstimatedTorqueError's jumps, also
                `robust.CONTROL_HISTORY`: the last output and the age +
                actuation_delay before it, newest first, k x q; NaN rows:
                none yet).
            nominal_control: u_nom with use_nominal_control=True.

        Returns:
            (control, diagnostics, result): arrays, what the update writes to
            its two states (control None where policy "hold" keeps the last
            one), and the QpResult (with a PayloadError, the cone program's).

        Raises:
            InfeasibleQpError: a failed QP under policy "stop".
        """
        if self._older is not None:
            made = np.asarray((inputs or {}).get(CONTROL_HISTORY, ()), dtype=float)
            count = 1 + self._older
            if made.shape != (count, self._num_controls):
                raise ValueError(f"inputs[{CONTROL_HISTORY!r}] of shape {made.shape} must be "
                                 f"the last {count} outputs ({count} x {self._num_controls}): "
                                 "the rows bound the torque error's jumps at the control's "
                                 "steps")
        return self._step(x, t, t, parameters, class_k_parameters, inputs, nominal_control,
                          False)

    def _step(self, x, t, t_row, theta, k, inputs, u_nom, strict):
        """(control or None, diagnostics, result) of the QP at x; t_row: the rows' time."""
        rows = self._rows(x, t_row, theta, k, inputs)
        if self._arrays:
            return self._step_arrays(x, t, theta, rows, u_nom, strict)
        values, blocks = rows.values, rows.layout
        G, h, psi = values[blocks.rows], values[blocks.bounds], values[blocks.psi]
        flags = values[blocks.enabled]
        known = all_finite(flags)
        off = [] if not flags or (known and min(flags) > 0.5) else [  # eq. 18 idle; NaN too
            i for i, f in zip(self._switchable, flags, strict=True) if not f > 0.5]
        mu = None
        if self._intersample is not None:  # a . u + c >= mu_k: safe between samples
            a = rows.barrier_a
            mu = self._intersample.margins(x, t, theta, k, rows.barrier_c, a, skip=off)
            nb = len(mu)  # the barrier rows come first
            h = [h_i + m / (sqrt(sum(v * v for v in a_i)) or 1.0)  # unit rows: mu / |a|
                 for h_i, m, a_i in zip(h[:nb], mu.tolist(), a.tolist(), strict=True)
                 ] + list(h[nb:])
        used = psi
        if off:  # rows switched off: a zero row, bound -inf, psi NaN
            G, h, psi, n = list(G), list(h), list(psi), blocks.shape[1]
            for i in off:
                for r in self._rows_of[i]:
                    G[r * n:(r + 1) * n] = [0.0] * n
                    h[r] = -inf
                psi[self._psi_of[i]] = [nan] * self._hocbfs[i].relative_degree
            used = [p for p, i in zip(values[blocks.psi], self._psi_owner, strict=True)
                    if i not in off]
        if not known or not all_finite(used):
            h = [nan] * len(h)  # a flag or a psi in use is not finite: no QP (NON_FINITE)
        if self._socp is not None:  # a payload: the cone program
            on = np.array([i not in off for i in range(self._num_barriers)])
            if any(map(isnan, h)):  # a flag or a psi in use is not finite: NON_FINITE
                u_nom = np.full(len(u_nom), nan)
            result, used = self._socp.solve_rows(rows, on, u_nom)
            return self._finish(t, x, theta, rows, psi, result, off=off,
                                robust=rows.model_error + np.nan_to_num(used), strict=strict)
        result = self._qp.solve_flat(G, h, u_nom)
        return self._finish(t, x, theta, rows, psi, result, off=off, mu=mu,
                            robust=rows.model_error if self._model_errors else None,
                            strict=strict)

    def _step_arrays(self, x, t, theta, rows, u_nom, strict):
        """`_step` for a row source of arrays (hundreds of rows): the same steps in numpy.

        The source has switched its rows off itself (bound -inf, psi NaN: `rows.off`).
        """
        h, psi = rows.h, rows.psi
        if np.count_nonzero(np.isfinite(psi)) != psi.size - rows.psi_off:
            h = np.full(h.shape, nan)  # a psi in use is not finite (those off are NaN): no QP
        result = self._qp.solve_arrays(rows.G, h, u_nom)
        return self._finish(t, x, theta, rows, psi, result, off=rows.off, strict=strict)

    def _predicted(self, x, t, theta, u, torque=None):
        """x one period ahead under the held u (Heun's rule on the model, with the estimated
        torque error r where one is read: vdot + M^-1 r); x if not finite."""
        if not (np.isfinite(x).all() and np.isfinite(theta).all() and np.isfinite(u).all()
                and (torque is None or np.isfinite(torque).all())):
            return x
        dt, model = self._dt, self._model

        def rate(x_, t_):
            if torque is None:
                f, g = model.dynamics_at(x_, theta, t_)
                return f + g @ u
            state = cast(Any, model).state_at(x_, t_, theta)  # a PlantModel's: v last
            f, g = state.dynamics()
            xdot = f + g @ u
            xdot[-torque.size:] += state.solve_mass(torque)
            return xdot

        k1 = rate(x, t)
        return x + 0.5 * dt * (k1 + rate(x + dt * k1, t + dt))

    def _finish(self, t, x, theta, rows, psi, result, off=(), mu=None, robust=None,
                strict=False):
        """(control, diagnostics, result) of a solved QP, or the policy's (control None).

        off: the HOCBFs whose rows were switched off (a list; for array rows a mask
        over the HOCBFs, or None); robust: each QP row's model-error margin at
        the answer (None without a model error); strict: raise on a failed QP
        whatever the policy.
        """
        status = result.status
        nb, q = self._num_barriers, self._num_controls
        if status == QpStatus.SOLVED and self._arrays:  # no model error on array rows
            z, tol = result.z, result.active_tolerance
            margins: np.ndarray | list[float] = np.asarray(result.residual[:nb], dtype=float)
            if off is not None:
                margins = np.where(off, nan, margins)
            diag: np.ndarray | list[float] = np.concatenate(
                [[t, 0.0, 0.0], z[q:], psi, margins <= tol, margins,
                 [self._solver_codes[result.solver]], rows.extra])
            return np.array(z[:q]), diag, result
        extra = rows.extra if self._arrays else rows.values[rows.layout.extra]
        robust = [] if robust is None else np.asarray(robust, dtype=float).tolist()
        robust_rows = robust  # per QP row (the messages); below per HOCBF (the diagnostics)
        if self._row_owner is not None and robust:  # several rows for one HOCBF
            robust = [robust[r[0]] if len(r) == 1 else nan for r in self._rows_of]
        if self._arrays:
            off = [] if off is None else np.flatnonzero(off).tolist()
        if status == QpStatus.SOLVED:
            z, tol = result.z, result.active_tolerance
            margins = result.residual[:nb]
            if self._row_owner is not None:  # per HOCBF: its least row, its worst vertex
                margins, robust = self._per_barrier(rows, z[:q], result.residual, robust)
            diag = [t, 0.0, 0.0, *z[q:], *psi,
                    *[1.0 if m <= tol else 0.0 for m in margins],
                    *margins, self._solver_codes[result.solver], *extra, *robust]
            for i in off:
                diag[self.layout.margin_indices[i]] = nan
                if robust:
                    diag[self.layout.model_error_block.start + i] = nan
            return np.array(z[:q]), np.array(diag), result
        if self._policy == "stop" or strict:
            on = [i for i in range(nb) if i not in off]
            raise self._error(t, x, theta, status, rows.barrier_a, rows.barrier_c, on,
                              mu=mu, flags=rows.enabled, reason=result.reason,
                              robust=robust_rows, nominal=None if self._row_owner is None
                              else rows.nominal,
                              payload=rows if self._socp is not None else None)
        layout = self.layout
        diag = np.zeros(layout.size)
        diag[layout.time] = t
        diag[layout.status] = status
        diag[layout.held] = 1.0
        diag[layout.psi_block] = psi
        diag[layout.margin_indices] = np.nan
        diag[layout.extra_block] = extra
        diag[layout.model_error_block] = robust if robust else []
        return None, diag, result  # the control keeps its last value (policy "hold")

    def _per_barrier(self, rows, u, residual, robust):
        """(margins, model errors) per HOCBF of rows owned by HOCBFs (a ParameterBox).

        margin: the least unit-norm residual of its rows; model error: its
        nominal row's value at u less its worst robust row's.
        """
        margins = [min(residual[r] for r in rs) for rs in self._rows_of]
        if not robust:
            return margins, robust
        values, layout = rows.values, rows.layout  # flat lists: no arrays per step
        a, c, nominal = (values[layout.barrier_a], values[layout.barrier_c],
                         values[layout.nominal])
        q, nb = len(u), len(self._rows_of)
        value = [c_r + sum(map(mul, a[r * q:r * q + q], u)) for r, c_r in enumerate(c)]
        return margins, [
            nominal[nb * q + i] + sum(map(mul, nominal[i * q:i * q + q], u))
            - min(value[r] for r in rs) for i, rs in enumerate(self._rows_of)]

    def _robust_sentence(self, a, c, margin, label="", nominal=None):
        """What a row's model-error margin asks of the control bound, in words ("" if none).

        label: the parameter-box vertex the row stands for ("" if none);
        nominal: (a, c) of its HOCBF's nominal row, for a vertex row.
        """
        if not label and (margin is None or not margin > 0):
            return ""
        factor = effort_factor(a, c, self._model.u_min, self._model.u_max)
        a_n, c_n = (a, c + margin) if nominal is None else nominal
        fits = effort_factor(a_n, c_n, self._model.u_min, self._model.u_max) <= 1.0
        need = ("no control helps: its u coefficients are zero" if not np.isfinite(factor)
                else f"it would need the control bound x{factor:.3g}")
        kept = f"keeps a margin of {float(margin):.6g} for it" if margin else ""
        where = f"at {label} the row {kept}".rstrip() if label else f"the row {kept}"
        fits = (" (the nominal row holds)" if label else " (without the margin it holds)") \
            if fits else ""
        return (f": the model-error bound is too large for the control bound: {where}{fits}; "
                f"{need}")

    def _at(self, r):
        """` at <the parameter-box vertex>` QP row r stands for, or ""."""
        label = self._rows.row_labels[r] if self._row_owner is not None else ""
        return f" at {label}" if label else ""

    def _row_name(self, r):
        """`the HOCBF 'name' row` of QP row r (at its vertex, if it stands for one)."""
        return f"the HOCBF {self._hocbfs[self._owner[r]].name!r} row{self._at(r)}"

    def _proof_sentence(self, weights, gap, problem):
        """The rows of a Farkas combination (`HocbfClfQp.infeasibility_proof`), in words."""
        _, _, G, h = problem
        nb, q = len(self._owner), self._model.num_controls
        terms = []
        for i in np.flatnonzero(weights > 1e-12):
            if i < nb:
                what = self._row_name(i)
            else:
                j = int(np.flatnonzero(G[i, :q])[0])
                what = (f"u[{j}] >= {float(h[i])!r}" if G[i, j] > 0 else
                        f"u[{j}] <= {float(-h[i])!r}")
                what = f"the control bound {what}"
            terms.append(f"{float(weights[i]):.6g} x {what}")
        bound = any("control bound" in term for term in terms)
        return (("the HOCBF rows together conflict with the control bound" if bound else
                 "the HOCBF rows conflict with each other") + " (a proof: " +
                " + ".join(terms) + f", each row scaled to unit norm in u, add up to 0 . u "
                f">= {gap!r} > 0, so one of them falls short by {gap:.3g} or more whatever "
                "u is)")

    def _error(self, t, x, theta, status, A, c, on, mu=None, flags=None, reason="",
               robust=(), nominal=None, payload=None):
        """The InfeasibleQpError of a failed QP; its sentences are worked out when read.

        A, c, robust: per QP row; on: the HOCBFs (indices) not switched off;
        mu: the inter-sample margins (per HOCBF: one row each); nominal: (a,
        c) of each HOCBF's nominal row where rows stand for box vertices;
        payload: the RowValues of a cone program (a payload's margin grows with u).
        """
        x, theta = np.array(x, dtype=float), np.array(theta, dtype=float)
        problem = self._qp.problem()  # copies: the QP object moves on with the next run

        def conflicts():
            return self._conflicts(t, x, theta, status, A, c, on, mu, flags, reason, robust,
                                   nominal, problem, payload)

        return InfeasibleQpError(f"HOCBF-CLF QP {status.name} at t={t!r}, state x={x.tolist()}",
                                 time=t, state=x.copy(), status=status, conflicts=conflicts)

    def _conflicts(self, t, x, theta, status, A, c, on, mu, flags, reason, robust, nominal,
                   problem, payload=None):
        """The sentences naming what conflicts in a failed QP (`problem`: its data)."""
        conflicts = []
        on_rows = [r for r, i in enumerate(self._owner) if i in on]
        if status == QpStatus.NON_FINITE:
            if not np.isfinite(x).all():
                conflicts.append(f"the state input holds non-finite values {x.tolist()}")
            elif flags is not None and not np.isfinite(flags).all():
                conflicts.append(f"a row's enabled flag (a parameter input) is not finite, so "
                                 f"it is unknown whether the row applies: {theta.tolist()}")
            elif not np.isfinite(theta).all():
                conflicts.append(f"a parameter input holds non-finite values {theta.tolist()}")
            elif mu is not None and not np.isfinite(mu[on]).all():
                for i in on:
                    if not np.isfinite(mu[i]):
                        conflicts.append(
                            f"the inter-sample margin of the HOCBF {self._hocbfs[i].name!r} is "
                            f"{float(mu[i])!r}: no enclosure of the states reachable in one "
                            f"period dt={self._dt!r} was found")
            else:
                for r in on_rows:
                    if not (np.isfinite(A[r]).all() and np.isfinite(c[r])):
                        conflicts.append(
                            f"{self._row_name(r)} is not finite: a={A[r].tolist()},"
                            f" c={float(c[r])!r}")
                conflicts = conflicts or [reason if reason and "range" in reason else
                                          "a CLF row or the nominal control is not finite"]
        else:  # every sentence below states a proof, or says that nothing was proven
            rows = ", ".join(
                f"{self._hocbfs[i].name!r}{self._at(r)}: {A[r].tolist()} . u + {float(c[r])!r}"
                " >= 0" for r, i in enumerate(self._owner))
            margins = self._qp.margins_within_bounds(A, c if mu is None else c - mu)
            if status == QpStatus.INFEASIBLE:
                for r in on_rows:
                    if payload is not None:  # a payload's margin grows with u: each row alone
                        best, margin = best_robust_row(payload, r, self._model.u_min,
                                                       self._model.u_max)
                        if best < 0:
                            conflicts.append(
                                f"{self._row_name(r)} cannot keep its model-error margin with "
                                f"any control in the bound [{self._model.u_min.tolist()}, "
                                f"{self._model.u_max.tolist()}]: its best value is {best!r}, "
                                f"with a margin of {margin:.6g} at that control")
                    elif margins[r] < 0:
                        i = self._owner[r]
                        conflicts.append(
                            f"{self._row_name(r)} {A[r].tolist()} . u + {float(c[r])!r}"
                            f" >= 0 cannot hold within the control bound (best value "
                            f"{float(margins[r])!r})" + self._robust_sentence(
                                A[r], c[r], robust[r] if len(robust) else None,
                                self._rows.row_labels[r] if nominal is not None else "",
                                None if nominal is None else (nominal[0][i], nominal[1][i])))
                if not conflicts:
                    proof = None if payload is not None else self._qp.infeasibility_proof(problem)
                    conflicts.append(
                        self._proof_sentence(*proof, problem) if proof is not None else
                        f"{reason or 'a solver proved the rows infeasible'} (its "
                        f"certificate; no combination of the rows with the control bound "
                        f"[{self._model.u_min.tolist()}, {self._model.u_max.tolist()}] was "
                        f"found here): {rows}")
            else:  # SOLVER_FAILED: nothing is proven
                conflicts.append(f"{reason or 'no solver returned a checked answer'}; the "
                                 f"rows: {rows}; the control bound "
                                 f"[{self._model.u_min.tolist()}, {self._model.u_max.tolist()}]")
        if len(robust) and status != QpStatus.NON_FINITE:
            conflicts.append("each HOCBF row keeps a margin for the model error " + str({
                self._hocbfs[i].name: float(robust[self._rows_of[i][0]]) for i in on}) + (
                " (a payload's margin grows with u: the cone program's part is not counted "
                "in the rows above)" if self._socp is not None else "") + (
                " and holds at every vertex of the parameter box" if nominal is not None
                else ""))
        if mu is not None and status != QpStatus.NON_FINITE:
            conflicts.append("each HOCBF row must hold with its inter-sample margin "
                             "(a . u + c >= mu): mu = " + str(
                                 {self._hocbfs[i].name: float(mu[i]) for i in on}))
        return conflicts
