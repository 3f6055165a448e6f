"""The numeric route: f, g and HOCBF rows from a MultibodyPlant's own computations at x.

A MultibodyPlant's dynamics are

    qdot = N(q) v,    M(q) vdot + C(q, v) v = tau_g(q) + tau_other(q, v) + B u,

so `f = (N v, M^-1 (tau_g + tau_other - C v))` and `g = (0, M^-1 B)`. At each
QP the plant (double) sets its own context to x = (q, v) and computes

- M with `CalcMassMatrix` (it includes reflected rotor inertia);
- `tau_g + tau_other - C v` in one pass, as minus the inverse dynamics at
  vdot = 0 (`CalcInverseDynamics`) with the forces of every force element
  (`CalcForceElementsContribution`: gravity, joint damping, springs); this
  is `CalcGravityGeneralizedForces + damping - CalcBiasTerm`, checked in the
  tests against the plant's own `EvalTimeDerivatives`;
- B from `MakeActuationMatrix`, N v from `MapVelocityToQDot`;

and solves `M [vdot_0, M^-1 B] = [tau, B]` (LAPACK, M symmetric positive definite).
Nothing symbolic is built, so the cost grows with the plant's size as
Drake's O(n) / O(n^2) algorithms do, not with an expression's swell.

With `model_instance`, the model is that instance's state and actuation
(the ports `get_state_output_port(instance)`, `get_actuation_input_port(instance)`);
every other degree of freedom is held where the model's context has it
(welded, as far as the model knows), and a welded gripper's inertia counts.

Moving obstacles are free bodies of the plant outside the model's instance:
each is a run-time parameter group (an input port of the controller) of 19
values `MOTION_FIELDS`: its pose (position, unit quaternion w x y z), its
spatial velocity (w, v) and acceleration (alpha, a) in the world, which the
rows take as the time-varying part of the barriers (Definition 8).
"""

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    ForceElementIndex,
    JacobianWrtVariable,
    ModelInstanceIndex,
    MultibodyForces,
    RigidBody,
    UniformGravityFieldElement,
)
from pydrake.symbolic import Variable
from pydrake.systems.framework import Context, Diagram
from scipy.linalg.lapack import dposv

from hocbf_drake.aliases import ParameterValues, VariableArray, Vector, Vectors
from hocbf_drake.class_k import power_arrays, power_jet_arrays
from hocbf_drake.model import ModelBase
from hocbf_drake.qp import all_finite, unit_rows
from hocbf_drake.robust import (
    CONTROL_HISTORY,
    AdditiveError,
    EstimatedTorqueError,
    ParameterBox,
    PayloadError,
    SampledDataError,
    _nonnegative,
    additive_margin,
    as_model_errors,
    jump_terms,
    payload_cones,
    payload_mass_terms,
    sampled_data_margin,
)
from hocbf_drake.rows import RowLayout, RowValues

__all__ = ["MOTION_FIELDS", "PlantModel", "PlantRows", "PlantState", "payload_frame"]

#: The parameter group of a moving body, its pose, spatial velocity and acceleration in W.
MOTION_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz", "wx", "wy", "wz", "vx", "vy", "vz",
                 "alphax", "alphay", "alphaz", "ax", "ay", "az")


class PlantModel(ModelBase):
    """The control-affine model of a MultibodyPlant, f and g computed numerically at x.

    Its state Variables (named after the plant's states) only name the
    state; no expression is built on them.

    Args:
        plant: a finalized MultibodyPlant (double), continuous or discrete,
            with or without a SceneGraph: only its continuous dynamics and
            kinematics are queried, never its contact.
        plant_context: a context of `plant` whose parameters (and, for the
            other model instances, positions) the model takes.
        model_instance: the model instance whose state and actuation are the
            model's (default: the whole plant).
        state: the state Variables.
        u_min, u_max: the control bounds.
        name: the model's name.
        diagram: a Diagram holding `plant` and its SceneGraph (for signed
            distances), or None.
        moving_bodies: free bodies outside the model instance whose motion
            comes from input ports (one parameter group each, named after
            the body, MOTION_FIELDS).
        parameters: further run-time parameter groups {name: Variables},
            after the moving bodies' (what a subclass's dynamics read).
    """

    def __init__(self, *, plant: MultibodyPlant, plant_context: Context | None,
                 model_instance: ModelInstanceIndex | None, state: np.ndarray,
                 u_min: np.ndarray, u_max: np.ndarray, name: str, diagram: Diagram | None = None,
                 moving_bodies: Sequence[RigidBody] = (),
                 parameters: Mapping[str, VariableArray] | None = None):
        self.moving_bodies = list(moving_bodies)
        parameters = {**{body.name(): [Variable(f"{body.name()}_{f}") for f in MOTION_FIELDS]
                         for body in self.moving_bodies}, **(parameters or {})}
        super().__init__(state=state, num_controls=u_min.size, u_min=u_min, u_max=u_max,
                         parameters=parameters, name=name)
        self.plant = plant
        self.model_instance = model_instance
        self.diagram = diagram
        if diagram is None:
            self._context = plant.CreateDefaultContext()
        else:
            self._root_context = diagram.CreateDefaultContext()
            self._context = plant.GetMyMutableContextFromRoot(self._root_context)
        if plant_context is not None:
            self._context.SetTimeStateAndParametersFrom(plant_context)
        nv = plant.num_velocities()
        if model_instance is None:
            self._positions = np.arange(plant.num_positions())
            self._velocities = np.arange(nv)
            actuators = plant.GetJointActuatorIndices()
        else:
            self._positions = plant.GetPositionsFromArray(
                model_instance, np.arange(plant.num_positions(), dtype=float)).astype(int)
            self._velocities = plant.GetVelocitiesFromArray(
                model_instance, np.arange(nv, dtype=float)).astype(int)
            actuators = plant.GetJointActuatorIndices(model_instance)
        columns = [plant.get_joint_actuator(i).input_start() for i in actuators]
        self._B = plant.MakeActuationMatrix()[np.ix_(self._velocities, np.array(columns))]
        every = np.array_equal(self._velocities, np.arange(nv))
        self._velocities_1d = slice(None) if every else self._velocities
        self._velocities_index = (  # rows and columns of the model's v in the plant's v
            (slice(None), slice(None)) if every else np.ix_(self._velocities, self._velocities))
        self._qdot_is_v = plant.IsVelocityEqualToQDot()
        self._forces = MultibodyForces(plant)
        self._zero_vdot = np.zeros(nv)
        self._damping_slopes = self._joint_damping_slopes()
        self._velocity_basis = np.zeros((self._velocities.size, nv))  # row j: e of the j-th v
        self._velocity_basis[np.arange(self._velocities.size), self._velocities] = 1.0
        self.num_positions = self._positions.size
        self.num_velocities = self._velocities.size

    def _joint_damping_slopes(self):
        """d tau / dv of the force elements (nv x nv) where gravity is the plant's only one:
        the joints' damping, -diag(d) (its parameters in the model's context); else None."""
        plant = self.plant
        if not (plant.num_force_elements() == 1 and isinstance(
                plant.get_force_element(ForceElementIndex(0)), UniformGravityFieldElement)):
            return None
        d = np.zeros(plant.num_velocities())
        for i in plant.GetJointIndices():
            joint = plant.get_joint(i)
            if joint.num_velocities():
                start = joint.velocity_start()
                d[start:start + joint.num_velocities()] = joint.GetDampingVector(self._context)
        return -np.diag(d[self._velocities])

    def state_at(self, x: Vector, t: float = 0.0, theta: Vector = ()) -> "PlantState":
        """The plant quantities at x = (q, v) of the model, time t, parameters theta.

        Raises:
            ValueError: x or theta is not finite (the plant refuses it, fatally).
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if x.size != self.num_states:
            raise ValueError(f"the state has {self.num_states} entries, got {x.size}: "
                             f"{x.tolist()}")
        if not (all_finite(x.tolist()) and all_finite(theta.tolist())):
            raise ValueError(f"the state x={x.tolist()} or the parameters {theta.tolist()} "
                             "are not finite")
        return self._state_type(self, x, float(t), theta)

    @property
    def _state_type(self):
        """The class of the quantities at one x (a subclass's model may compute more)."""
        return PlantState

    @property
    def actuation_parameters(self) -> tuple[str, ...]:
        """The run-time parameter groups `PlantState.actuation` reads (none: it is B)."""
        return ()

    def _set(self, x, theta):
        """Sets the model's context to x and the moving bodies' poses; returns the context."""
        plant, context = self.plant, self._context
        nq = self.num_positions
        if self.model_instance is None:
            plant.SetPositionsAndVelocities(context, x)
        else:
            plant.SetPositions(context, self.model_instance, x[:nq])
            plant.SetVelocities(context, self.model_instance, x[nq:])
        for i, body in enumerate(self.moving_bodies):  # their motion enters the rows
            m = theta[19 * i:19 * i + 7]
            plant.SetFreeBodyPose(context, body, RigidTransform(
                Quaternion(m[3:7] / np.linalg.norm(m[3:7])), m[:3]))
        self._context_x = x
        return context

    def motion(self, theta: np.ndarray, body: RigidBody | int) -> tuple[np.ndarray, ...]:
        """(p_WBo, R_WB, w, v, alpha, a) of a moving body from the parameters theta."""
        i = self.moving_bodies.index(body) if not isinstance(body, int) else body
        m = theta[19 * i:19 * (i + 1)]
        R = Quaternion(m[3:7] / np.linalg.norm(m[3:7])).rotation()
        return m[:3], R, m[7:10], m[10:13], m[13:16], m[16:19]

    def dynamics_at(self, x: Vector, theta: Vector = (),
                    t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(f, g) at x: `xdot = f + g u` (n, and n x q)."""
        return self.state_at(x, t, theta).dynamics()

    def row_source(self, hocbfs: Sequence[Any], clfs: Sequence[Any],
                   model_error: Sequence[Any] = ()) -> "PlantRows":
        """The numeric rows (PlantRows), tightened by a model error (hocbf_drake.robust);
        PlantArrayRows where barriers come in groups (sphere pairs)."""
        if clfs:
            raise ValueError(
                f"CLFs {[c.name for c in clfs]} need a symbolic model; with the numeric "
                f"model {self.name!r} give the controller a nominal control instead "
                "(use_nominal_control=True, as a safety filter does)")
        if any(getattr(h, "group", None) is not None for h in hocbfs):
            if model_error:
                raise ValueError(
                    f"model_error={list(model_error)!r} is not supported with the batched "
                    "sphere rows (sphere_collision_hocbfs) yet: leave it out, or use "
                    "collision_hocbfs for the rows that need it")
            from hocbf_drake.multibody.array_rows import PlantArrayRows

            return PlantArrayRows(self, hocbfs)
        return PlantRows(self, hocbfs, model_error)

    def barrier_values(self, hocbfs: Sequence[Any], states: Vectors, times: Vector,
                       parameters: ParameterValues = None,
                       per_state: Vectors | None = None) -> np.ndarray:
        """b of each HOCBF at each state: an (N, len(hocbfs)) array (NaN: a slot off)."""
        thetas = self.parameters_per_state(parameters, per_state, len(states))
        out = np.empty((len(states), len(hocbfs)))
        states = np.asarray(states, dtype=float)
        for i, (x, t, theta) in enumerate(zip(states, times, thetas, strict=True)):
            state = self.state_at(x, t, theta)
            out[i] = [h.value_at(state) for h in hocbfs]
        return out


class PlantState:
    """What the rows need of the plant at one x, computed once and shared.

    Attributes:
        x, q, v: the model's state and its parts.
        t, theta: the time and the run-time parameters (moving bodies).
        qdot: N(q) v.
        Minv_B: M^-1 B (nv x q).
        vdot_drift: M^-1 (tau_g + tau_other - C v), the acceleration at u = 0.
        cache: a dict for what several rows share at this x (signed distances).
    """

    def __init__(self, model, x, t=0.0, theta=()):
        self.model = model
        self.x, self.t, self.theta = x, t, theta
        nq = model.num_positions
        self.q, self.v = x[:nq], x[nq:]
        self.cache = {}
        self.inputs = {}  # the controller's abstract inputs (a simulated SceneGraph's query)
        self._context = model._set(x, theta)
        self._dynamics: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # vdot_0, M^-1 B, M
        self._tau = None  # tau_g + tau_other - C v, beside _dynamics
        self._points = {}
        self._point_frames = {}  # per point: (frame, p_FQ as an array)
        self._slopes = None  # velocity_sweep's (computed on first use)

    def mass_and_forces(self):
        """(M, tau_g + tau_other - C v) of the model's velocities at this state."""
        model, plant, context = self.model, self.model.plant, self.context()
        ix = model._velocities_index  # all of the plant's: slices, no copy
        M = plant.CalcMassMatrix(context)[ix]
        plant.CalcForceElementsContribution(context, model._forces)
        tau = -plant.CalcInverseDynamics(context, model._zero_vdot, model._forces)[
            model._velocities_1d]
        return M, tau

    def _solve_dynamics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """M^-1 [tau, B], computed on first use (a barrier's value needs none of it)."""
        M, tau = self.mass_and_forces()
        self._tau = tau
        self._dynamics = dynamics = self._solve(M, tau, self.model._B)
        return dynamics

    @staticmethod
    def _solve(M, tau, B):
        """(M^-1 tau, M^-1 B, M) (M symmetric positive definite).

        LAPACK's Cholesky solve (dposv) called as it is: on 7 x 7 the Python
        checks of numpy's and scipy's solvers cost several times the arithmetic.
        """
        rhs = np.empty((M.shape[0], 1 + B.shape[1]))
        rhs[:, 0], rhs[:, 1:] = tau, B
        _, solved, info = dposv(M, rhs)
        if info != 0:  # not positive definite in floating point: LU, or its error
            solved = np.linalg.solve(M, rhs)
        return solved[:, 0], solved[:, 1:], M

    def actuation(self):
        """(T, tau_0): the generalised force the control u puts on the model is `T u + tau_0`.

        The plant's own actuation: (B, 0). (An arm behind its driver: the
        driver's torque, hocbf_drake.multibody.drive.)
        """
        return self.model._B, np.zeros(self.model.num_velocities)

    def dynamics(self) -> tuple[np.ndarray, np.ndarray]:
        """(f, g) at this state: `xdot = f + g u` (PlantModel.dynamics_at)."""
        nq, q = self.model.num_positions, self.model.num_controls
        return (np.concatenate([self.qdot, self.vdot_drift]),
                np.vstack([np.zeros((nq, q)), self.Minv_B]))

    @property
    def mass_matrix(self) -> np.ndarray:
        """M of the model's velocities (computed with M^-1 B, once)."""
        return (self._dynamics if self._dynamics is not None else self._solve_dynamics())[2]

    def solve_mass(self, rhs):
        """M^-1 rhs (rhs: nv or nv x k; LAPACK's Cholesky solve, as `_solve`)."""
        M = self.mass_matrix
        _, solved, info = dposv(M, rhs)
        return solved if info == 0 else np.linalg.solve(M, rhs)

    @property
    def vdot_drift(self):
        dynamics = self._dynamics if self._dynamics is not None else self._solve_dynamics()
        return dynamics[0]

    @property
    def Minv_B(self):
        dynamics = self._dynamics if self._dynamics is not None else self._solve_dynamics()
        return dynamics[1]

    @property
    def qdot(self):
        model = self.model
        if model._qdot_is_v:
            return self.v
        plant, context = model.plant, self.context()
        return plant.MapVelocityToQDot(context, plant.GetVelocities(context))[model._positions]

    #: velocity_sweep's step in v_j, times max(1, |v_j|)
    SLOPE_STEP = 1e-6

    def velocity_sweep(self):
        """(d vdot_0 / dv, {point key: d (Jdot v) / dv}, h) at this x, from one sweep over v.

        Per velocity j the plant's forces and the bias accelerations of every
        point asked for so far (`point`) at v + h_j e_j, `h_j = SLOPE_STEP
        max(1, |v_j|)`: one-sided differences, within h_j / 2 times the second
        derivative in v_j (C v and Jdot v are quadratics in v, the damping
        linear). d vdot_0 / dv = M^-1 d tau / dv (nv x nv); a point's 3 x nv.
        """
        if self._slopes is None or not self._points.keys() <= self._slopes[1].keys():
            self._slopes = self._sweep()
        return self._slopes

    def _sweep(self):
        """`velocity_sweep`, computed (the context's v restored after)."""
        model, plant = self.model, self.model.plant
        M = self._dynamics[2] if self._dynamics is not None else self._solve_dynamics()[2]
        tau0, context, world = self._tau, self.context(), plant.world_frame()
        assert tau0 is not None  # set beside _dynamics
        points = [(*self._point_frames[key], bias, key)
                  for key, (_, _, bias) in self._points.items()]
        h = self.SLOPE_STEP * np.maximum(1.0, np.abs(self.v))
        v_all = plant.GetVelocities(context)
        shifted = v_all + model._velocity_basis * h[:, None]  # row j: v + h_j e_j
        damping = model._damping_slopes  # gravity the only force element: the forces at v
        if damping is not None:
            plant.CalcForceElementsContribution(context, model._forces)
        inverse_dynamics: list[np.ndarray] = []
        bias_accelerations: list[list[np.ndarray]] = [[] for _ in points]
        try:
            for v_j in shifted:
                plant.SetVelocities(context, v_j)
                if damping is None:
                    plant.CalcForceElementsContribution(context, model._forces)
                inverse_dynamics.append(
                    plant.CalcInverseDynamics(context, model._zero_vdot, model._forces))
                for (frame, point, _, _), out in zip(points, bias_accelerations, strict=True):
                    out.append(plant.CalcBiasTranslationalAcceleration(
                        context, JacobianWrtVariable.kV, frame, point, world, world))
        finally:
            plant.SetVelocities(context, v_all)
        # column j: (tau(v + h_j e_j) - tau(v)) / h_j, tau = -(inverse dynamics at vdot = 0)
        D = (-np.array(inverse_dynamics)[:, model._velocities_1d].T - tau0[:, None]) / h
        if damping is not None:  # the joints' damping, -d v, held at v in the sweep
            D += damping
        S = {key: (np.concatenate(out, axis=1) - bias[:, None]) / h
             for (_, _, bias, key), out in zip(points, bias_accelerations, strict=True)}
        _, drift, info = dposv(M, D)
        if info != 0:
            drift = np.linalg.solve(M, D)
        return drift, S, h

    def context(self):
        """The model's plant context, set to this state."""
        model = self.model
        return self._context if model._context_x is self.x else model._set(self.x, self.theta)

    def query_object(self):
        """SceneGraph's QueryObject at this state (the model's diagram is needed)."""
        return self.model.plant.get_geometry_query_input_port().Eval(self.context())

    def point(self, frame, p_FQ):
        """(p_WQ, J_WQ, Jdot_WQ v) of a point Q fixed in a frame, cached for this x.

        J_WQ (3 x nv) maps v to Q's velocity in the world
        (`CalcJacobianTranslationalVelocity`, kV); `Jdot v` is Q's bias
        acceleration (`CalcBiasTranslationalAcceleration`, kV).
        """
        key = (int(frame.index()), p_FQ)
        if key not in self._points:
            plant = self.model.plant
            context = self.context()
            world = plant.world_frame()
            point = np.array(p_FQ, dtype=float)
            p = plant.CalcPointsPositions(context, frame, point, world).reshape(3)
            J = plant.CalcJacobianTranslationalVelocity(
                context, JacobianWrtVariable.kV, frame, point, world, world)
            bias = plant.CalcBiasTranslationalAcceleration(
                context, JacobianWrtVariable.kV, frame, point, world, world).reshape(3)
            self._points[key] = (p, J[:, self.model._velocities], bias)
            self._point_frames[key] = (frame, point)
        return self._points[key]

    def point_slopes(self, frame, p_FQ):
        """The one-sided differences of Jdot_WQ v in each v_j (3 x nv; `velocity_sweep`)
        of a point Q fixed in a frame."""
        key = (int(frame.index()), p_FQ)
        if key not in self._points:
            self.point(frame, p_FQ)
        return self.velocity_sweep()[1][key]


class PlantRows:
    """The rows of numeric plant HOCBFs at x (the controller's row source).

    Attributes:
        psi_owner: the HOCBF (index) each entry of `psi` belongs to.
        switchable: the HOCBFs that are row slots (on only while assigned).
        extra_names: names of the extra diagnostics values (e.g. each
            collision slot's geometry pair).
        abstract_inputs, vector_inputs: {port name: value or size} of the
            inputs the rows read besides x (a SceneGraph query; a torque
            error estimate).
    """

    def __init__(self, model, hocbfs, model_error=()):
        self._model = model
        self._hocbfs = list(hocbfs)
        self.row_owner = None  # one QP row per HOCBF (RowSource)
        self.row_labels = [""] * len(self._hocbfs)  # no row stands for a vertex
        self._errors = _numeric_errors(model, as_model_errors(model_error))
        self.vector_inputs = {e.port: e.port_size(model.num_velocities) for e, _ in self._errors
                              if isinstance(e, EstimatedTorqueError)}
        self._slices = []
        start = 0
        for h in self._hocbfs:
            self._slices.append(slice(start, start + h.class_k_defaults.size))
            start += h.class_k_defaults.size
        self.psi_owner = np.array([i for i, h in enumerate(self._hocbfs)
                                   for _ in range(h.relative_degree)], dtype=int)
        self._psi_slices = [slice(int(np.searchsorted(self.psi_owner, i)),
                                  int(np.searchsorted(self.psi_owner, i)) + h.relative_degree)
                            for i, h in enumerate(self._hocbfs)]
        # Rows of one kind that can be computed together (`batch`: one product for all),
        # and the others, one by one in order (their extra values in order).
        kinds: dict[type[Any], list[int]] = {}  # HOCBF class -> its batchable HOCBFs' indices
        for i, h in enumerate(self._hocbfs):
            if getattr(h, "batchable", False):
                kinds.setdefault(type(h), []).append(i)
        self._batches = [(members, [self._psi_slices[i] for i in members],
                          [self._slices[i] for i in members],
                          kind.batch([self._hocbfs[i] for i in members]))
                         for kind, members in kinds.items()]
        batched = {i for members in kinds.values() for i in members}
        self._unbatched = [(i, h, self._slices[i], self._psi_slices[i])
                         for i, h in enumerate(self._hocbfs) if i not in batched]
        self.switchable = np.array([i for i, h in enumerate(self._hocbfs) if h.switchable],
                                   dtype=int)
        self.extra_names = [f"{h.name}.{e}" for h in self._hocbfs for e in h.extra_names]
        self.abstract_inputs = {name: value for h in self._hocbfs
                                for name, value in h.abstract_inputs.items()}
        self._nb, self._q = len(self._hocbfs), model.num_controls
        self._payloads = [(e, frame) for e, frame in self._errors
                          if isinstance(e, PayloadError)]
        # the torque errors, which act beside a payload through its mass matrix
        self._torque_errors = [e for e, _ in self._errors if isinstance(e, EstimatedTorqueError)
                               or (isinstance(e, AdditiveError) and e.on == "torque")]
        #: the `age` of an estimate whose jumps are bounded apart, whose rows read the
        #: controller's last outputs (`CONTROL_HISTORY`), or None
        self.control_history = next((e.age for e, _ in self._errors if isinstance(
            e, EstimatedTorqueError) and e.jumps is not None), None)
        # one point mass of unknown mass, no torque error beside it: the exact rows
        self._mass = (len(self._payloads) == 1 and self._payloads[0][0].is_point_mass
                      and not self._torque_errors)
        self._lipschitz = {id(error): self._lipschitz_of(error) for error, _ in self._errors
                           if isinstance(error, SampledDataError)}
        self._motion = {id(error): error.motion_bounds(model.num_positions, model.num_velocities)
                        for error, _ in self._errors if isinstance(error, SampledDataError)}
        # the rows with slopes in v: power-family chains together (their k and psi entries)
        power = [i for i, h in enumerate(self._hocbfs)
                 if getattr(h, "has_velocity_slopes", False) and h.power_chain]
        self._power_slopes = (np.array(power, dtype=int),
                              np.array([np.arange(4) + self._slices[i].start for i in power],
                                       dtype=int).reshape(-1, 4),
                              np.array([np.arange(2) + self._psi_slices[i].start for i in power],
                                       dtype=int).reshape(-1, 2))
        self._general_slopes = [i for i, h in enumerate(self._hocbfs)
                                if getattr(h, "has_velocity_slopes", False) and i not in power]
        self._bias_slopes = [(i, self._hocbfs[i].bias_slopes) for i in power
                             if callable(self._hocbfs[i].bias_slopes)]
        # the statements whose v part the sweep gives: not where dv = T a_max + e_v = 0 (no
        # noise, acceleration_bound 0), whose v part is zero
        self._swept = set()
        for error, _ in self._errors:
            if isinstance(error, SampledDataError) and error.velocity_slopes == "state":
                T, a_max, _, e_v = self._motion[id(error)]
                if a_max is None or (T * a_max + e_v).any():
                    self._swept.add(id(error))
        # their curvature: estimated only where swept; a stated one is checked either way
        self._curvature = {id(error): self._curvature_of(error) for error, _ in self._errors
                           if id(error) in self._swept or (
                               isinstance(error, SampledDataError)
                               and error.curvature is not None)}
        self.layout = RowLayout(num_barriers=self._nb, num_clfs=0, num_controls=self._q,
                                num_psi=self.psi_owner.size, num_enabled=self.switchable.size,
                                num_extra=len(self.extra_names),
                                model_error=bool(self._errors),
                                cone_dims=() if self._mass else (3, 3) * (
                                    len(self._payloads) + (self.control_history is not None)),
                                mass=self._mass)

    def _state(self, x, t, theta, inputs):
        """The PlantState at x, with the abstract inputs (OverflowError if x or theta is not
        finite: the plant is not queried)."""
        try:  # state_at checks x and theta (one sum each)
            state = self._model.state_at(x, t, theta)
        except ValueError:
            if np.isfinite(x).all() and np.isfinite(theta).all():
                raise  # the wrong size
            raise OverflowError from None
        state.inputs = inputs or {}
        return state

    def __call__(self, x, t, theta, k, inputs=None):
        nb, q = self._nb, self._q
        a = np.zeros((nb, q))
        c = np.zeros(nb)
        on = np.ones(nb)
        psi, extra = [np.nan] * self.psi_owner.size, []
        w = np.zeros((nb, self._model.num_velocities)) if self._errors else None
        mu, cones, mass = np.zeros(nb if self._errors else 0), [], np.zeros(0)
        k_values = np.asarray(k, dtype=float)
        k = k_values.tolist()  # floats: the class-K jets' fastest arguments
        with np.errstate(all="ignore"):
            try:
                state = self._state(x, t, theta, inputs)
                for members, psi_slices, k_slices, batch in self._batches:
                    psi_rows, a[members], c[members], w_rows = batch(
                        state, [k[s] for s in k_slices])
                    for s, values in zip(psi_slices, psi_rows, strict=True):
                        psi[s] = values
                    if w is not None:
                        w[members] = w_rows
                for i, h, k_slice, psi_slice in self._unbatched:
                    row = h.row_at(state, k[k_slice])
                    extra.extend(h.extra_at(state))
                    if row is None:  # a slot with nothing assigned
                        on[i] = 0.0
                        continue
                    psi[psi_slice], a[i], c[i], w_i = row
                    if w is not None:
                        w[i] = w_i
                if self._errors:
                    mu, cones, mass = self._model_error(state, w, psi, k_values)
                    c -= mu  # the robust row: a . u + c - mu (- the cones' part) >= 0
            except (OverflowError, ZeroDivisionError):  # no finite row: NON_FINITE
                a[:], c[:] = np.nan, np.nan
                psi = [np.nan] * self.psi_owner.size
                extra = [np.nan] * len(self.extra_names)
                mu[:] = np.nan
                cones = [np.full(self.layout.cones.stop - self.layout.cones.start, np.nan)]
                mass = np.full(self.layout.mass.stop - self.layout.mass.start, np.nan)
            G, h = unit_rows(a, c, np.zeros((0, q)), np.zeros(0))
        return RowValues.from_arrays(self.layout, G=G, h=h, psi=psi, enabled=on[self.switchable],
                                     barrier_a=a, barrier_c=c, extra=extra, model_error=mu,
                                     cones=np.concatenate([np.ravel(v) for v in cones])
                                     if cones else (), mass=mass)

    def _model_error(self, state, w, psi, k):
        """(mu, cone data, mass terms): each row's margin that does not depend on u, the
        cones', and a point mass's terms (k, G, g0 flat; none if no point mass). w, psi, k:
        the rows' d psi_{m-1} / dv, psi (a list) and class-K parameters (an array)."""
        mu = np.zeros(self._nb)
        coefs, cones, mass = [], [], np.zeros(0)
        for error, frame in self._errors:
            if isinstance(error, AdditiveError):
                weights = w if error.on == "acceleration" else state.solve_mass(w.T).T
                mu += additive_margin(weights, error, state.v)  # w M^-1 for a torque
            elif isinstance(error, EstimatedTorqueError):
                nv = self._model.num_velocities
                estimate = np.asarray(state.inputs[error.port], dtype=float)
                wMinv = state.solve_mass(w.T).T
                mu += np.abs(wMinv) @ estimate[nv:2 * nv] - wMinv @ estimate[:nv]
                if error.jumps is not None:  # the steps since the estimate's control, as one
                    coef, E1, E2 = jump_terms(state, error.payload(estimate), frame, w)
                    made = np.asarray(state.inputs[CONTROL_HISTORY], dtype=float)
                    made = made[np.isfinite(made).all(axis=1)]  # NaN: before the first output
                    if not made.size:  # the first control: the estimate's initial bound's
                        coef, made = 0.0 * coef, np.zeros((1, E1.shape[1]))
                    coefs.append(coef)
                    cones.extend([(E1, -E1 @ made[-1]), (E2, -E2 @ made[-1])])
            elif isinstance(error, SampledDataError):
                key = id(error)
                slopes = (self._velocity_slopes(state, w, psi, k), self._curvature[key],
                          state.velocity_sweep()[2]) if key in self._swept else None
                mu += sampled_data_margin(state, error, self._lipschitz[key], slopes,
                                          self._motion[key])
            elif self._mass:
                mass = np.concatenate([np.ravel(v) for v in
                                       payload_mass_terms(state, error, frame, w)])
            else:
                coef, const, payload = payload_cones(state, error, frame, w,
                                                     self._torque_set(state))
                mu += const
                coefs.append(coef)
                cones.extend(payload)
        if not coefs:
            return mu, [], mass
        return mu, [np.hstack(coefs)] + [v for E, e in cones for v in (E, e)], mass

    def _torque_set(self, state):
        """(center, box, ball) of the torque errors stated beside a payload (see
        robust.torque_reach), or None: the sum of every AdditiveError on the torque and
        every EstimatedTorqueError (r +- E) at this state."""
        if not self._torque_errors:
            return None
        nv = self._model.num_velocities
        center, box, ball = np.zeros(nv), np.zeros(nv), 0.0
        for error in self._torque_errors:
            if isinstance(error, AdditiveError):
                bound, gain = error.sized(nv)
                if error.norm == "2":
                    ball += float(bound[0])
                else:
                    box = box + bound + gain * np.abs(state.v)
            else:  # an EstimatedTorqueError: r +- E
                estimate = np.asarray(state.inputs[error.port], dtype=float)
                center, box = center + estimate[:nv], box + estimate[nv:2 * nv]
        return center, box, ball

    def _velocity_slopes(self, state, w, psi, k):
        """`PlantHOCBF.velocity_slopes` of every row at a PlantState (rows x nv; NaN rows:
        a barrier without them), from the rows' w, psi (flat list) and k (flat array)."""
        drift, _, h = state.velocity_sweep()
        G = np.full(w.shape, np.nan)
        rows, k_at, psi_at = self._power_slopes
        if rows.size:  # eq. (18)'s c: J_b vdot_0, alpha_1'(b) bdot, alpha_2(psi_1) in each v_j
            kk, W = k.take(k_at), w.take(rows, axis=0)
            if not (kk[:, 1::2] != 1.0).any():  # linear: alpha_1'(b) = p_1, alpha_2' = p_2
                G[rows] = W @ drift + (kk[:, 0:1] + kk[:, 2:3]) * W
            else:
                pp = np.take(psi, psi_at)
                p2, q2, psi1 = kk[:, 2:3], kk[:, 3:4], pp[:, 1:2]
                alpha2 = (power_arrays(psi1 + h * W, p2, q2) - power_arrays(psi1, p2, q2)) / h
                G[rows] = W @ drift + alpha2 + power_jet_arrays(
                    pp[:, 0], kk[:, 0], kk[:, 1])[1][:, None] * W
        for i, bias_slopes in self._bias_slopes:  # Jdot_b v + kappa_t
            G[i] += bias_slopes(state)
        for i in self._general_slopes:
            G[i] = self._hocbfs[i].velocity_slopes(state, k[self._slices[i]],
                                                   psi[self._psi_slices[i]], w[i])
        return G

    def _curvature_of(self, error):
        """H (rows x nv x nv): the largest |d^2 c / dv_i dv_j| of each row at the
        SampledDataError's sampled states (as `_lipschitz_of`'s), times its safety: the
        differences of `_velocity_slopes` in each v_j (exact where c is a quadratic in v)."""
        model, nb = self._model, self._nb
        nq, nv = model.num_positions, model.num_velocities
        if error.curvature is not None:
            return np.array([_nonnegative(value, f"curvature[{name!r}]", nv * nv).reshape(nv, nv)
                             for name, value in self._per_row(error.curvature, "curvature")])
        k = np.concatenate([h.class_k_defaults for h in self._hocbfs])
        H = np.zeros((nb, nv, nv))
        for x, _ in self._sampled_states(error):
            slopes: list[np.ndarray] = []
            for j in range(-1, nv):
                xs = x.copy()
                step = 1e-3 * max(1.0, abs(x[nq + j])) if j >= 0 else 0.0
                if j >= 0:
                    xs[nq + j] += step
                state = model.state_at(xs)
                rows = [h.row_at(state, k[self._slices[i]]) for i, h in enumerate(self._hocbfs)]
                w = np.array([np.zeros(nv) if r is None else r[3] for r in rows])
                psi = [np.nan] * self.psi_owner.size
                for i, r in enumerate(rows):
                    if r is not None:
                        psi[self._psi_slices[i]] = r[0]
                G = self._velocity_slopes(state, w, psi, k)
                slopes.append(G if j < 0 else (G - slopes[0]) / step)
            second = np.abs(np.nan_to_num(np.stack(slopes[1:], axis=2)))  # rows x nv x nv
            H = np.fmax(H, np.fmax(second, second.transpose(0, 2, 1)))
        return H * error.safety

    def curvature(self, error):
        """H, rows x nv x nv: the bound on each row's `|d^2 c / dv^2|` of a SampledDataError
        of this source with velocity_slopes="state" (stated, or as estimated here; not
        estimated where its v part is zero: a KeyError)."""
        return self._curvature[id(error)]

    def lipschitz(self, error):
        """(L_q, L_v), rows x nq and rows x nv, the rows' Lipschitz constants of a
        SampledDataError of this source (stated, or as estimated here)."""
        return self._lipschitz[id(error)]

    def _per_row(self, stated, label):
        """[(name, value)] of a SampledDataError's per-HOCBF dict, in row order (a
        ValueError for a name that is not a row's, or a row without one)."""
        names = [h.name for h in self._hocbfs]
        unknown = set(stated) - set(names)
        if unknown:
            raise ValueError(f"SampledDataError {label} names {sorted(unknown)}, which "
                             f"are not HOCBFs of the filter: {names}")
        missing = [name for name in names if name not in stated]
        if missing:
            raise ValueError(f"SampledDataError {label} has no entry for {missing[0]!r}")
        return [(name, stated[name]) for name in names]

    def _sampled_states(self, error):
        """A SampledDataError's seeded states and control jitters [(x, jitter)]: q inside
        the joint limits (within +-pi), v inside the velocity limits and +-3, the jitter
        within control_fraction of the bound."""
        model = self._model
        if model.actuation_parameters:
            raise ValueError(f"SampledDataError estimates its constants at sampled states, "
                             f"and the actuation of the model {model.name!r} reads the run-time "
                             f"parameters {list(model.actuation_parameters)}: state lipschitz= "
                             "(and curvature=) instead")
        plant = model.plant
        low = np.clip(plant.GetPositionLowerLimits()[model._positions], -np.pi, np.pi)
        high = np.clip(plant.GetPositionUpperLimits()[model._positions], -np.pi, np.pi)
        speed = np.minimum(plant.GetVelocityUpperLimits()[model._velocities], 3.0)
        spread = error.control_fraction * np.maximum(np.abs(model.u_min), np.abs(model.u_max))
        rng = np.random.default_rng(error.seed)
        return [(np.concatenate([rng.uniform(low, high), rng.uniform(-speed, speed)]),
                 rng.uniform(-spread, spread)) for _ in range(int(error.samples))]

    def _lipschitz_of(self, error):
        """(L_q, L_v) of every row for a SampledDataError: stated, or estimated (see robust)."""
        model, nb = self._model, self._nb
        nq, nv = model.num_positions, model.num_velocities
        if error.lipschitz is not None:
            L_q, L_v = np.zeros((nb, nq)), np.zeros((nb, nv))
            for i, (name, value) in enumerate(self._per_row(error.lipschitz, "lipschitz")):
                L_q[i] = _nonnegative(value[0], f"lipschitz[{name!r}][0]", nq)
                L_v[i] = _nonnegative(value[1], f"lipschitz[{name!r}][1]", nv)
            return L_q, L_v
        k = np.concatenate([h.class_k_defaults for h in self._hocbfs])
        L = np.zeros((nb, nq + nv))
        for x, jitter in self._sampled_states(error):
            state = model.state_at(x)  # u: what holds the arm up at x, +- a fraction of the bound
            held = np.linalg.lstsq(state.Minv_B, -state.vdot_drift, rcond=None)[0]
            u = np.clip(held + jitter, model.u_min, model.u_max)
            for j in range(x.size):
                step = 1e-6 * max(1.0, abs(x[j]))
                values = []
                for sign in (1.0, -1.0):
                    xs = x.copy()
                    xs[j] += sign * step
                    state = model.state_at(xs)
                    values.append([np.nan if row is None else float(row[1] @ u + row[2])
                                   for row in (h.row_at(state, k[self._slices[i]])
                                               for i, h in enumerate(self._hocbfs))])
                plus, minus = values
                slope = np.abs(np.subtract(plus, minus)) / (2.0 * step)
                L[:, j] = np.fmax(L[:, j], slope)
        L *= error.safety
        return L[:, :nq], L[:, nq:]


def _numeric_errors(model, errors):
    """[(error, its frame (payloads) or None)], each checked against the numeric model."""
    out = []
    for error in errors:
        frame = None
        if isinstance(error, ParameterBox) or (isinstance(error, AdditiveError)
                                               and error.on == "state"):
            raise ValueError(f"{error!r} is a model error of a symbolic ControlAffineModel; "
                             f"the numeric model {model.name!r} takes AdditiveError on "
                             "'acceleration' or 'torque', PayloadError or EstimatedTorqueError")
        if isinstance(error, AdditiveError):
            error.sized(model.num_velocities)  # the right number of entries
        if isinstance(error, SampledDataError) and not (
                model.plant.IsVelocityEqualToQDot()
                and np.isfinite([*model.u_min, *model.u_max]).all()):
            raise ValueError(f"SampledDataError needs qdot = v and finite control bounds; the "
                             f"model {model.name!r} has bounds {model.u_min.tolist()} .. "
                             f"{model.u_max.tolist()}")
        if (isinstance(error, SampledDataError) and error.velocity_slopes == "state"
                and model._state_type._solve_dynamics is not PlantState._solve_dynamics):
            raise ValueError(f"SampledDataError velocity_slopes='state' sweeps the plant's own "
                             f"forces in v; the model {model.name!r} adds its own "
                             f"({model._state_type.__name__}): use 'lipschitz'")
        if isinstance(error, PayloadError):
            frame = payload_frame(model, error)
        elif isinstance(error, EstimatedTorqueError) and error.jumps is not None:
            frame = payload_frame(model, error.jumps)
        out.append((error, frame))
    return out


def payload_frame(model, error):
    """The plant's Frame of a PayloadError (its frame, or the frame of that name)."""
    frame = error.frame
    if isinstance(frame, str):
        if not model.plant.HasFrameNamed(frame):
            raise ValueError(f"PayloadError frame={frame!r}: the plant "
                             f"{model.plant.get_name()!r} has no frame of that name")
        frame = model.plant.GetFrameByName(frame)
    return frame
