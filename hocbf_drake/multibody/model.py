"""MultibodyModel: the HOCBF model of a MultibodyPlant, by either route, and its barriers.

- `route="numeric"` (the default): f, g and every row computed at each QP
  from the plant's own mass matrix, forces and kinematics
  (hocbf_drake.multibody.numeric); built in milliseconds for any plant.
- `route="symbolic"`: exact symbolic f, g (hocbf_drake.multibody.symbolic),
  for small plants and what needs expressions (the interval inter-sample
  option, the Theorem 5 checks).

The barrier methods take the same arguments on both routes: joint position
and velocity limits, a point of a frame in a half-space, in a box or outside
a sphere, and a user's own `h(plant, context)`.
"""

from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
from pydrake.autodiffutils import InitializeAutoDiff
from pydrake.geometry import Shape
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, Joint, ModelInstanceIndex, RigidBody
from pydrake.symbolic import Variable
from pydrake.systems.framework import Context, Diagram
from pydrake.trajectories import Trajectory

from hocbf_drake.aliases import Vector
from hocbf_drake.barrier import HOCBF
from hocbf_drake.class_k import ClassK
from hocbf_drake.compile import as_expression
from hocbf_drake.model import ControlAffineModel
from hocbf_drake.multibody.barriers import PlantHOCBF
from hocbf_drake.multibody.collision import CollisionAvoidance
from hocbf_drake.multibody.numeric import PlantModel
from hocbf_drake.multibody.spheres import SphereCollision
from hocbf_drake.multibody.symbolic import symbolic_model

_T = TypeVar("_T")

__all__ = ["MultibodyModel"]

_ROUTES = ("numeric", "symbolic")


def _variable_name(text):
    """A readable variable name: letters, digits and underscores only."""
    return "".join(c if c.isalnum() or c == "_" else "_" for c in text)


def _unique_names(names_without, names_with):
    return names_without if len(set(names_without)) == len(names_without) else names_with


class MultibodyModel:
    """The model of a MultibodyPlant for HOCBF rows, and barriers on it.

    The model's state is the plant's (or the model instance's) state
    `x = (q, v)` in the order of `plant.get_state_output_port()` (or
    `get_state_output_port(instance)`); its control is the actuation vector
    in the order of `get_actuation_input_port()` (or of the instance).
    Give the filter a separate *control plant* parsed from the same model
    files, as Drake's `InverseDynamicsController` takes one: the simulated
    plant may be discrete, with a SceneGraph and contact.

    Args:
        plant: a finalized MultibodyPlant (double) with actuators. Numeric
            route: continuous or discrete, with or without a SceneGraph (only
            its dynamics and kinematics are queried). Symbolic route:
            continuous and without a SceneGraph.
        route: "numeric" (default) or "symbolic" (see the module docstring).
        plant_context: a context of `plant` whose parameters (masses,
            inertias, ...) the model takes; default the plant's defaults.
        model_instance: numeric route: the model instance (index or name)
            whose state and actuation the model has; the other degrees of
            freedom are held at `plant_context`'s values. Default: the whole plant.
        u_min: the lower actuation bounds (default `-effort_limit` of each
            actuator, -inf where unlimited); a scalar applies to every actuator.
        u_max: the upper actuation bounds (default `+effort_limit`).
        name: the model's name (default the plant's system name).
        diagram: numeric route: a Diagram holding `plant` and its SceneGraph
            (with the obstacles' geometry), for `collision_hocbfs`.
        moving_bodies: numeric route: free bodies (names or bodies) outside
            the model instance whose motion comes from the controller's input
            ports, one parameter group each (see numeric.MOTION_FIELDS).

    Attributes:
        model: the model to give HocbfClfController (a PlantModel on the
            numeric route, a ControlAffineModel on the symbolic one).
        plant: the plant given.
        route: the route.
        positions, velocities: the Variables naming q and v (model.state).
        control: the Variables naming u.

    Raises:
        ValueError: the plant is not a finalized MultibodyPlant, has no
            actuator (in the instance), the instance does not exist, a bound
            is outside the effort limits, or the route cannot take the plant.
    """

    def __init__(self, *, plant: MultibodyPlant, route: str = "numeric",
                 plant_context: Context | None = None,
                 model_instance: ModelInstanceIndex | str | None = None,
                 u_min: Vector | float | None = None, u_max: Vector | float | None = None,
                 name: str | None = None, diagram: Diagram | None = None,
                 moving_bodies: Sequence[str | RigidBody] = ()):
        if not isinstance(plant, MultibodyPlant):
            raise ValueError(
                f"plant must be a MultibodyPlant (double), got {plant!r}")
        if route not in _ROUTES:
            raise ValueError(f"route={route!r} must be one of {_ROUTES}")
        label = plant.get_name() or "<unnamed>"
        if not plant.is_finalized():
            raise ValueError(f"the MultibodyPlant {label!r} is not finalized; call Finalize()")
        self.plant = plant
        self.route = route
        instance = self._instance(model_instance)
        if route == "symbolic" and (instance is not None or diagram is not None
                                    or moving_bodies):
            raise ValueError("route='symbolic' models the whole plant alone; model_instance, "
                             "diagram and moving_bodies need route='numeric'")
        scope = () if instance is None else (instance,)
        actuators = plant.GetJointActuatorIndices(*scope)
        if not actuators:
            where = "" if instance is None else f" in model instance {model_instance!r}"
            raise ValueError(f"the MultibodyPlant {label!r} has no actuators{where} "
                             "(no control)")
        # mypy picks no overload for *scope, () or (model instance,): both are bound
        names = _unique_names(plant.GetStateNames(*scope, False),  # type: ignore[call-overload]
                              plant.GetStateNames(*scope, True))  # type: ignore[call-overload]
        actuator_names = _unique_names(
            plant.GetActuatorNames(*scope, False),  # type: ignore[call-overload]
            plant.GetActuatorNames(*scope, True))  # type: ignore[call-overload]
        state = np.array([Variable(_variable_name(s)) for s in names], dtype=object)
        nq = plant.num_positions(*scope)
        self.positions, self.velocities = state[:nq], state[nq:]
        self.control = np.array([Variable(_variable_name(f"u_{s}")) for s in actuator_names],
                                dtype=object)
        u_min, u_max = _actuation_bounds(plant, actuators, actuator_names, u_min, u_max)
        positions = np.arange(plant.num_positions(), dtype=float)
        velocities = np.arange(plant.num_velocities(), dtype=float)
        self._q_index = (positions if instance is None else plant.GetPositionsFromArray(
            instance, positions)).astype(int)
        self._v_index = (velocities if instance is None else plant.GetVelocitiesFromArray(
            instance, velocities)).astype(int)
        self._instance_index = instance
        name = name or label
        self.model: PlantModel | ControlAffineModel  # as the route
        if route == "numeric":
            self.model = PlantModel(plant=plant, plant_context=plant_context,
                                    model_instance=instance, state=state, u_min=u_min,
                                    u_max=u_max, name=name, diagram=self._diagram(diagram),
                                    moving_bodies=[self._moving_body(b) for b in moving_bodies])
            self._symbolic = self._context = None
        else:
            self.model, self._symbolic, self._context = symbolic_model(
                plant, plant_context=plant_context, state=state, control=self.control,
                u_min=u_min, u_max=u_max, name=name)
        self._autodiff = None

    def _instance(self, model_instance):
        if model_instance is None:
            return None
        plant = self.plant
        if isinstance(model_instance, str):
            if not plant.HasModelInstanceNamed(model_instance):
                raise ValueError(f"the plant {plant.get_name()!r} has no model instance named "
                                 f"{model_instance!r}")
            return plant.GetModelInstanceByName(model_instance)
        if isinstance(model_instance, ModelInstanceIndex) and (
                0 <= int(model_instance) < plant.num_model_instances()):
            return model_instance
        raise ValueError(f"model_instance={model_instance!r} is not a model instance (name or "
                         f"ModelInstanceIndex) of the plant {plant.get_name()!r}")

    def _diagram(self, diagram):
        if diagram is None:
            return None
        try:
            self.plant.GetMyContextFromRoot(diagram.CreateDefaultContext())
        except (RuntimeError, AttributeError, TypeError):
            raise ValueError(f"diagram={diagram!r} does not hold the plant "
                             f"{self.plant.get_name()!r}") from None
        return diagram

    def _moving_body(self, body):
        plant = self.plant
        if isinstance(body, str):
            if not plant.HasBodyNamed(body):
                raise ValueError(f"the plant {plant.get_name()!r} has no body named {body!r}")
            body = plant.GetBodyByName(body)
        if not body.is_floating_base_body():
            raise ValueError(f"the moving body {body.name()!r} is not a free body: its pose "
                             "comes from an input port, so it needs a floating joint")
        if int(body.floating_velocities_start_in_v()) in self._v_index:
            raise ValueError(f"the moving body {body.name()!r} is in the model's own state; "
                             "give the robot's model_instance")
        return body

    # Joints, frames and their variables.
    def _scope(self):
        """The model instance to look names up in: () for the whole plant."""
        return () if self._instance_index is None else (self._instance_index,)

    def _named(self, value: str | _T, kind: str, has: Callable[..., bool],
               get: Callable[..., Any], cls: type[_T]) -> _T:
        """value itself if a `cls`, else the plant's `kind` of that name (in the instance)."""
        if isinstance(value, str):
            if not has(value, *self._scope()):
                raise ValueError(f"the plant {self.plant.get_name()!r} has no {kind} named "
                                 f"{value!r}")
            value = get(value, *self._scope())
        if not isinstance(value, cls):
            raise ValueError(
                f"{kind} must be a {kind} name or a {cls.__name__}, got {value!r}")
        return value

    def _joint(self, joint: str | Joint) -> Joint:
        joint = self._named(joint, "joint", self.plant.HasJointNamed, self.plant.GetJointByName,
                            Joint)
        if joint.num_positions() != 1 or joint.num_velocities() != 1:
            raise ValueError(f"the joint {joint.name()!r} ({joint.type_name()}) has "
                             f"{joint.num_positions()} positions; only single-dof joints "
                             "(revolute, prismatic) have one position variable")
        if joint.position_start() not in self._q_index:
            raise ValueError(f"the joint {joint.name()!r} is not in the model's instance")
        return joint

    def _local(self, joint):
        """(index of the joint's q in the model's q, of its v in the model's v)."""
        return (int(np.flatnonzero(self._q_index == joint.position_start())[0]),
                int(np.flatnonzero(self._v_index == joint.velocity_start())[0]))

    def _frame(self, frame: str | Frame) -> Frame:
        return self._named(frame, "frame", self.plant.HasFrameNamed, self.plant.GetFrameByName,
                           Frame)

    def position(self, joint: str | Joint) -> Variable:
        """The Variable naming the position of a single-dof joint (name or Joint)."""
        return self.positions[self._local(self._joint(joint))[0]]

    def velocity(self, joint: str | Joint) -> Variable:
        """The Variable naming the velocity of a single-dof joint (name or Joint)."""
        return self.velocities[self._local(self._joint(joint))[1]]

    def frame_position(self, frame: str | Frame, point: Vector = (0.0, 0.0, 0.0)) -> np.ndarray:
        """Symbolic route: the world position of a point fixed in a frame, 3 Expressions in q.

        Args:
            frame: a frame name or a Frame of the plant.
            point: the point's coordinates in that frame (p_FQ_F).
        """
        symbolic = self._need_symbolic("frame_position")
        frame = symbolic.get_frame(self._frame(frame).index())
        p = symbolic.CalcPointsPositions(
            self._context, frame, np.asarray(point, dtype=float).reshape(3, 1).astype(object),
            symbolic.world_frame())
        return np.array([as_expression(e) for e in p.reshape(-1)], dtype=object)

    def _need_symbolic(self, what):
        """The symbolic plant, or a ValueError naming `what` on the numeric route."""
        if self.route != "symbolic" or self._symbolic is None:
            raise ValueError(f"{what} gives expressions: it needs route='symbolic' (the numeric "
                             "route builds nothing symbolic)")
        return self._symbolic

    # Barriers.
    def _hocbf(self, name, class_k, *, symbolic, kinematics, relative_degree, kwargs,
               bias_slopes=None):
        """An HOCBF on either route: symbolic b (an Expression), or numeric kinematics (and
        the slopes in v of its Jdot_b v, PlantHOCBF's bias_slopes)."""
        model = self.model
        if isinstance(model, ControlAffineModel):  # the symbolic route
            return HOCBF(model, symbolic(), class_k=class_k, name=name, **kwargs)
        if kwargs:
            raise ValueError(f"{sorted(kwargs)} are HOCBF arguments of route='symbolic'")
        return PlantHOCBF(model, kinematics, relative_degree=relative_degree,
                          class_k=class_k, name=name, bias_slopes=bias_slopes)

    def joint_limit_hocbfs(self, joint: str | Joint, *, class_k: Sequence[ClassK],
                           lower: float | None = None, upper: float | None = None,
                           margin: float = 0.0, **kwargs: Any) -> list[HOCBF | PlantHOCBF]:
        """HOCBFs `q - lower - margin >= 0`, `upper - margin - q >= 0` (relative degree 2).

        Args:
            joint: a single-dof joint (name or Joint).
            class_k: the class-K functions of each barrier (alpha_1, alpha_2).
            lower, upper: the limits (default the joint's own; an infinite one is
                left out).
            margin: how far inside its limits the HOCBFs keep the joint, >= 0.
                The filter's control is held over each sample period, so a
                barrier held at zero can dip below it between samples by an
                amount that shrinks with dt; a margin of that order keeps the
                limits themselves. (With linear class-K functions a margin d
                is the same as asking the HOCBF row for `p1 p2 d` to spare.)
            **kwargs: further HOCBF arguments (state_samples, seed; symbolic route).

        Returns:
            A list of HOCBF objects named "<joint>_lower" and "<joint>_upper".
        """
        joint = self._joint(joint)
        lower, upper, margin = _limits(joint.name(), joint.position_lower_limits()[0],
                                       joint.position_upper_limits()[0], lower, upper, margin)
        iq, iv = self._local(joint)
        nv = self.velocities.size
        q = self.positions[iq]
        out = []
        for side, limit, sign in (("lower", lower, 1.0), ("upper", upper, -1.0)):
            if not np.isfinite(limit):
                continue
            gradient = np.zeros(nv)
            gradient[iv] = sign

            def kinematics(state, sign=sign, edge=limit + sign * margin, gradient=gradient):
                return sign * (state.q[iq] - edge), gradient, 0.0  # b = +-(q - edge)

            out.append(self._hocbf(
                f"{joint.name()}_{side}", class_k, relative_degree=2, kwargs=kwargs,
                symbolic=lambda sign=sign, edge=limit + sign * margin: sign * (q - edge),
                kinematics=kinematics, bias_slopes=0))  # Jdot_b v = 0
            out[-1].joint_limit = (iq, iv, sign, limit + sign * margin)  # rows batched
        if not out:
            raise ValueError(f"the joint {joint.name()!r} has no finite limit; pass lower "
                             "or upper")
        return out

    def joint_velocity_hocbfs(self, joint: str | Joint, *, class_k: Sequence[ClassK],
                              lower: float | None = None, upper: float | None = None,
                              margin: float = 0.0, **kwargs: Any) -> list[HOCBF | PlantHOCBF]:
        """HOCBFs `v - lower - margin >= 0`, `upper - margin - v >= 0` (relative degree 1).

        Args:
            joint: a single-dof joint (name or Joint).
            class_k: [alpha_1].
            lower, upper: the velocity limits (default the joint's own).
            margin: how far inside them, >= 0.
            **kwargs: further HOCBF arguments (symbolic route).

        Returns:
            A list of HOCBFs named "<joint>_velocity_lower" / "_velocity_upper".
        """
        joint = self._joint(joint)
        lower, upper, margin = _limits(joint.name(), joint.velocity_lower_limits()[0],
                                       joint.velocity_upper_limits()[0], lower, upper, margin)
        _, iv = self._local(joint)
        v = self.velocities[iv]
        out = []
        for side, limit, sign in (("lower", lower, 1.0), ("upper", upper, -1.0)):
            if not np.isfinite(limit):
                continue
            gradient = np.zeros(self.velocities.size)
            gradient[iv] = sign

            def kinematics(state, sign=sign, edge=limit + sign * margin, gradient=gradient):
                return sign * (state.v[iv] - edge), 0.0, gradient  # b = +-(v - edge)

            out.append(self._hocbf(
                f"{joint.name()}_velocity_{side}", class_k, relative_degree=1, kwargs=kwargs,
                symbolic=lambda sign=sign, edge=limit + sign * margin: sign * (v - edge),
                kinematics=kinematics))
            out[-1].joint_limit = (None, iv, sign, limit + sign * margin)  # rows batched
        if not out:
            raise ValueError(f"the joint {joint.name()!r} has no finite velocity limit; pass "
                             "lower or upper")
        return out

    def point_half_space_hocbf(self, frame: str | Frame, *, normal: Vector, plane_point: Vector,
                               class_k: Sequence[ClassK], point: Vector = (0, 0, 0),
                               margin: float = 0.0, name: str | None = None,
                               **kwargs: Any) -> HOCBF | PlantHOCBF:
        """HOCBF `n . (p_WQ - plane_point) - margin >= 0`: a point Q of a frame kept on one side.

        `n` is the unit normal (normalised here) pointing to the safe side:
        (0, 0, 1) keeps Q above a table at plane_point's height; rows from
        `CalcPointsPositions`, J_WQ and `Jdot_WQ v` (DESIGN: J_b = n^T J, Jdot_b v = n^T Jdot v).

        Args:
            frame: a frame name or a Frame; point: Q in that frame (p_FQ).
            normal, plane_point: the plane (world coordinates).
            class_k: (alpha_1, alpha_2); margin: >= 0 (m); name: default "<frame>_half_space".
            **kwargs: further HOCBF arguments (symbolic route).
        """
        frame = self._frame(frame)
        point, n, p0 = (_vector3(v, label) for v, label in (
            (point, "point"), (normal, "normal"), (plane_point, "plane_point")))
        size = np.linalg.norm(n)
        if not size > 0.0:
            raise ValueError(f"normal={n.tolist()} must be a non-zero vector")
        n = n / size
        margin = _margin(margin)
        key = tuple(point.tolist())
        offset = float(n @ p0) + margin

        def kinematics(state):
            p, J, Jdot_v = state.point(frame, key)
            return float(n @ p) - offset, n @ J, float(n @ Jdot_v)

        return self._hocbf(
            name or f"{frame.name()}_half_space", class_k, relative_degree=2, kwargs=kwargs,
            symbolic=lambda: sum(n[i] * e for i, e in enumerate(
                self.frame_position(frame, point))) - offset,
            kinematics=kinematics, bias_slopes=lambda state: n @ state.point_slopes(frame, key))

    def point_in_box_hocbfs(self, frame: str | Frame, *, lower: Vector, upper: Vector,
                            class_k: Sequence[ClassK], point: Vector = (0, 0, 0),
                            margin: float = 0.0, name: str | None = None,
                            **kwargs: Any) -> list[HOCBF | PlantHOCBF]:
        """HOCBFs keeping a point Q of a frame inside the box lower <= p_WQ <= upper.

        One half-space HOCBF per finite face ("<name>_x_lower", ... "<name>_z_upper").
        """
        lower, upper = _vector3(lower, "lower", finite=False), _vector3(upper, "upper",
                                                                        finite=False)
        if not np.all(lower < upper):
            raise ValueError(f"the box lower={lower.tolist()} must lie below "
                             f"upper={upper.tolist()} on every axis")
        base = name or f"{self._frame(frame).name()}_box"
        out = []
        for axis, label in enumerate("xyz"):
            for side, bound, sign in (("lower", lower, 1.0), ("upper", upper, -1.0)):
                if np.isfinite(bound[axis]):
                    normal = np.zeros(3)
                    normal[axis] = sign
                    corner = np.zeros(3)
                    corner[axis] = bound[axis]
                    out.append(self.point_half_space_hocbf(
                        frame, normal=normal, plane_point=corner, class_k=class_k, point=point,
                        margin=margin, name=f"{base}_{label}_{side}", **kwargs))
        return out

    def point_outside_sphere_hocbf(self, frame: str | Frame, *, center: Vector | Trajectory,
                                   radius: float, class_k: Sequence[ClassK],
                                   point: Vector = (0, 0, 0), margin: float = 0.0,
                                   name: str | None = None,
                                   **kwargs: Any) -> HOCBF | PlantHOCBF:
        """HOCBF `|p_WQ - c|^2 - (r + margin)^2 >= 0`: a point Q of a frame kept out of a sphere.

        DESIGN: `J_b = 2 (p - c)^T J`, `Jdot_b v = 2 (p - c)^T Jdot v + 2 |J v|^2`.
        The centre may move on a known path: `center` a pydrake Trajectory of
        3 rows (numeric route); then b depends on t (Definition 8):
        `b_t = -2 (p - c) . c'` and the second-order time terms
        `-4 (J v) . c' + 2 |c'|^2 - 2 (p - c) . c''`.
        """
        frame = self._frame(frame)
        point = _vector3(point, "point")
        path = center if isinstance(center, Trajectory) else None
        if path is not None and (path.rows(), path.cols()) != (3, 1):
            raise ValueError(f"the centre trajectory has shape {(path.rows(), path.cols())}, "
                             "not (3, 1)")
        if path is not None and self.route == "symbolic":
            raise ValueError("a moving centre (a Trajectory) needs route='numeric'")
        c = None if isinstance(center, Trajectory) else _vector3(center, "center")
        radius = float(radius)
        if not (np.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"radius={radius!r} must be finite and >= 0")
        r2 = (radius + _margin(margin)) ** 2
        key = tuple(point.tolist())

        def kinematics(state):
            p, J, Jdot_v = state.point(frame, key)
            centre = c if path is None else path.value(state.t).reshape(3)
            d = p - centre
            Jv = J @ state.v
            static = (float(d @ d) - r2, 2.0 * d @ J, float(2.0 * d @ Jdot_v + 2.0 * Jv @ Jv))
            if path is None:
                return static
            c1 = path.EvalDerivative(state.t, 1).reshape(3)
            c2 = path.EvalDerivative(state.t, 2).reshape(3)
            return (*static, float(-2.0 * d @ c1),
                    float(-4.0 * Jv @ c1 + 2.0 * c1 @ c1 - 2.0 * d @ c2))

        def bias_slopes(state):  # one-sided in each v_j: 2 d . Jdot v + 2 |J v|^2 (- 4 J v . c')
            p, J, _ = state.point(frame, key)
            d = p - (c if path is None else path.value(state.t).reshape(3))
            Jv = J @ state.v
            if path is not None:
                Jv = Jv - path.EvalDerivative(state.t, 1).reshape(3)
            h = state.velocity_sweep()[2]
            return (2.0 * d @ state.point_slopes(frame, key) + 4.0 * Jv @ J
                    + 2.0 * h * np.einsum("ij,ij->j", J, J))

        def symbolic():
            assert c is not None  # a fixed centre: a moving one was refused above
            p = self.frame_position(frame, point)
            return sum((p[i] - c[i]) ** 2 for i in range(3)) - r2

        return self._hocbf(name or f"{frame.name()}_sphere", class_k, relative_degree=2,
                           kwargs=kwargs, symbolic=symbolic, kinematics=kinematics,
                           bias_slopes=bias_slopes)

    def collision_hocbfs(self, *, slots: int, max_distance: float, d_safe: float,
                         class_k: Sequence[ClassK], name: str = "collision",
                         pairs: Sequence[tuple[str, str]] | None = None,
                         self_collision: bool = True,
                         scene_plant: MultibodyPlant | None = None) -> CollisionAvoidance:
        """Distance HOCBFs `phi_AB - d_safe >= 0` in `slots` row slots (numeric route).

        At each step the pairs of the model's collision geometry with every
        other geometry of the model's SceneGraph (`diagram=`) closer than
        max_distance are found; the `slots` nearest enter the QP (see
        hocbf_drake.multibody.collision).

        Args:
            slots: the number of row slots (the most pairs in the QP at once).
            max_distance: the activation distance (m), > d_safe.
            d_safe: the distance kept (m).
            class_k: (alpha_1, alpha_2) of every slot.
            name: slot names are "<name>_0", "<name>_1", ...
            pairs: only these (geometry name, geometry name) pairs; default all.
            self_collision: also pairs of two of the robot's geometries (those
                the plant filters, adjacent links, never appear).
            scene_plant: the simulated plant, to read distances from its
                SceneGraph through the filter's `geometry_query` input
                instead of the model's own `diagram`.

        Returns:
            A CollisionAvoidance; its `hocbfs` go to the controller.
        """
        if self.route != "numeric":
            raise ValueError("collision_hocbfs needs route='numeric' and a SceneGraph")
        return CollisionAvoidance(self, slots=slots, max_distance=max_distance, d_safe=d_safe,
                                  class_k=class_k, name=name, pairs=pairs,
                                  self_collision=self_collision, scene_plant=scene_plant)

    def sphere_collision_hocbfs(self, *, spheres: Mapping[str, Sequence[tuple[Vector, float]]],
                                obstacles: Sequence[tuple[str, Shape, Any]] = (),
                                d_safe: float, class_k: Sequence[ClassK],
                                self_collision: bool | Sequence[tuple[str, str]] = False,
                                exclude: Sequence[tuple[str, str]] = (),
                                max_distance: float | None = None,
                                name: str = "spheres") -> SphereCollision:
        """Distance HOCBFs of robot spheres against obstacles and each other, all at once.

        Every pair's row is exact (hocbf_drake.multibody.spheres) and all are
        computed in one batched call per step; no SceneGraph is needed.

        Args:
            spheres: {link name: [(centre in the link frame, radius), ...]}.
            obstacles: [(name, shape, pose)] with Sphere, Box, Capsule or HalfSpace.
            d_safe: the distance kept (m).
            class_k: (alpha_1, alpha_2) of every pair (power family).
            self_collision: False, True (links no joint connects) or [(link, link)].
            exclude: link pairs never paired with self_collision=True.
            max_distance: None (every pair in the QP) or the distance within
                which a pair's row enters it.
            name: the pairs are named "<name>[<sphere>|<other>]".

        Returns:
            A SphereCollision; its `hocbfs` go to the controller.
        """
        if self.route != "numeric":
            raise ValueError("sphere_collision_hocbfs needs route='numeric'")
        return SphereCollision(self, spheres=spheres, obstacles=obstacles, d_safe=d_safe,
                               class_k=class_k, self_collision=self_collision, exclude=exclude,
                               max_distance=max_distance, name=name)

    def plant_hocbf(self, h: Callable[[Any, Any], Any], *, class_k: Sequence[ClassK],
                    name: str = "plant_barrier", **kwargs: Any) -> HOCBF | PlantHOCBF:
        """A user's HOCBF `h(plant, context) >= 0`, of q (relative degree 2) or q and v (1).

        `h` takes a MultibodyPlant_[T] and its context (q and v set) and
        returns a scalar T, for T = AutoDiffXd (numeric route) or Expression
        (symbolic route): e.g. a distance built from `CalcPointsPositions`.

        Numeric route: each step, one `MultibodyPlant_[AutoDiffXd]` pass with q
        and v seeded gives b, db/dq and db/dv exactly (so a, and psi_1 for a
        barrier of q). A barrier that uses v has relative degree 1 and needs
        nothing more. A barrier of q alone also needs `Jdot_b v`, a second
        derivative along the motion, which first-order AutoDiffXd cannot give
        (pydrake has no nested AutoDiff): it is the central difference of the
        exact `bdot = (db/dq) N v` of two more passes at `q +- e N v`,
        `e |N v| = 1e-5`, whose error is O(1e-10) (measured against the
        symbolic route in the tests). Which case applies is found at
        construction from db/dv at random states.

        Args:
            h: the barrier function.
            class_k: the class-K functions (2 for a barrier of q, 1 with v).
            name: the barrier's name.
            **kwargs: further HOCBF arguments (symbolic route).
        """
        if not callable(h):
            raise ValueError(f"h={h!r} must be a function h(plant, context) -> scalar")
        model = self.model
        if isinstance(model, ControlAffineModel):  # the symbolic route
            b = h(self._symbolic, self._context)
            return HOCBF(model, as_expression(b), class_k=class_k, name=name, **kwargs)
        if kwargs:
            raise ValueError(f"{sorted(kwargs)} are HOCBF arguments of route='symbolic'")
        barrier = _AutoDiffBarrier(self, h, name)
        return PlantHOCBF(model, barrier, relative_degree=barrier.relative_degree,
                          class_k=class_k, name=name)


class _AutoDiffBarrier:
    """The kinematics of a user's h(plant, context) through MultibodyPlant_[AutoDiffXd]."""

    _STEP = 1e-5  # |q+ - q| of the central difference (see MultibodyModel.plant_hocbf)

    def __init__(self, mb, h, name):
        model = mb.model
        self._h, self._name = h, name
        self._plant = mb.plant.ToAutoDiffXd()
        self._context = self._plant.CreateDefaultContext()
        self._context.SetTimeStateAndParametersFrom(model._context)
        self._full = mb.plant.GetPositionsAndVelocities(model._context)
        self._rows = np.concatenate([mb._q_index, mb.plant.num_positions() + mb._v_index])
        self._nq = mb._q_index.size
        self._N = None  # N(q) at a given q, where qdot != v (a quaternion, say)
        if not mb.plant.IsVelocityEqualToQDot():
            plant, context = mb.plant, mb.plant.CreateDefaultContext()
            context.SetTimeStateAndParametersFrom(model._context)

            def N(q):
                full = self._full.copy()
                full[self._rows[:self._nq]] = q
                plant.SetPositionsAndVelocities(context, full)
                return plant.MakeVelocityToQDotMap(context).toarray()[
                    np.ix_(mb._q_index, mb._v_index)]

            self._N = N
        rng = np.random.default_rng(0)
        uses_v = False
        for _ in range(8):
            x = self._full[self._rows] + rng.uniform(-1.0, 1.0, self._rows.size)
            _, _, dv = self._gradients(x)
            uses_v |= bool(np.any(dv != 0.0))
        self.relative_degree = 1 if uses_v else 2

    def _gradients(self, x):
        """(b, db/dq, db/dv) at x, exact: one AutoDiffXd pass."""
        full = self._full.copy()
        full[self._rows] = x
        seeds = np.zeros((full.size, x.size))
        seeds[self._rows, np.arange(x.size)] = 1.0
        self._plant.SetPositionsAndVelocities(self._context, InitializeAutoDiff(full, seeds))
        b = self._h(self._plant, self._context)
        value = float(b.value()) if hasattr(b, "derivatives") else float(b)
        if not np.isfinite(value):
            raise ValueError(f"the barrier {self._name!r} h(plant, context) returned "
                             f"{value!r} at x={np.asarray(x).tolist()}")
        gradient = b.derivatives() if hasattr(b, "derivatives") else np.zeros(0)
        if gradient.size == 0:  # h did not depend on its context
            gradient = np.zeros(x.size)
        return value, gradient[:self._nq], gradient[self._nq:]

    def __call__(self, state):
        b, dq, dv = self._gradients(state.x)
        if self.relative_degree == 1:
            return b, float(dq @ state.qdot), dv
        J = dq if self._N is None else dq @ self._N(state.q)  # J_b = (db/dq) N(q)
        w = state.qdot
        size = np.linalg.norm(w)
        if size == 0.0:
            return b, J, 0.0
        e = self._STEP / size
        bdot = []
        for sign in (1.0, -1.0):  # bdot = (db/dq) N v at q +- e N v, the same v
            x = state.x.copy()
            x[:self._nq] += sign * e * w
            _, dq_s, _ = self._gradients(x)
            N = None if self._N is None else self._N(x[:self._nq])
            bdot.append(dq_s @ (state.v if N is None else N @ state.v))
        return b, J, float((bdot[0] - bdot[1]) / (2.0 * e))


def _vector3(value: Vector, label: str, *, finite: bool = True) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != 3 or np.isnan(v).any() or (finite and not np.isfinite(v).all()):
        raise ValueError(f"{label}={np.asarray(value).tolist()} must be 3 finite numbers")
    return v


def _margin(margin):
    margin = float(margin)
    if not (np.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"margin={margin!r} must be finite and >= 0")
    return margin


def _limits(joint, default_lower, default_upper, lower, upper, margin):
    lower = float(default_lower if lower is None else lower)
    upper = float(default_upper if upper is None else upper)
    if lower > upper:
        raise ValueError(f"the joint {joint!r} limits lower={lower!r} > upper={upper!r}")
    margin = _margin(margin)
    if np.isfinite(lower) and np.isfinite(upper) and upper - lower <= 2.0 * margin:
        raise ValueError(f"the joint {joint!r} range [{lower!r}, {upper!r}] leaves "
                         f"no room inside margin={margin!r}")
    return lower, upper, margin


def _actuation_bounds(plant: MultibodyPlant, actuators: Sequence[Any], names: Sequence[str],
                      u_min: Vector | float | None,
                      u_max: Vector | float | None) -> tuple[np.ndarray, np.ndarray]:
    """The control bounds, default ± the effort limits, never beyond them."""
    nu = len(actuators)
    limits = np.array([plant.get_joint_actuator(i).effort_limit() for i in actuators])
    u_min = -limits if u_min is None else np.broadcast_to(
        np.asarray(u_min, dtype=float), (nu,)).copy()
    u_max = limits if u_max is None else np.broadcast_to(
        np.asarray(u_max, dtype=float), (nu,)).copy()
    for i in range(nu):  # beyond an effort limit the plant clamps u: not affine
        if u_max[i] > limits[i] or u_min[i] < -limits[i]:
            raise ValueError(
                f"the bound [{float(u_min[i])!r}, {float(u_max[i])!r}] of the actuator "
                f"{names[i]!r} exceeds its effort limit {float(limits[i])!r}, "
                "beyond which the plant clamps u")
    return u_min, u_max
