"""An HOCBF safety filter inserted between any Drake controller and its plant.

The filter is a HocbfClfController with `use_nominal_control=True`: at each
`t_k = k dt` it solves (eq. 20 with the cost of a safety filter)::

    min  (u - u_nom)^T H (u - u_nom)
    s.t. L_f psi_{m-1} + L_g psi_{m-1} u + alpha_m(psi_{m-1}) >= 0   every HOCBF (eq. 18)
         u_min <= u <= u_max

and holds the answer until t_{k+1}. Where `u_nom` already satisfies every
row and the bound, the answer is `u_nom` itself: far from the boundary the
nominal control passes through unchanged. ::

                        +--------------- safety filter ---------------+
 nominal controller --> | nominal_control                             |
 (PD, LQR, yours)       |        HocbfClfController       control ---+--> plant actuation
                        | state                                       |
                        +---^-----------------------------------------+
 plant state ---------------+
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, InputPort, OutputPort
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink, ZeroOrderHold

from hocbf_drake.aliases import ParameterValues
from hocbf_drake.barrier import Barrier
from hocbf_drake.model import ModelBase
from hocbf_drake.qp import QpStatus
from hocbf_drake.robust import EstimatedTorqueError, as_model_errors
from hocbf_drake.systems.controller import HocbfClfController, InfeasibleQpError
from hocbf_drake.systems.momentum_observer import MomentumObserver, filter_horizon

__all__ = [
    "SafetyFilterLoggers",
    "SafetyFilterRun",
    "add_safety_filter",
    "add_safety_filter_loggers",
    "connected_output",
    "plant_step",
    "simulate_safety_filter",
]


def connected_output(builder, input_port):
    """The OutputPort connected to `input_port` in `builder`, or None."""
    key = (input_port.get_system(), input_port.get_index())
    for (system, index), (source, out_index) in builder.connection_map().items():
        if system is key[0] and index == key[1]:
            return source.get_output_port(out_index)
    return None


def _port_label(port):
    return f"{port.get_system().get_name()!r}.{port.get_name()!r}"


def plant_step(builder: DiagramBuilder, input_port: InputPort) -> float:
    """The time step of the discrete MultibodyPlant the control fed to `input_port` reaches,
    0.0 if none (a continuous plant, or a system that is no plant).

    The signal is followed into the Diagrams that export the port and on from
    any other system through what its outputs connect to (a delay's hold, a
    driver; in `builder`, or inside the Diagram it was exported from); where
    it reaches several plants, the largest step.
    """
    def downstream(connections):
        out: dict[int, list] = {}
        for (system, index), (source, _) in connections.items():
            out.setdefault(id(source), []).append((system, index))
        return out

    todo = [(input_port.get_system(), input_port.get_index(),
             downstream(builder.connection_map()))]
    seen, steps = set(), []
    while todo:
        system, index, inside = todo.pop()
        if (id(system), int(index)) in seen:
            continue
        seen.add((id(system), int(index)))
        if isinstance(system, MultibodyPlant):
            steps.append(system.time_step())
        elif isinstance(system, Diagram):
            connections = downstream(system.connection_map())
            todo.extend((s, i, connections) for s, i in system.GetInputPortLocators(index))
        else:
            todo.extend((s, i, inside) for s, i in inside.get(id(system), ()))
    return max(steps, default=0.0)


def add_safety_filter(builder: DiagramBuilder, *, model: ModelBase, hocbfs: Sequence[Barrier],
                      dt: float, plant_state_port: OutputPort, plant_actuation_port: InputPort,
                      nominal_control_port: OutputPort | None = None,
                      parameter_ports: Mapping[str, OutputPort] | None = None,
                      name: str = "safety_filter", estimator: MomentumObserver | None = None,
                      **controller_kwargs: Any) -> HocbfClfController:
    """Adds an HOCBF safety filter to `builder`: nominal -> filter -> plant.

    Either give `nominal_control_port`, or leave it None to insert the filter
    into an existing connection: the output now connected to
    `plant_actuation_port` is disconnected from it and becomes the nominal
    control.

    Args:
        builder: the DiagramBuilder holding the plant and the nominal controller.
        model: the ControlAffineModel of the plant (e.g. `MultibodyModel(...).model`);
            its state must be what `plant_state_port` outputs, in that order,
            and its control what `plant_actuation_port` takes.
        hocbfs: the HOCBF objects on `model`.
        dt: the filter's sample period, > 0.
        plant_state_port: the plant's state output (for a MultibodyPlant,
            `plant.get_state_output_port()`).
        plant_actuation_port: the plant's control input (for a MultibodyPlant,
            `plant.get_actuation_input_port()`).
        nominal_control_port: the nominal controller's output, or None (see above).
        parameter_ports: {group: OutputPort} feeding the model's run-time
            parameter groups; groups left out stay unconnected for the caller.
        name: the filter's system name.
        estimator: a MomentumObserver (hocbf_drake.systems) to add and wire:
            it reads the plant state and the filter's control, and the rows
            take its torque-error estimate and bound (an EstimatedTorqueError
            joins `model_error`); or None. Its period must be dt, and its
            bound must cover the time until the control chosen with it stops
            acting: `horizon` >= `filter_horizon(dt, actuation_delay=,
            plant_step=)`, the step that of the discrete MultibodyPlant the
            actuation port leads to (`plant_step`: through Diagrams that
            export it and systems between, a delay's hold) (the filter reads
            the estimate a period after it is made: Drake's simultaneous
            updates). With `actuation_delay=1` it reads the control through
            a one-period hold (what the plant got). An observer with `jumps`
            gives the rows `EstimatedTorqueError(jumps=)` (the filter then
            solves a cone program), with `other_error` also its mass bound
            (`mass_bound=True`).
        **controller_kwargs: further HocbfClfController arguments (clfs,
            control_weight, infeasibility_policy, check_initial_state, solver,
            fallback, model_error, ...).

    Returns:
        The HocbfClfController added (its `control` drives the plant).

    Raises:
        ValueError: port sizes disagree with the model, the actuation input is
            connected to something other than the nominal control, no
            nominal control is given and none is connected, or an estimator
            whose period or horizon does not fit the filter's.
    """
    if "use_nominal_control" in controller_kwargs:
        raise ValueError("a safety filter always uses its nominal control; do not pass "
                         "use_nominal_control")
    n, q = model.num_states, model.num_controls
    if plant_state_port.size() != n:
        raise ValueError(f"the state port {_port_label(plant_state_port)} has size "
                         f"{plant_state_port.size()}, the model {model.name!r} has {n} states")
    if plant_actuation_port.size() != q:
        raise ValueError(f"the actuation port {_port_label(plant_actuation_port)} has size "
                         f"{plant_actuation_port.size()}, the model {model.name!r} has {q} "
                         "controls")
    current = connected_output(builder, plant_actuation_port)
    if nominal_control_port is None:
        if current is None:
            raise ValueError(f"the actuation port {_port_label(plant_actuation_port)} is not "
                             "connected: pass nominal_control_port")
        nominal_control_port = current
    elif current is not None and current is not nominal_control_port and not (
            current.get_system() is nominal_control_port.get_system()
            and current.get_index() == nominal_control_port.get_index()):
        raise ValueError(f"the actuation port {_port_label(plant_actuation_port)} is already "
                         f"connected to {_port_label(current)}, not to the nominal control "
                         f"{_port_label(nominal_control_port)}")
    if nominal_control_port.size() != q:
        raise ValueError(f"the nominal control {_port_label(nominal_control_port)} has size "
                         f"{nominal_control_port.size()}, the model has {q} controls")
    if current is None and builder.IsConnectedOrExported(plant_actuation_port):
        raise ValueError(f"the actuation port {_port_label(plant_actuation_port)} is exported "
                         "from the diagram; the filter cannot drive it")
    parameter_ports = dict(parameter_ports or {})
    unknown = set(parameter_ports) - set(model.parameters)
    if unknown:
        raise ValueError(f"unknown parameter group(s) {sorted(unknown)}; the model has "
                         f"{list(model.parameters)}")
    if estimator is not None:
        if not isinstance(estimator, MomentumObserver):
            raise ValueError(f"estimator={estimator!r} must be a MomentumObserver")
        if estimator.period != dt:
            raise ValueError(f"the estimator's period {estimator.period!r} s is not the "
                             f"filter's dt={dt!r} s: its bound covers one of its own periods")
        estimate = EstimatedTorqueError(jumps=estimator.jumps, age=0 if estimator.current else 1,
                                        mass_bound=estimator.bounds_mass)
        controller_kwargs["model_error"] = [*as_model_errors(
            controller_kwargs.get("model_error")), estimate]
    controller = HocbfClfController(model=model, hocbfs=hocbfs, dt=dt,
                                    use_nominal_control=True, **controller_kwargs)
    delay = controller.actuation_delay
    if estimator is not None:
        step = plant_step(builder, plant_actuation_port)
        needed = filter_horizon(dt, actuation_delay=delay, plant_step=step,
                                current=estimator.current)
        if estimator.horizon < needed - 1e-12:
            raise ValueError(
                f"the estimator's bound covers horizon={estimator.horizon!r} s after its next "
                f"period, but the filter reads it "
                f"{'at once' if estimator.current else 'a period after it is made'} and its "
                f"control acts {1 + delay} period(s) after that (actuation_delay={delay!r}) "
                f"and a plant step of {step!r} s more: construct the MomentumObserver with "
                f"horizon={needed!r}")
    # Only now, with every argument checked, is the builder changed.
    if current is not None:
        builder.Disconnect(current, plant_actuation_port)
    builder.AddNamedSystem(name, controller)
    builder.Connect(plant_state_port, controller.get_state_input_port())
    builder.Connect(nominal_control_port, controller.get_nominal_control_input_port())
    builder.Connect(controller.get_control_output_port(), plant_actuation_port)
    for group, port in parameter_ports.items():
        builder.Connect(port, controller.get_parameter_input_port(group))
    if estimator is not None:
        builder.AddNamedSystem(f"{name}_estimator", estimator)
        builder.Connect(plant_state_port, estimator.get_state_input_port())
        applied = controller.get_control_output_port()
        if delay:  # what the plant got: the control of the QP a period before
            hold = builder.AddNamedSystem(f"{name}_applied_control", ZeroOrderHold(dt, q))
            builder.Connect(applied, hold.get_input_port())
            applied = hold.get_output_port()
        builder.Connect(applied, estimator.get_applied_control_input_port())
        builder.Connect(estimator.get_estimate_output_port(),
                        controller.GetInputPort(estimate.port))
    return controller


@dataclass
class SafetyFilterLoggers:
    """Loggers around a safety filter, and sample-and-holds of what its QPs saw.

    Attributes:
        controller: the filter (HocbfClfController).
        nominal_hold: a ZeroOrderHold sampling the nominal control at the
            filter's sample times, so its log holds exactly the u_nom each QP saw.
        state_hold: the same for the plant state. (A discrete MultibodyPlant
            with sampled output ports shows an update at t_k the state after
            its own step at t_k, which a log at t_k does not hold yet.)
        state_logger: the plant state at every integrator step.
        sampled_state_logger: the held state, every dt: the x of each QP.
        nominal_logger, control_logger, diagnostics_logger: the held nominal
            control, the filtered control and the diagnostics, every dt.
        parameter_loggers: {group: logger} of each connected run-time
            parameter input (a moving obstacle's motion), at every step.
    """

    controller: HocbfClfController
    nominal_hold: ZeroOrderHold
    state_hold: ZeroOrderHold
    state_logger: VectorLogSink
    sampled_state_logger: VectorLogSink
    nominal_logger: VectorLogSink
    control_logger: VectorLogSink
    diagnostics_logger: VectorLogSink
    parameter_loggers: dict = field(default_factory=dict)

    def clear(self, context: Context) -> None:
        """Empties every log in a root context."""
        for logger in (self.state_logger, self.sampled_state_logger, self.nominal_logger,
                       self.control_logger, self.diagnostics_logger,
                       *self.parameter_loggers.values()):
            logger.FindMutableLog(context).Clear()

    def _logged_parameters(self, context, fine_t):
        """(N, p) flat parameters at every logged step, from the parameter loggers."""
        model = self.controller.model
        columns = []
        for group in model.parameters:
            log = self.parameter_loggers[group].FindLog(context)
            if not np.array_equal(log.sample_times(), fine_t):
                raise RuntimeError(f"the parameter log of {group!r} is not aligned with the "
                                   "state log")
            columns.append(log.data().T)
        return np.hstack(columns)

    def collect(self, context: Context, *, parameters: ParameterValues = None,
                error: InfeasibleQpError | None = None, tolerance: float = 1e-6,
                nominal_margins: bool = True, barrier_values: bool = True) -> "SafetyFilterRun":
        """The SafetyFilterRun logged in a root context.

        Args:
            context: the root context the Simulator ran.
            parameters: the model's run-time parameter values (if it has any),
                as for HOCBF.evaluate; default: as logged at every step by the
                parameter loggers (a moving obstacle's motion).
            error: the InfeasibleQpError that ended the run, if any.
            tolerance: `|u - u_nom|` above this (max norm, relative to
                `1 + |u_nom|`) counts as the filter changing the control.
            nominal_margins: compute `nominal_margin` and `nominal_safe` (every
                row at every QP sample, for u_nom); False leaves them empty.
            barrier_values: compute `b_fine` (every barrier at every logged
                step); False leaves it empty. A campaign that reads neither
                skips most of the cost of collecting a run.
        """
        controller = self.controller
        model = controller.model
        layout = controller.layout
        diagnostics = self.diagnostics_logger.FindLog(context).data()
        controls = self.control_logger.FindLog(context).data()
        nominal = self.nominal_logger.FindLog(context).data()
        sampled = self.sampled_state_logger.FindLog(context).data()
        states = self.state_logger.FindLog(context)
        # Each log column at t_j is published before the QP at t_j: the last
        # column stamped with a QP time holds that QP's answer, its u_nom and x.
        column = {}
        for j in range(diagnostics.shape[1]):
            column[float(diagnostics[layout.time, j])] = j
        times = np.array(sorted(column))
        cols = [column[t] for t in times]
        fine_t, fine_x = states.sample_times(), states.data().T
        index = np.searchsorted(fine_t, times)
        index = np.minimum(index, len(fine_t) - 1)
        if not np.allclose(fine_t[index], times, rtol=0.0, atol=1e-12):
            raise RuntimeError("the state log lacks some QP sample times")
        diag = diagnostics[:, cols]
        hocbfs = controller.hocbfs
        x = sampled[:, cols].T.copy()
        theta_fine = None
        theta = [parameters] * len(times)
        if parameters is None and model.parameters:  # as the filter saw them, every step
            theta_fine = self._logged_parameters(context, fine_t)
            theta = theta_fine[index]
        u, u_nom = controls[:, cols].T.copy(), nominal[:, cols].T.copy()
        nominal_safe = np.ones(len(times), dtype=bool)
        nominal_margin = {}
        for h in hocbfs if nominal_margins else []:
            k = controller.get_class_k_parameters(context, h.name)
            margins = []
            for xk, tk, uk, pk in zip(x, times, u_nom, theta, strict=True):
                row = h.evaluate(xk, tk, pk, k)
                margins.append(float(row.a @ uk + row.c))
            nominal_margin[h.name] = np.array(margins)
            nominal_safe &= nominal_margin[h.name] >= 0.0
        nominal_safe &= np.all((u_nom >= model.u_min) & (u_nom <= model.u_max), axis=1)
        if not nominal_margins:
            nominal_safe = np.zeros(0, dtype=bool)
        scale = 1.0 + np.abs(u_nom).max(axis=1) if len(u_nom) else np.zeros(0)
        changed = np.abs(u - u_nom).max(axis=1, initial=0.0) > tolerance * scale
        b_fine = (model.barrier_values(hocbfs, fine_x, fine_t, parameters, per_state=theta_fine)
                  if barrier_values else np.zeros((len(fine_t), 0)))
        status = diag[layout.status].astype(int)
        failed = np.flatnonzero(status != QpStatus.SOLVED)
        return SafetyFilterRun(
            t=times, x=x, u=u, u_nominal=u_nom,
            psi_all={h.name: diag[layout.psi[h.name]].copy() for h in hocbfs},
            active_all={h.name: diag[layout.active[h.name]].astype(bool) for h in hocbfs},
            extra_all={name: diag[i].copy() for name, i in layout.extra.items()},
            model_error_all={name: diag[i].copy() for name, i in layout.model_error.items()},
            status=status, changed=changed, nominal_safe=nominal_safe,
            nominal_margin=nominal_margin, t_fine=fine_t.copy(), x_fine=fine_x.copy(),
            b_fine={h.name: b_fine[:, i].copy() for i, h in enumerate(hocbfs)
                    if i < b_fine.shape[1]},
            feasible=error is None and failed.size == 0,
            infeasible_time=(error.time if error is not None
                             else float(times[failed[0]]) if failed.size else None),
            message=str(error) if error is not None else "",
            t_final=float(context.get_time()),
            u_min=model.u_min.copy(), u_max=model.u_max.copy())


def add_safety_filter_loggers(builder: DiagramBuilder, *, controller: HocbfClfController,
                              plant_state_port: OutputPort) -> SafetyFilterLoggers:
    """Logs the plant state, the nominal and filtered controls and diagnostics.

    Call after add_safety_filter, before `builder.Build()`.

    Args:
        builder: the DiagramBuilder holding the filter.
        controller: the filter returned by add_safety_filter.
        plant_state_port: the plant's state output (the filter's state input).

    Returns:
        SafetyFilterLoggers.
    """
    nominal = connected_output(builder, controller.get_nominal_control_input_port())
    if nominal is None:
        raise ValueError("the filter's nominal_control input is not connected")
    dt = controller.dt
    hold = builder.AddNamedSystem(f"{controller.get_name()}_nominal_hold",
                                  ZeroOrderHold(dt, controller.model.num_controls))
    builder.Connect(nominal, hold.get_input_port())
    state_hold = builder.AddNamedSystem(f"{controller.get_name()}_state_hold",
                                        ZeroOrderHold(dt, controller.model.num_states))
    builder.Connect(plant_state_port, state_hold.get_input_port())
    loggers = {
        "state_logger": LogVectorOutput(plant_state_port, builder),  # every step
        "sampled_state_logger": LogVectorOutput(state_hold.get_output_port(), builder,
                                                publish_period=dt),
        "nominal_logger": LogVectorOutput(hold.get_output_port(), builder, publish_period=dt),
        "control_logger": LogVectorOutput(controller.get_control_output_port(), builder,
                                          publish_period=dt),
        "diagnostics_logger": LogVectorOutput(controller.get_diagnostics_output_port(),
                                              builder, publish_period=dt),
    }
    for label, logger in loggers.items():
        logger.set_name(f"{controller.get_name()}_{label}")
    parameter_loggers = {}
    for group in controller.model.parameters:
        source = connected_output(builder, controller.get_parameter_input_port(group))
        if source is not None:  # every step, as the state
            parameter_loggers[group] = LogVectorOutput(source, builder)
            parameter_loggers[group].set_name(f"{controller.get_name()}_{group}_logger")
    return SafetyFilterLoggers(controller=controller, nominal_hold=hold, state_hold=state_hold,
                               parameter_loggers=parameter_loggers, **loggers)


@dataclass
class SafetyFilterRun:
    """One filtered run, sampled at the filter's QP times t_k (and finer for b).

    Attributes:
        t: (N,) QP sample times.
        x: (N, n) the plant state each QP saw.
        u: (N, q) the filtered control (held on [t_k, t_k + dt)).
        u_nominal: (N, q) the nominal control each QP saw.
        psi_all: {HOCBF name: (m, N)} the chain at x[k] (row 0 is b).
        active_all: {HOCBF name: (N,)} True where the row was active.
        extra_all: {name: (N,)} the row source's extra diagnostics (e.g. the
            geometry pair of each collision slot).
        model_error_all: {HOCBF name: (N,)} the margin each row kept for the
            controller's model error (empty without one).
        status: (N,) QpStatus values.
        changed: (N,) True where the filter changed the nominal control.
        nominal_safe: (N,) True where u_nominal satisfied every HOCBF row
            and the control bound (then the QP's answer is u_nominal).
        nominal_margin: {HOCBF name: (N,)} `a . u_nom + c` of each row.
        t_fine: (M,) every integrator step.
        x_fine: (M, n) the state there.
        b_fine: {HOCBF name: (M,)} each barrier b at every integrator step.
        feasible: False if a QP failed.
        infeasible_time: the time of the first failed QP, or None.
        message: the controller's message for it, or "".
        t_final: the end of the run.
        u_min, u_max: the model's control bound.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_nominal: np.ndarray
    psi_all: dict
    active_all: dict
    extra_all: dict
    model_error_all: dict
    status: np.ndarray
    changed: np.ndarray
    nominal_safe: np.ndarray
    nominal_margin: dict
    t_fine: np.ndarray
    x_fine: np.ndarray
    b_fine: dict
    feasible: bool
    infeasible_time: float | None
    message: str
    t_final: float
    u_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u_max: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def min_barrier(self) -> dict[str, float]:
        """{HOCBF name: min of b over every integrator step} (NaN for an empty run).

        A row slot counts only where it was in use (its b is NaN elsewhere).
        """
        return {name: float(np.nanmin(b)) if np.isfinite(b).any() else np.nan
                for name, b in self.b_fine.items()}


def simulate_safety_filter(diagram: Diagram, loggers: SafetyFilterLoggers, *, context: Context,
                           duration: float, parameters: ParameterValues = None,
                           nominal_margins: bool = True,
                           barrier_values: bool = True) -> SafetyFilterRun:
    """Runs a Diagram holding a safety filter; returns the SafetyFilterRun.

    Args:
        diagram: the built Diagram.
        loggers: its SafetyFilterLoggers.
        context: a root context of `diagram` with the initial state set
            (its logs are cleared here).
        duration: the simulated time, > 0.
        parameters: the model's run-time parameter values, if any.
        nominal_margins, barrier_values: what `SafetyFilterLoggers.collect`
            computes besides the logs (False: what the caller does not read).

    Returns:
        A SafetyFilterRun; a QP failure under policy "stop" ends the run
        (`feasible` False, `message` says why).
    """
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration={duration!r} must be finite and > 0")
    loggers.clear(context)
    simulator = Simulator(diagram, context)
    error = None
    try:
        simulator.Initialize()
        simulator.AdvanceTo(float(duration))
    except InfeasibleQpError as e:
        error = e
    return loggers.collect(context, parameters=parameters, error=error,
                           nominal_margins=nominal_margins, barrier_values=barrier_values)
