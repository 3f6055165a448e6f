"""The safety proxy's configuration: a YAML file read by `yaml_load_typed` (config_files).

Every field has a default (the shipped iiwa 14 in position_only mode on
Drake's channels, its joint limits kept); a file holds the fields it
changes. Bad values raise ValueError naming the field and the value.
"""

from dataclasses import dataclass, field

import numpy as np

from hocbf_drake.deploy.robots import RobotInterface, robot_interface

__all__ = ["Estimator", "HalfSpace", "Payload", "ProxyConfig", "SphereObstacle", "TorqueError"]


def _three(value, label):
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != 3 or not np.isfinite(v).all():
        raise ValueError(f"{label}={list(value)!r} must be 3 finite numbers")


def _positive(value, label, zero=False):
    if not (np.isfinite(value) and (value >= 0.0 if zero else value > 0.0)):
        raise ValueError(f"{label}={value!r} must be finite and {'>= 0' if zero else '> 0'}")


@dataclass
class HalfSpace:
    """A point Q of a frame kept on one side of a plane: `n . (p_WQ - point) - margin >= 0`.

    Attributes:
        name: the barrier's name (default "<frame>_half_space").
        frame: the frame of the robot (e.g. iiwa_link_ee).
        offset: Q in that frame (m).
        normal: the plane's normal, towards the safe side (world).
        point: a point of the plane (world, m).
        margin: kept to spare (m), >= 0.
    """

    name: str = ""
    frame: str = "iiwa_link_ee"
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    point: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    margin: float = 0.0

    def __post_init__(self):
        for label in ("offset", "normal", "point"):
            _three(getattr(self, label), label)
        if not np.linalg.norm(self.normal) > 0.0:
            raise ValueError(f"normal={self.normal!r} must be a non-zero vector")
        _positive(self.margin, "margin", zero=True)


@dataclass
class SphereObstacle:
    """A point Q of a frame kept out of a sphere: `|p_WQ - center|^2 - (radius + margin)^2 >= 0`.

    Attributes:
        name: the barrier's name (default "<frame>_sphere").
        frame, offset: the frame and Q in it.
        center: the sphere's centre (world, m).
        radius: its radius (m), >= 0.
        margin: kept to spare (m), >= 0.
    """

    name: str = ""
    frame: str = "iiwa_link_ee"
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    center: list[float] = field(default_factory=lambda: [0.5, 0.0, 0.5])
    radius: float = 0.1
    margin: float = 0.0

    def __post_init__(self):
        _three(self.offset, "offset")
        _three(self.center, "center")
        _positive(self.radius, "radius", zero=True)
        _positive(self.margin, "margin", zero=True)


def _bounds(values, label):
    """A list of finite values >= 0 (one, or one per joint), not empty."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size == 0 or not np.isfinite(v).all() or (v < 0).any():
        raise ValueError(f"{label}={list(values)!r} must be finite values >= 0 (one, or one "
                         "per joint)")


@dataclass
class TorqueError:
    """A joint-torque error the rows tolerate: `|d_j| <= bound_j + viscous_j |v_j|`.

    The error of the arm's torque balance `M vdot = tau + ... + d` (hocbf_drake.robust
    AdditiveError on the torque): what the model leaves out (friction, a
    wrong inertia, the driver's own error), its viscous part friction's.

    Attributes:
        bound: D_j (N m), one value or one per joint, >= 0.
        viscous: k_j (N m s/rad), one value or one per joint, >= 0 ([]: none).
    """

    bound: list[float] = field(default_factory=lambda: [1.0])
    viscous: list[float] = field(default_factory=list)

    def __post_init__(self):
        _bounds(self.bound, "bound")
        if self.viscous:
            _bounds(self.viscous, "viscous")


@dataclass
class Payload:
    """A payload of unknown mass held at a frame of the arm (hocbf_drake.robust PayloadError).

    Attributes:
        frame: the frame it is fixed to (e.g. iiwa_link_ee).
        mass_max: its largest mass (kg), >= 0.
        com_lower, com_upper: the box of its centre of mass in the frame (m).
        inertia_max: its largest rotational inertia about that centre (kg m^2), >= 0.
    """

    frame: str = "iiwa_link_ee"
    mass_max: float = 1.0
    com_lower: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    com_upper: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    inertia_max: float = 0.0

    def __post_init__(self):
        _positive(self.mass_max, "mass_max", zero=True)
        _positive(self.inertia_max, "inertia_max", zero=True)
        _three(self.com_lower, "com_lower")
        _three(self.com_upper, "com_upper")
        if any(low > high for low, high in zip(self.com_lower, self.com_upper, strict=True)):
            raise ValueError(f"com_lower={list(self.com_lower)!r} lies above "
                             f"com_upper={list(self.com_upper)!r}")


@dataclass
class Estimator:
    """The external torque estimated from the measured momentum (systems.MomentumObserver).

    The rows take the estimate r and the bound E of its error
    (EstimatedTorqueError), which holds while `|d tau_ext / dt| <= rate_bound`
    and `|tau_ext| <= initial_bound` at the status it starts from (the
    first good status, and the first after a gap in the statuses). A tick's
    rows read the estimate made at the status before (the observer steps
    after the tick), so its bound covers the period after the next
    (`MomentumObserver(horizon=period)`). Torque modes only.

    Attributes:
        gain: K_O (1/s), > 0.
        rate_bound: rho (N m/s), one value or one per joint, >= 0.
        initial_bound: E_0 (N m), one value or one per joint, >= 0.
        velocity_noise_bound: the measured velocity's error (rad/s), >= 0.
        quadrature_bound: the trapezoid rule's error over a period (N m), >= 0.
    """

    gain: float = 50.0
    rate_bound: list[float] = field(default_factory=lambda: [50.0])
    initial_bound: list[float] = field(default_factory=lambda: [20.0])
    velocity_noise_bound: float = 0.0
    quadrature_bound: float = 0.0

    def __post_init__(self):
        _positive(self.gain, "gain")
        _bounds(self.rate_bound, "rate_bound")
        _bounds(self.initial_bound, "initial_bound")
        _positive(self.velocity_noise_bound, "velocity_noise_bound", zero=True)
        _positive(self.quadrature_bound, "quadrature_bound", zero=True)


@dataclass
class ProxyConfig:
    """The safety proxy: the robot, its driver, the channels, the barriers.

    Attributes:
        robot: "iiwa" or "panda" (the LCM messages and Drake's translators).
        control_mode: the driver's mode: iiwa position_only,
            position_and_torque or torque_only; Panda torque.
        model_url: the arm's model (URDF/SDF URL); "" for the robot's
            shipped model (the iiwa 14, the Panda: hocbf_drake.multibody.arms).
        base_frame: the model's frame welded to the world ("" for the
            robot's: iiwa_link_0, panda_link0).
        lcm_url: "" for Drake's default (LCM_DEFAULT_URL, else UDP multicast
            udpm://239.255.76.67:7667?ttl=0, the robot's network); "memq://"
            in one process.
        status_channel, command_channel: the driver's channels ("" for
            Drake's: IIWA_STATUS / IIWA_COMMAND, PANDA_STATUS / PANDA_COMMAND).
        upstream_channel: where the unsafe commands arrive ("" for
            "<command_channel>_UPSTREAM").
        diagnostics_channel: lcmt_scope messages of the faults and the
            filter's diagnostics ("" for "<robot>_SAFETY_DIAGNOSTICS" in capitals).
        status_period: the driver's status period (s; 0 for the robot's:
            iiwa 0.005, Panda 0.001): the filter's sample time.
        status_timeout: no status for longer (s): a stale status, the held
            braking command published every period until statuses return.
        command_timeout: no upstream command for longer (s): braking.
        command_tolerance: an upstream command farther outside the command
            bounds (rad, or N m for torques beyond the effort limits) is a fault.
        kp: the driver's position gains (desired_kp_gains; [] for
            SimIiwaDriver's 2000, 1500, 1500, 1500, 1500, 500, 500).
        feedforward: position modes: how the filter models the driver's
            velocity command v_d: "commanded" (the command's own difference,
            one period early: the QP's commands settle) or "sampled" (the
            driver exactly, as it lags: a row held with equality makes the
            commands alternate and grow; see hocbf_drake.multibody.drive).
        torque_margin: the torque rows keep (1 - torque_margin) of each
            effort limit, in [0, 1).
        braking_gain: the braking command in torque modes, -braking_gain v (N m s/rad).
        joint_margin: the joint-limit barriers keep this far inside each
            joint's limits (rad); null: no joint-limit barriers.
        p1, p2: the linear class-K penalties of every barrier (1/s).
        warm_start: the QPs solved at seeded samples about the first good
            status before the proxy answers any (each active set met gets
            its exact step generated then; 0: none). The proxy never
            generates a step while answering statuses: a set met first
            later is solved by the step's list version.
        half_spaces: HalfSpace barriers (a table, a wall).
        spheres: SphereObstacle barriers.
        torque_error: a TorqueError {bound: [N m], viscous: [N m s/rad]}
            the rows keep a margin for, or null.
        payload: a Payload {frame, mass_max, com_lower, com_upper,
            inertia_max} the rows are robust to (each tick is then a cone
            program, solved by Clarabel), or null.
        estimator: an Estimator {gain, rate_bound, initial_bound,
            velocity_noise_bound, quadrature_bound} whose estimate and
            bound the rows take, or null (torque modes).
        meshcat: draw the arm at its measured configuration and the
            barriers in Meshcat (served on localhost only; hocbf_drake.deploy.view).
        meshcat_period: the proxy's clock seconds between two drawings (> 0),
            each after a tick's command is published.
    """

    robot: str = "iiwa"
    control_mode: str = "position_only"
    model_url: str = ""
    base_frame: str = ""
    lcm_url: str = ""
    status_channel: str = ""
    command_channel: str = ""
    upstream_channel: str = ""
    diagnostics_channel: str = ""
    status_period: float = 0.0
    status_timeout: float = 0.02
    command_timeout: float = 0.1
    command_tolerance: float = 0.05
    kp: list[float] = field(default_factory=list)
    feedforward: str = "commanded"
    torque_margin: float = 0.05
    braking_gain: float = 10.0
    joint_margin: float | None = 0.05
    p1: float = 4.0
    p2: float = 8.0
    warm_start: int = 200
    half_spaces: list[HalfSpace] = field(default_factory=list)
    spheres: list[SphereObstacle] = field(default_factory=list)
    torque_error: TorqueError | None = None
    payload: Payload | None = None
    estimator: Estimator | None = None
    meshcat: bool = False
    meshcat_period: float = 0.05

    def __post_init__(self):
        robot = robot_interface(self.robot)
        robot.check_mode(self.control_mode)
        for label in ("status_timeout", "command_timeout", "p1", "p2", "meshcat_period"):
            _positive(getattr(self, label), label)
        for label in ("status_period", "command_tolerance", "braking_gain"):
            _positive(getattr(self, label), label, zero=True)
        if self.feedforward not in ("commanded", "sampled"):
            raise ValueError(f"feedforward={self.feedforward!r} must be 'commanded' or "
                             "'sampled'")
        if not 0.0 <= self.torque_margin < 1.0:
            raise ValueError(f"torque_margin={self.torque_margin!r} must be in [0, 1)")
        if self.joint_margin is not None:
            _positive(self.joint_margin, "joint_margin", zero=True)
        if self.status_timeout < self.period:
            raise ValueError(f"status_timeout={self.status_timeout!r} is shorter than the "
                             f"status period {self.period!r}")
        if isinstance(self.warm_start, bool) or not (isinstance(self.warm_start, int)
                                                     and self.warm_start >= 0):
            raise ValueError(f"warm_start={self.warm_start!r} must be a whole number >= 0")
        if any(not (np.isfinite(k) and k > 0) for k in self.kp):
            raise ValueError(f"kp={self.kp!r} must hold finite gains > 0")
        if self.estimator is not None and robot.modes[self.control_mode] != "torque":
            raise ValueError(f"estimator with control_mode={self.control_mode!r}: the "
                             "estimator needs a torque mode (in position modes the driver's "
                             "torque follows its own state, which the observer does not see)")

    @property
    def interface(self) -> RobotInterface:
        return robot_interface(self.robot)

    @property
    def arm_model(self) -> dict[str, str]:
        """{model_url, base_frame} of the arm (the robot's shipped model where "")."""
        robot = self.interface
        return {"model_url": self.model_url or robot.model_url,
                "base_frame": self.base_frame or robot.base_frame}

    @property
    def period(self) -> float:
        """The status period in s, status_period or else the robot's."""
        return self.status_period or self.interface.status_period

    def channels(self) -> dict[str, str]:
        """{status, command, upstream, diagnostics}: the channel names in use."""
        robot = self.interface
        command = self.command_channel or robot.command_channel
        return {"status": self.status_channel or robot.status_channel, "command": command,
                "upstream": self.upstream_channel or f"{command}_UPSTREAM",
                "diagnostics": self.diagnostics_channel
                or f"{self.robot.upper()}_SAFETY_DIAGNOSTICS"}
