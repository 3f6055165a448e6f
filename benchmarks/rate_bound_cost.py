"""What the estimator's bound costs on payload-free runs (issue 19's 20 % goal), before and now.

Before 2026-12-21 the estimator filter's bound E was mostly its rate term,
about `rho (1 / K_O + Delta + H)`, at a rate bound rho (3 E_0/s with the
momentum from the velocity, 6 E_0/s from the positions under velocity
noise) that had to cover the payload's torque error's jumps at the
control's steps in every period, and the filter read the estimate a period
after it was made (docs/robust.md). The campaign's observer now bounds the
jumps apart (`ArmConfig.observer_jumps`: the observer's recursion and the
rows' cones), states the rate between them (0.3 E_0/s), and is read at its
own sample (`observer_current`), and since 2026-12-22 bounds the payload's
mass online (`observer_mass_bound`: the jumps' bounds then take the set up
to what the estimate allows). On payload-free runs the true torque error
is nearly zero, so E and the jumps' bounds are what the filter pays there.

This study runs the campaign's payload-free draws (`draw_cases(...,
payload_scale=0)`, the statements as in the campaign), one case per
setting, with the nominal filter, the former estimator ("former": the rates
above, no jumps, read a period late), the campaign's without the mass bound
("fixed": the jumps' bounds for the whole set) and the campaign's estimator
at its rate bound times each `--scales` factor, and prints each estimator's
tracking over the nominal filter's, its least barrier and the plant steps
where its stated bound failed (`scenarios.arm.estimate_check`). With
`--payload-scale 1` the same on the campaign's payload runs, where a rate
below what the torque error needs lets the bound fail (the steps are
counted).

    python benchmarks/rate_bound_cost.py [--scales 1] [--workers 2] [--duration 6]
        [--payload-scale 0]
"""

import argparse
import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor

from hocbf_drake.scenarios.arm import SWEEP, outcome, run
from hocbf_drake.scenarios.robust_campaign import SETTINGS, draw_cases, label

#: The former campaign observer's rate bound over E_0 (1/s), by velocity noise.
FORMER_RATES = {False: 3.0, True: 6.0}


def estimator_config(case, variant, duration):
    """The ArmConfig of a case's estimator filter: variant "former", "fixed" (no mass bound),
    or a factor on the campaign's rate bound."""
    config = case.config("estimator", duration)
    if variant == "former":
        return dataclasses.replace(config, observer_rate=FORMER_RATES[case.velocity_noise > 0],
                                   observer_jumps=False, observer_current=False,
                                   observer_mass_bound=False)
    if variant == "fixed":
        return dataclasses.replace(config, observer_mass_bound=False)
    return dataclasses.replace(config, observer_rate=config.observer_rate * variant)


def tracking(case, variant, duration):
    """(setting, variant, estimator tracking / nominal's, its least barrier, bound failures)."""
    nominal = outcome(*run(case.config("nominal", duration), nominal_margins=False))
    estimator = outcome(*run(estimator_config(case, variant, duration), nominal_margins=False))
    return (case.setting, variant, estimator["tracking_rms"] / nominal["tracking_rms"],
            estimator["min_barrier"], estimator["estimate_bound_failures"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--duration", type=float, default=SWEEP["duration"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--payload-scale", type=float, default=0.0,
                        help="the unknown payload's fraction of its draw (1: the campaign's "
                             "payload runs)")
    args = parser.parse_args(argv)
    cases = draw_cases(len(SETTINGS), seed=args.seed, payload_scale=args.payload_scale)
    variants = ["former", "fixed", *args.scales]
    jobs = [(case, variant, args.duration) for variant in variants for case in cases]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(tracking, *zip(*jobs, strict=True)))
    print(f"load average {os.getloadavg()[0]:.2f}; the campaign's draws (seed {args.seed}), "
          f"the unknown payload x{args.payload_scale:g}, {args.duration:g} s each")
    print("estimator tracking / nominal's (least barrier, plant steps where its bound "
          "failed): the former estimator, the campaign's without its mass bound, the "
          "campaign's at its rate bound times "
          + ", ".join(f"{s:g}" for s in args.scales))
    table = {}
    for setting, variant, ratio, least, failed in rows:
        table.setdefault(setting, {})[variant] = (ratio, least, failed)
    for setting, row in table.items():
        print(f"  {label(setting):32s}" + "  ".join(
            f"{row[v][0]:5.2f} ({row[v][1]:+.4f}, {row[v][2]})" for v in variants))
    for variant in variants:
        within = sum(row[variant][0] <= 1.2 for row in table.values())
        name = variant if isinstance(variant, str) else f"x{variant:g}"
        print(f"  {name}: within 20 % of the nominal filter in {within} of {len(table)} "
              "settings")
    return table


if __name__ == "__main__":
    main()
