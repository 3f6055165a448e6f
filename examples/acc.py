"""Adaptive cruise control with HOCBFs (paper Section V-A, Fig. 1 and Fig. 2).

Writes, into --out (default figures/):
  fig1_acc_control_vs_b.png  u(t) against b(x(t)) for quadratic class-K
                             functions and several p, control bound left off,
                             with the HOCBF limit on u dashed (Fig. 1);
  fig2_acc_b_psi.png         b(x(t)) and psi_1(x(t)) for linear p = 1 and
                             quadratic p = 0.02 with the control bound (Fig. 2);
and prints a table over class-K families and penalties p: the run with the
control bound +-0.4 g (feasible? when did the QP fail?) and the run without it
(would it have braked or accelerated beyond 0.4 g?).

    python examples/acc.py [--out DIR] [--quick]
"""

import argparse
from pathlib import Path

import numpy as np

from hocbf_drake.diagrams.acc import acc_hocbf, acc_model
from hocbf_drake.plotting import (
    ControlCurve,
    format_table,
    hocbf_control_limit,
    plot_barrier_chain,
    plot_control_vs_barrier,
)
from hocbf_drake.scenarios.acc import AccConfig, run

FIG1_P = (1.0, 0.1, 0.02)
FIG2_RUNS = (("linear", 1.0), ("quadratic", 0.02))
FAMILIES = ("sqrt", "linear", "quadratic")
TABLE_P = (0.02, 0.05, 0.1, 0.2, 0.5, 0.7, 1.0, 2.0)
QUICK_P = (0.02, 0.1, 1.0)

TABLE_COLUMNS = (
    ("class_k", "class K", ""),
    ("p", "p", "g"),
    ("psi1_init", "psi1(x0)", ".3g"),
    ("bounded_feasible", "feasible", ""),
    ("bounded_fail_time", "fails at t(s)", ".1f"),
    ("bounded_min_u_g", "min u/g", ".3f"),
    ("bounded_min_b", "min b(m)", ".3g"),
    ("bounded_min_psi1", "min psi1", ".3g"),
    ("unbounded_min_u_g", "| min u/g", ".3f"),
    ("unbounded_max_u_g", "max u/g", ".3f"),
    ("unbounded_min_b", "min b(m)", ".3g"),
    ("unbounded_min_psi1", "min psi1", ".3g"),
    ("unbounded_brakes_beyond", "u<-0.4g", ""),
    ("unbounded_accelerates_beyond", "u>+0.4g", ""),
    ("note", "note", ""),
)


def initial_chain(config):
    """psi_0(x0), psi_1(x0) of the ACC HOCBF for `config`."""
    hocbf = acc_hocbf(config, acc_model(config))
    return hocbf.evaluate([config.v_init, config.z_init]).psi


def _summary(result, g):
    u = result.u[:, 0]
    return {"min_u_g": float(u.min() / g), "max_u_g": float(u.max() / g),
            "min_b": float(result.b.min()), "min_psi1": float(result.psi[1].min())}


def acc_row(class_k, p, **config_fields):
    """One table row: the run with and the run without the control bound.

    If x(0) is outside C_1 ∩ C_2 for this (class_k, p) (the HOCBF is not
    defined there), nothing is simulated and the run fields are None.
    """
    bounded = AccConfig(class_k=class_k, p=p, control_bound=True, **config_fields)
    unbounded = AccConfig(class_k=class_k, p=p, control_bound=False, **config_fields)
    g, u_max = bounded.gravity, bounded.u_max
    psi0 = initial_chain(bounded)
    row = {"class_k": class_k, "p": float(p), "psi1_init": float(psi0[1]),
           "admissible": bool(np.all(psi0 >= 0.0))}
    row["note"] = "" if row["admissible"] else "x(0) outside C_2, not run"
    keys = ("feasible", "fail_time", "min_u_g", "max_u_g", "min_b", "min_psi1")
    row.update({f"bounded_{k}": None for k in keys})
    row.update({f"unbounded_{k}": None for k in keys})
    row.update(unbounded_brakes_beyond=None, unbounded_accelerates_beyond=None)
    if not row["admissible"]:
        return row
    rb, ru = run(bounded), run(unbounded)
    row.update({f"bounded_{k}": v for k, v in _summary(rb, g).items()})
    row.update(bounded_feasible=bool(rb.feasible), bounded_fail_time=rb.infeasible_time)
    row.update({f"unbounded_{k}": v for k, v in _summary(ru, g).items()})
    row.update(unbounded_feasible=bool(ru.feasible), unbounded_fail_time=ru.infeasible_time)
    u = ru.u[:, 0]
    row.update(unbounded_brakes_beyond=bool(u.min() < -u_max),
               unbounded_accelerates_beyond=bool(u.max() > u_max))
    return row


def acc_table(families=FAMILIES, p_values=TABLE_P, **config_fields):
    """Rows (dicts) of acc_row for every family and penalty."""
    return [acc_row(f, p, **config_fields) for f in families for p in p_values]


def print_table(rows):
    print("ACC, p1 = p2 = p.  Left: WITH the control bound -0.4g <= u <= 0.4g; "
          "right of '|': WITHOUT it.")
    print(format_table(rows, TABLE_COLUMNS))


def figure1(path, p_values=FIG1_P):
    """Fig. 1: quadratic class-K, no control bound, u and the HOCBF limit against b."""
    curves = []
    for p in p_values:
        config = AccConfig(class_k="quadratic", p=p, control_bound=False)
        result = run(config)
        limit = hocbf_control_limit(acc_hocbf(config, acc_model(config)), result.x, result.t)
        curves.append(ControlCurve(label=f"p = {p:g}", b=result.b, u=result.u[:, 0],
                                   limit=limit, active=result.active))
    g, u_max = config.gravity, config.u_max
    return plot_control_vs_barrier(
        curves, u_bounds=(-u_max, u_max), bound_label="$\\pm 0.4g$ (reference, not imposed)",
        scale=g, unit="g = 9.81 m/s$^2$", zoom=(-1.2, 2.3),
        b_label="b(x(t)) = z - $\\delta$ (m)",
        title="ACC, quadratic class K, no control bound (cf. Xiao & Belta 2022, Fig. 1)\n"
              "solid = optimal u, dashed = HOCBF limit on u; the solid lines coincide "
              "until their HOCBF row becomes active",
        path=path)


def figure2(path, runs=FIG2_RUNS):
    """Fig. 2: b and psi_1 against time, control bound on."""
    results, labels = [], []
    for class_k, p in runs:
        results.append(run(AccConfig(class_k=class_k, p=p, control_bound=True)))
        labels.append(f"{class_k}, p = {p:g}")
    return plot_barrier_chain(
        results, labels, orders=(0, 1),
        value_labels=["b(x(t)) = z - $\\delta$ (m)", "$\\psi_1(x(t))$ (m/s)"],
        title="ACC with $-0.4g \\leq u \\leq 0.4g$ (cf. Xiao & Belta 2022, Fig. 2)\n"
              "$b \\geq 0$, $\\psi_1 \\geq 0$ keep $C_1 \\cap C_2$ invariant",
        path=path)


def main(argv=None):
    """Runs the ACC case study; returns {"rows": table rows, "figures": paths}."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"),
                        help="folder for the PNG files (default: figures/)")
    parser.add_argument("--quick", action="store_true",
                        help=f"table only for p in {QUICK_P}")
    args = parser.parse_args(argv)
    fig1 = args.out / "fig1_acc_control_vs_b.png"
    fig2 = args.out / "fig2_acc_b_psi.png"
    figure1(fig1)
    figure2(fig2)
    rows = acc_table(p_values=QUICK_P if args.quick else TABLE_P)
    print_table(rows)
    print(f"wrote {fig1}\nwrote {fig2}")
    return {"rows": rows, "figures": [fig1, fig2]}


if __name__ == "__main__":
    main()
