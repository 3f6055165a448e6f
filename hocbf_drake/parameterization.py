"""The parameterization method (Remark 6, Algorithm 1), parallel over an Executor.

Random samples of the class-K penalties and powers theta = (p_1..p_m,
q_1..q_m) are drawn in boxes (default p in (0, 3], q in [1, 3]); the
worst-case scenario is simulated for each; from every feasible sample,
gradient descent on J = b(x(t_a)) (b when the HOCBF row first becomes
active) runs with a learning rate, each iterate kept feasible: a step that
loses feasibility is halved until it keeps it, never taken as it is. The best
iterate of all is returned with the full history.

Gradients are forward finite differences. J is a closed-loop quantity (a
Drake simulation with a QP at every step), so no analytic derivative is at
hand, and the samples are cheap enough that 2m extra short runs per
iteration (each stops shortly after t_a) cost less than the full run that
checks the new iterate's feasibility.

A scenario may also offer `objective(theta, until)`, the J of
`evaluate(theta, until)` found another way (the robot's reads it off one
recorded run, hocbf_drake.replay); the short runs then use it.

One sample (its first run and its descent) is one task. Tasks go to any
`concurrent.futures.Executor`: by default a process pool over this
machine's cores; a Dask cluster's `distributed.Client(...).get_executor()`
works unchanged. Each worker process builds the scenario's Diagram and
Simulator once (cached per process and thread) and resets the context
between runs. The result depends only on the seed and the settings, not on
the executor or the order in which tasks finish.
"""

import concurrent.futures
import json
import os
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hocbf_drake.workers import as_finished, pool_unless_given

__all__ = [
    "Evaluation",
    "ParameterizationError",
    "ParameterizationResult",
    "SampleRecord",
    "SerialExecutor",
    "activation_objective",
    "parameterization_method",
]

_CHECKPOINT_VERSION = 1


class ParameterizationError(RuntimeError):
    """A task of the search failed on its executor."""


@dataclass(frozen=True)
class Evaluation:
    """One closed-loop run at theta.

    Attributes:
        theta: (p_1..p_m, q_1..q_m).
        feasible: every QP on [t0, tf] was solved (False also for an
            initial state outside C_1 ∩ ... ∩ C_m).
        J: the descent objective, b at the first activation interpolated
            between samples (see the scenario), or None if never active.
        b_at_t_a: b(x(t_a)) at the first sample where the row is active.
        t_a: that sample's time, or None.
        infeasible_time: the time of the first failed QP, or None.
    """

    theta: tuple
    feasible: bool
    J: float | None
    b_at_t_a: float | None
    t_a: float | None
    infeasible_time: float | None


@dataclass
class SampleRecord:
    """One sample and its descent.

    Attributes:
        index: the sample's index (its order in the seeded draw).
        iterates: the accepted iterates, the sample itself first.
        rejected: runs that were tried and not taken (infeasible steps).
        gradient_runs: how many short runs the finite differences used.
    """

    index: int
    iterates: list
    rejected: list = field(default_factory=list)
    gradient_runs: int = 0

    @property
    def start(self):
        return self.iterates[0]

    @property
    def best(self):
        """The feasible iterate of least J, or None."""
        good = [e for e in self.iterates if e.feasible and e.J is not None]
        return min(good, key=lambda e: e.J) if good else None


@dataclass
class ParameterizationResult:
    """The search's answer and its history.

    Attributes:
        best: the feasible Evaluation of least J over all samples and
            iterates, or None if no sample was feasible.
        samples: one SampleRecord per sample, by index.
        settings: the settings the search ran with (seed, boxes, ...).
        wall_time: seconds spent in this call (not counting a resumed part).
    """

    best: Evaluation | None
    samples: list
    settings: dict
    wall_time: float

    @property
    def num_feasible(self):
        return sum(1 for s in self.samples if s.start.feasible)

    @property
    def best_initial(self):
        """The feasible sample of least J before any descent, or None."""
        good = [s.start for s in self.samples if s.start.feasible and s.start.J is not None]
        return min(good, key=lambda e: e.J) if good else None

    @property
    def num_runs(self):
        """Closed-loop runs made, full and short."""
        return sum(len(s.iterates) + len(s.rejected) + s.gradient_runs for s in self.samples)


def activation_objective(result, hocbf, parameters, class_k_parameters):
    """(J, t_a, b(x(t_a))) of a run: b when the HOCBF row first becomes active.

    `b(x(t_a))` at the first active sample is piecewise constant in theta:
    before the row activates it does not shape u, so x(t_k) does not depend on
    theta, and theta only moves t_a by whole steps. J interpolates instead the
    instant between t_{k-1} and t_k at which the row's margin `(a . u + c)/|a|`
    crosses zero, evaluated with the control held from t_{k-1}, and takes b
    there (linear in time between the two samples). J is continuous in theta,
    so finite differences see its slope; it lies between b(x(t_{k-1})) and
    b(x(t_a)).

    Returns:
        (J, t_a, b_at_t_a), or (None, None, None) if the row never activates.
    """
    hits = np.flatnonzero(result.active_all[hocbf.name])
    if hits.size == 0:
        return None, None, None
    k = hits[0]
    b = result.psi_all[hocbf.name][0]
    t_a, b_a = float(result.t[k]), float(b[k])
    if k == 0 or not np.isfinite(b[k - 1]):  # active as soon as the row exists
        return b_a, t_a, b_a
    before = result.margin_all[hocbf.name][k - 1]
    row = hocbf.evaluate(result.x[k], result.t[k], parameters, class_k_parameters)
    norm = np.linalg.norm(row.a)
    held = (row.a @ result.u[k - 1] + row.c) / norm if norm > 0 else row.c
    fraction = before / (before - held) if before > 0.0 > held else 1.0
    return float(b[k - 1] + fraction * (b[k] - b[k - 1])), t_a, b_a


class SerialExecutor(concurrent.futures.Executor):
    """Runs each task at submit time in this process (a baseline, and for tests)."""

    def submit(self, fn, /, *args, **kwargs):
        future: concurrent.futures.Future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as e:  # handed to the caller through the future
            future.set_exception(e)
        return future


# (scenario key, thread id) -> built scenario, one per worker thread
_LIVE: dict[tuple, object] = {}


def _live(scenario):
    key = (scenario.key, threading.get_ident())
    if key not in _LIVE:
        _LIVE[key] = scenario.build()
    return _LIVE[key]


def _clip(theta, low, high):
    return tuple(float(v) for v in np.clip(theta, low, high))


def _objective(live, theta, until):
    """J of the short run to `until`: the scenario's `objective` if it has one."""
    objective = getattr(live, "objective", None)
    return objective(theta, until) if objective is not None else live.evaluate(
        theta, until=until).J


def _descend(scenario, index, theta0, settings):
    """Algorithm 1 for one sample: run it, then descend J while feasible."""
    live = _live(scenario)
    low, high = np.array(settings["low"]), np.array(settings["high"])
    rate, h = settings["learning_rate"], settings["fd_step"]
    current = live.evaluate(tuple(theta0))
    record = SampleRecord(index=index, iterates=[current])
    if not (current.feasible and current.J is not None):
        return record
    for _ in range(settings["iterations"]):
        theta = np.array(current.theta)
        until = current.t_a + settings["gradient_horizon"]
        gradient = np.zeros(theta.size)
        for i in range(theta.size):
            step = h if theta[i] + h <= high[i] else -h  # stay in the box
            probe = theta.copy()
            probe[i] += step
            J = _objective(live, tuple(probe), until)
            record.gradient_runs += 1
            if J is not None:
                gradient[i] = (J - current.J) / step
        move = rate * gradient
        norm = np.linalg.norm(move)
        if norm == 0.0:
            break
        if norm > settings["max_step"]:
            move *= settings["max_step"] / norm
        accepted = None
        for _ in range(settings["halvings"] + 1):
            candidate = live.evaluate(_clip(theta - move, low, high))
            if candidate.feasible and candidate.J is not None:
                accepted = candidate
                break
            record.rejected.append(candidate)
            move /= 2.0
        if accepted is None or accepted.theta == current.theta:
            break
        record.iterates.append(accepted)
        current = accepted
    return record


def _draw(seed, num_samples, low, high):
    rng = np.random.default_rng(seed)
    u = rng.random((num_samples, low.size))
    # p in (low, high]: 1 - u lies in (0, 1], so p never equals the open end
    return low + (1.0 - u) * (high - low)


def _validate_boxes(p_box, q_box, m):
    boxes = []
    for label, box, floor, open_floor in (("p_box", p_box, 0.0, True),
                                          ("q_box", q_box, 1.0, False)):
        low, high = (float(v) for v in box)
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"{label}={tuple(box)!r} must be finite with low < high")
        if low < floor:
            kind = f"(> {floor:g})" if open_floor else f"(>= {floor:g})"
            raise ValueError(f"{label}={tuple(box)!r} must lie in {kind}: "
                             f"{'penalties p > 0' if open_floor else 'powers q >= 1'}")
        boxes.append((low, high))
    (pl, ph), (ql, qh) = boxes
    return np.array([pl] * m + [ql] * m), np.array([ph] * m + [qh] * m)


def _to_json(record):
    return {"index": record.index, "gradient_runs": record.gradient_runs,
            "iterates": [asdict(e) for e in record.iterates],
            "rejected": [asdict(e) for e in record.rejected]}


def _from_json(data):
    def ev(d):
        return Evaluation(**{**d, "theta": tuple(d["theta"])})
    return SampleRecord(index=data["index"], gradient_runs=data["gradient_runs"],
                        iterates=[ev(d) for d in data["iterates"]],
                        rejected=[ev(d) for d in data["rejected"]])


def _write_checkpoint(path, header, records):
    """Writes the whole checkpoint to a temporary file, then renames it over."""
    payload = {**header, "samples": [_to_json(records[i]) for i in sorted(records)]}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read_checkpoint(path, header):
    data = json.loads(path.read_text())
    for key, value in header.items():
        if data.get(key) != value:
            raise ValueError(
                f"the checkpoint {str(path)!r} was written by another search: its {key} is "
                f"{data.get(key)!r}, this search has {value!r}")
    return {d["index"]: _from_json(d) for d in data["samples"]}


def parameterization_method(scenario, *, num_samples=2000, p_box=(0.0, 3.0), q_box=(1.0, 3.0),
                            learning_rate=0.01, iterations=10, fd_step=1e-3, max_step=0.25,
                            halvings=4, gradient_horizon=1.0, seed=0, executor=None,
                            max_workers=None, checkpoint=None, progress=True):
    """Searches class-K penalties and powers (Remark 6, Algorithm 1).

    Args:
        scenario: a picklable object with `key` (a string naming the scenario
            and its settings) and `build()`, returning an object whose
            `evaluate(theta, until=None)` simulates the worst case at
            theta = (p_1..p_m, q_1..q_m) (up to time `until` if given) and
            returns an Evaluation, and optionally `objective(theta, until)`
            returning that Evaluation's J (the short runs read only J);
            `scenario.relative_degree` is m.
        num_samples: how many random samples, >= 1.
        p_box: (low, high) of every p_i: sampled in (low, high], low >= 0.
        q_box: (low, high) of every q_i: sampled in (low, high], low >= 1.
        learning_rate: gamma in theta <- theta - gamma * grad J.
        iterations: descent steps per feasible sample, at most.
        fd_step: the finite-difference step on each coordinate.
        max_step: the longest step in theta (a trust region on gamma * grad J).
        halvings: how often an infeasible step is halved before giving up.
        gradient_horizon: the short runs for the gradient stop this long after t_a (s).
        seed: the seed of the samples; the answer depends only on it and the settings.
        executor: a concurrent.futures.Executor; default a process pool of
            `max_workers` (default: all cores), started with "spawn" (so a
            script calling this needs the `if __name__ == "__main__":` guard).
            Use SerialExecutor() for one process.
        max_workers: the default pool's size.
        checkpoint: a file path; done samples are saved there as they
            finish (atomically), and a rerun with the same settings skips them.
        progress: show a progress bar (samples done, feasible, best J).

    Returns:
        A ParameterizationResult.

    Raises:
        ValueError: bad boxes or counts, or a checkpoint of another search.
        ParameterizationError: a task raised on the executor; samples done
            before it stay in the checkpoint, complete.
    """
    m = int(scenario.relative_degree)
    if int(num_samples) != num_samples or num_samples < 1:
        raise ValueError(f"num_samples={num_samples!r} must be a whole number >= 1")
    for label, value in (("learning_rate", learning_rate), ("fd_step", fd_step),
                         ("max_step", max_step)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{label}={value!r} must be finite and > 0")
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations={iterations!r} must be a whole number >= 0")
    low, high = _validate_boxes(p_box, q_box, m)
    settings = {"low": low.tolist(), "high": high.tolist(), "learning_rate": float(learning_rate),
                "iterations": int(iterations), "fd_step": float(fd_step),
                "max_step": float(max_step), "halvings": int(halvings),
                "gradient_horizon": float(gradient_horizon)}
    header = {"version": _CHECKPOINT_VERSION, "scenario": scenario.key, "seed": int(seed),
              "num_samples": int(num_samples), "settings": settings}
    draws = _draw(seed, int(num_samples), low, high)

    path = Path(checkpoint) if checkpoint is not None else None
    records = _read_checkpoint(path, header) if path is not None and path.exists() else {}
    todo = [i for i in range(int(num_samples)) if i not in records]

    start = time.perf_counter()
    bar = _progress(progress, int(num_samples), len(records))
    last_write = time.monotonic()

    def failed(i, error, finished):
        records.update(finished)  # keep what did finish
        return ParameterizationError(
            f"sample {i} (theta={tuple(round(float(v), 6) for v in draws[i])}) failed on the "
            f"executor: {type(error).__name__}: {error}")

    try:
        with pool_unless_given(executor, max_workers) as pool:
            calls = {i: (_descend, (scenario, i, tuple(draws[i]), settings)) for i in todo}
            for i, record in as_finished(pool, calls, fail=failed):
                records[i] = record
                if bar is not None:
                    _update_bar(bar, records)
                if path is not None and time.monotonic() - last_write > 2.0:
                    _write_checkpoint(path, header, records)
                    last_write = time.monotonic()
    finally:
        if path is not None and records:
            _write_checkpoint(path, header, records)
        if bar is not None:
            bar.close()
    samples = [records[i] for i in range(int(num_samples))]
    bests = [s.best for s in samples if s.best is not None]
    best = min(bests, key=lambda e: (e.J, e.theta)) if bests else None
    return ParameterizationResult(best=best, samples=samples,
                                  settings={**settings, "seed": int(seed),
                                            "num_samples": int(num_samples)},
                                  wall_time=time.perf_counter() - start)


def _progress(enabled, total, done):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, desc="parameterization", unit="sample")


def _update_bar(bar, records):
    feasible = sum(1 for r in records.values() if r.start.feasible)
    bests = [r.best.J for r in records.values() if r.best is not None]
    bar.set_postfix(feasible=feasible, best_J=f"{min(bests):.4g}" if bests else "-",
                    refresh=False)
    bar.update(1)
