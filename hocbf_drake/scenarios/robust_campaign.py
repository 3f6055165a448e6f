"""The robustness campaign (issue 19): the arm sweeping over the table with what its model lacks.

Each case is one draw, from its own seed (seed, index), of the simulated arm
of hocbf_drake.scenarios.arm (the `SWEEP` reference) in one setting:

- the payload: a known part in every model (0, 4, 8 or 11 kg at (0, 0, 0.15)
  in iiwa_link_7) and an unknown part no model has, uniform in [0, width]
  (4, 4, 3, 3 kg: 0 to 14 kg in all) with its centre of mass uniform in the
  ball of radius 0.1 m about (0, 0, 0.15);
- the joint damping, scaled by a factor uniform in [0.5, 2];
- no delay or a one-sample actuation delay;
- no noise, or measured velocities with uniform noise in +-0.01 rad/s.

The case runs three times, one per filter of `scenarios.arm.FILTERS`: the
nominal rows (the model with the known payload and the nominal damping),
robust rows stating the setting's bounds (the unknown payload up to its
width in that ball, damping off by up to 100 %, the delay by prediction,
the noise's margin), and the MomentumObserver's estimate instead of the
payload and damping bounds, its momentum from the better measured of v and
q: from v (K_O at most 50 1/s) where v is exact, from q (exact here; no
velocity noise enters; K_O at most 200 1/s) where v is noisy. The
observer and the rows bound the payload's torque jumps at the control's
steps apart (`ArmConfig.observer_jumps`, the rows' payload set), and its
rate bound covers the torque error's motion between them: 0.3 E_0 per
second, about twice the largest measured between the steps on the first
payload draw of each setting (0.16 E_0/s; before 2026-12-21 the rates had
to cover the jumps too: 3 E_0/s from v and 6 from q). The filter reads the
estimate of its own sample (`ArmConfig.observer_current`).
With no noise in its momentum the bound-optimal gain is infinite (the
one-period estimate); the cap carries E_0 over the first periods: uncapped
(both observers, at the former rates), the bound failed in 108 of the 176
seed-0 runs, by up to 21 N m. The observer's horizon
is what add_safety_filter requires (scenarios.arm).
Every number of a record is computed from the run; `summarize` groups them
by setting and filter. The parameter `payload_scale` (1) scales the
simulated arm's unknown payload, the rest of each draw kept: 0 gives the
payload-free runs (the statements as drawn, the arm carrying none of it).

The plant steps `TIME_STEP` = 2^-10 s and the filter samples every `DT` = 5
TIME_STEP (binary fractions): with 1 ms and 5 ms the two event clocks drift
apart by an ulp, and a sample sees the state after the plant's step at that
instant at some periods and before it at others. The momentum from the
velocity barely notices (p moves by pdot h); the momentum from the
positions does (q by v h, divided by Delta twice: tens of N m), so the
campaign's clocks agree exactly, as a robot's timestamped samples would.
"""

import itertools
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hocbf_drake.campaign import Campaign
from hocbf_drake.scenarios.arm import FILTERS, SWEEP, ArmConfig, outcome, run

__all__ = ["CAMPAIGN", "SETTINGS", "RobustCase", "draw_cases", "figure", "label", "report",
           "run_case", "summarize"]

PAYLOADS = ((0.0, 4.0), (4.0, 4.0), (8.0, 3.0), (11.0, 3.0))  # (known, unknown width) in kg
#: The 16 settings, (known payload, unknown part) in kg (PAYLOADS), a delay of 0 or 1
#: sample, velocity noise 0 or 0.01 rad/s.
#: :meta hide-value:
SETTINGS = tuple(itertools.product(PAYLOADS, (0, 1), (0.0, 0.01)))  # payload, delay, noise
COM_CENTER, COM_RADIUS = (0.0, 0.0, 0.15), 0.1
TIME_STEP, DT = 2.0**-10, 5 * 2.0**-10  # the plant's step, the filter's period (s)
#: The estimator filter's observer by velocity noise: (momentum_from, rate bound over E_0
#: (1/s) between the control's steps, largest K_O (1/s)); its jumps bounded apart.
OBSERVERS = {False: ("velocity", 0.3, 50.0), True: ("positions", 0.3, 200.0)}


@dataclass(frozen=True)
class RobustCase:
    """One draw: the setting and the simulated arm's payload, damping and noise seed."""

    index: int
    known: float
    width: float
    delay_steps: int
    velocity_noise: float
    payload_mass: float
    payload_com: tuple
    damping_scale: float
    noise_seed: int

    @property
    def setting(self):
        """(known kg, width kg, delay steps, noise rad/s)."""
        return (self.known, self.width, self.delay_steps, self.velocity_noise)

    def config(self, filter_, duration=SWEEP["duration"]):
        """The ArmConfig of this case for one filter."""
        momentum, rate, gain = OBSERVERS[self.velocity_noise > 0]
        return ArmConfig(**{**SWEEP, "duration": duration}, filter=filter_,
                         time_step=TIME_STEP, dt=DT, observer_momentum=momentum,
                         observer_rate=rate, observer_gain=gain, observer_jumps=True,
                         observer_current=True, observer_mass_bound=True,
                         payload_known=self.known, payload_mass=self.payload_mass,
                         payload_com=self.payload_com, payload_com_center=COM_CENTER,
                         payload_com_radius=COM_RADIUS, payload_mass_max=self.width,
                         damping_scale=self.damping_scale, delay_steps=self.delay_steps,
                         velocity_noise=self.velocity_noise, noise_seed=self.noise_seed)


def draw_cases(count, *, seed=0, payload_scale=1.0):
    """`count` cases, the settings in turn; case i from the generator seeded (seed, i), its
    unknown payload's mass times payload_scale (in [0, 1]: inside the statement)."""
    if int(count) != count or count < 1:
        raise ValueError(f"count={count!r} must be a whole number >= 1")
    if not 0.0 <= payload_scale <= 1.0:  # NaN too
        raise ValueError(f"payload_scale={payload_scale!r} must be in [0, 1] (the unknown "
                         "payload's fraction of its draw)")
    cases = []
    for i in range(int(count)):
        (known, width), delay, noise = SETTINGS[i % len(SETTINGS)]
        rng = np.random.default_rng([seed, i])
        direction = rng.normal(size=3)
        offset = direction / np.linalg.norm(direction) * COM_RADIUS * rng.uniform() ** (1 / 3)
        cases.append(RobustCase(
            index=i, known=known, width=width, delay_steps=delay, velocity_noise=noise,
            payload_mass=float(payload_scale * rng.uniform(0.0, width)),
            payload_com=tuple((np.asarray(COM_CENTER) + offset).tolist()),
            damping_scale=float(rng.uniform(0.5, 2.0)), noise_seed=int(rng.integers(2**31))))
    return cases


def run_case(case, duration=SWEEP["duration"]):
    """{"case": the case's fields, filter: its outcome} for every filter (see scenarios.arm)."""
    record = {"case": asdict(case)}
    for name in FILTERS:
        try:
            result, parts, wall = run(case.config(name, duration), nominal_margins=False)
        except ValueError as error:  # the bound refused at the initial state
            record[name] = {"refused": str(error)}
            continue
        summary = outcome(result, parts, wall)
        summary.pop("min_barrier_per_hocbf")
        summary["stopped"] = result.message
        record[name] = summary
    return record


def label(setting):
    """A setting (known kg, width kg, delay steps, noise) in words."""
    known, width, delay, noise = setting
    return (f"{known:g}+[0,{width:g}] kg" + (", delay" if delay else "")
            + (f", noise {noise:g}" if noise else ""))


def summarize(records, parameters=None):
    """{setting label: {filter: {runs, violated, worst, refused, infeasible_qps, tracking_rms,
    tracking_ratio}}}, the settings in the order of SETTINGS met.

    violated: runs with a barrier below -1e-3; worst: the least barrier of any run;
    refused: runs whose bound the filter refused at the start; bound_failed: runs where the
    estimator's stated bound failed at some plant step (scenarios.arm.estimate_check; 0 for
    the other filters), bound_slack: its least slack (N m; inf: none); mass_failed: runs
    where the observer's mass bound fell below the payload the arm carried at some sample;
    tracking_rms: the median
    over the setting's runs; tracking_ratio: that median over the nominal filter's.
    """
    out: dict[tuple, dict[str, dict]] = {}
    for record in records:
        c = record["case"]
        setting = label((c["known"], c["width"], c["delay_steps"], c["velocity_noise"]))
        cell = out.setdefault(setting, {name: {"runs": 0, "violated": 0, "worst": np.inf,
                                               "refused": 0, "infeasible_qps": 0,
                                               "bound_failed": 0, "bound_slack": np.inf,
                                               "mass_failed": 0, "tracking": []}
                                        for name in FILTERS})
        for name in FILTERS:
            row, entry = record[name], cell[name]
            entry["runs"] += 1
            if "refused" in row:
                entry["refused"] += 1
                continue
            entry["violated"] += int(row["violations"] > 0)
            entry["worst"] = min(entry["worst"], row["min_barrier"])
            entry["infeasible_qps"] += row["infeasible_qps"]
            entry["bound_failed"] += int(row.get("estimate_bound_failures", 0) > 0)
            entry["mass_failed"] += int(row.get("mass_bound_failures", 0) > 0)
            entry["bound_slack"] = min(entry["bound_slack"],
                                       row.get("estimate_bound_slack", np.inf))
            entry["tracking"].append(row["tracking_rms"])
    for cell in out.values():
        for entry in cell.values():
            entry["tracking_rms"] = float(np.median(entry.pop("tracking") or [np.nan]))
            entry["worst"] = float(entry["worst"])
            entry["bound_slack"] = float(entry["bound_slack"])
        for entry in cell.values():
            entry["tracking_ratio"] = entry["tracking_rms"] / cell["nominal"]["tracking_rms"]
    return out


def report(summary):
    """The table per setting and filter, and the totals, as printed lines."""
    lines = [f"{'setting':34s} {'filter':10s} {'runs':>4s} {'violated':>8s} {'worst':>9s} "
             f"{'refused':>7s} {'infeasible QPs':>14s} {'tracking / nominal':>18s}"]
    for setting, cell in summary.items():
        for name in FILTERS:
            e = cell[name]
            lines.append(f"{setting:34s} {name:10s} {e['runs']:4d} {e['violated']:8d} "
                         f"{e['worst']:+9.4f} {e['refused']:7d} {e['infeasible_qps']:14d} "
                         f"{e['tracking_ratio']:18.3f}")
    totals = {name: {k: sum(cell[name][k] for cell in summary.values())
                     for k in ("runs", "violated", "refused", "infeasible_qps")}
              for name in FILTERS}
    lines.append("totals: " + ", ".join(
        f"{name}: {t['runs']} runs, {t['violated']} violated, {t['refused']} refused, "
        f"{t['infeasible_qps']} infeasible QPs" for name, t in totals.items()))
    estimator = [cell["estimator"] for cell in summary.values()]
    lines.append(f"the estimator's stated bound |tau_ext - r| <= E (+ the jumps' bound since "
                 f"its sample): failed in "
                 f"{sum(e['bound_failed'] for e in estimator)} of "
                 f"{sum(e['runs'] - e['refused'] for e in estimator)} runs; least slack "
                 f"{min(e['bound_slack'] for e in estimator):+.3f} N m")
    lines.append(f"its mass bound below the payload the arm carried: in "
                 f"{sum(e['mass_failed'] for e in estimator)} runs")
    return lines


def figure(summary, path):
    """Per setting: the worst barrier and the tracking cost over the nominal filter's."""
    from hocbf_drake.plotting import new_figure, save_figure

    settings = list(summary)
    x = np.arange(len(settings))
    fig, axes = new_figure(nrows=2, ncols=1, figsize=(12, 8), sharex=True)
    for k, (name, color) in enumerate(zip(FILTERS, ("C3", "C0", "C2"), strict=True)):
        worst = [summary[s][name]["worst"] for s in settings]
        ratio = [summary[s][name]["tracking_ratio"] for s in settings]
        axes[0].bar(x + (k - 1) * 0.27, worst, 0.27, color=color, label=name)
        axes[1].bar(x + (k - 1) * 0.27, ratio, 0.27, color=color, label=name)
    axes[0].axhline(-1e-3, color="r", ls=":", lw=0.8, label="violation (-1e-3)")
    axes[0].set_ylabel("worst barrier over the runs")
    axes[1].set_ylabel("tracking cost / nominal filter's\n(median)")
    axes[1].set_xticks(x, settings, rotation=60, ha="right", fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    fig.suptitle("The iiwa with an unknown payload, damping, delay and noise: per setting")
    save_figure(fig, path)
    return path


def _cases(runs, parameters):
    return draw_cases(runs, seed=parameters["seed"], payload_scale=parameters["payload_scale"])


def _run(case, parameters):
    return run_case(case, parameters["duration"])


def _figures(records, summary, out):
    return [figure(summary, Path(out) / "robust_campaign.png")]


#: The campaign `robust` (`hocbf-drake campaign robust`).
#: :meta hide-value:
CAMPAIGN = Campaign(
    name="robust",
    description="the iiwa sweeping over the table with an unknown payload, damping, delay "
                "and noise: nominal, robust and estimator rows",
    cases=_cases, run=_run, summarize=summarize, report=report,
    figures=_figures,
    parameters={"seed": 0, "duration": SWEEP["duration"], "payload_scale": 1.0})
