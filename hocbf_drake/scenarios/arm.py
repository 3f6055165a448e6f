"""The arm case: a KUKA iiwa 14 kept inside its joint limits, above a table and off a wall.

The plant simulated is what a Drake user has: a discrete MultibodyPlant
(time_step 1 ms) registered with a SceneGraph, with contact (the hand's
collision sphere against the table and the wall, both collision boxes).
The nominal controller is Drake's `InverseDynamicsController` on a separate
continuous *control plant* parsed from the same model file, tracking
joint-space waypoints that put the hand through the table top, then through
the wall, then ask joints 4, 6 and 7 past their limits. The HOCBF safety
filter between them, built on the same control plant
(`MultibodyModel(plant=control_plant)`, numeric route), keeps::

    q_i - q_i,min - m >= 0,  q_i,max - m - q_i >= 0   (14 joint-limit barriers,
                                                       0.1 rad inside the hardware limits)
    z_hand - (z_table + r_hand + m) >= 0               (the hand above the table)
    (y_wall - r_hand - m) - y_hand >= 0                (the hand off the wall)
    |tau_i| <= effort limit_i

(relative degree 2; eq. 18) and passes the nominal torque through wherever
it is safe.

The simulated arm may differ from the control plant, as a robot does
(issue 19): a payload welded to iiwa_link_7 (`payload_mass` at
`payload_com`, which no model knows, on top of `payload_known` at
`payload_com_center`, which the control plants of the filter and the nominal
controller hold too), its joint damping scaled (`damping_scale`), its
actuation a period late (`delay_steps`), its measured velocities noisy
(`velocity_noise`, uniform). The filter is then one of `FILTERS`: "nominal"
(the model is the arm), "robust" (rows robust to an unknown payload of up to
`payload_mass_max` kg with its centre of mass within `payload_com_radius` of
`payload_com_center`, to damping off by up to `damping_bound` times the
model's, a one-sample delay by prediction, and the noise), or "estimator"
(a MomentumObserver's torque-error estimate and its bound in place of the
payload and friction bounds).
"""

import functools
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.geometry import Box, MeshcatVisualizer
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    RandomSource,
    TrajectorySource,
    ZeroOrderHold,
)
from pydrake.trajectories import PiecewisePolynomial

from hocbf_drake.class_k import ClassK
from hocbf_drake.diagrams.safety_filter import (
    add_safety_filter,
    add_safety_filter_loggers,
    connected_output,
    simulate_safety_filter,
)
from hocbf_drake.multibody import MultibodyModel
from hocbf_drake.multibody.arms import add_iiwa14, weld_point_mass
from hocbf_drake.multibody.numeric import PlantModel, payload_frame
from hocbf_drake.robust import (
    AdditiveError,
    PayloadError,
    SampledDataError,
    jump_bound,
    jump_terms,
)
from hocbf_drake.systems.momentum_observer import (
    MomentumObserver,
    bound_optimal_gains,
    filter_horizon,
)

__all__ = ["FILTERS", "HAND", "HAND_RADIUS", "SWEEP", "ArmConfig", "arm_hocbfs", "build",
           "control_plant", "estimate_check", "estimate_steps",
           "initial_context", "model_errors", "outcome", "run", "run_unfiltered",
           "torque_error", "tracking_rms"]

HAND = "iiwa_link_ee"  #: the frame at the flange, the centre of the hand's collision sphere
HAND_RADIUS = 0.04  #: the radius of that sphere (m)
PAYLOAD_FRAME = "iiwa_link_7"
#: The three filters compared, nominal rows, robust rows, robust rows with the estimator.
FILTERS = ("nominal", "robust", "estimator")
VIOLATION = -1e-3  # a barrier below this counts as a violation
#: The observer's mass bound's relative error of the payload's load at the measured state
#: (`observer_mass_bound`; the velocity noise's part measured at most 0.04 %: tests).
LOAD_ERROR = 0.01


#: The robustness case (examples/arm_robust.py, `hocbf-drake campaign robust`), the hand
#: down to 1.6 cm above the table barrier's edge and swept along it at that height, then
#: home, so the reference itself is safe; a payload the nominal controller does not know
#: sags the hand into the table.
#: :meta hide-value:
SWEEP = {
    "waypoints": ((0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0),
                  (-0.4, 1.1, 0.0, -1.2, 0.0, 1.2, 0.0),
                  (0.4, 1.1, 0.0, -1.2, 0.0, 1.2, 0.0),
                  (0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0)),
    "waypoint_times": (0.0, 2.0, 4.0, 6.0),
    "duration": 6.0,
}


@dataclass(frozen=True)
class ArmConfig:
    """The arm scenario (angles in rad, lengths in m, times in s).

    Attributes:
        waypoints: joint-space targets of the nominal controller, one per
            `waypoint_times` entry (cubic, shape-preserving, through them).
        waypoint_times: when each waypoint is due.
        table_z: the table's top; the hand's sphere must stay above it.
        wall_y: the wall's face; the hand's sphere must stay at y <= wall_y.
        joint_band: the joint-limit HOCBFs guard limits this far inside the
            model's hardware limits (rad), which the simulated plant enforces
            itself (its joint-limit constraints), as a robot's software limits do.
        margin: every HOCBF keeps this much to spare (rad or m): the
            sampled-data margin (the control is held over each dt).
        kp, kd: the inverse dynamics controller's gains (every joint).
        p1, p2: linear class-K penalties of every HOCBF.
        dt: the filter's sample period.
        time_step: the simulated plant's discrete step.
        duration: the simulated time.
        model: where the iiwa comes from ("shipped", "drake_models", "auto").
        payload_mass, payload_com: a point mass welded to iiwa_link_7 of the
            simulated arm only (kg; m in that frame): what no model knows.
        payload_known: a point mass at payload_com_center that the simulated
            arm and every control plant (the filter's, the nominal
            controller's) have: what the user knows of the payload (kg).
        damping_scale: the simulated arm's joint damping over the model's.
        delay_steps: 0, or 1: the simulated arm applies each torque one
            filter period late.
        velocity_noise: the measured velocities' error, uniform in +-this
            (rad/s), redrawn every dt (the filter and the nominal see it).
        noise_seed: the seed of that noise.
        filter: one of FILTERS (see the module docstring).
        payload_mass_max, payload_com_center, payload_com_radius: the robust
            rows' payload set (kg; m in iiwa_link_7).
        damping_bound: the robust rows' bound on the damping error, as a
            multiple of the model's damping (1: anything from 0 to twice it).
        sampled_data: the robust filters' rows also keep the sampled-data
            margin (SampledDataError).
        acceleration_bound: the accelerations (rad/s^2) the sampled-data
            margin assumes the arm keeps to, as a multiple of the URDF's
            acceleration limits (None: any control in the effort limits). The
            default 0 covers the drift of q at the speed of the sample and the
            measurement noise; the change of v within a period (the
            zero-order hold's dip, measured -4e-4 m here) is left to `margin`.
        observer_momentum: the MomentumObserver's `momentum_from`
            ("velocity" or "positions": the latter needs time_step and dt
            on one clock, binary fractions such as 2^-10 and 5 2^-10 s; see
            scenarios.robust_campaign).
        velocity_slopes: the sampled-data margin's v part, SampledDataError's
            ("state": each row's own slopes; "lipschitz": L_v . dv).
        observer_gain, observer_rate: the MomentumObserver's largest K_O
            (1/s; per joint it takes the gain that makes its bound least
            under the velocity noise, `bound_optimal_gains`, if smaller) and
            its rho as a multiple of E_0 (1/s: the payload's torque on each
            joint, at most E_0, changes at most this fast) of the "estimator"
            filter.
        observer_jumps: the observer and the rows bound the payload's
            torque jumps at the control's steps apart (MomentumObserver
            `jumps`, the payload set above); observer_rate then bounds the
            rate between them.
        observer_current: the filter reads the observer's estimate of its
            own sample (MomentumObserver `current`), not the one before.
        observer_mass_bound: with observer_jumps, the observer bounds the
            payload's mass online (MomentumObserver `other_error`: the
            damping error the robust rows state, `load_error` LOAD_ERROR),
            and the jumps' bounds take the set up to that mass.
    """

    waypoints: tuple = (
        (0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0),     # home: hand 0.35 m above the base
        (0.0, 1.9, 0.0, -0.4, 0.0, 0.8, 0.0),     # hand at z = -0.17: through the table
        (1.6, 1.0, 0.0, -1.2, 0.0, 1.0, 0.0),     # hand at y = 0.67: through the wall
        (0.4, 0.5, 0.0, -2.4, 0.0, 2.3, 3.2),     # joints 4, 6, 7 past their limits
        (0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0),     # home
    )
    waypoint_times: tuple = (0.0, 2.5, 5.0, 7.5, 10.0)
    table_z: float = 0.1
    wall_y: float = 0.45
    joint_band: float = 0.1
    margin: float = 0.01
    kp: float = 100.0
    kd: float = 20.0
    p1: float = 4.0
    p2: float = 8.0
    dt: float = 0.005
    time_step: float = 1e-3
    duration: float = 10.0
    model: str = "shipped"
    payload_mass: float = 0.0
    payload_com: tuple = (0.0, 0.0, 0.15)
    payload_known: float = 0.0
    damping_scale: float = 1.0
    delay_steps: int = 0
    velocity_noise: float = 0.0
    noise_seed: int = 0
    filter: str = "nominal"
    payload_mass_max: float = 14.0
    payload_com_center: tuple = (0.0, 0.0, 0.15)
    payload_com_radius: float = 0.1
    damping_bound: float = 1.0
    acceleration_bound: float | None = 0.0
    sampled_data: bool = True
    observer_momentum: str = "velocity"
    observer_gain: float = 50.0
    observer_rate: float = 3.0
    observer_jumps: bool = False
    observer_current: bool = False
    observer_mass_bound: bool = False
    velocity_slopes: str = "state"

    def __post_init__(self):
        if self.filter not in FILTERS:
            raise ValueError(f"ArmConfig.filter={self.filter!r} must be one of {FILTERS}")
        for name in ("payload_mass", "payload_known", "velocity_noise", "payload_mass_max",
                     "payload_com_radius", "damping_bound"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ArmConfig.{name}={value!r} must be finite and >= 0")
        if not (np.isfinite(self.damping_scale) and self.damping_scale >= 0):
            raise ValueError(f"ArmConfig.damping_scale={self.damping_scale!r} must be >= 0")
        if self.delay_steps not in (0, 1):
            raise ValueError(f"ArmConfig.delay_steps={self.delay_steps!r} must be 0 or 1")
        if self.velocity_slopes not in ("lipschitz", "state"):
            raise ValueError(f"ArmConfig.velocity_slopes={self.velocity_slopes!r} must be "
                             "'lipschitz' or 'state'")


def add_obstacles(plant, config):
    """The table (top at table_z) and the wall (face at y = wall_y) as collision boxes."""
    friction = CoulombFriction(0.5, 0.5)
    world = plant.world_body()
    for name, size, center in (
            ("table", (0.8, 1.6, 0.05), (0.75, 0.0, config.table_z - 0.025)),
            ("wall", (1.6, 0.05, 1.2), (0.2, config.wall_y + 0.025, 0.4))):
        pose = RigidTransform(center)
        plant.RegisterCollisionGeometry(world, pose, Box(*size), name, friction)
        plant.RegisterVisualGeometry(world, pose, Box(*size), name, [0.6, 0.5, 0.4, 0.5])


def arm_hocbfs(mb, config):
    """Joint-limit HOCBFs of all 7 joints, the hand above the table and off the wall."""
    k = [ClassK.linear(config.p1), ClassK.linear(config.p2)]
    hocbfs = []
    for i in range(1, 8):
        joint = mb.plant.GetJointByName(f"iiwa_joint_{i}")
        hocbfs += mb.joint_limit_hocbfs(
            joint, class_k=k, margin=config.margin,
            lower=joint.position_lower_limits()[0] + config.joint_band,
            upper=joint.position_upper_limits()[0] - config.joint_band)
    hocbfs.append(mb.point_half_space_hocbf(
        HAND, normal=[0.0, 0.0, 1.0], plane_point=[0.0, 0.0, config.table_z + HAND_RADIUS],
        margin=config.margin, class_k=k, name="hand_above_table"))
    hocbfs.append(mb.point_half_space_hocbf(
        HAND, normal=[0.0, -1.0, 0.0], plane_point=[0.0, config.wall_y - HAND_RADIUS, 0.0],
        margin=config.margin, class_k=k, name="hand_off_wall"))
    return hocbfs


def model_errors(config, control_plant):
    """The filter's model_error for config.filter ("nominal": none)."""
    if config.filter == "nominal":
        return []
    accelerations = None if config.acceleration_bound is None else (
        config.acceleration_bound * control_plant.GetAccelerationUpperLimits())
    state = config.velocity_slopes == "state"
    sampled = [SampledDataError(period=config.dt, delay_steps=config.delay_steps,
                                velocity_error=config.velocity_noise,
                                acceleration_bound=accelerations,
                                lipschitz=_lipschitz(_rows_key(config)),
                                velocity_slopes=config.velocity_slopes,
                                curvature=_curvature(_rows_key(config)) if state else None)
               ] if config.sampled_data else []
    if config.filter == "estimator":
        return sampled  # the payload and friction come from the observer
    return [payload_set(config), damping_error(config, control_plant), *sampled]


def damping_error(config, plant):
    """The damping error the robust rows state: up to damping_bound times each joint's
    damping in `plant`, an AdditiveError on the torque."""
    damping = np.array([plant.GetJointByName(f"iiwa_joint_{i}").default_damping()
                        for i in range(1, 8)])
    return AdditiveError(0.0, on="torque", velocity_gain=config.damping_bound * damping)


def payload_set(config):
    """The rows' (and the observer's jumps') PayloadError: up to payload_mass_max kg, its
    centre of mass within payload_com_radius of payload_com_center."""
    center = np.asarray(config.payload_com_center, dtype=float)
    half = np.full(3, config.payload_com_radius)
    return PayloadError(PAYLOAD_FRAME, mass_max=config.payload_mass_max,
                        com_lower=center - half, com_upper=center + half,
                        com_radius=config.payload_com_radius)


def _rows_key(config):
    """What the rows' Lipschitz constants depend on: the control plant and the barriers."""
    return (config.model, config.payload_known, tuple(config.payload_com_center), config.dt,
            config.table_z, config.wall_y, config.joint_band, config.margin, config.p1,
            config.p2)


def _estimates(key, estimate):
    """(the row source, the HOCBFs) of a SampledDataError `estimate` on the rows of `key`."""
    model, known, centre, dt, table_z, wall_y, band, margin, p1, p2 = key
    config = ArmConfig(model=model, payload_known=known, payload_com_center=centre, dt=dt,
                       table_z=table_z, wall_y=wall_y, joint_band=band, margin=margin, p1=p1,
                       p2=p2)
    mb = MultibodyModel(plant=control_plant(config))
    hocbfs = arm_hocbfs(mb, config)
    model = mb.model
    assert isinstance(model, PlantModel)  # the numeric route, MultibodyModel's default
    return model.row_source(hocbfs, [], model_error=[estimate]), hocbfs


@functools.lru_cache(maxsize=8)
def _lipschitz(key):
    """The SampledDataError estimate of the rows' Lipschitz constants, once per process."""
    estimate = SampledDataError(period=key[3])
    source, hocbfs = _estimates(key, estimate)
    L_q, L_v = source.lipschitz(estimate)
    return {h.name: (L_q[i], L_v[i]) for i, h in enumerate(hocbfs)}


@functools.lru_cache(maxsize=8)
def _curvature(key):
    """The SampledDataError estimate of the rows' curvature in v, once per process."""
    estimate = SampledDataError(period=key[3], velocity_slopes="state",
                                lipschitz=_lipschitz(key))
    source, hocbfs = _estimates(key, estimate)
    H = source.curvature(estimate)
    return {h.name: H[i] for i, h in enumerate(hocbfs)}


def _observer(config, mb):
    """The estimator filter's MomentumObserver: E_0 the payload set's largest static torque,
    K_O per joint the bound-optimal gain at the first waypoint, at most observer_gain, its
    horizon what add_safety_filter requires (`filter_horizon`)."""
    plant = mb.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(config.waypoints[0], dtype=float))
    J = plant.CalcJacobianTranslationalVelocity(
        context, JacobianWrtVariable.kV, plant.GetFrameByName(PAYLOAD_FRAME),
        np.asarray(config.payload_com_center, float), plant.world_frame(), plant.world_frame())
    reach = np.linalg.norm(J, axis=0) + config.payload_com_radius  # per joint, m (>= |J_j|)
    initial = config.payload_mass_max * 9.81 * reach  # |tau| of the heaviest payload at rest
    rate = config.observer_rate * initial
    M = plant.CalcMassMatrix(context)  # at rest at the first waypoint
    # from the positions (exact here) the velocity noise enters only through g (its Gamma)
    noise = {} if config.observer_momentum == "positions" else dict(
        velocity_noise_bound=config.velocity_noise)
    gains = np.minimum(config.observer_gain, bound_optimal_gains(
        M, period=config.dt, rate_bound=rate, **noise))
    jumps = dict(jumps=payload_set(config)) if config.observer_jumps else {}
    if config.observer_jumps and config.observer_mass_bound:
        jumps.update(other_error=damping_error(config, plant), load_error=LOAD_ERROR)
    return MomentumObserver(model=mb.model, period=config.dt, gain=gains, rate_bound=rate,
                            initial_bound=initial, quadrature_bound=1e-2,
                            velocity_noise_bound=config.velocity_noise,
                            plant_step=config.time_step,
                            momentum_from=config.observer_momentum,
                            horizon=filter_horizon(config.dt, actuation_delay=config.delay_steps,
                                                   plant_step=config.time_step,
                                                   current=config.observer_current),
                            current=config.observer_current, **jumps)


def _add_point_mass(plant, instance, name, mass, position):
    """A point mass welded to iiwa_link_7 at `position` (in that frame), if mass > 0."""
    if mass > 0:
        weld_point_mass(plant, plant.GetFrameByName(PAYLOAD_FRAME, instance), name=name,
                        mass=mass, position=position)


def control_plant(config):
    """The continuous iiwa with the known payload: the filter's and the nominal's model."""
    plant = MultibodyPlant(time_step=0.0)
    arm = add_iiwa14(plant, source=config.model)
    _add_point_mass(plant, arm, "known_payload", config.payload_known, config.payload_com_center)
    plant.Finalize()
    plant.set_name("iiwa14_control")
    return plant


def _simulated_arm(builder, config):
    """The simulated plant (discrete, SceneGraph, contact, table, wall, the payloads)."""
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=config.time_step)
    arm = add_iiwa14(plant, source=config.model)
    add_obstacles(plant, config)
    _add_point_mass(plant, arm, "known_payload", config.payload_known, config.payload_com_center)
    _add_point_mass(plant, arm, "payload", config.payload_mass, config.payload_com)
    for i in range(1, 8):
        joint = plant.GetJointByName(f"iiwa_joint_{i}", arm)
        joint.set_default_damping(joint.default_damping() * config.damping_scale)
    plant.Finalize()
    return plant, scene_graph, arm


def _measured(builder, config, state_port):
    """The state the controllers see: the true one, with noise on v if configured."""
    if config.velocity_noise == 0.0:
        return state_port
    noise = builder.AddNamedSystem("velocity_noise", RandomSource(
        RandomDistribution.kUniform, 7, config.dt))  # seeded by initial_context
    # uniform [0, 1) -> [-e, e) on v, 0 on q
    scale = np.vstack([np.zeros((7, 7)), 2.0 * config.velocity_noise * np.eye(7)])
    gain = builder.AddSystem(MatrixGain(scale))
    offset = builder.AddSystem(Adder(3, 14))
    builder.Connect(noise.get_output_port(), gain.get_input_port())
    builder.Connect(state_port, offset.get_input_port(0))
    builder.Connect(gain.get_output_port(), offset.get_input_port(1))
    centre = builder.AddSystem(ConstantVectorSource(np.concatenate(
        [np.zeros(7), np.full(7, -config.velocity_noise)])))
    builder.Connect(centre.get_output_port(), offset.get_input_port(2))
    return offset.get_output_port()


def build(config, *, filtered=True, meshcat=None, model_error=None):
    """The Diagram: simulated arm, nominal controller, (filter), loggers; and its parts.

    model_error: the filter's statement of the model error in place of the
    one config.filter gives (`model_errors`), or None.

    Returns:
        {"diagram", "plant", "arm", "model" (the MultibodyModel), "hocbfs",
        "q0", "reference" (the waypoint trajectory), "loggers" (filtered) or
        "state_logger", "filter" (the HocbfClfController or None),
        "build_seconds"}.
    """
    start = time.perf_counter()
    controlled = control_plant(config)
    mb = MultibodyModel(plant=controlled)
    hocbfs = arm_hocbfs(mb, config)
    model_seconds = time.perf_counter() - start

    builder = DiagramBuilder()
    plant, scene_graph, arm = _simulated_arm(builder, config)
    waypoints = np.array(config.waypoints, dtype=float).T
    # the stub spells this (Eigen vector, matrix) overload list[float], list[list[float]]
    reference = PiecewisePolynomial.CubicShapePreserving(  # type: ignore[call-overload]
        np.array(config.waypoint_times, dtype=float), waypoints, zero_end_point_derivatives=True)
    desired = builder.AddNamedSystem("desired_state", TrajectorySource(
        reference, output_derivative_order=1))
    nominal = InverseDynamicsController(
        controlled, kp=np.full(7, config.kp), ki=np.zeros(7), kd=np.full(7, config.kd),
        has_reference_acceleration=False)
    builder.AddNamedSystem("inverse_dynamics", nominal)
    state_port = plant.get_state_output_port(arm)
    actuation_port = plant.get_actuation_input_port(arm)
    measured = _measured(builder, config, state_port)
    builder.Connect(measured, nominal.get_input_port_estimated_state())
    builder.Connect(desired.get_output_port(), nominal.get_input_port_desired_state())
    builder.Connect(nominal.get_output_port_control(), actuation_port)
    parts = {"plant": plant, "arm": arm, "model": mb, "hocbfs": hocbfs, "q0": waypoints[:, 0],
             "reference": reference, "filter": None, "config": config}
    start = time.perf_counter()
    observer = _observer(config, mb) if filtered and config.filter == "estimator" else None
    if filtered:  # the filter goes into the nominal -> plant connection
        parts["filter"] = filter_ = add_safety_filter(
            builder, model=mb.model, hocbfs=hocbfs, dt=config.dt, plant_state_port=measured,
            plant_actuation_port=actuation_port,
            model_error=model_errors(config, controlled) if model_error is None else model_error,
            actuation_delay=0 if config.filter == "nominal" else config.delay_steps,
            estimator=observer)
        parts["loggers"] = add_safety_filter_loggers(builder, controller=filter_,
                                                     plant_state_port=state_port)
        if observer is not None:
            parts["observer"] = observer
            parts["estimate_logger"] = LogVectorOutput(observer.get_estimate_output_port(),
                                                       builder)
    else:
        parts["state_logger"] = LogVectorOutput(state_port, builder)
    if config.delay_steps:  # the arm gets each torque a period late
        source = connected_output(builder, actuation_port)
        builder.Disconnect(source, actuation_port)
        # a hold sampling the filter's output at its own update times: one period (a
        # DiscreteTimeDelay of one step would be two, its buffer on top of that sample)
        delay = builder.AddNamedSystem("actuation_delay", ZeroOrderHold(config.dt, 7))
        builder.Connect(source, delay.get_input_port())
        builder.Connect(delay.get_output_port(), actuation_port)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    parts["diagram"] = builder.Build()
    parts["build_seconds"] = {"model_and_hocbfs": model_seconds,
                              "filter": time.perf_counter() - start}
    return parts


def initial_context(parts, noise_seed=0):
    """A root context of the built diagram, the noise seeded, the arm at its first waypoint."""
    context = parts["diagram"].CreateDefaultContext()
    parts["diagram"].SetRandomContext(context, RandomGenerator(int(noise_seed)))
    plant = parts["plant"]
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), parts["arm"], parts["q0"])
    return context


def run(config=ArmConfig(), meshcat=None, *, nominal_margins=True, model_error=None):
    """The filtered run: (SafetyFilterRun, parts, wall seconds).

    nominal_margins=False skips the nominal control's row margins (what
    `outcome` does not read; see `simulate_safety_filter`); model_error: as
    `build`'s.
    """
    parts = build(config, meshcat=meshcat, model_error=model_error)
    context = initial_context(parts, config.noise_seed)
    start = time.perf_counter()
    result = simulate_safety_filter(parts["diagram"], parts["loggers"], context=context,
                                    duration=config.duration, nominal_margins=nominal_margins)
    wall = time.perf_counter() - start
    if "estimate_logger" in parts:
        log = parts["estimate_logger"].FindLog(context)
        parts["estimate"] = (log.sample_times(), log.data().T)
    return result, parts, wall


def run_unfiltered(config=ArmConfig()):
    """The nominal controller alone: {"t", "x", "b": {HOCBF name: b at every step}}."""
    parts = build(config, filtered=False)
    context = initial_context(parts, config.noise_seed)
    Simulator(parts["diagram"], context).AdvanceTo(config.duration)
    log = parts["state_logger"].FindLog(context)
    t, x = log.sample_times(), log.data().T
    b = parts["model"].model.barrier_values(parts["hocbfs"], x, t)
    return {"t": t, "x": x, "b": {h.name: b[:, i] for i, h in enumerate(parts["hocbfs"])}}


def tracking_rms(t, x, reference):
    """The RMS over time of `|q(t) - q_ref(t)|` (rad), q the first 7 entries of x."""
    error = x[:, :7] - np.array([reference.value(tk).reshape(-1) for tk in t])
    return float(np.sqrt(np.mean(np.sum(error * error, axis=1))))


def torque_error(result, parts):
    """The torque error the arm truly had at each plant step: (t, tau_ext), from its log.

    tau_ext = M vdot + C v - tau_forces - u in the control plant's terms (the
    observer's, systems.momentum_observer), vdot the plant's own velocity
    step over time_step, u what the arm applied over it (the filter's control
    of the previous QP at a QP time: Drake's simultaneous discrete updates;
    `delay_steps` more with a delay). Left out: the first two steps (the log's
    start), with a delay the first `delay_steps` periods (the hold then
    carries the filter's initial output), and the steps after the last
    logged QP's hold (a QP the loggers did not record before the run's end).
    Includes contact, which no bound covers.
    """
    config, mb = parts["config"], parts["model"]
    plant = mb.plant
    context, forces = plant.CreateDefaultContext(), MultibodyForces(plant)
    h = config.time_step
    first = 2 + round(config.delay_steps * config.dt / h)
    # the steps up to the last logged QP's next one (after it the control's QP is not logged)
    end = min(float(result.t_fine[-1]), float(result.t[-1]) + config.dt + h)
    grid = np.arange(first, int(np.floor(end / h + 1e-6)) + 1) * h
    x = result.x_fine[np.searchsorted(result.t_fine, grid - 1e-9)]  # before the step's update
    k = _applied_qp(result, config, grid[:-1])
    u = np.where((k >= 0)[:, None], result.u[np.maximum(k, 0)], 0.0)
    tau = np.empty((grid.size - 1, 7))
    for n in range(grid.size - 1):
        plant.SetPositionsAndVelocities(context, x[n])
        plant.CalcForceElementsContribution(context, forces)
        tau[n] = plant.CalcInverseDynamics(context, (x[n + 1, 7:] - x[n, 7:]) / h,
                                           forces) - u[n]
    return grid[:-1], tau


def _applied_qp(result, config, t):
    """The index of the QP whose control the arm applies over the plant step from each t
    (the previous QP at a QP time: Drake's simultaneous discrete updates; `delay_steps`
    more with a delay): -1 for the hold's initial output."""
    return np.searchsorted(result.t, t - 1e-9, side="right") - 1 - config.delay_steps


def estimate_steps(result, parts):
    """The torque error at each plant step and the estimator's output that the QP of the
    control the arm applied there read: (t, tau_ext from `torque_error`, r, E), each but t
    N x 7. That QP read the output of the observer's update a period before it (Drake's
    simultaneous updates read the state before any of them): the per-step log's sample at
    the QP's time, published before the updates at that time; with `current` that of the
    update at its own time, the log's next sample. With `jumps`, E is that output plus the
    jumps' bounds since the estimate's sample (`_jumps_since`)."""
    t, tau = torque_error(result, parts)
    t_estimate, estimate = parts["estimate"]
    k = _applied_qp(result, parts["config"], t)
    j = np.searchsorted(t_estimate, result.t[k] + 1e-9, side="right") - 1
    observer = parts["observer"]
    if observer.current:  # read at once: the log's next sample (published after the update)
        j = j + 1
    bound = estimate[j, 7:14]
    if observer.jumps is not None:  # the jumps after the estimate's sample, bounded apart
        made = result.t[k] - (0.0 if observer.current else parts["config"].dt)
        masses = estimate[j, 14] if observer.bounds_mass else np.full(
            t.size, observer.jumps.mass_max)
        bound = bound + _jumps_since(result, parts, t, made, masses)
    return t, tau, estimate[j, :7], bound


def _jumps_since(result, parts, t, since, masses):
    """Per plant step t_n, the observer's per-joint bound (`robust.jump_terms` at the state
    of that step, the payload set up to masses_n kg) on the torque error's move by the
    control's steps since since_n: the map of their sum, the control applied at t_n less
    the one applied at since_n."""
    config, model = parts["config"], parts["model"].model
    jumps = parts["observer"].jumps
    frame = payload_frame(model, jumps)
    k = _applied_qp(result, config, t)
    u = np.where((k >= 0)[:, None], result.u[np.maximum(k, 0)], 0.0)
    x = result.x_fine[np.searchsorted(result.t_fine, t - 1e-9)]
    held = u[np.maximum(np.searchsorted(t, since + 1e-9, side="right") - 1, 0)]
    total = np.zeros((t.size, 7))
    for n in np.flatnonzero((u != held).any(axis=1)):
        state = model.state_at(x[n])
        coef, E1, E2 = jump_terms(state, jumps.up_to(masses[n]), frame, state.mass_matrix)
        total[n] = jump_bound(coef, E1, E2, u[n] - held[n])
    return total


def estimate_check(result, parts):
    """How the estimator's stated bound did along a run: {"estimate_bound_failures" (plant
    steps with `|tau_ext - r_k| > E_k` at some joint, `estimate_steps`),
    "estimate_bound_slack" (the least `E_k - |tau_ext - r_k|`, N m)}."""
    _, tau, r, bound = estimate_steps(result, parts)
    slack = bound - np.abs(tau - r)
    check = {"estimate_bound_failures": int(np.count_nonzero((slack < 0).any(axis=1))),
             "estimate_bound_slack": float(slack.min())}
    if parts["observer"].bounds_mass:  # mbar against the unknown payload the arm carries
        masses = parts["estimate"][1][:, 14]
        check.update(mass_bound_failures=int(np.count_nonzero(
            masses < parts["config"].payload_mass)), mass_bound_end=float(masses[-1]))
    return check


def outcome(result, parts, wall_seconds):
    """The summary of a filtered run: min_barrier, violations, infeasible_qps, tracking_rms,
    qps, wall_s (and the least barrier per HOCBF; with the estimator `estimate_check`'s)."""
    per_barrier = result.min_barrier()
    b = np.column_stack(list(result.b_fine.values()))
    check = estimate_check(result, parts) if "estimate" in parts else {}
    return {
        **check,
        "min_barrier": float(np.nanmin(b)),
        "violations": int(np.count_nonzero(np.nanmin(b, axis=1) < VIOLATION)),
        "infeasible_qps": int(np.count_nonzero(result.status != 0)),
        "tracking_rms": tracking_rms(result.t_fine, result.x_fine, parts["reference"]),
        "qps": int(result.t.size),
        "wall_s": float(wall_seconds),
        "min_barrier_per_hocbf": per_barrier,
    }
