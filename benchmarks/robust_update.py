"""What robust rows cost: one filter update of the arm (16 rows) with each model-error form.

The iiwa of hocbf_drake.scenarios.arm (14 joint limits, the hand above the
table and off the wall), numeric route, at the same seeded states (inside
every barrier's safe set), under two nominal controls: "holds", the torque
that holds the arm still plus noise (N(0, 5) N m), and "pushes", that torque
plus a uniform +-60 N m within 0.95 of the effort limits (most rows then
bind for some payload). The median update time (µs) with no model error, an additive
torque box, the same with a viscous part, an estimate's port, a sampled-data
margin (stated Lipschitz constants, as the scenario caches them; its v part
from L_v, and from each row's own slopes in v at the state), the two the
campaign's estimator filter keeps (the estimate's port and that margin; and
with the payload's jumps bounded apart, as the campaign's since 2026-12-21:
a cone program; and with the payload's mass bounded online, the port's mass
bound at 0.5 kg of the set's 4, as the campaign's since 2026-12-22), a
payload (the cone program: Clarabel), and a point mass of unknown mass at a
known point (the exact rows: two rotated cones per row, Clarabel), each as
a ratio to the nominal update in the same run. The forms are interleaved in
blocks of `--block` states (the order rotated from block to block), each
block timing every form on the same states a few milliseconds apart; the
ratio printed is the median over the blocks of each block's ratio to the
nominal's (the machine's speed swings within a second here, so a ratio of
two timings taken apart moves by a third), beside the median time of each
form over the blocks. Goals (issue 19): robust rows <= 2x a nominal update,
a cone program <= 4x.

    python benchmarks/robust_update.py [--states 200] [--repeats 5] [--block 10]
"""

import argparse
import os
import statistics
import time

import numpy as np

from hocbf_drake.multibody import MultibodyModel
from hocbf_drake.robust import AdditiveError, EstimatedTorqueError, PayloadError
from hocbf_drake.scenarios import arm as scenario
from hocbf_drake.systems.controller import HocbfClfController

FORMS = {
    "nominal": [],
    "torque box": [AdditiveError(5.0, on="torque")],
    "torque box + viscous": [AdditiveError(5.0, on="torque", velocity_gain=0.5)],
    "estimate port": [EstimatedTorqueError()],
    "sampled data": "lipschitz",
    "sampled data, state slopes": "state",
    "estimator filter": "estimator",
    "estimator, jumps (cone program)": "jumps",
    "estimator, mass bound (cones)": "mass bound",
    "payload (cone program)": [PayloadError(scenario.PAYLOAD_FRAME, mass_max=5.0,
                                            com_lower=[-0.1, -0.1, 0.05],
                                            com_upper=[0.1, 0.1, 0.25], com_radius=0.1)],
    "point mass (exact, cones)": [PayloadError(scenario.PAYLOAD_FRAME, mass_max=5.0,
                                               com_lower=[0.0, 0.0, 0.15],
                                               com_upper=[0.0, 0.0, 0.15])],
}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--block", type=int, default=10, help="states per interleaved block")
    args = parser.parse_args(argv)
    config = scenario.ArmConfig(filter="robust")
    plant = scenario.control_plant(config)
    mb = MultibodyModel(plant=plant)
    hocbfs = scenario.arm_hocbfs(mb, config)
    rng = np.random.default_rng(0)
    low, high = plant.GetPositionLowerLimits() + 0.3, plant.GetPositionUpperLimits() - 0.3
    states = []
    while len(states) < args.states:
        x = np.concatenate([rng.uniform(low, high), rng.uniform(-0.5, 0.5, 7)])
        if all(np.all(h.evaluate(x).psi >= 0.0) for h in hocbfs):
            states.append(x)
    context = plant.CreateDefaultContext()
    limit = 0.95 * plant.GetEffortUpperLimits()
    nominals = {"holds": [], "pushes": []}
    for x in states:
        plant.SetPositionsAndVelocities(context, x)
        held = -plant.CalcGravityGeneralizedForces(context)
        nominals["holds"].append(held + rng.normal(0, 5, 7))
        nominals["pushes"].append(np.clip(held + rng.uniform(-60, 60, 7), -limit, limit))
    # the control of the period before (what the jumps' cones are centred on): the nominal
    # less a step of N(0, 1) N m per joint, as the campaign's noisy control steps
    before = {kind: [u - rng.normal(0, 1, 7) for u in us] for kind, us in nominals.items()}
    timers = {}
    for name, errors in FORMS.items():
        if errors in ("estimator", "jumps", "mass bound"):  # the campaign's: an estimate,
            # the state's slopes
            estimator = scenario.ArmConfig(filter="estimator", velocity_noise=0.01,
                                           velocity_slopes="state", payload_mass_max=4.0)
            jumps = scenario.payload_set(estimator) if errors != "estimator" else None
            errors = [EstimatedTorqueError(jumps=jumps, mass_bound=errors == "mass bound"),
                      *scenario.model_errors(estimator, plant)]
        elif isinstance(errors, str):  # the sampled-data margin, its v part as named
            errors = scenario.model_errors(scenario.ArmConfig(
                filter="estimator", velocity_noise=0.01, velocity_slopes=errors), plant)
        controller = HocbfClfController(model=mb.model, hocbfs=hocbfs, dt=config.dt,
                                        use_nominal_control=True, check_initial_state=False,
                                        model_error=errors)
        ctx = controller.CreateDefaultContext()
        for port_name, size in controller._rows.vector_inputs.items():  # (r, E[, mbar])
            controller.GetInputPort(port_name).FixValue(
                ctx, np.concatenate([np.zeros(7), np.full(7, 1.0), np.full(size - 14, 0.5)]))
        timers[name] = (controller, ctx)
    blocks = [slice(i, i + args.block) for i in range(0, len(states), args.block)]
    times = {(name, kind): [] for name in FORMS for kind in nominals}  # µs per update, per block
    names = list(FORMS)
    turn = 0
    for _ in range(args.repeats):
        for kind, nominal in nominals.items():
            for block in blocks:
                turn += 1
                for name in names[turn % len(names):] + names[:turn % len(names)]:
                    controller, ctx = timers[name]
                    state, nominal_port = controller.get_state_input_port(), \
                        controller.get_nominal_control_input_port()
                    last = ctx.get_mutable_discrete_state(0)  # the control held
                    start = time.perf_counter()
                    for x, u, u_before in zip(states[block], nominal[block],
                                              before[kind][block], strict=True):
                        state.FixValue(ctx, x)
                        nominal_port.FixValue(ctx, u)
                        last.SetFromVector(u_before)
                        controller.EvalUniquePeriodicDiscreteUpdate(ctx)
                    times[name, kind].append(
                        (time.perf_counter() - start) / len(states[block]) * 1e6)
    print(f"load average {os.getloadavg()[0]:.2f}; {len(states)} states x {args.repeats} "
          f"passes, blocks of {args.block} interleaved")
    print(f"{'form':26s}" + "".join(f" {kind + ' (µs)':>13s} {'/ nominal':>10s}"
                                    for kind in nominals))
    for name in FORMS:
        cells = ""
        for kind in nominals:
            ratios = np.array(times[name, kind]) / np.array(times["nominal", kind])
            cells += (f" {statistics.median(times[name, kind]):13.0f}"
                      f" {statistics.median(ratios):10.2f}")
        goal = "goal <= 4x" if "cone" in name else ("" if name == "nominal" else "goal <= 2x")
        print(f"{name:26s}{cells}   {goal}")
    return times


if __name__ == "__main__":
    main()
