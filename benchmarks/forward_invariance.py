"""Forward invariance at scale: random initial states in C_1 ∩ C_2, runs, a dense check.

For the ACC and for the robot (random obstacle placements and sizes), draws
random initial states inside C_1 ∩ ... ∩ C_m, runs each closed loop with
Drake's Simulator and counts

* runs with b < 0 at a sample time (what the controller saw),
* runs with b < 0 between sample times: every period re-integrated from
  x(t_k) with u_k held (scipy DOP853, rtol = atol = 1e-10, dense output), b
  on 21 points per period and a bounded minimisation around the least one
  (periods an interval enclosure proves safe are skipped),
* runs with an infeasible QP (apart: infeasible is not unsafe; the run
  stops with a message naming the time, state and rows),

and prints the worst violation. Cases (see hocbf_drake.campaign):

* ACC: v ~ U[10, 30], z ~ U[10, 120], alpha_1 = alpha_2 linear with
  p ~ U[0.05, 0.24] (the QP is then provably feasible) or quadratic with
  p ~ U[0.002, 0.01]; plus a separate set with the square-root family
  (p ~ U[0.5, 3]), whose alpha is not Lipschitz at 0;
* robot: obstacle of barrier radius U[2, 8] in the way of the route, the
  paper's (p1, p2, q1, q2), squared barrier, u in the paper's box.

    python benchmarks/forward_invariance.py [--acc 1000] [--robot 1000] [--sqrt 300]
        [--dt 0.1] [--intersample] [--workers 2]
"""

import argparse
import os
import platform
import time

from hocbf_drake.campaign import (
    ACC_SQRT,
    draw_acc_cases,
    draw_robot_cases,
    run_cases,
    summarize,
)


def report(label, cases, workers):
    start = time.perf_counter()
    outcomes = run_cases(cases, max_workers=workers)
    wall = time.perf_counter() - start
    summary = summarize(outcomes)
    for line in summary.lines(label):
        print(line)
    print(f"  ({wall:.0f} s wall, {len(cases) / wall:.1f} runs/s)", flush=True)
    return summary


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--acc", type=int, default=1000)
    parser.add_argument("--robot", type=int, default=1000)
    parser.add_argument("--sqrt", type=int, default=300)
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--intersample", action="store_true",
                        help="also run every set with intersample='interval'")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    args = parser.parse_args(argv)
    print(f"forward invariance campaign: python {platform.python_version()}, "
          f"{args.workers} workers, dt = {args.dt} s, 30 s runs, seed {args.seed}")
    options = [None, "interval"] if args.intersample else [None]
    for option in options:
        tag = "" if option is None else ", intersample='interval'"
        if args.acc:
            report(f"ACC, linear/quadratic class-K{tag}",
                   draw_acc_cases(args.acc, seed=args.seed, dt=args.dt, intersample=option),
                   args.workers)
        if args.sqrt:
            report(f"ACC, square-root class-K (not Lipschitz at 0){tag}",
                   draw_acc_cases(args.sqrt, seed=args.seed + 1, dt=args.dt,
                                  intersample=option, families=ACC_SQRT), args.workers)
        if args.robot:
            report(f"robot, random obstacles, paper's (p1, p2, q1, q2){tag}",
                   draw_robot_cases(args.robot, seed=args.seed, dt=args.dt,
                                    intersample=option), args.workers)


if __name__ == "__main__":
    main()
