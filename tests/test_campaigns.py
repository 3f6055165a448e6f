"""The campaign API (hocbf_drake.campaign): executors, checkpoints, early stops, bad input."""

import concurrent.futures
import json
import multiprocessing
import os
import time
from dataclasses import replace

import numpy as np
import pytest

from hocbf_drake.barrier import HOCBF
from hocbf_drake.campaign import (
    CampaignError,
    campaign_executor,
    read_checkpoint,
    run_campaign,
)
from hocbf_drake.casestudies.campaigns import campaigns, get_campaign
from hocbf_drake.class_k import ClassK
from hocbf_drake.cli import main
from hocbf_drake.diagrams.acc import acc_clf, acc_model
from hocbf_drake.diagrams.closed_loop import make_closed_loop_diagram
from hocbf_drake.parameterization import SerialExecutor
from hocbf_drake.scenarios.acc import AccConfig
from hocbf_drake.scenarios.explore import ExploreConfig, run, study_config
from hocbf_drake.scenarios.forward_invariance import (
    ACC_SQRT,
    CAMPAIGNS,
    draw_acc_cases,
    draw_robot_cases,
    run_case,
    summarize,
)
from hocbf_drake.simulation import simulate
from hocbf_drake.systems import HocbfClfController
from hocbf_drake.workers import WORKER_ENVIRONMENT, as_finished, process_pool

ACC = CAMPAIGNS["invariance-acc"]
RUNS = 6


def _same(a, b):
    """Equal as JSON (so NaN equals NaN, as a checkpoint writes it)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.fixture(scope="module")
def serial():
    return run_campaign(ACC, runs=RUNS, executor=SerialExecutor(), progress=False)


def test_serial_campaign_summarizes_what_run_case_gives(serial):
    # the campaign's summary is the scenario's own summary of the same cases, run directly
    direct = summarize([run_case(c) for c in draw_acc_cases(RUNS)])
    s = serial.summary
    assert s["runs"] == RUNS == len(serial.records)
    assert s["feasible"] == direct.feasible == sum(r["feasible"] for r in serial.records)
    assert s["worst_dense"] == direct.worst_dense and s["worst_case"]["seed"] == \
        direct.worst_case.seed
    assert [r["case"]["seed"] for r in serial.records] == list(range(RUNS))
    assert "wall" not in json.dumps(s)  # no timing in a summary


def test_the_same_summary_on_a_process_pool_and_a_dask_local_cluster(serial):
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        pooled = run_campaign(ACC, runs=RUNS, executor=pool, progress=False)
    with campaign_executor(workers=2, dask="local") as (executor, where):
        assert where == "Dask LocalCluster of 2 workers"
        dasked = run_campaign(ACC, runs=RUNS, executor=executor, progress=False)
    assert _same(pooled.summary, serial.summary) and _same(dasked.summary, serial.summary)
    assert _same(pooled.records, serial.records) and _same(dasked.records, serial.records)


def test_the_same_summary_through_a_dask_scheduler_address(serial):
    # `--dask ADDRESS`: a Client joins a running scheduler (here one in this process)
    from distributed import LocalCluster

    with (LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                       dashboard_address=None) as cluster,
          campaign_executor(dask=cluster.scheduler_address) as (executor, where)):
        assert where == f"Dask scheduler {cluster.scheduler_address}"
        joined = run_campaign(ACC, runs=RUNS, executor=executor, progress=False)
    assert _same(joined.summary, serial.summary) and _same(joined.records, serial.records)


def test_a_checkpoint_written_halfway_resumes_to_the_same_result(serial, tmp_path):
    full = run_campaign(ACC, runs=RUNS, executor=SerialExecutor(), out=tmp_path / "full",
                        progress=False)
    lines = (tmp_path / "full" / "invariance-acc.jsonl").read_text().splitlines()
    assert len(lines) == 1 + RUNS and json.loads(lines[0])["campaign"] == "invariance-acc"
    half = tmp_path / "half"
    half.mkdir()
    # the header, three runs, and a fourth line cut by a stop in the middle of its write
    (half / "invariance-acc.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:40])
    ran = []

    class Counting(SerialExecutor):
        def submit(self, fn, /, *args, **kwargs):
            ran.append(args[0].seed)
            return super().submit(fn, *args, **kwargs)

    resumed = run_campaign(ACC, runs=RUNS, executor=Counting(), out=half, resume=True,
                           progress=False)
    done_before = sorted(json.loads(line)["index"] for line in lines[1:4])
    assert sorted(ran) == sorted(set(range(RUNS)) - set(done_before))  # only the rest ran
    assert resumed.resumed == 3
    assert _same(resumed.summary, full.summary) and _same(full.summary, serial.summary)
    assert _same(resumed.records, full.records)
    assert len(read_checkpoint(half / "invariance-acc.jsonl", ACC, resumed.parameters)) == RUNS
    assert (half / "invariance-acc.csv").read_text().count("\n") == RUNS + 1
    # a longer campaign resumes from the shorter one's checkpoint: case i depends only on i
    longer = run_campaign(ACC, runs=RUNS + 1, executor=SerialExecutor(), out=half,
                          resume=True, progress=False)
    assert longer.resumed == RUNS and _same(longer.records[:RUNS], full.records)


def test_a_checkpoint_of_another_campaign_or_other_parameters_is_refused(tmp_path):
    run_campaign(ACC, runs=1, executor=SerialExecutor(), out=tmp_path, progress=False)
    mine = tmp_path / "invariance-acc.jsonl"
    other = CAMPAIGNS["invariance-acc-sqrt"]
    mine.rename(tmp_path / "invariance-acc-sqrt.jsonl")
    with pytest.raises(ValueError, match="is of the campaign 'invariance-acc', not "
                                         "'invariance-acc-sqrt'"):
        run_campaign(other, runs=1, executor=SerialExecutor(), out=tmp_path, resume=True)
    (tmp_path / "invariance-acc-sqrt.jsonl").rename(mine)
    with pytest.raises(ValueError, match="written with seed=0; this campaign "
                                         "'invariance-acc' has seed=3"):
        run_campaign(ACC, runs=1, parameters={"seed": 3}, executor=SerialExecutor(),
                     out=tmp_path, resume=True)
    lines = mine.read_text().splitlines()
    mine.write_text("\n".join([lines[0], "{not json", lines[1]]) + "\n")
    with pytest.raises(ValueError, match=r"invariance-acc\.jsonl' line 2 is not JSON"):
        run_campaign(ACC, runs=1, executor=SerialExecutor(), out=tmp_path, resume=True)


def test_the_progress_bar_counts_the_runs_and_the_resumed_ones(tmp_path, capsys):
    run_campaign(ACC, runs=2, executor=SerialExecutor(), out=tmp_path, progress=True)
    bar = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert any(line.startswith("invariance-acc: 100%") and "2/2" in line for line in bar)
    run_campaign(ACC, runs=3, executor=SerialExecutor(), out=tmp_path, resume=True,
                 progress=True)
    bar = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert any("2/3" in line for line in bar) and any("3/3" in line for line in bar)
    assert not any("0/3" in line or "1/3" in line for line in bar)  # it starts at 2 done
    run_campaign(ACC, runs=1, executor=SerialExecutor(), progress=False)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("runs", [0, -2, 1.5, True])
def test_runs_must_be_a_whole_number_of_at_least_one(runs):
    with pytest.raises(ValueError, match=f"runs={runs!r} must be a whole number >= 1"):
        run_campaign(ACC, runs=runs, executor=SerialExecutor())


def test_bad_input_on_the_command_line(capsys):
    assert main(["campaign", "no-such", "--runs", "2"]) == 2
    assert "invalid choice: 'no-such'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no campaign named 'no-such'; the campaigns: "
                                         "invariance-acc, "):
        get_campaign("no-such")
    assert main(["campaign", "invariance-acc", "--runs", "0"]) == 2
    assert "'0' must be a whole number >= 1" in capsys.readouterr().err
    assert main(["campaign", "invariance-acc", "--runs", "1", "--set", "speed=3"]) == 2
    assert "campaign 'invariance-acc' has no parameter 'speed'" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"resume=True needs out="):
        run_campaign(ACC, runs=1, resume=True)
    with pytest.raises(ValueError, match=r"bases=\['nope'\]: no base 'nope'; the bases: "):
        run_campaign(get_campaign("navigation"), runs=1, parameters={"bases": ["nope"]})
    start = time.perf_counter()
    assert main(["campaign", "invariance-acc", "--runs", "1", "--dask",
                 "tcp://127.0.0.1:9"]) == 2
    assert time.perf_counter() - start < 20.0  # a clear error, no hang
    assert ("dask='tcp://127.0.0.1:9': no Dask scheduler answered within 5 s"
            in capsys.readouterr().err)
    assert main(["campaign", "invariance-acc", "--runs", "1", "--workers", "2", "--dask",
                 "tcp://127.0.0.1:9"]) == 2
    assert "workers=2 sizes a process pool or a LocalCluster" in capsys.readouterr().err


def test_help_lists_every_campaign(capsys):
    assert main(["campaign", "--help"]) == 0
    out = capsys.readouterr().out
    for name, c in campaigns().items():
        assert f"  {name}: {c.description.split()[0]}" in out


def test_a_run_that_raises_names_its_case():
    broken = replace(ACC, run=_raises)
    with pytest.raises(CampaignError, match=r"run [01] \(AccCase\(.*\) raised RuntimeError: no"):
        run_campaign(broken, runs=2, executor=SerialExecutor(), progress=False)


def _raises(case, parameters):
    raise RuntimeError("no")


def _raises_at_one(case, parameters):
    if case == ACC.cases(3, parameters)[1]:
        raise RuntimeError("no")
    return ACC.run(case, parameters)


def test_as_finished_hands_the_failure_the_calls_that_did_finish():
    seen = {}

    def fail(key, error, finished):
        seen.update(key=key, error=str(error), finished=finished)
        return ValueError(f"call {key} failed")

    calls = {0: (abs, (-3,)), 1: (int, ("x",)), 2: (abs, (-5,))}
    with pytest.raises(ValueError, match="call 1 failed"):
        dict(as_finished(SerialExecutor(), calls, fail=fail))
    assert seen["key"] == 1 and "invalid literal" in seen["error"]
    assert seen["finished"] == {0: 3, 2: 5}  # all three ran at submit, whatever the order
    assert dict(as_finished(SerialExecutor(), {"a": (abs, (-1,))}, fail=fail)) == {"a": 1}


def test_the_runs_done_when_one_raises_stay_in_the_checkpoint(tmp_path):
    # the serial executor runs all three at submit: 0 and 2 are done when 1's error is seen
    broken = replace(ACC, run=_raises_at_one)
    with pytest.raises(CampaignError, match=r"run 1 \(AccCase\(.*\) raised RuntimeError: no"):
        run_campaign(broken, runs=3, executor=SerialExecutor(), out=tmp_path, progress=False)
    kept = read_checkpoint(tmp_path / f"{broken.name}.jsonl", broken, broken.resolve())
    assert sorted(kept) == [0, 2]
    done = run_campaign(ACC, runs=3, executor=SerialExecutor(), out=tmp_path, resume=True,
                        progress=False)
    assert done.resumed == 2 and done.records[0] == kept[0]


def test_run_monitor_ends_the_run_at_the_first_sample_its_rule_answers():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    from hocbf_drake.systems import RunMonitor

    builder = DiagramBuilder()
    one = builder.AddSystem(ConstantVectorSource([1.0]))
    integrator = builder.AddSystem(Integrator(1))  # x(t) = t
    builder.Connect(one.get_output_port(), integrator.get_input_port())
    seen = []

    def rule(t, x, theta):
        seen.append((round(t, 9), float(x[0])))
        return f"x = {x[0]:.2f}" if x[0] >= 0.35 else None

    monitor = builder.AddSystem(RunMonitor(state_size=1, period=0.1, rule=rule))
    builder.Connect(integrator.get_output_port(), monitor.get_state_input_port())
    simulator = Simulator(builder.Build())
    status = simulator.AdvanceTo(10.0)
    assert status.message() == "x = 0.40"
    assert simulator.get_context().get_time() == pytest.approx(0.4)
    assert [t for t, _ in seen] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert [x for _, x in seen] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="period=0 must be finite and > 0"):
        RunMonitor(state_size=1, period=0, rule=rule)


# --- early stops: the same verdicts as the full runs -------------------------------------

def test_robot_stops_early_with_the_verdicts_of_the_full_run():
    cases = draw_robot_cases(8, seed=5)
    full = [run_case(c) for c in cases]
    early = [run_case(replace(c, early_stop=True)) for c in cases]
    stopped = [e for e in early if e.stopped]
    assert len(stopped) >= 4  # the rule fires (the test could fail)
    for f, e in zip(full, early, strict=True):
        assert (f.feasible, f.unsafe_at_samples, f.unsafe_between_samples) == \
            (e.feasible, e.unsafe_at_samples, e.unsafe_between_samples)
        assert e.names[0] == "obstacle"
        assert e.min_at_samples[0] == f.min_at_samples[0]  # the obstacle's least b: final
        assert e.min_dense[0] == pytest.approx(f.min_dense[0], rel=1e-12)
        if e.stopped:
            assert e.t_final < f.t_final and "moving away for good" in e.stopped
    # the summary: the same verdicts; its worst b (the speed barrier v_max - v, still falling
    # at the stop) is not final, so the campaign runs to the end unless told early_stop=true
    s_full, s_early = summarize(full), summarize(early)
    for key in ("runs", "feasible", "infeasible", "unsafe_at_samples", "unsafe_between_samples"):
        assert getattr(s_early, key) == getattr(s_full, key), key
    assert s_full.worst_barrier == "speed_max" and s_early.worst_dense > s_full.worst_dense
    robot = CAMPAIGNS["invariance-robot"]
    assert not any(c.early_stop for c in robot.cases(2, robot.resolve()))
    assert all(c.early_stop for c in robot.cases(2, robot.resolve({"early_stop": True})))
    # the claim behind the rule, on the full runs: from the stop on, b never falls
    for c, e in zip(cases, early, strict=True):
        if e.stopped:
            result = _robot_run(c)
            after = result.t >= e.t_final - 1e-9
            assert np.all(np.diff(result.b[after]) >= -1e-9), c.seed


def test_the_robot_runs_to_its_end_with_the_inter_sample_margin():
    # the margin can make the obstacle row fail at u = 0, so the rule's argument does not hold
    case = next(c for c in draw_robot_cases(8, seed=5, duration=12.0, early_stop=True)
                if run_case(c).stopped)
    margin = run_case(replace(case, intersample="interval"))
    assert margin.stopped == ""
    assert margin.feasible and margin.t_final == pytest.approx(12.0)


def _robot_run(case):
    from hocbf_drake.scenarios import forward_invariance as fi

    live = fi._Live("robot", case.dt, None)
    live.run(case)
    return simulate(live.loop, x0=list(case.x0), duration=case.duration, context=live.context,
                    barrier="obstacle")


def test_acc_stops_at_an_infeasible_qp_with_the_verdict_of_the_full_run():
    # square-root class K: most runs meet an infeasible QP; "hold" runs on to t = 30 s
    config = AccConfig()
    model = acc_model(config)
    distance = HOCBF(model, model.state[1] - config.delta,
                     class_k=[ClassK.power(1.0, 1.0), ClassK.power(1.0, 1.0)], name="distance")
    loop = make_closed_loop_diagram(controller=HocbfClfController(
        model=model, hocbfs=[distance], clfs=[acc_clf(config, model)], dt=config.dt,
        infeasibility_policy="hold"), name="acc")
    context = loop.diagram.CreateDefaultContext()
    cases = draw_acc_cases(6, seed=3, families=ACC_SQRT)
    infeasible = 0
    for case in cases:
        early = run_case(case)
        loop.controller.set_class_k_parameters(context, "distance",
                                               [case.p, case.q, case.p, case.q])
        full = simulate(loop, x0=[case.v, case.z], duration=case.duration, context=context)
        assert early.feasible == full.feasible
        assert early.infeasible_time == pytest.approx(full.infeasible_time) \
            if not full.feasible else early.infeasible_time is None
        upto = full.t <= (full.infeasible_time if not full.feasible else np.inf)  # that QP too
        assert early.min_at_samples[0] == pytest.approx(min(full.b[upto]), abs=1e-12)
        infeasible += not early.feasible
    assert infeasible >= 3


def test_navigation_stops_at_the_last_destination_with_the_outcome_of_the_full_run():
    outcomes = []
    for seed in (0, 3):
        config, _, _, _ = study_config(seed, base=ExploreConfig())
        early = run(config)
        full = run(replace(config, stop_at_end=False))
        outcomes.append(early.outcome)
        assert early.outcome == full.outcome
        np.testing.assert_array_equal(early.arrival_times, full.arrival_times)
        assert full.t_final > early.t_final + 10.0  # it went on, at the destination
        assert early.clearance_actual.min() == full.clearance_actual.min()
        assert early.clearance_barrier.min() == full.clearance_barrier.min()
    assert outcomes == ["completed", "completed"]


def test_the_robust_campaign_runs_through_the_api_with_the_examples_numbers(tmp_path):
    # one case, 0.5 s: the campaign's record (run without the nominal margins) holds what
    # the example's own path (scenarios.arm.run, every margin computed) gives, filter by filter
    from hocbf_drake.scenarios.arm import FILTERS, outcome
    from hocbf_drake.scenarios.arm import run as arm_run
    from hocbf_drake.scenarios.robust_campaign import draw_cases, label

    robust = get_campaign("robust")
    done = run_campaign(robust, runs=1, parameters={"duration": 0.5}, executor=SerialExecutor(),
                        out=tmp_path, progress=False)
    record, case = done.records[0], draw_cases(1)[0]
    cell = done.summary[label((case.known, case.width, case.delay_steps, case.velocity_noise))]
    for name in FILTERS:
        expected = outcome(*arm_run(case.config(name, 0.5)))
        for key in ("min_barrier", "violations", "infeasible_qps", "tracking_rms", "qps"):
            assert record[name][key] == expected[key], (name, key)
        assert cell[name]["runs"] == 1 and cell[name]["worst"] == expected["min_barrier"]
        assert cell[name]["violated"] == int(expected["min_barrier"] < -1e-3)
        if name == "estimator":  # the stated bound's check, run by run
            assert record[name]["estimate_bound_slack"] == expected["estimate_bound_slack"]
            assert cell[name]["bound_slack"] == expected["estimate_bound_slack"] > 0.0
            assert cell[name]["bound_failed"] == expected["estimate_bound_failures"] == 0
        else:
            assert "estimate_bound_failures" not in record[name]
    assert record["nominal"]["qps"] == 102  # 0.5 s at dt = 5 / 1024 s: t = 0, ..., 101 dt
    assert any(line.startswith("the estimator's stated bound") and "failed in 0 of 1 runs"
               in line for line in robust.report(done.summary))
    assert {p.name for p in done.files} == {"robust.jsonl", "robust.csv", "robust_summary.json",
                                            "robust_campaign.png"}


def test_the_robust_campaign_s_payload_scale_takes_the_unknown_payload_out_and_keeps_the_rest(
        tmp_path):
    """payload_scale scales the simulated arm's unknown payload and keeps every other
    field of each draw; 0 gives the payload-free runs, through the campaign too."""
    from hocbf_drake.scenarios.robust_campaign import draw_cases

    drawn, free, half = (draw_cases(16, payload_scale=s) for s in (1.0, 0.0, 0.5))
    assert all(c.payload_mass == 0.0 for c in free)
    assert max(c.payload_mass for c in drawn) > 2.0
    for a, b, c in zip(drawn, free, half, strict=True):
        assert replace(b, payload_mass=a.payload_mass) == a
        assert c.payload_mass == 0.5 * a.payload_mass
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"payload_scale=.* must be in \[0, 1\]"):
            draw_cases(2, payload_scale=bad)
    robust = get_campaign("robust")
    assert robust.parameters["payload_scale"] == 1.0
    done = run_campaign(robust, runs=1, parameters={"duration": 0.1, "payload_scale": 0},
                        executor=SerialExecutor(), out=tmp_path, progress=False)
    assert done.records[0]["case"]["payload_mass"] == 0.0 < drawn[0].payload_mass


def _worker_environment():
    return {k: os.environ.get(k) for k in WORKER_ENVIRONMENT}


def test_pool_workers_run_blas_on_one_thread_and_keep_the_users_setting(monkeypatch):
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's own setting is kept
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = dict(os.environ)
    with process_pool(1) as pool:
        seen = pool.submit(_worker_environment).result()
    assert seen == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "3"}
    assert dict(os.environ) == before  # the parent's environment as it was
