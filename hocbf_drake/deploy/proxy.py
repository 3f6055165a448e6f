"""The safety proxy: an HOCBF filter between an upstream commander and a robot's LCM driver.

The Diagram::

  upstream ----(command channel _UPSTREAM)--> LcmSubscriberSystem -> Iiwa/PandaCommandReceiver -+
                                                                                                v
  driver ---(status channel)--> LcmSubscriberSystem -> Iiwa/PandaStatusReceiver -> InputGuard --+
                                                                 x, (v_d, z), u_nom |
                                                                                    v
                                        HocbfClfController (the driven arm's rows, torque rows)
                                                                                    | safe command
  driver <--(command channel)-- LcmPublisherSystem <- Iiwa/PandaCommandSender <----+
  diagnostics channel <-- LcmScopeSystem <- [faults, the filter's diagnostics]

The Diagram is driven by the status, as Drake's own iiwa controller process
is (examples/kuka_iiwa_arm/iiwa_controller.cc): `SafetyProxy.step` waits on
the LcmInterfaceSystem for a status; when one arrives it runs one tick:
the subscribers take the newest messages (their forced updates), the guard
takes its periodic discrete update, then the filter its own (its QP sees
the guard's decision: this status and this command), and forced publishes
send the safe command, then the diagnostics. The filter's sample
time is the driver's status period; nothing waits on a clock, so a status
is answered as soon as its QP is solved. No status for `status_timeout`:
the proxy ticks on its own every period (the guard holds the braking command
at the last good state and flags it). Before the first status it publishes
nothing; the first good status starts the warm start (`SafetyProxy._warm_start`)
and is not answered, and from then on the QP never generates code while a
status waits. With a model error (`model_errors`) the rows keep its margin;
the estimator (a MomentumObserver) steps after each tick's publication, off
the latency path, as does the Meshcat view (hocbf_drake.deploy.view).
"""

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from struct import error as struct_error
from typing import Any

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.lcm import DrakeLcm
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import (
    LcmInterfaceSystem,
    LcmPublisherSystem,
    LcmScopeSystem,
    LcmSubscriberSystem,
)
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from hocbf_drake.class_k import ClassK
from hocbf_drake.deploy.config import ProxyConfig
from hocbf_drake.deploy.guard import FAULT_FIELDS, InputGuard
from hocbf_drake.deploy.robots import add_arm
from hocbf_drake.deploy.view import ProxyView, local_meshcat
from hocbf_drake.multibody.drive import DrivenMultibodyModel
from hocbf_drake.robust import AdditiveError, EstimatedTorqueError, PayloadError
from hocbf_drake.systems.controller import Diagnostics, HocbfClfController
from hocbf_drake.systems.momentum_observer import MomentumObserver, filter_horizon

__all__ = ["HISTORY", "ProxyParts", "SafetyProxy", "build_proxy", "control_plant",
           "model_errors", "proxy_barriers"]

HISTORY = 100_000  #: ticks kept in SafetyProxy's histories (latencies, split, ...)


def control_plant(config):
    """The arm alone, continuous, finalized: the filter's model (and the driver's control plant)."""
    plant = MultibodyPlant(time_step=0.0)
    add_arm(plant, **config.arm_model)
    plant.Finalize()
    plant.set_name(f"{config.robot}_control")
    return plant


def model_errors(config):
    """The model-error statements of a ProxyConfig (hocbf_drake.robust), in this order:

    AdditiveError on the torque (torque_error), PayloadError (payload),
    EstimatedTorqueError (estimator: the MomentumObserver's output).
    """
    errors: list[AdditiveError | PayloadError | EstimatedTorqueError] = []
    if config.torque_error is not None:
        e = config.torque_error
        errors.append(AdditiveError(bound=list(e.bound), on="torque",
                                    velocity_gain=list(e.viscous) or None))
    if config.payload is not None:
        p = config.payload
        errors.append(PayloadError(frame=p.frame, mass_max=p.mass_max,
                                   com_lower=tuple(p.com_lower), com_upper=tuple(p.com_upper),
                                   inertia_max=p.inertia_max))
    if config.estimator is not None:
        errors.append(EstimatedTorqueError())
    return errors


def proxy_barriers(mb, config):
    """The HOCBFs of a ProxyConfig on a DrivenMultibodyModel: joint limits, half-spaces, spheres."""
    k = [ClassK.linear(config.p1), ClassK.linear(config.p2)]
    plant = mb.plant
    hocbfs = []
    if config.joint_margin is not None:
        for index in plant.GetJointIndices():
            joint = plant.get_joint(index)
            if joint.num_positions() == 1 and np.isfinite(joint.position_lower_limits()[0]):
                hocbfs += mb.joint_limit_hocbfs(joint, class_k=k, margin=config.joint_margin)
    for h in config.half_spaces:
        hocbfs.append(mb.point_half_space_hocbf(
            h.frame, normal=h.normal, plane_point=h.point, point=h.offset, margin=h.margin,
            class_k=k, name=h.name or None))
    for s in config.spheres:
        hocbfs.append(mb.point_outside_sphere_hocbf(
            s.frame, center=s.center, radius=s.radius, point=s.offset, margin=s.margin,
            class_k=k, name=s.name or None))
    return hocbfs


@dataclass
class ProxyParts:
    """The proxy's Diagram and the systems a caller reads.

    Attributes:
        diagram: the Diagram.
        lcm_system: its LcmInterfaceSystem.
        guard: the InputGuard.
        filter: the HocbfClfController.
        model: the DrivenMultibodyModel.
        barriers: the HOCBFs (the safety constraints).
        torque_rows: the torque-limit rows.
        diagnostics_names: the names of the diagnostics vector's entries.
        channels: {status, command, upstream, diagnostics}.
        subscribers: the status's and the upstream's LcmSubscriberSystems.
        command_publisher, diagnostics_publisher: their LcmPublisherSystems.
        estimator: the MomentumObserver (config.estimator), or None.
    """

    diagram: Diagram
    lcm_system: LcmInterfaceSystem
    guard: InputGuard
    filter: HocbfClfController
    model: DrivenMultibodyModel
    barriers: list
    torque_rows: list
    command_publisher: LcmPublisherSystem
    diagnostics_publisher: LcmPublisherSystem
    diagnostics_names: list[str] = field(default_factory=list)
    channels: dict[str, str] = field(default_factory=dict)
    subscribers: list[LcmSubscriberSystem] = field(default_factory=list)
    estimator: MomentumObserver | None = None


def build_proxy(config: ProxyConfig, lcm: DrakeLcm) -> "ProxyParts":
    """The proxy Diagram of a ProxyConfig on an LCM (a DrakeLcm)."""
    robot = config.interface
    drive = robot.check_mode(config.control_mode)
    plant = control_plant(config)
    mb = DrivenMultibodyModel(plant=plant, mode=drive, kp=config.kp or None,
                              torque_margin=config.torque_margin,
                              feedforward=config.feedforward, period=config.period)
    n = mb.model.num_velocities
    barriers = proxy_barriers(mb, config)
    torque_rows = mb.torque_limit_rows()
    channels = config.channels()

    builder = DiagramBuilder()
    lcm_system = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))

    def subscriber(channel, lcm_type, label):
        return builder.AddNamedSystem(f"{label}_subscriber", LcmSubscriberSystem.Make(
            channel, lcm_type, lcm_system, use_cpp_serializer=True))

    status_cpp = subscriber(channels["status"], robot.status_type, "status")
    command_cpp = subscriber(channels["upstream"], robot.command_type, "upstream")
    status_rx = builder.AddNamedSystem("status_receiver", robot.status_receiver(n))
    command_rx = builder.AddNamedSystem("upstream_receiver",
                                        robot.command_receiver(n, config.control_mode))
    builder.Connect(status_cpp.get_output_port(), status_rx.get_input_port(0))
    builder.Connect(command_cpp.get_output_port(), command_rx.get_input_port(0))

    model = mb.model
    effort = mb.torque_limits / (1.0 - config.torque_margin)  # torques beyond: out of range
    low, high = model.u_min.copy(), model.u_max.copy()
    if drive != "position":
        low[-n:], high[-n:] = -effort, effort
    guard = builder.AddNamedSystem("guard", InputGuard(
        robot=robot, mode=config.control_mode, num_joints=n, command_min=low,
        command_max=high, period=config.period, status_timeout=config.status_timeout,
        command_timeout=config.command_timeout, command_tolerance=config.command_tolerance,
        braking_gain=config.braking_gain, feedforward=config.feedforward))
    for port, source in (("position_measured", "position_measured"),
                         ("velocity", robot.velocity_port()),
                         ("position_commanded", "position_commanded")):
        builder.Connect(status_rx.GetOutputPort(source), guard.GetInputPort(port))
    if drive != "torque":
        builder.Connect(command_rx.GetOutputPort("position"),
                        guard.GetInputPort("command_position"))
    if drive != "position":
        builder.Connect(command_rx.GetOutputPort("torque"), guard.GetInputPort("command_torque"))

    errors = model_errors(config)
    safety = builder.AddNamedSystem("safety_filter", HocbfClfController(
        model=model, hocbfs=barriers + torque_rows, dt=config.period, use_nominal_control=True,
        infeasibility_policy="hold", check_initial_state=False, model_error=errors or None))
    estimator = None
    if config.estimator is not None:  # its applied control: set by SafetyProxy (u_{k-1})
        e = config.estimator
        # a tick's rows read the estimate of the status before: its bound covers this period
        estimator = builder.AddNamedSystem("estimator", MomentumObserver(
            model=model, period=config.period, gain=e.gain, rate_bound=e.rate_bound,
            initial_bound=e.initial_bound, velocity_noise_bound=e.velocity_noise_bound,
            quadrature_bound=e.quadrature_bound, horizon=filter_horizon(config.period)))
        builder.Connect(guard.get_state_output_port(), estimator.get_state_input_port())
        builder.Connect(estimator.get_estimate_output_port(),
                        safety.GetInputPort(errors[-1].port))
    builder.Connect(guard.get_state_output_port(), safety.get_state_input_port())
    builder.Connect(guard.get_nominal_control_output_port(),
                    safety.get_nominal_control_input_port())
    if drive != "torque":
        builder.Connect(guard.get_driver_output_port(), safety.get_parameter_input_port("driver"))

    sender = builder.AddNamedSystem("command_sender",
                                    robot.command_sender(n, config.control_mode))
    control = safety.get_control_output_port()
    if drive == "position_and_torque":
        split = builder.AddNamedSystem("split", Demultiplexer([n, n]))
        builder.Connect(control, split.get_input_port())
        builder.Connect(split.get_output_port(0), sender.GetInputPort("position"))
        builder.Connect(split.get_output_port(1), sender.GetInputPort("torque"))
    else:
        builder.Connect(control, sender.GetInputPort("position" if drive == "position"
                                                      else "torque"))
    if robot.name == "iiwa":  # stamp the command with the status time it answers
        builder.Connect(guard.get_time_output_port(), sender.GetInputPort("time"))
    publisher = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        channels["command"], robot.command_type, lcm_system, use_cpp_serializer=True))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())

    layout = safety.layout
    mux = builder.AddNamedSystem("diagnostics", Multiplexer(
        [len(FAULT_FIELDS), layout.size]))
    builder.Connect(guard.get_faults_output_port(), mux.get_input_port(0))
    builder.Connect(safety.get_diagnostics_output_port(), mux.get_input_port(1))
    _, scope_publisher = LcmScopeSystem.AddToBuilder(builder, lcm, mux.get_output_port(),
                                                     channels["diagnostics"], 0.0)
    names = [*FAULT_FIELDS, *_diagnostics_names(safety)]
    return ProxyParts(diagram=builder.Build(), lcm_system=lcm_system, guard=guard,
                      filter=safety, model=mb, barriers=barriers, torque_rows=torque_rows,
                      diagnostics_names=names, channels=channels,
                      subscribers=[status_cpp, command_cpp], command_publisher=publisher,
                      diagnostics_publisher=scope_publisher, estimator=estimator)


def _diagnostics_names(controller):
    """The name of each entry of the filter's diagnostics vector (its DiagnosticsLayout)."""
    layout = controller.layout
    names = [""] * layout.size
    names[layout.time], names[layout.status], names[layout.held] = "time", "status", "held"
    for row, s in layout.psi.items():
        for i in range(s.start, s.stop):
            names[i] = f"psi{i - s.start}.{row}"
    for row, i in layout.active.items():
        names[i] = f"active.{row}"
    for row, i in layout.margin.items():
        names[i] = f"margin.{row}"
    names[layout.solver] = "solver"
    for name, i in layout.extra.items():
        names[i] = name
    for row, i in layout.model_error.items():
        names[i] = f"model_error.{row}"
    return names


class SafetyProxy:
    """The running proxy: waits for a status, filters, publishes (see the module docstring).

    Args:
        config: the ProxyConfig.
        lcm: a DrakeLcm to use (default: a new one on config.lcm_url).
        clock: the proxy's clock in seconds (default time.monotonic; a
            simulation harness passes its simulated time).
        meshcat: the Meshcat to draw in with config.meshcat (default a new
            one on localhost).

    Attributes:
        parts: the ProxyParts.
        latencies: seconds from each status's receipt (its dispatch by this
            proxy's LCM handle) to the safe command's publication.
        split: each tick's seconds (lcm, guard, filter, publish): the raw
            messages' checks and the subscribers' updates, the guard's
            update, the filter's (rows and QP), the command's publication
            (the diagnostics are published after it).
        statuses, held: each tick's QpStatus and whether the control was held.
        These histories keep the last HISTORY ticks.
        ticks, stale_ticks: ticks run, and those run without a new status.
        published: commands published.
        warm_start_seconds: how long the warm start took (None until the
            first good status; 0.0 with warm_start 0).
        view: the ProxyView with config.meshcat, else None.
    """

    def __init__(self, config: ProxyConfig, *, lcm: DrakeLcm | None = None,
                 clock: Callable[[], float] = time.monotonic, meshcat: Meshcat | None = None):
        self.config = config
        self.lcm = lcm if lcm is not None else DrakeLcm(config.lcm_url) if config.lcm_url \
            else DrakeLcm()
        self.parts = build_proxy(config, self.lcm)
        self._clock = clock
        diagram = self.parts.diagram
        self.context = diagram.CreateDefaultContext()
        self._guard_context = self.parts.guard.GetMyMutableContextFromRoot(self.context)
        self._filter_context = self.parts.filter.GetMyMutableContextFromRoot(self.context)
        self._publishers = [(p, p.GetMyContextFromRoot(self.context)) for p in (
            self.parts.command_publisher, self.parts.diagnostics_publisher)]
        self._subscribers = [(s, s.GetMyMutableContextFromRoot(self.context))
                             for s in self.parts.subscribers]
        guard = self.parts.guard
        self._clock_value = guard.GetInputPort("clock").FixValue(self._guard_context, [clock()])
        self._checks = {name: guard.GetInputPort(f"{name}_check").FixValue(
            self._guard_context, [0.0, -1.0]) for name in ("status", "command")}
        # the newest raw message of each
        self._latest: dict[str, bytes | None] = {"status": None, "command": None}
        self._checked = dict(self._latest)  # the last one checked
        self._command_subscription = self.lcm.Subscribe(
            self.parts.channels["upstream"], lambda data: self._latest.__setitem__(
                "command", data))
        diagram.ExecuteInitializationEvents(self.context)
        self.parts.filter.qp.generate_steps = False  # never compile on the hot path
        self.warm_start_seconds = None if config.warm_start else 0.0  # (see _warm_start)
        self._arrivals: list[float] = []  # receipt times of statuses not answered yet
        self._subscription = self.lcm.Subscribe(self.parts.channels["status"], self._on_status)
        self._last_status: float | None = None  # the clock of the last status received
        self._last_tick = -np.inf
        self.latencies: deque[float] = deque(maxlen=HISTORY)
        self.split: deque[tuple[float, float, float, float]] = deque(maxlen=HISTORY)
        self.statuses: deque[int] = deque(maxlen=HISTORY)
        self.held: deque[bool] = deque(maxlen=HISTORY)
        self.ticks = self.stale_ticks = self.published = 0
        self._estimator = None  # (its context, its applied_control value, last status's time)
        if self.parts.estimator is not None:
            estimator = self.parts.estimator
            estimator_context = estimator.GetMyMutableContextFromRoot(self.context)
            self._estimator = [estimator_context, estimator.get_applied_control_input_port(
            ).FixValue(estimator_context, np.zeros(self.parts.model.model.num_controls)), None]
        self.view, self._drawn = None, -np.inf
        if config.meshcat:
            parts = self.parts
            frame_barriers = parts.barriers[len(parts.barriers) - len(config.half_spaces)
                                            - len(config.spheres):]
            self.view = ProxyView(config=config, meshcat=meshcat or local_meshcat(),
                                  names=[h.name for h in frame_barriers])

    def _on_status(self, data):
        self._arrivals.append(time.perf_counter())
        self._latest["status"] = data

    def _check(self):
        """[utime, good] of the newest raw status and command (RobotInterface checks)."""
        robot, n = self.config.interface, self.parts.model.model.num_velocities
        checks: tuple[tuple[str, Any, Callable[..., str | None]], ...] = (
            ("status", robot.status_type, robot.check_status),
            ("command", robot.command_type, robot.check_command))
        for name, kind, check in checks:
            data = self._latest[name]
            if data is None or data is self._checked[name]:  # none yet, or checked
                continue
            self._checked[name] = data
            try:
                msg = kind.decode(data)
            except (ValueError, KeyError, IndexError, struct_error):  # not this message type
                self._checks[name].GetMutableData().set_value([-2.0, 0.0])
                continue
            reason = (check(msg, n) if name == "status" else
                      check(msg, n, self.config.control_mode))
            self._checks[name].GetMutableData().set_value(
                [float(msg.utime), 1.0 if reason is None else 0.0])

    def step(self, timeout: float = 0.0) -> str:
        """Waits up to `timeout` s for a status and answers it; returns what happened.

        Returns:
            "status" (a tick answered a status), "stale" (no status for
            status_timeout: a tick on the clock), "warming" (the first good
            status: the warm start ran, nothing published; see ProxyConfig),
            "waiting" (before the first status: nothing published) or "idle".
        """
        deadline = time.perf_counter() + max(0.0, timeout)
        lcm = self.parts.lcm_system
        while True:
            lcm.HandleSubscriptions(0)
            if self._arrivals:
                break
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                break
            lcm.HandleSubscriptions(max(1, int(remaining * 1e3)))
        now = self._clock()
        if self._arrivals and self.warm_start_seconds is None and self._warm_start():
            self._arrivals.clear()
            return "warming"
        if self._arrivals:
            received = self._arrivals[0]
            self._arrivals.clear()
            self._last_status = now
            self.latencies.append(self._tick(now) - received)
            return "status"
        if self._last_status is None:
            return "waiting"
        period = self.config.period
        if now - self._last_status > self.config.status_timeout and \
                now - self._last_tick >= period - 1e-9:
            self._tick(now)
            self.stale_ticks += 1
            return "stale"
        return "idle"

    def _warm_start(self):
        """Before the first good status is answered: the QP's steps for states about it.

        Solves the filter's QP (on its own context) at `config.warm_start`
        seeded samples about the status's state: positions within 0.2 rad,
        velocities within 0.5 rad/s of it; position modes: the command the
        driver holds within 1 mrad of the position (its integral zero) and
        a nominal command one period of the velocity (+-0.5 rad/s) on from
        it; torques within 30% of the effort limits (a tenth of that as the
        feedforward of position_and_torque). Each active set met has its
        step generated now; later sets are solved by the step's list version
        (the proxy never compiles on its hot path). Returns False (nothing
        done) if the status is not good.
        """
        robot, mb = self.config.interface, self.parts.model
        n = mb.model.num_velocities
        try:
            status = robot.status_type.decode(self._latest["status"])
        except (ValueError, KeyError, IndexError, struct_error):
            return False
        if robot.check_status(status, n) is not None:
            return False
        start = time.perf_counter()
        _, q0, v0, _ = (np.asarray(f, dtype=float) for f in robot.status_fields(status))
        controller, drive = self.parts.filter, mb.mode
        context = controller.CreateDefaultContext()
        for i in range(controller.num_input_ports()):  # as the proxy has them, then sampled
            port = controller.get_input_port(i)
            port.FixValue(context, port.Eval(self._filter_context))
        rng = np.random.default_rng(0)
        effort = mb.torque_limits / (1.0 - self.config.torque_margin)
        ports = [controller.get_state_input_port(), controller.get_nominal_control_input_port()]
        if drive != "torque":
            ports.append(controller.get_parameter_input_port("driver"))
        qp, h = controller.qp, self.config.period
        qp.generate_steps = True
        for _ in range(self.config.warm_start):
            q, v = q0 + rng.uniform(-0.2, 0.2, n), v0 + rng.uniform(-0.5, 0.5, n)
            held = q + rng.uniform(-1e-3, 1e-3, n)  # the command the driver holds
            position = held + h * (v + rng.uniform(-0.5, 0.5, n))  # the next, a period on
            torque = rng.uniform(-0.3, 0.3, n) * effort
            values = [np.concatenate([q, v]), {
                "torque": torque, "position": position,
                "position_and_torque": np.concatenate([position, 0.1 * torque])}[drive]]
            if drive != "torque":  # the driver's (v_d or q_cmd, z)
                first = (v if self.config.feedforward == "sampled" else held)
                values.append(np.concatenate([first, np.zeros(n)]))
            for port, value in zip(ports, values, strict=True):
                port.FixValue(context, value)
            controller.EvalUniquePeriodicDiscreteUpdate(context)
        qp.generate_missing_steps()
        qp.generate_steps = False
        qp.reset()
        self.warm_start_seconds = time.perf_counter() - start
        return True

    def _tick(self, now):
        context, parts, clock = self.context, self.parts, time.perf_counter
        t0 = clock()
        context.SetTime(now)
        self._clock_value.GetMutableData().set_value([now])
        self._check()
        for subscriber, subscriber_context in self._subscribers:  # the newest messages
            subscriber.ExecuteForcedEvents(subscriber_context, publish=False)
        t1 = clock()
        self._guard_context.SetDiscreteState(
            parts.guard.EvalUniquePeriodicDiscreteUpdate(self._guard_context))
        t2 = clock()  # the filter sees the guard's decision of this tick
        if not self.ticks:  # what the filter holds if its first QP fails: the braking command
            n = parts.model.model.num_velocities
            x = parts.guard.get_state_output_port().Eval(self._guard_context)
            self._filter_context.SetDiscreteState(0, parts.guard.braking(x[:n], x[n:]))
        if self._estimator is not None:  # the control held over the period that just ended
            held = parts.filter.get_control_output_port().Eval(self._filter_context).copy()
        safe = parts.filter.EvalUniquePeriodicDiscreteUpdate(self._filter_context)
        t3 = clock()
        self._filter_context.SetDiscreteState(safe)
        layout = parts.filter.layout
        diagnostics = safe.get_vector(1).get_value()
        self.statuses.append(int(diagnostics[layout.status]))
        self.held.append(bool(diagnostics[layout.held]))
        (command, command_context), (scope, scope_context) = self._publishers
        command.ForcedPublish(command_context)  # the safe command
        t4 = clock()
        scope.ForcedPublish(scope_context)  # then the diagnostics
        if self._estimator is not None and self.parts.estimator is not None:
            self._estimate(self.parts.estimator, self._estimator, held)
        if self.view is not None and now - self._drawn >= self.config.meshcat_period - 1e-9:
            self._draw(self.view, now, diagnostics)
        self.split.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3))
        self._last_tick = now
        self.ticks += 1
        self.published += 1
        return t4

    def _estimate(self, estimator, state, held):
        """The estimator's step after a tick: on a new good status, with the control held.

        It starts (its estimate zero, its bound the stated initial one) at
        the first good status and at the first after a gap (a status missed,
        stale or bad: the sample period its bound assumes is broken).
        """
        context, applied, last = state  # self._estimator
        guard_context = self._guard_context
        sampled = float(self.parts.guard.get_time_output_port().Eval(guard_context)[0])
        if sampled == last:  # no new good status this tick
            return
        h = self.config.period
        if last is not None and abs(sampled - last - h) <= 0.5 * h:
            applied.GetMutableData().set_value(held)
            context.SetDiscreteState(estimator.EvalUniquePeriodicDiscreteUpdate(context))
        else:
            estimator.ExecuteInitializationEvents(context)
        state[2] = sampled

    def _draw(self, view, now, diagnostics):
        """The Meshcat view at the guard's state, each barrier coloured by its row."""
        n = self.parts.model.model.num_velocities
        q = self.parts.guard.get_state_output_port().Eval(self._guard_context)[:n]
        active = self.parts.filter.layout.active
        view.update(q, {name: diagnostics[i] > 0.5 for name, i in active.items()})
        self._drawn = now

    def run(self, duration: float = np.inf) -> "SafetyProxy":
        """Steps until `duration` seconds of the clock have passed (or Ctrl-C)."""
        end = self._clock() + duration
        try:
            while self._clock() < end:
                self.step(timeout=min(self.config.period, max(0.0, end - self._clock())))
        except KeyboardInterrupt:
            pass
        return self

    def faults(self) -> dict[str, float]:
        """{FAULT_FIELDS name: value} after the last tick."""
        values = self.parts.guard.get_faults_output_port().Eval(self._guard_context)
        return dict(zip(FAULT_FIELDS, values.tolist(), strict=True))

    def diagnostics(self) -> Diagnostics:
        """The filter's Diagnostics after the last tick."""
        filter_ = self.parts.filter
        return filter_.layout.unpack(filter_.get_diagnostics_output_port().Eval(
            self._filter_context))

    def command(self) -> np.ndarray:
        """The last safe command (the filter's control)."""
        return self.parts.filter.get_control_output_port().Eval(self._filter_context).copy()
