"""A plant's own motion under a constant actuation, for checking rows against it."""

from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput


def constant_input_motion(plant, x0, u, duration, *, period, step, accuracy=None):
    """A finalized continuous MultibodyPlant under the constant actuation u from x0.

    Drake's RK5 from `step`: fixed steps, or error-controlled to `accuracy`.
    Returns (t, x) logged every `period`.
    """
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    logger = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=period)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), x0)
    simulator = Simulator(diagram, context)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", step)
    if accuracy is None:
        simulator.get_mutable_integrator().set_fixed_step_mode(True)
    else:
        simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(context)
    return log.sample_times(), log.data().T
