"""Campaigns: many seeded closed-loop runs on any Executor, resumable, summarized.

A `Campaign` is seeded cases, a run function and a summary:

- `cases(runs, parameters)` draws the cases; case i depends only on the
  parameters and i (so a campaign of 200 runs starts with the 100 of a
  campaign of 100, and a checkpoint can be extended);
- `run(case, parameters)` simulates one case and returns its record, a
  JSON-ready dict (a module-level function: a spawned process or a Dask
  worker imports it; each worker builds what it can once and reuses it);
- `summarize(records, parameters)` turns the records, in case order, into
  the summary (a JSON-ready dict) and `report(summary)` into printed lines;
  `figures(records, summary, out)` draws its figures.

`run_campaign` runs one on any `concurrent.futures.Executor` (a spawn
process pool by default; a Dask `distributed.Client(...).get_executor()`,
see `campaign_executor`), shows a progress bar, appends each record to the
checkpoint `OUT/NAME.jsonl` as it finishes (a header line naming the
campaign and its parameters, then one line per run), resumes from it, and
writes `OUT/NAME.csv` (one row per run), `OUT/NAME_summary.json` and the
figures. The records are put in case order before they are summarized and
the summary holds no wall time, so it depends neither on the executor nor
on the order in which runs finish.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hocbf_drake.workers import as_finished, pool_unless_given, process_pool

__all__ = ["Campaign", "CampaignError", "CampaignResult", "campaign_executor",
           "flat_record", "read_checkpoint", "run_campaign"]

_CHECKPOINT_VERSION = 1
DASK_TIMEOUT = 5.0  # s to wait for a Dask scheduler before giving up


class CampaignError(RuntimeError):
    """A run of a campaign raised on its executor (the runs done before stay checkpointed)."""


@dataclass(frozen=True)
class Campaign:
    """A campaign: seeded cases, a run function and a summary (see the module docstring).

    Attributes:
        name: the campaign's name (the checkpoint's and the files' name).
        description: one line for `--help`.
        cases: (runs, parameters) -> the cases, case i from (parameters, i) only.
        run: (case, parameters) -> the record of one run (JSON-ready dict).
        summarize: (records in case order, parameters) -> the summary (JSON-ready,
            no wall times).
        report: (summary) -> printed lines.
        parameters: the parameters' defaults (the seed, the durations, ...);
            a checkpoint belongs to one name and one set of parameters.
        figures: (records, summary, out folder) -> the paths drawn, or None.
    """

    name: str
    description: str
    cases: Callable
    run: Callable
    summarize: Callable
    report: Callable
    parameters: dict = field(default_factory=dict)
    figures: Callable | None = None

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The defaults with `overrides`; a ValueError names an unknown parameter."""
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self.parameters))
        if unknown:
            raise ValueError(f"campaign {self.name!r} has no parameter {unknown[0]!r}; its "
                             f"parameters: {sorted(self.parameters)}")
        return {**self.parameters, **overrides}


@dataclass
class CampaignResult:
    """What `run_campaign` returns.

    Attributes:
        campaign: the campaign's name; parameters: the parameters it ran with.
        records: one record per run, in case order.
        summary: `campaign.summarize(records, parameters)`.
        resumed: how many records came from the checkpoint.
        wall_time: seconds spent in this call.
        files: the paths written (checkpoint, table, summary, figures).
    """

    campaign: str
    parameters: dict
    records: list
    summary: dict
    resumed: int
    wall_time: float
    files: list = field(default_factory=list)


def _header(campaign, parameters):
    return {"campaign": campaign.name, "version": _CHECKPOINT_VERSION,
            "parameters": json.loads(json.dumps(parameters))}


def read_checkpoint(path, campaign, parameters):
    """{case index: record} from a checkpoint of this campaign with these parameters.

    Raises:
        ValueError: the file is of another campaign or of other parameters (named).
    """
    path = Path(path)
    lines = path.read_text().splitlines()
    if not lines:
        return {}
    header, expected = json.loads(lines[0]), _header(campaign, parameters)
    if header.get("campaign") != expected["campaign"]:
        raise ValueError(f"the checkpoint {str(path)!r} is of the campaign "
                         f"{header.get('campaign')!r}, not {campaign.name!r}")
    for key, value in expected["parameters"].items():
        theirs = header.get("parameters", {}).get(key)
        if theirs != value:
            raise ValueError(f"the checkpoint {str(path)!r} was written with {key}={theirs!r}; "
                             f"this campaign {campaign.name!r} has {key}={value!r}")
    records = {}
    for number, line in enumerate(lines[1:], start=2):
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):  # the last line, cut by a stop mid-write
                break
            raise ValueError(f"the checkpoint {str(path)!r} line {number} is not JSON") from None
        records[int(entry["index"])] = entry["record"]
    return records


def flat_record(record, prefix=""):
    """A record as one CSV row: nested keys joined by '.', lists as JSON."""
    row = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            row.update(flat_record(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            row[name] = json.dumps(value)
        else:
            row[name] = value
    return row


def _write_table(path, records):
    rows = [flat_record(r) for r in records]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def _validate_runs(runs):
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise ValueError(f"runs={runs!r} must be a whole number >= 1")
    return int(runs)


def run_campaign(campaign: Campaign, *, runs: int, parameters: Mapping[str, Any] | None = None,
                 executor: concurrent.futures.Executor | None = None, workers: int | None = None,
                 out: str | Path | None = None, resume: bool = False,
                 progress: bool = True) -> CampaignResult:
    """Runs `runs` cases of `campaign`; returns a CampaignResult.

    Args:
        campaign: a Campaign.
        runs: how many cases, >= 1.
        parameters: overrides of the campaign's parameters.
        executor: a concurrent.futures.Executor; default a spawn process pool
            of `workers` (default all cores; a script calling this needs the
            `if __name__ == "__main__":` guard).
        workers: the default pool's size.
        out: a folder for the checkpoint, the table, the summary and the
            figures; None writes nothing (and cannot resume).
        resume: continue from `out`'s checkpoint (refused if it is of another
            campaign or other parameters); without it a checkpoint there is
            started afresh.
        progress: show a progress bar (tqdm, on stderr).

    Raises:
        ValueError: bad runs, an unknown parameter, a checkpoint of another
            campaign or parameters, resume without out.
        CampaignError: a run raised (the runs done before it stay in the checkpoint).
    """
    runs = _validate_runs(runs)
    parameters = campaign.resolve(parameters)
    if resume and out is None:
        raise ValueError("resume=True needs out= (the folder holding the checkpoint)")
    cases = campaign.cases(runs, parameters)
    checkpoint = Path(out) / f"{campaign.name}.jsonl" if out is not None else None
    records = {}
    if checkpoint is not None:
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
        kept = (read_checkpoint(checkpoint, campaign, parameters)
                if resume and checkpoint.exists() else {})
        # written anew: the header and the complete lines (not one cut by a stop)
        checkpoint.write_text("".join(
            json.dumps(entry) + "\n" for entry in [_header(campaign, parameters)] + [
                {"index": i, "record": r} for i, r in sorted(kept.items())]))
        records = {i: r for i, r in kept.items() if i < runs}
    resumed = len(records)
    todo = [i for i in range(runs) if i not in records]
    start = time.perf_counter()
    bar = _bar(progress, campaign.name, runs, resumed)

    try:
        with (open(checkpoint, "a") if checkpoint is not None
              else contextlib.nullcontext()) as sink, \
                pool_unless_given(executor, workers) as pool:  # a pool starts no process idle
            def keep(i, record):
                records[i] = record
                if sink is not None:  # a checkpoint file
                    sink.write(json.dumps({"index": i, "record": record}) + "\n")
                    sink.flush()
                if bar is not None:
                    bar.update(1)

            def failed(i, error, finished):
                for j in sorted(set(finished) - set(records)):  # done while it failed: kept
                    keep(j, finished[j])
                return CampaignError(f"campaign {campaign.name!r}: run {i} ({cases[i]!r}) "
                                     f"raised {type(error).__name__}: {error}")

            calls = {i: (campaign.run, (cases[i], parameters)) for i in todo}
            for i, record in as_finished(pool, calls, fail=failed):
                keep(i, record)
    finally:
        if bar is not None:
            bar.close()
    ordered = [records[i] for i in range(runs)]
    summary = campaign.summarize(ordered, parameters)
    result = CampaignResult(campaign=campaign.name, parameters=parameters, records=ordered,
                            summary=summary, resumed=resumed,
                            wall_time=time.perf_counter() - start)
    if out is not None:
        out = Path(out)
        table, written = out / f"{campaign.name}.csv", out / f"{campaign.name}_summary.json"
        _write_table(table, ordered)
        written.write_text(json.dumps({"campaign": campaign.name, "runs": runs,
                                       "parameters": parameters, "summary": summary},
                                      indent=1) + "\n")
        result.files = [checkpoint, table, written]
        if campaign.figures is not None:
            result.files += list(campaign.figures(ordered, summary, out))
    return result


def _bar(enabled, name, total, done):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, desc=name, unit="run")


@contextlib.contextmanager
def campaign_executor(*, workers=None, dask=None):
    """An Executor for `run_campaign`, shut down on exit.

    Args:
        workers: processes (default all cores).
        dask: None (a spawn process pool of `workers`), "local" (a Dask
            LocalCluster of `workers` single-threaded worker processes), or a
            Dask scheduler's address ("tcp://host:8786"; needs the
            `distributed` extra).

    Yields:
        (executor, a one-line description of it).

    Raises:
        ValueError: bad workers, workers with a scheduler's address (it has
            its own), or no Dask scheduler answered at `dask` within
            DASK_TIMEOUT seconds.
    """
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers
                                or workers < 1):
        raise ValueError(f"workers={workers!r} must be a whole number >= 1")
    n = int(workers or os.cpu_count() or 1)
    if dask is None:
        with process_pool(n) as pool:
            yield pool, f"process pool of {n} worker{'s' * (n > 1)}"
        return
    from distributed import Client, LocalCluster

    if dask == "local":
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            yield client.get_executor(), f"Dask LocalCluster of {n} worker{'s' * (n > 1)}"
        return
    if workers is not None:
        raise ValueError(f"workers={workers!r} sizes a process pool or a LocalCluster; the Dask "
                         f"scheduler dask={dask!r} has its own workers")
    try:
        client = Client(dask, timeout=DASK_TIMEOUT)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"dask={dask!r}: no Dask scheduler answered within {DASK_TIMEOUT:g} s "
                         f"({type(e).__name__}: {e})") from None
    with client:
        yield client.get_executor(), f"Dask scheduler {dask}"
