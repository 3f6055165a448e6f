"""Hundreds of collision rows at a kilohertz: OSCBF's cluttered tabletop here, beside OSCBF.

The problem (StanfordASL/oscbf, examples/cluttered_tabletop.py): a Franka Panda
under torque control, 21 collision spheres on its links (this package's
PANDA_LINK_SPHERES, the same count per link as OSCBF's model), against the
first N of 50 obstacle spheres drawn with numpy seed 0 as the example draws
them, plus one table row `z >= 0.1` per robot sphere: 21 (N + 1) rows, 546 at
N = 25, every one enforced; alpha_1 = alpha_2 = 10 h; the torque bound (87 /
12 N m). Here: `sphere_collision_hocbfs` (exact sphere-sphere and
sphere-plane rows, batched) in a `HocbfClfController(use_nominal_control=True)`
at dt = 1 ms, numeric route.

Measured in one run (the machine is shared: the load is printed):

1. 2000 seeded states (OSCBF's own sampling: q ~ N(PANDA_HOME, 0.1 I), v ~ N(0,
   0.1 I)), a nominal torque per state (gravity compensation plus a seeded
   random torque, N(0, 5^2) N m); one update `EvalUniquePeriodicDiscreteUpdate`
   per state after the FixValue of state and nominal (not timed): median and
   p90 of the 546-row filter, of the same with distance culling
   (`max_distance=0.2`: only pairs within 0.2 m enter the QP), and of OSCBF's
   own jitted safety filter on the same states and nominal torques in its
   own interpreter (benchmarks/oscbf_baseline.py, served: skipped with a
   message when absent), in blocks of 100 states interleaved, the order
   rotated from block to block, so that the three see the same load, the
   whole interleaving repeated `--passes` times and the times pooled (one
   pass takes a few seconds, and the machine's speed swings from minute to
   minute; each pass's ratios are printed); OSCBF's whole example controller
   (OSC + filter) alone after;
2. every timed update checked: solved by the exact step (every pass, each
   equal to the first pass's answer), the first pass's KKT-certified here
   again independently (every row within 1e-9, multipliers of the active rows
   from a least-squares fit of the stationarity condition, >= 0, residual
   <= 1e-8), and equal (to 1e-7) to the answer of the solver path (a twin with
   active_set=False: Clarabel on the sparse rows, polished);
3. the split of both updates, timed inside them: kinematics (the state, M
   and the forces, the sphere Jacobians and bias accelerations), rows
   (distances, normals, every HOCBF row, the unit scaling), the QP (the exact
   step), and the rest (Drake's dispatch and the controller's bookkeeping);
   and the floor: the same filter with the table's 21 rows alone, interleaved
   with the culled one (what an update costs with few rows in the QP);
4. the curve: N = 2 .. 50 obstacles (63 .. 1071 rows), ours and OSCBF's,
   interleaved the same way.

    python benchmarks/many_rows.py [--states 2000] [--curve-states 500] [--passes 5] [--quick]
        [--oscbf-python /tmp/oscbf-venv/bin/python] [--oscbf-checkout /tmp/oscbf]
"""

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time

import numpy as np

from hocbf_drake.class_k import ClassK
from hocbf_drake.multibody import MultibodyModel
from hocbf_drake.multibody.arms import PANDA_HOME, PANDA_LINK_SPHERES, panda_control_plant
from hocbf_drake.qp import QpStatus
from hocbf_drake.scenarios.tabletop import tabletop_obstacles
from hocbf_drake.systems.controller import HocbfClfController

DT = 0.001
CULL = 0.2
CURVE = (2, 5, 10, 17, 25, 35, 47, 50)
OSCBF_HELP = ("OSCBF needs jax 0.4.30, which this project does not depend on: python3 -m venv "
              "/tmp/oscbf-venv && /tmp/oscbf-venv/bin/pip install jax==0.4.30 jaxlib==0.4.30 "
              "cbfpy==0.0.1 qpax six lxml trimesh networkx pillow, and a checkout of "
              "StanfordASL/oscbf at /tmp/oscbf; then pass --oscbf-python "
              "/tmp/oscbf-venv/bin/python --oscbf-checkout /tmp/oscbf (or set OSCBF_PYTHON, "
              "OSCBF_CHECKOUT)")


def build(count, max_distance=None, active_set=True):
    """(controller, MultibodyModel, SphereCollision) of the problem with `count` obstacles."""
    mb = MultibodyModel(plant=panda_control_plant())
    k = [ClassK.linear(10.0), ClassK.linear(10.0)]
    spheres = mb.sphere_collision_hocbfs(spheres=PANDA_LINK_SPHERES,
                                         obstacles=tabletop_obstacles(count), d_safe=0.0,
                                         class_k=k, max_distance=max_distance)
    controller = HocbfClfController(model=mb.model, hocbfs=spheres.hocbfs, dt=DT,
                                    use_nominal_control=True, infeasibility_policy="hold",
                                    check_initial_state=False, active_set=active_set)
    return controller, mb, spheres


def sample(mb, count, seed):
    """OSCBF's sampling near the posture, and nominal torques: (states, nominals)."""
    rng = np.random.default_rng(seed)
    q = rng.multivariate_normal(PANDA_HOME, 0.1 * np.eye(7), count)
    v = rng.multivariate_normal(np.zeros(7), 0.1 * np.eye(7), count)
    plant, context = mb.plant, mb.plant.CreateDefaultContext()
    nominals = []
    for qi in q:
        plant.SetPositions(context, qi)
        nominals.append(-plant.CalcGravityGeneralizedForces(context) + rng.normal(0.0, 5.0, 7))
    return np.column_stack([q, v]), np.array(nominals)


def ee_targets(count, seed):
    """Hand targets for OSCBF's whole controller (its test's sampling): 18 values each."""
    rng = np.random.default_rng(seed + 1)
    positions = rng.uniform([0.15, -0.25, 0.25], [0.75, 0.25, 0.75], (count, 3))
    return np.column_stack([positions, np.tile(np.eye(3).ravel(), (count, 1)),
                            rng.uniform(-1.0, 1.0, (count, 3)), np.zeros((count, 3))])


def run_updates(controller, states, nominals):
    """Per state: FixValue (untimed), one update timed. Returns (µs, u, diagnostics)."""
    context = controller.CreateDefaultContext()
    state_port, nominal_port = (controller.get_state_input_port(),
                                controller.get_nominal_control_input_port())
    times, us, diags = [], [], []
    clock = time.perf_counter
    for x, u_nom in zip(states, nominals, strict=True):
        state_port.FixValue(context, x)
        nominal_port.FixValue(context, u_nom)
        t0 = clock()
        update = controller.EvalUniquePeriodicDiscreteUpdate(context)
        times.append(clock() - t0)
        us.append(update.get_vector(0).CopyToVector())
        diags.append(update.get_vector(1).CopyToVector())
    return np.array(times) * 1e6, np.array(us), np.array(diags)


def kkt_check(controller, states, nominals, us):
    """The largest row violation, stationarity residual and most negative multiplier over
    the states, from the rows alone (least squares on the active rows), and the count."""
    source = controller._rows
    H = 2.0 * np.eye(7)  # the QP's Q: cost (u - u_nom)^T (u - u_nom)
    k = np.concatenate([h.class_k_defaults for h in controller.hocbfs])
    low, high = controller.model.u_min, controller.model.u_max
    worst = [0.0, 0.0, 0.0]
    for x, u_nom, u in zip(states, nominals, us, strict=True):
        rows = source(x, 0.0, np.zeros(0), k)
        G, h = rows.G.copy(), rows.h.copy()
        off = source.switchable[~(rows.enabled > 0.5)]
        G[off], h[off] = 0.0, -np.inf
        A = np.vstack([G, np.eye(7), -np.eye(7)])
        b = np.concatenate([h, low, -high])
        residual = A @ u - b
        active = residual <= 1e-9
        gradient = H @ (u - u_nom)  # = A_S^T lam at a KKT point
        lam, *_ = np.linalg.lstsq(A[active].T, gradient, rcond=None)
        stationarity = np.abs(A[active].T @ lam - gradient).max(initial=0.0)
        worst = [max(worst[0], -residual.min()), max(worst[1], stationarity),
                 max(worst[2], -lam.min(initial=0.0))]
    return worst


def solver_path(count, states, nominals, max_distance=None):
    """u of the twin with active_set=False (Clarabel on the sparse rows, polished)."""
    twin, _, _ = build(count, max_distance, active_set=False)
    _, us, diags = run_updates(twin, states, nominals)
    return us, diags


class _Split:
    """Times pieces of each update from inside it (wrapped methods; a separate pass)."""

    def __init__(self, controller, spheres):
        self.times = {"kinematics": [], "row source": [], "QP": []}
        clock = time.perf_counter
        source, qp = controller._rows, controller.qp
        kinematics = spheres._products
        spent = [0.0]

        def timed_kinematics(state, links=None):
            t0 = clock()
            out = kinematics(state, links)
            spent[0] += clock() - t0
            return out

        def timed_source(*args, **kwargs):
            spent[0] = 0.0
            t0 = clock()
            out = type(source).__call__(source, *args, **kwargs)
            self.times["row source"].append(clock() - t0)
            self.times["kinematics"].append(spent[0])
            return out

        def timed_qp(*args, **kwargs):
            t0 = clock()
            out = type(qp).solve_arrays(qp, *args, **kwargs)
            self.times["QP"].append(clock() - t0)
            return out

        spheres._products = timed_kinematics
        self._spheres = spheres
        controller._rows = _Callable(timed_source, source)
        controller.qp.solve_arrays = timed_qp
        self._controller, self._source = controller, source

    def close(self):
        del self._spheres._products
        del self._controller.qp.solve_arrays
        self._controller._rows = self._source

    def figures(self, update_us):
        out = {k: np.array(v) * 1e6 for k, v in self.times.items()}
        kin = out["kinematics"]
        return {"kinematics (state, M, forces, sphere J and Jdot v)": kin,
                "rows (distances, normals, HOCBF rows, unit scaling)": out["row source"] - kin,
                "QP (exact step)": out["QP"],
                "rest (dispatch, controller bookkeeping)": update_us - out["row source"]
                - out["QP"]}


class _Callable:
    """A stand-in row source whose call is timed; every other attribute is the source's."""

    def __init__(self, call, source):
        self._call, self._source = call, source

    def __call__(self, *args, **kwargs):
        return self._call(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._source, name)


def oscbf_interpreter(option):
    for candidate in (option, os.environ.get("OSCBF_PYTHON"), "/tmp/oscbf-venv/bin/python"):
        if candidate and os.path.exists(candidate):
            return candidate
    return None


class Peer:
    """OSCBF's filter served from its own interpreter (benchmarks/oscbf_baseline.py), so that
    its blocks of calls interleave with ours under the same load."""

    def __init__(self, python, checkout, states, nominals, targets, counts, warmup=50):
        spec = {"states": states.tolist(), "u_nominal": nominals.tolist(),
                "ee_targets": targets.tolist(), "obstacles": list(counts), "warmup": warmup}
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump(spec, f)
        self._spec = f.name
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "oscbf_baseline.py")
        self._process = subprocess.Popen([python, script, checkout, f.name],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True)
        line = self._process.stdout.readline()
        if not line:
            tail = self._process.stderr.read().strip().splitlines()[-3:]
            self.close()
            raise RuntimeError(f"{python} {script} failed: {' | '.join(tail)}")
        self.info = json.loads(line)

    def block(self, kind, count, start, stop):
        """Per-call µs and the torques of OSCBF's `kind` on states start..stop-1."""
        self._process.stdin.write(f"{kind} {count} {start} {stop}\n")
        self._process.stdin.flush()
        out = json.loads(self._process.stdout.readline())
        return np.array(out["us"]), np.array(out["u"])

    def close(self):
        if self._process.poll() is None:
            self._process.stdin.write("quit\n")
            self._process.stdin.flush()
            self._process.wait(timeout=60)
        os.unlink(self._spec)


def start_peer(python, checkout, states, nominals, targets, counts):
    """(Peer, None), or (None, why it was skipped)."""
    if python is None:
        return None, "no interpreter for OSCBF found. " + OSCBF_HELP
    if not (checkout and os.path.isdir(os.path.join(checkout, "oscbf"))):
        return None, f"no OSCBF checkout at {checkout!r}. " + OSCBF_HELP
    try:
        return Peer(python, checkout, states, nominals, targets, counts), None
    except (RuntimeError, OSError, ValueError) as error:
        return None, f"{error}. " + OSCBF_HELP


def interleaved(runs, count, block=100):
    """Per-call µs of each named run, in blocks of `block` states, the runs' order rotated
    from block to block: {name: µs}; each run is `fn(start, stop) -> µs`."""
    out = {name: [] for name in runs}
    names = list(runs)
    for b, start in enumerate(range(0, count, block)):
        stop = min(count, start + block)
        for name in names[b % len(names):] + names[:b % len(names)]:
            out[name].append(runs[name](start, stop))
    return {name: np.concatenate(v) for name, v in out.items()}


def _line(label, t):
    return f"{label:<52} median {np.median(t):7.1f} µs  p90 {np.percentile(t, 90):7.1f} µs"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--curve-states", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--oscbf-python", default=None)
    parser.add_argument("--oscbf-checkout", default=os.environ.get("OSCBF_CHECKOUT",
                                                                    "/tmp/oscbf"))
    parser.add_argument("--passes", type=int, default=5,
                        help="passes of the interleaved blocks over the states (pooled)")
    parser.add_argument("--quick", action="store_true", help="a small run that checks it runs")
    args = parser.parse_args(argv)
    if args.quick:
        args.states, args.curve_states, args.passes = 60, 30, 1
    curve = (2, 25) if args.quick else CURVE
    print(f"{platform.platform()}, Python {platform.python_version()}, load average "
          f"{os.getloadavg()[0]:.2f} (2 cores, shared)")
    controller, mb, spheres = build(25)
    culled, _, _ = build(25, max_distance=CULL)
    states, nominals = sample(mb, args.states, args.seed)
    print(f"\nPanda, {len(spheres.sphere_names)} robot spheres x (25 obstacle spheres + the "
          f"table) = {len(controller.hocbfs)} HOCBF rows, all enforced; linear class-K 10, 10; "
          "torque bound")
    peer, why = start_peer(oscbf_interpreter(args.oscbf_python), args.oscbf_checkout, states,
                           nominals, ee_targets(args.states, args.seed), curve)
    answers = {}

    def ours(c, name):
        def run(start, stop):
            t, u, d = run_updates(c, states[start:stop], nominals[start:stop])
            answers.setdefault((name, len(passes)), []).append((u, d))
            return t
        return run

    for c in (controller, culled):
        run_updates(c, states[:100], nominals[:100])  # warm-up, untimed
    runs = {"546 rows": ours(controller, "full"), f"culled {CULL} m": ours(culled, "culled")}
    if peer is not None:
        runs["OSCBF filter"] = lambda start, stop: peer.block("filter", 25, start, stop)[0]
    print(f"\n== one update per state, {args.states} states, blocks of 100 interleaved (the "
          f"order rotated), {args.passes} passes pooled, the load printed before and after")
    print(f"   load average {os.getloadavg()[0]:.2f}")
    passes: list[dict] = []
    for _ in range(args.passes):
        passes.append(interleaved(runs, args.states))
    timed = {name: np.concatenate([p[name] for p in passes]) for name in runs}
    print(f"   load average {os.getloadavg()[0]:.2f}")
    for name, t in timed.items():
        print("   " + _line(name, t))
    if peer is not None and args.passes > 1:
        for name in list(runs)[:2]:
            ratios = [np.median(p[name]) / np.median(p["OSCBF filter"]) for p in passes]
            print(f"   {name} / OSCBF, median of each pass: "
                  + " ".join(f"{r:.3f}" for r in ratios))
        # the goal takes the pooled p90; a pass the machine disturbed shows here
        tails = [np.percentile(p["546 rows"], 90) / np.median(p["OSCBF filter"]) for p in passes]
        print("   546 rows p90 / OSCBF's median, each pass: "
              + " ".join(f"{r:.3f}" for r in tails))
    # the first pass's answers are checked below; every later one must equal them (the QP is
    # strictly convex: one optimum, whatever the warm start)
    first = {name: [np.concatenate([a[i] for a in answers[(name, 0)]]) for i in range(2)]
             for name in ("full", "culled")}
    later = [(np.concatenate([a[0] for a in answers[(name, p)]]),
              np.concatenate([a[1] for a in answers[(name, p)]]), name)
             for name in ("full", "culled") for p in range(1, args.passes)]
    if later:
        layouts = {"full": controller.layout, "culled": culled.layout}
        exact_later = all((d[:, layouts[name].solver] == 1.0).all()
                          and (d[:, layouts[name].status] == QpStatus.SOLVED).all()
                          for _, d, name in later)
        print(f"   passes 2 to {args.passes}: every update solved by the exact step: "
              f"{exact_later}; u equal to the first pass's to "
              f"{max(np.abs(u - first[name][0]).max() for u, _, name in later):.1e}")
    us, diags = first["full"]
    layout = controller.layout
    solved = diags[:, layout.status] == QpStatus.SOLVED
    exact = diags[:, layout.solver] == 1.0
    active = diags[:, layout.active_block].sum(axis=1)
    print(f"   546 rows: {solved.sum()} / {len(states)} solved, {exact.sum()} by the exact step "
          f"(KKT-certified); active rows per QP: median {np.median(active):.0f}, max "
          f"{active.max():.0f}")
    violation, stationarity, negative = kkt_check(controller, states, nominals, us)
    twin_u, _ = solver_path(25, states, nominals)
    print(f"   KKT, checked here from the rows: largest row violation {violation:.1e} (<= 1e-9),"
          f" stationarity residual {stationarity:.1e}, most negative multiplier "
          f"{negative:.1e}; the solver path (Clarabel, sparse rows, polished) agrees to "
          f"{np.abs(us - twin_u).max():.1e}")
    culled_u, culled_d = first["culled"]
    in_range = np.isfinite(culled_d[:, culled.layout.margin_block]).sum(axis=1)
    culled_twin, _ = solver_path(25, states, nominals, max_distance=CULL)
    print(f"   culled: rows in the QP per state median {np.median(in_range):.0f}, max "
          f"{in_range.max():.0f}; {int(np.sum(culled_d[:, culled.layout.solver] == 1.0))} by "
          f"the exact step; agrees with its solver path to "
          f"{np.abs(culled_u - culled_twin).max():.1e}")

    for c, label in ((controller, "546 rows"), (culled, f"culled {CULL} m")):
        split = _Split(c, spheres if c is controller else c._rows._groups[0].group)
        split_update, _, _ = run_updates(c, states, nominals)
        pieces = split.figures(split_update)
        split.close()
        print(f"   split of the update, {label} (a separate pass, timed inside each update):")
        for name, t in pieces.items():
            print("     " + _line(name, t))
    floor, _, _ = build(0)  # the table's rows alone: what an update costs with few rows
    run_updates(floor, states[:50], nominals[:50])
    t = interleaved({name: lambda start, stop, c=c: run_updates(
        c, states[start:stop], nominals[start:stop])[0]
        for name, c in (("culled", culled), ("floor", floor))}, args.curve_states)
    print(f"   the floor: the same filter with the table's {len(floor.hocbfs)} rows alone (no "
          f"obstacles), {args.curve_states} states interleaved with the culled one: "
          f"{np.median(t['floor']):.1f} µs against {np.median(t['culled']):.1f} µs culled "
          f"({np.median(t['culled']) / np.median(t['floor']):.2f}x)")

    goals = []
    if peer is None:
        print(f"\n== OSCBF: SKIPPED: {why}")
    else:
        info = peer.info
        print(f"\n== OSCBF (jax {info['jax']}, cbfpy {info['cbfpy']}; its example's filter: "
              "relaxed rows, qpax at 1e-3), the same states and nominal torques, in its own "
              "interpreter")
        _, u_peer = peer.block("filter", 25, 0, args.states)
        d = np.abs(us - u_peer).max(axis=1)
        whole = np.concatenate([
            peer.block("controller", 25, start, min(args.states, start + 100))[0]
            for start in range(0, args.states, 100)])
        print("   " + _line("OSCBF whole controller (its OSC nominal + the filter)", whole)
              + " (alone, after)")
        print(f"   |u - u_OSCBF| median {np.median(d):.2g} N m (different QPs: its cost is "
              "OSC-weighted and its rows relaxed; ours exact)")
        f = timed["OSCBF filter"]
        ours_t, culled_t = timed["546 rows"], timed[f"culled {CULL} m"]
        goals = [("546 rows: median <= 0.5x OSCBF's filter", np.median(ours_t) / np.median(f),
                  0.5),
                 ("546 rows: p90 <= OSCBF's median", np.percentile(ours_t, 90) / np.median(f),
                  1.0),
                 (f"culled within {CULL} m: median <= 0.25x OSCBF",
                  np.median(culled_t) / np.median(f), 0.25)]

    print(f"\n   curve ({args.curve_states} states, interleaved as above): obstacles, rows, "
          "ours median (p90), OSCBF filter median (p90), ratio of the medians")
    for count in curve:
        c, _, _ = build(count)
        run_updates(c, states[:50], nominals[:50])
        runs = {"ours": lambda start, stop, c=c: run_updates(c, states[start:stop],
                                                            nominals[start:stop])[0]}
        if peer is not None:
            runs["OSCBF"] = lambda start, stop, n=count: peer.block("filter", n, start, stop)[0]
        t = interleaved(runs, args.curve_states)
        line = (f"   {count:3d} {len(c.hocbfs):5d}   {np.median(t['ours']):7.1f} "
                f"({np.percentile(t['ours'], 90):7.1f}) µs")
        if peer is not None:
            ratio = np.median(t["ours"]) / np.median(t["OSCBF"])
            line += (f"   {np.median(t['OSCBF']):7.1f} ({np.percentile(t['OSCBF'], 90):7.1f}) "
                     f"µs   {ratio:5.2f}x")
            if count == 47:
                goals.append((f"{len(c.hocbfs)} rows: median <= OSCBF's", ratio, 1.0))
        print(line)
    if peer is not None:
        peer.close()
    if goals:
        print("\n   goals (this run):")
        for label, ratio, limit in goals:
            print(f"   {label:<46} {ratio:5.2f}x  {'met' if ratio <= limit else 'NOT met'}")
    print(f"\n   load average at the end {os.getloadavg()[0]:.2f}")
    return timed


if __name__ == "__main__":
    main()
