"""Spawn process pools whose workers run BLAS on one thread each, and the loop of tasks on any
concurrent.futures.Executor (the parameterization search's and the campaigns').

NumPy's and SciPy's OpenBLAS start a thread per core in every process. A
pool of one worker per core then runs cores x cores BLAS threads, and the
small products of a closed loop spend their time waiting on each other:
measured here (`benchmarks/campaigns.py --runs 12 --campaigns navigation`,
2 cores) the CPU per run grew from 1.6 to 2.0 s with the second worker and
2 workers ran 1.65x one; with one BLAS thread per worker, 1.2 and 1.4 s and
1.86x (docs/campaigns.md). Dask's nanny sets the same for its workers.
OpenBLAS reads its thread count from the environment once, when a process
loads it, so each worker is started with the variables set (the user's own
settings are kept, and the parent's environment is left as it was).
"""

import concurrent.futures
import contextlib
import multiprocessing
import multiprocessing.context
import os
from collections.abc import Callable, Iterator, Mapping
from typing import Any

__all__ = ["WORKER_ENVIRONMENT", "as_finished", "pool_unless_given", "process_pool"]

#: The thread counts each worker starts with, unless the environment sets them.
WORKER_ENVIRONMENT = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
                      "MKL_NUM_THREADS": "1"}


class _SingleThreadedProcess(multiprocessing.context.SpawnProcess):
    """A spawned process that inherits WORKER_ENVIRONMENT (where it is not set)."""

    def start(self) -> None:
        added = {k: v for k, v in WORKER_ENVIRONMENT.items() if k not in os.environ}
        os.environ.update(added)
        try:
            super().start()
        finally:
            for k in added:
                os.environ.pop(k, None)


class _SingleThreadedContext(multiprocessing.context.SpawnContext):
    Process = _SingleThreadedProcess


def process_pool(max_workers: int | None = None) -> concurrent.futures.Executor:
    """A spawn ProcessPoolExecutor of `max_workers` (default all cores), BLAS on one thread each."""
    return concurrent.futures.ProcessPoolExecutor(
        max_workers=max_workers or os.cpu_count(), mp_context=_SingleThreadedContext())


@contextlib.contextmanager
def pool_unless_given(executor: concurrent.futures.Executor | None,
                      workers: int | None = None) -> Iterator[concurrent.futures.Executor]:
    """`executor`, or a `process_pool(workers)` shut down (its queued tasks cancelled) at exit."""
    if executor is not None:
        yield executor
        return
    pool = process_pool(workers)
    try:
        yield pool
    finally:
        pool.shutdown(cancel_futures=True)


def as_finished(executor: concurrent.futures.Executor,
                calls: Mapping[Any, tuple[Callable[..., Any], tuple[Any, ...]]], *,
                fail: Callable[[Any, Exception, dict[Any, Any]], Exception],
                ) -> Iterator[tuple[Any, Any]]:
    """(key, result) of each call `{key: (fn, args)}` as it finishes on `executor`, in any order.

    All are submitted at once. The first call that raises cancels the calls
    not yet started and raises `fail(key, exception, finished)` from it,
    `finished` the {key: result} of the calls that completed meanwhile.
    """
    futures = {executor.submit(fn, *args): key for key, (fn, args) in calls.items()}
    for future in concurrent.futures.as_completed(futures):
        key = futures[future]
        try:
            result = future.result()
        except Exception as error:
            for other in futures:
                other.cancel()
            finished = {k: f.result() for f, k in futures.items()
                        if f.done() and not f.cancelled() and f.exception() is None}
            raise fail(key, error, finished) from error
        yield key, result
