"""Throughput of the parameterization search (Algorithm 1) on 1 and 2 workers.

Prints closed-loop simulations per second of `parameterization_method` on
a process pool of 1 and of 2 workers (`hocbf_drake.workers.process_pool`,
the pool the search starts itself; same seed, same samples, so the same
runs), the speed-up and the scaling efficiency, against a serial run in
this process as the baseline. The pools are started and warmed first (each
worker builds its Diagram once), so the figures are the search itself.

    python benchmarks/search.py [--samples 120] [--iterations 3] [--form squared]
"""

import argparse
import importlib.metadata
import os
import platform
import sys
import time

from hocbf_drake.parameterization import SerialExecutor, parameterization_method
from hocbf_drake.scenarios.robot import RobotConfig, RobotScenario
from hocbf_drake.workers import process_pool


def _warm(scenario):
    from hocbf_drake.parameterization import _live

    _live(scenario)
    return os.getpid()


def timed_search(scenario, executor, args):
    start = time.perf_counter()
    result = parameterization_method(scenario, num_samples=args.samples,
                                     iterations=args.iterations, seed=args.seed,
                                     executor=executor, progress=False)
    return time.perf_counter() - start, result


def throughput(scenario, args, *, workers=(1, 2)):
    """The same search serially and on process pools of `workers` (started and warmed first).

    Args:
        scenario: a parameterization scenario (RobotScenario).
        args: an object with samples, iterations, seed.
        workers: the pool sizes.

    Returns:
        [(label, worker processes used, wall s, ParameterizationResult)], the
        serial run first; every pool's samples equal the serial run's.
    """
    rows = []
    _warm(scenario)
    wall, serial = timed_search(scenario, SerialExecutor(), args)
    rows.append(("serial, this process", 1, wall, serial))
    for n in workers:
        with process_pool(n) as pool:  # the pool the search starts itself
            pids = set(pool.map(_warm, [scenario] * (4 * n)))
            wall, result = timed_search(scenario, pool, args)
        if result.samples != serial.samples:
            raise RuntimeError("a process pool changed the answer")
        rows.append((f"process pool, {n} worker{'s' * (n > 1)}", len(pids), wall, result))
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=120)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--form", default="distance", choices=("squared", "distance"))
    parser.add_argument("--lower-bound", action="store_true",
                        help="impose u2 >= -0.5 (default off: more samples are feasible, "
                             "so the descent, the costly part, is exercised)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scenario = RobotScenario(RobotConfig(barrier_form=args.form,
                                         u2_lower_bound=args.lower_bound))
    print("parameterization search throughput")
    print(f"  python {platform.python_version()}, drake {importlib.metadata.version('drake')}, "
          f"os.cpu_count() = {os.cpu_count()}, {platform.machine()}, load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"  scenario: robot, {args.form} barrier, u2 >= -0.5 "
          f"{'on' if args.lower_bound else 'off'}; {args.samples} samples, "
          f"{args.iterations} descent steps each, seed {args.seed}")
    rows = throughput(scenario, args)
    serial = rows[0][3]
    runs = serial.num_runs
    print(f"  {serial.num_feasible} of {args.samples} samples feasible; {runs} closed-loop "
          f"runs per search (30 s horizon, full or stopped after t_a)")
    print(f"  {'executor':<26} {'workers':>7} {'wall s':>8} {'runs/s':>8} {'speed-up':>9}")
    base = rows[1][2]
    for label, workers, wall, _ in rows:
        print(f"  {label:<26} {workers:>7} {wall:>8.2f} {runs / wall:>8.1f} {base / wall:>9.2f}")
    speedup = rows[1][2] / rows[2][2]
    print(f"  1 -> 2 workers: {speedup:.2f}x, scaling efficiency {speedup / 2:.0%} "
          f"(target >= 1.8x: {'MET' if speedup >= 1.8 else 'NOT MET'})")
    per_sample = rows[2][2] / args.samples
    print(f"  at this rate 2000 samples take about {2000 * per_sample / 60:.1f} min on 2 workers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
