"""The exact rows of a mass unknown at a known point against the certified cones, on the arm.

The arm case of hocbf_drake.scenarios.arm (its default waypoints: the hand
through the table, the wall, joints past their limits) with a payload of
`--mass` kg at (0, 0, 0.15) in iiwa_link_7 that no model has, the filter
told "up to `--bound` kg at that point" (and the sampled-data margin, as
the robust filter's): the nominal rows; the certified cones of
`payload_cones` for the point within 1 nm (a box that small: the set as
far as any row can tell, but not one point, so not the exact form); the
exact rows (`payload_mass_terms`, `socp.MassSocp`). Per run: the least
barrier, the samples below -1e-3, infeasible QPs, the tracking RMS to the
reference, the simulation's wall time (10 s simulated, 2000 QPs). Issue 19's
"margin attained" for the payload form, on a whole run.

    python benchmarks/payload_mass.py [--mass 5] [--bound 6]
"""

import argparse
import dataclasses
import os

import numpy as np

from hocbf_drake.robust import PayloadError, SampledDataError
from hocbf_drake.scenarios import arm


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mass", type=float, default=5.0)
    parser.add_argument("--bound", type=float, default=6.0)
    args = parser.parse_args(argv)
    centre = np.array([0.0, 0.0, 0.15])
    config = arm.ArmConfig(payload_mass=args.mass, payload_com=tuple(centre), filter="robust",
                           payload_mass_max=args.bound)
    sampled = [e for e in arm.model_errors(config, arm.control_plant(config))
               if isinstance(e, SampledDataError)]
    filters = {
        "nominal rows": (dataclasses.replace(config, filter="nominal"), None),
        "certified cones (1 nm box)": (config, [PayloadError(
            arm.PAYLOAD_FRAME, mass_max=args.bound, com_lower=centre - 1e-9,
            com_upper=centre + 1e-9), *sampled]),
        "exact rows (the point)": (config, [PayloadError(
            arm.PAYLOAD_FRAME, mass_max=args.bound, com_lower=centre, com_upper=centre),
            *sampled]),
    }
    print(f"load average {os.getloadavg()[0]:.2f}; {args.mass:g} kg unknown at "
          f"{centre.tolist()} in {arm.PAYLOAD_FRAME}, the bound {args.bound:g} kg")
    print(f"{'filter':28s} {'least b':>9s} {'violations':>10s} {'infeasible':>10s} "
          f"{'tracking':>9s} {'wall (s)':>9s}")
    for name, (cfg, errors) in filters.items():
        result, parts, wall = arm.run(cfg, nominal_margins=False, model_error=errors)
        out = arm.outcome(result, parts, wall)
        print(f"{name:28s} {out['min_barrier']:+9.4f} {out['violations']:10d} "
              f"{out['infeasible_qps']:10d} {out['tracking_rms']:9.3f} {wall:9.1f}")


if __name__ == "__main__":
    main()
