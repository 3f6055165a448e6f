"""What the estimator's rate bound costs on payload-free runs (issue 19's 20 % goal).

The estimator filter's bound E is mostly its rate term, about `rho (1 / K_O
+ Delta + H)`, with the campaign's rate bound rho = 3 E_0/s (momentum from
the velocity) or 6 E_0/s (from the positions, under velocity noise): a rate
that must cover the payload's torque error's jumps at the control's steps
in every period (docs/robust.md). On payload-free runs the true torque
error is nearly zero, so E is what the filter pays there. This study runs
the campaign's payload-free draws (`draw_cases(..., payload_scale=0)`, the
statements as in the campaign), one case per setting, with the nominal
filter and with the estimator filter at the campaign's rate bound times
each `--scales` factor, and prints the estimator's tracking over the
nominal filter's, its least barrier and the plant steps where its stated
bound failed (`scenarios.arm.estimate_check`).

A factor below 1 is not a safe statement of a payload's rate (the
campaign's payload runs need the full rate: at 3 E_0/s from the positions
its bound failed by 0.8 N m in a case); payload-free, the bound holds until
the factor is small enough that the noise and quadrature terms alone are
short. It measures what a bound that covered the jumps some other way (a
bound on the jump per control step, `|Delta tau_ext| <= K |u_k - u_k-1|`)
could gain, if it left the smooth part of the rate at that factor.

With `--payload-scale 1` the same on the campaign's payload runs: there a
factor below 1 lets the stated bound fail (the steps are counted).

    python benchmarks/rate_bound_cost.py [--scales 1 0.25] [--workers 2] [--duration 6]
        [--payload-scale 0]
"""

import argparse
import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor

from hocbf_drake.scenarios.arm import SWEEP, outcome, run
from hocbf_drake.scenarios.robust_campaign import SETTINGS, draw_cases, label


def tracking(case, scale, duration):
    """(setting, scale, estimator tracking / nominal's, its least barrier, bound failures)."""
    nominal = outcome(*run(case.config("nominal", duration), nominal_margins=False))
    config = case.config("estimator", duration)
    estimator = outcome(*run(dataclasses.replace(
        config, observer_rate=config.observer_rate * scale), nominal_margins=False))
    return (case.setting, scale, estimator["tracking_rms"] / nominal["tracking_rms"],
            estimator["min_barrier"], estimator["estimate_bound_failures"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.25])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--duration", type=float, default=SWEEP["duration"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--payload-scale", type=float, default=0.0,
                        help="the unknown payload's fraction of its draw (1: the campaign's "
                             "payload runs, where a factor below 1 lets the bound fail)")
    args = parser.parse_args(argv)
    cases = draw_cases(len(SETTINGS), seed=args.seed, payload_scale=args.payload_scale)
    jobs = [(case, scale, args.duration) for scale in args.scales for case in cases]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(tracking, *zip(*jobs, strict=True)))
    print(f"load average {os.getloadavg()[0]:.2f}; the campaign's draws (seed {args.seed}), "
          f"the unknown payload x{args.payload_scale:g}, {args.duration:g} s each")
    print("estimator tracking / nominal's (least barrier, plant steps where its bound "
          "failed), the campaign's rate bound times " + ", ".join(f"{s:g}" for s in args.scales))
    table = {}
    for setting, scale, ratio, least, failed in rows:
        table.setdefault(setting, {})[scale] = (ratio, least, failed)
    for setting, row in table.items():
        print(f"  {label(setting):32s}" + "  ".join(
            f"{row[s][0]:5.2f} ({row[s][1]:+.4f}, {row[s][2]})" for s in args.scales))
    for scale in args.scales:
        within = sum(row[scale][0] <= 1.2 for row in table.values())
        print(f"  x{scale:g}: within 20 % of the nominal filter in {within} of {len(table)} "
              "settings")
    return table


if __name__ == "__main__":
    main()
