"""What velocity noise costs the estimator filter, and what part of it is the noise margin.

Issue 19's goals for the estimator are a tracking cost at least halfway
between the worst-case rows and the nominal filter's on payload runs, and
within 20 % of the nominal filter's on payload-free ones. This study
separates the two margins an estimator filter keeps under +-0.01 rad/s of
velocity noise, on the first noisy, undelayed case of each payload setting
(the campaign's own draws, hocbf_drake.scenarios.robust_campaign, with its
estimator):

- "noise only": the whole payload known to every model (at the centre of
  the set), the damping as modelled, so that the rows keep only the
  sampled-data and measurement-noise margin (SampledDataError) the estimator
  filter keeps too: a filter that knew tau_ext exactly would pay this, so
  where it is above the halfway mark no estimate of tau_ext meets the goal;
  as a ratio to the case's nominal filter and to the nominal filter of the
  arm with its payload known (that arm has no model error but the noise:
  the second ratio is what rows covering the noise with SampledDataError
  pay there, the floor of the payload-free goal), with the margin's v part
  from the rows' own slopes (the scenario's default) and from L_v;
- the estimator filter (MomentumObserver, bound-optimal gains; its bound E
  carries `alpha 2 |M| dv / dt` of worst-case noise with the momentum from
  the velocity, none from exact positions): per joint, its median
  over the run against the torque error it must cover (`estimate_steps`: the
  true |tau_ext - r| at every plant step, median and largest).

    python benchmarks/noise_cost.py [--duration 10]
"""

import argparse
import dataclasses
import os
import time

import numpy as np

from hocbf_drake.scenarios.arm import estimate_steps, run, tracking_rms
from hocbf_drake.scenarios.robust_campaign import COM_CENTER, PAYLOADS, SETTINGS, draw_cases


def tracking(config):
    """(tracking RMS, parts, result) of one run."""
    result, parts, _ = run(config, nominal_margins=False)
    return tracking_rms(result.t_fine, result.x_fine, parts["reference"]), parts, result


def noise_only(config, case):
    """The case's arm with its whole payload known at the set's centre and its damping as
    modelled: the rows' only model error is the sampled-data and noise margin."""
    return dataclasses.replace(config, payload_known=case.known + case.payload_mass,
                               payload_mass=0.0, payload_com=COM_CENTER, payload_mass_max=0.0,
                               damping_scale=1.0, damping_bound=0.0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores, shared)")
    indices = [SETTINGS.index((payload, 0, 0.01)) for payload in PAYLOADS]
    cases = draw_cases(max(indices) + 1)
    start = time.perf_counter()
    for i in indices:
        case = cases[i]
        print(f"\ncase {i}: {case.known:g}+[0,{case.width:g}] kg (drawn {case.payload_mass:.2f} "
              f"kg), damping x{case.damping_scale:.2f}, noise {case.velocity_noise} rad/s")
        rms = {}
        for name in ("nominal", "robust", "estimator"):
            rms[name], parts, result = tracking(case.config(name, args.duration))
            if name == "estimator":
                estimator = parts, result
        halfway = 0.5 * (1.0 + rms["robust"] / rms["nominal"])
        for name in ("nominal", "robust"):
            rms["known " + name], _, _ = tracking(
                noise_only(case.config(name, args.duration), case))
        rms["known robust, L_v"], _, _ = tracking(dataclasses.replace(
            noise_only(case.config("robust", args.duration), case), velocity_slopes="lipschitz"))
        print(f"   tracking / nominal's: robust rows {rms['robust'] / rms['nominal']:.2f}, "
              f"estimator {rms['estimator'] / rms['nominal']:.2f} (halfway {halfway:.2f})")
        for label, key in (("the rows' own slopes in v", "known robust"),
                           ("L_v . dv", "known robust, L_v")):
            print(f"   payload known, noise margin only ({label}): "
                  f"{rms[key] / rms['nominal']:.2f} x the case's nominal filter, "
                  f"{rms[key] / rms['known nominal']:.2f} x that of the arm with its payload "
                  f"known ({rms[key]:.4f}, {rms['nominal']:.4f}, {rms['known nominal']:.4f} rad)")
        parts, result = estimator
        _, tau, r, bound = estimate_steps(result, parts)
        error = np.abs(tau - r)
        bound = np.median(bound, axis=0)
        print("   joint:                    " + " ".join(f"{k + 1:>6d}" for k in range(7)))
        print("   E median (N m)            " + " ".join(f"{v:6.2f}" for v in bound))
        print("   |tau_ext - r| median      " + " ".join(
            f"{v:6.2f}" for v in np.median(error, axis=0)))
        print("   |tau_ext - r| largest     " + " ".join(f"{v:6.2f}" for v in error.max(axis=0)))
        print("   |tau_ext| largest         " + " ".join(
            f"{v:6.2f}" for v in np.abs(tau).max(axis=0)))
    print(f"\n{time.perf_counter() - start:.0f} s; load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
