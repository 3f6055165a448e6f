"""Control-affine models from Drake systems: MultibodyPlant and any symbolic LeafSystem.

A `MultibodyPlant` (loaded from URDF/SDF) has the dynamics

    qdot = N(q) v,    M(q) vdot + C(q, v) v = tau_g(q) + tau_other(q, v) + B u,

affine in the actuation u. `MultibodyModel` derives f and g exactly from the
plant's own symbolic scalar conversion (`plant.ToSymbolic()`), by this route:

1. The plant's implicit dynamics residual (`CalcImplicitTimeDerivativesResidual`,
   recursive Newton-Euler inverse dynamics plus every force the plant applies:
   gravity, joint damping, force elements, reflected rotor inertia) is
   evaluated on symbolic q, v, proposed derivatives xdot and u. It is affine in
   (xdot, u): `r = A(q) xdot + K(q) u + r0(q, v)` with `A = blockdiag(I, M(q))`
   (checked, see `hocbf_drake.model.split_affine`).
2. `f = -A^-1 r0` and `g = -A^-1 K` are written out by Gaussian elimination on
   A (no pivoting: M is symmetric positive definite), exactly, with no
   numeric step. For 2 degrees of freedom this is the 2 x 2 inverse.

`EvalTimeDerivatives` on `MultibodyPlant_[Expression]` itself does not work:
the articulated-body algorithm factorises each hinge inertia with an LDLT
whose pivoting compares symbolic values, and Drake raises "The following
environment does not have an entry for the variable ...". The actuation
reaches the residual through the `applied_generalized_force` input as `B u`
rather than through the `actuation` input, because the plant clamps the
latter to the actuators' effort limits (`max(-e, min(e, u))`, which is not
affine); the model's control bound is then kept within those limits, where
the clamp does nothing.

`model_from_system` does the same for any LeafSystem (or Diagram) with
continuous state that converts to symbolic (`ToSymbolic`, e.g. Drake's
`SymbolicVectorSystem` or a `TemplateSystem`): it evaluates
`EvalTimeDerivatives` on symbolic x and u and splits the result into f and
g, rejecting dynamics not affine in u. (The split is done here rather than
by `ControlAffineModel.from_dynamics`: Drake's derivative of a nested
quotient keeps terms like `u * (0 / pow(d, 2))`, which a purely structural
check takes for a dependence on u.)
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Joint, JointActuatorIndex
from pydrake.symbolic import Expression, ExpressionKind, Variable
from pydrake.systems.framework import InputPort

from hocbf_drake.barrier import HOCBF
from hocbf_drake.compile import as_expression, is_structurally_zero
from hocbf_drake.model import ControlAffineModel, split_affine, uses_any

__all__ = ["MultibodyModel", "model_from_system"]


def _variable_name(text):
    """A readable variable name: letters, digits and underscores only."""
    return "".join(c if c.isalnum() or c == "_" else "_" for c in text)


def _solve(A, B):
    """X with A X = B (A n x n, B n x k), by Gaussian elimination without pivoting.

    Symbolic and exact for the `blockdiag(I, M)` of a multibody residual (M is
    symmetric positive definite, so no pivot vanishes); structurally zero
    entries are skipped, so the identity block costs nothing.
    """
    n, k = B.shape
    A = [[as_expression(A[i, j]) for j in range(n)] for i in range(n)]
    B = [[as_expression(B[i, j]) for j in range(k)] for i in range(n)]
    for p in range(n):
        if is_structurally_zero(A[p][p]):
            raise ValueError(f"the implicit dynamics have a structurally zero pivot at row {p}")
        for i in range(p + 1, n):
            if is_structurally_zero(A[i][p]):
                continue
            factor = A[i][p] / A[p][p]
            for j in range(p + 1, n):
                if not is_structurally_zero(A[p][j]):
                    A[i][j] = A[i][j] - factor * A[p][j]
            for j in range(k):
                if not is_structurally_zero(B[p][j]):
                    B[i][j] = B[i][j] - factor * B[p][j]
    X = [[None] * k for _ in range(n)]
    for i in reversed(range(n)):
        for j in range(k):
            total = B[i][j]
            for m in range(i + 1, n):
                if not is_structurally_zero(A[i][m]):
                    total = total - A[i][m] * X[m][j]
            if is_structurally_zero(total) or _is_one(A[i][i]):
                X[i][j] = total
            else:
                X[i][j] = total / A[i][i]
    return np.array(X, dtype=object).reshape(n, k)


def _is_one(e):
    return e.get_kind() == ExpressionKind.Constant and float(e.Evaluate()) == 1.0


class MultibodyModel:
    """The ControlAffineModel of a continuous MultibodyPlant, and its kinematics.

    The model's state is the plant's state `x = (q, v)` in the order of
    `plant.get_state_output_port()`; its control is the plant's actuation
    vector `u` in the order of `plant.get_actuation_input_port()`. f and g
    are exact symbolic expressions (see the module docstring for the route).
    Position barriers `h(q) >= 0` built from `position`, `frame_position` or
    `joint_limit_hocbfs` then have relative degree 2, found by the HOCBF.

    Args:
        plant: a finalized MultibodyPlant with `time_step == 0` (continuous),
            with at least one actuator, and not registered with a SceneGraph
            (contact has no symbolic form: parse the same model files into a
            plain `MultibodyPlant(0.0)` to build the model).
        plant_context: a context of `plant` whose parameters (masses,
            inertias, ...) the model takes; default the plant's defaults.
        u_min: the lower actuation bounds (default `-effort_limit` of each
            actuator, -inf where unlimited); a scalar applies to every actuator.
        u_max: the upper actuation bounds (default `+effort_limit`).
        name: the model's name (default the plant's system name).

    Attributes:
        model: the ControlAffineModel.
        plant: the plant given.
        positions: the nq Variables of q (the first nq entries of model.state).
        velocities: the nv Variables of v.
        control: the nu Variables of u.

    Raises:
        ValueError: the plant is not finalized, is discrete, has no actuator or
            uses a SceneGraph; a bound is outside the effort limits; or the
            dynamics are not affine in u.
    """

    def __init__(self, *, plant, plant_context=None, u_min=None, u_max=None, name=None):
        if not isinstance(plant, MultibodyPlant):
            raise ValueError(  # noqa: TRY004 (bad input is a ValueError here)
                f"plant must be a MultibodyPlant (double), got {plant!r}")
        label = plant.get_name() or "<unnamed>"
        if not plant.is_finalized():
            raise ValueError(f"the MultibodyPlant {label!r} is not finalized; call Finalize()")
        if plant.time_step() > 0.0:
            raise ValueError(
                f"the MultibodyPlant {label!r} is discrete (time_step="
                f"{plant.time_step()!r}); HOCBF models need continuous dynamics: "
                "build it with time_step=0")
        nq, nv, nu = plant.num_positions(), plant.num_velocities(), plant.num_actuators()
        if nu == 0:
            raise ValueError(f"the MultibodyPlant {label!r} has no actuators (no control)")
        self.plant = plant
        names = plant.GetStateNames(add_model_instance_prefix=False)
        if len(set(names)) != len(names):
            names = plant.GetStateNames(add_model_instance_prefix=True)
        actuator_names = plant.GetActuatorNames(add_model_instance_prefix=False)
        if len(set(actuator_names)) != len(actuator_names):
            actuator_names = plant.GetActuatorNames(add_model_instance_prefix=True)
        state = np.array([Variable(_variable_name(s)) for s in names], dtype=object)
        self.positions, self.velocities = state[:nq], state[nq:]
        self.control = np.array([Variable(_variable_name(f"u_{s}")) for s in actuator_names],
                                dtype=object)
        limits = np.array([plant.get_joint_actuator(JointActuatorIndex(i)).effort_limit()
                           for i in range(nu)])
        u_min = -limits if u_min is None else np.broadcast_to(
            np.asarray(u_min, dtype=float), (nu,)).copy()
        u_max = limits if u_max is None else np.broadcast_to(
            np.asarray(u_max, dtype=float), (nu,)).copy()
        for i in range(nu):  # beyond an effort limit the plant clamps u: not affine
            if u_max[i] > limits[i] or u_min[i] < -limits[i]:
                raise ValueError(
                    f"the bound [{float(u_min[i])!r}, {float(u_max[i])!r}] of the actuator "
                    f"{actuator_names[i]!r} exceeds its effort limit {float(limits[i])!r}, "
                    "beyond which the plant clamps u")

        self._symbolic = plant.ToSymbolic()
        self._context = self._symbolic.CreateDefaultContext()
        if plant_context is not None:
            plant.ValidateContext(plant_context)
            self._context.get_mutable_parameters().SetFrom(plant_context.get_parameters())
        time = Variable("t")
        self._context.SetTime(Expression(time))
        self._context.SetContinuousState(state)
        self._symbolic.get_actuation_input_port().FixValue(
            self._context, np.array([Expression(0.0)] * nu, dtype=object))
        B = plant.MakeActuationMatrix()
        tau = [sum((float(B[i, j]) * self.control[j] for j in range(nu) if B[i, j] != 0.0),
                   Expression(0.0)) for i in range(nv)]
        self._symbolic.get_applied_generalized_force_input_port().FixValue(
            self._context, np.array(tau, dtype=object))
        derivative_vars = np.array([Variable(f"d_{s.get_name()}") for s in state], dtype=object)
        proposed = self._symbolic.AllocateTimeDerivatives()
        proposed.SetFromVector(derivative_vars)
        try:
            residual = self._symbolic.CalcImplicitTimeDerivativesResidual(self._context,
                                                                         proposed)
        except RuntimeError as e:
            if "query input port" in str(e):
                raise ValueError(
                    f"the MultibodyPlant {label!r} is registered with a SceneGraph; its "
                    "dynamics then evaluate contact through the geometry_query port, which "
                    "has no symbolic form. Build the model from a plant without SceneGraph "
                    "(the same model files parsed into MultibodyPlant(time_step=0))") from None
            raise ValueError(f"the dynamics of the MultibodyPlant {label!r} cannot be "
                             f"evaluated symbolically: {e}") from None
        # r = A xdot + K u + r0, affine in (xdot, u) with coefficients in (q, v, t)
        coefficients, r0 = split_affine(
            residual, [*derivative_vars, *self.control], [*state, time],
            f"the implicit dynamics of the MultibodyPlant {label!r}", "(xdot, u)")
        n = state.size
        A, K = coefficients[:, :n], coefficients[:, n:]
        rhs = np.array([[-e for e in row] for row in np.column_stack([r0, K])], dtype=object)
        solution = _solve(A, rhs)  # xdot = -A^-1 r0 - A^-1 K u
        f, g = solution[:, 0], solution[:, 1:]
        used_time = uses_any([*f, *g.reshape(-1)], [time])
        self.model = ControlAffineModel(state=state, f=f, g=g, u_min=u_min, u_max=u_max,
                                        time=time if used_time else None, name=name or label)

    # Kinematics as symbolic expressions in q.
    def _joint(self, joint):
        if isinstance(joint, str):
            if not self.plant.HasJointNamed(joint):
                raise ValueError(f"the plant {self.plant.get_name()!r} has no joint named "
                                 f"{joint!r}")
            joint = self.plant.GetJointByName(joint)
        if not isinstance(joint, Joint):
            raise ValueError(  # noqa: TRY004 (bad input is a ValueError here)
                f"joint must be a joint name or a Joint, got {joint!r}")
        if joint.num_positions() != 1 or joint.num_velocities() != 1:
            raise ValueError(f"the joint {joint.name()!r} has {joint.num_positions()} positions; "
                             "only single-dof joints have one position variable")
        return joint

    def position(self, joint):
        """The position Variable of a single-dof joint (name or Joint)."""
        return self.positions[self._joint(joint).position_start()]

    def velocity(self, joint):
        """The velocity Variable of a single-dof joint (name or Joint)."""
        return self.velocities[self._joint(joint).velocity_start()]

    def frame_position(self, frame, point=(0.0, 0.0, 0.0)):
        """The world position of a point fixed in a frame, 3 Expressions in q.

        Args:
            frame: a frame name or a Frame of the plant.
            point: the point's coordinates in that frame (p_FQ_F).
        """
        if isinstance(frame, str):
            if not self.plant.HasFrameNamed(frame):
                raise ValueError(f"the plant {self.plant.get_name()!r} has no frame named "
                                 f"{frame!r}")
            frame = self.plant.GetFrameByName(frame)
        symbolic_frame = self._symbolic.get_frame(frame.index())
        p = self._symbolic.CalcPointsPositions(
            self._context, symbolic_frame,
            np.asarray(point, dtype=float).reshape(3, 1).astype(object),
            self._symbolic.world_frame())
        return np.array([as_expression(e) for e in p.reshape(-1)], dtype=object)

    def joint_limit_hocbfs(self, joint, *, class_k, lower=None, upper=None, margin=0.0,
                           **kwargs):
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
            **kwargs: further HOCBF arguments (state_samples, seed).

        Returns:
            A list of HOCBF objects named "<joint>_lower" and "<joint>_upper".
        """
        joint = self._joint(joint)
        lower = float(joint.position_lower_limits()[0] if lower is None else lower)
        upper = float(joint.position_upper_limits()[0] if upper is None else upper)
        if lower > upper:
            raise ValueError(f"the joint {joint.name()!r} limits lower={lower!r} > upper={upper!r}")
        margin = float(margin)
        if not (np.isfinite(margin) and margin >= 0.0):
            raise ValueError(f"margin={margin!r} must be finite and >= 0")
        if np.isfinite(lower) and np.isfinite(upper) and upper - lower <= 2.0 * margin:
            raise ValueError(f"the joint {joint.name()!r} range [{lower!r}, {upper!r}] leaves "
                             f"no room inside margin={margin!r}")
        q = self.position(joint)
        out = []
        if np.isfinite(lower):
            out.append(HOCBF(self.model, q - (lower + margin), class_k=class_k,
                             name=f"{joint.name()}_lower", **kwargs))
        if np.isfinite(upper):
            out.append(HOCBF(self.model, (upper - margin) - q, class_k=class_k,
                             name=f"{joint.name()}_upper", **kwargs))
        if not out:
            raise ValueError(f"the joint {joint.name()!r} has no finite limit; pass lower "
                             "or upper")
        return out


def model_from_system(system, *, context=None, input_port=None, u_min=None, u_max=None,
                      name=None):
    """A ControlAffineModel of any control-affine continuous Drake system.

    The system (a LeafSystem or Diagram) is converted with `ToSymbolic`; its
    time derivatives on symbolic state x and input u are split into f and g.
    A MultibodyPlant goes through MultibodyModel (its symbolic time
    derivatives are not available directly).

    Args:
        system: the System (double).
        context: a context of `system` whose parameters the model takes
            (default the system's defaults).
        input_port: the control input (an InputPort, a name or an index);
            default the system's only input port.
        u_min, u_max: the control bounds (default unbounded).
        name: the model's name (default the system's name).

    Returns:
        A ControlAffineModel whose state is the system's continuous state
        vector, in its order, and whose control is the chosen input.

    Raises:
        ValueError: the system cannot be converted to symbolic, has discrete
            or abstract state or no continuous state, the input port is
            ambiguous or not a vector, its derivatives cannot be evaluated
            symbolically, or they are not affine in u.
    """
    if isinstance(system, MultibodyPlant):
        return MultibodyModel(plant=system, plant_context=context, u_min=u_min, u_max=u_max,
                              name=name).model
    label = f"{system.get_name() or '<unnamed>'!r} ({type(system).__name__})"
    try:
        symbolic = system.ToSymbolic()
    except (RuntimeError, TypeError) as e:
        raise ValueError(
            f"the system {label} cannot be converted to symbolic: {str(e).splitlines()[0]}. "
            "Write it as a TemplateSystem (pydrake.systems.scalar_conversion) or a "
            "SymbolicVectorSystem to build an HOCBF model from it") from None
    sym_context = symbolic.CreateDefaultContext()
    if context is not None:
        system.ValidateContext(context)
        sym_context.SetTimeStateAndParametersFrom(context)
    if sym_context.num_discrete_state_groups() or sym_context.num_abstract_states():
        raise ValueError(f"the system {label} has discrete or abstract state; an HOCBF model "
                         "needs purely continuous dynamics")
    n = sym_context.num_continuous_states()
    if n == 0:
        raise ValueError(f"the system {label} has no continuous state")
    if input_port is None:
        if system.num_input_ports() != 1:
            raise ValueError(f"the system {label} has {system.num_input_ports()} input ports; "
                             "say which is the control with input_port=")
        index = 0
    elif isinstance(input_port, InputPort):
        if input_port.get_system() is not system:
            raise ValueError(f"the input port {input_port.get_name()!r} does not belong to "
                             f"the system {label}")
        index = int(input_port.get_index())
    elif isinstance(input_port, str):
        if not system.HasInputPort(input_port):
            raise ValueError(f"the system {label} has no input port named {input_port!r}")
        index = int(system.GetInputPort(input_port).get_index())
    else:
        index = int(input_port)
        if not 0 <= index < system.num_input_ports():
            raise ValueError(f"input_port={input_port!r} is not an input port index of {label}")
    port = symbolic.get_input_port(index)
    q = port.size()
    if q == 0:
        raise ValueError(f"the input port {port.get_name()!r} of {label} is not a vector port")
    state = np.array([Variable(f"x{i}") for i in range(n)], dtype=object)
    control = np.array([Variable(f"u{j}") for j in range(q)], dtype=object)
    time = Variable("t")
    sym_context.SetTime(Expression(time))
    sym_context.SetContinuousState(state)
    port.FixValue(sym_context, control)
    try:
        dynamics = symbolic.EvalTimeDerivatives(sym_context).CopyToVector()
    except (RuntimeError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"the time derivatives of the system {label} cannot be evaluated "
                         f"symbolically: {str(e).splitlines()[0]}") from None
    dynamics = np.array([as_expression(e) for e in dynamics], dtype=object)
    g, f = split_affine(dynamics, control, [*state, time], f"the system {label}",
                         f"its input {port.get_name()!r} (the model is not control affine)")
    used_time = uses_any([*f, *g.reshape(-1)], [time])
    return ControlAffineModel(state=state, f=f, g=g, u_min=u_min, u_max=u_max,
                              time=time if used_time else None,
                              name=name or system.get_name() or "model")
