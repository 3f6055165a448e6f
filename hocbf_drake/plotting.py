"""Matplotlib figures and text tables of simulation results.

Figures are built with the object-oriented API (`matplotlib.figure.Figure`
drawn by the Agg canvas): nothing here touches pyplot's global state or needs
a screen, and a figure is freed as soon as it is no longer referenced. Every
plotting function takes plain arrays or SimulationResult-like objects,
returns the Figure and, given `path`, saves it there.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "ControlCurve",
    "format_table",
    "hocbf_control_limit",
    "new_figure",
    "plot_barrier_chain",
    "plot_control_vs_barrier",
    "save_figure",
]

_COLORS = ("black", "tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def new_figure(*, nrows=1, ncols=1, figsize=(7.0, 4.5), **subplot_kw):
    """A Figure on an Agg canvas and its axes (an array unless 1 x 1)."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=True, **subplot_kw)
    return fig, axes


def save_figure(fig, path, *, dpi=150):
    """Saves `fig` to `path` (parent folders are created); returns the Path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def hocbf_control_limit(hocbf, x, t=None, *, parameters=None, class_k_parameters=None):
    """The limit the HOCBF row puts on a scalar control, at each state.

    The row `a u + c >= 0` is `u <= -c / a` when a < 0 and `u >= -c / a`
    when a > 0; with `a = L_g L_f^{m-1} b` and `c = L_f^m b + O(b) +
    alpha_m(psi_{m-1})` this is the paper's "right-hand side of the HOCBF
    constraint" (the dashed lines of Fig. 1).

    Args:
        hocbf: an HOCBF on a model with one control.
        x: (N, n) states.
        t: (N,) times (default zeros; only time-varying barriers use them).
        parameters, class_k_parameters: as for HOCBF.evaluate.

    Returns:
        (N,) array of -c / a (NaN where a = 0).

    Raises:
        ValueError: the model has more than one control.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    t = np.zeros(len(x)) if t is None else np.asarray(t, dtype=float)
    if t.shape != (len(x),):
        raise ValueError(f"t has shape {t.shape}, expected ({len(x)},) to match x")
    out = np.empty(len(x))
    for k, (xk, tk) in enumerate(zip(x, t)):
        row = hocbf.evaluate(xk, tk, parameters, class_k_parameters)
        if row.a.size != 1:
            raise ValueError(
                f"hocbf_control_limit needs a single control, the barrier {hocbf.name!r} "
                f"has {row.a.size}")
        a = float(row.a[0])
        out[k] = -row.c / a if a != 0.0 else np.nan
    return out


@dataclass
class ControlCurve:
    """One run in a control-versus-barrier plot.

    Attributes:
        label: the legend text.
        b: (N,) barrier values b(x(t_k)).
        u: (N,) controls.
        limit: (N,) the HOCBF row's limit on u (hocbf_control_limit), or None.
        active: (N,) bool, True where the HOCBF row was active, or None.
    """

    label: str
    b: np.ndarray
    u: np.ndarray
    limit: np.ndarray | None = None
    active: np.ndarray | None = None


def plot_control_vs_barrier(curves, *, u_bounds=None, bound_label="control bound",
                            scale=1.0, unit="m/s$^2$", zoom=None, title=None,
                            b_label="b(x(t))", path=None):
    """The control against the barrier value as b falls (the paper's Fig. 1).

    Solid lines are the controls, dashed lines (same colour) the HOCBF limits;
    they coincide where the HOCBF row is active. The b axis is reversed so
    that time runs from left to right.

    Args:
        curves: ControlCurve objects.
        u_bounds: (u_min, u_max) drawn as horizontal reference lines, or None.
        bound_label: the legend text of those lines.
        scale: the controls and limits are divided by it (e.g. g).
        unit: the unit of u / scale, for the axis label.
        zoom: (low, high) y limits of a second panel, or None for one panel.
        title: the figure title.
        b_label: the x axis label (its unit included).
        path: where to save, or None.

    Returns:
        The Figure.
    """
    curves = list(curves)
    if not curves:
        raise ValueError("plot_control_vs_barrier needs at least one curve")
    ncols = 1 if zoom is None else 2
    fig, axes = new_figure(ncols=ncols, figsize=(6.5 * ncols, 4.8))
    axes = np.atleast_1d(axes)
    u_all = np.concatenate([np.asarray(c.u, float) / scale for c in curves])
    span = np.nanmax(u_all) - np.nanmin(u_all)
    full = (np.nanmin(u_all) - 0.08 * span, np.nanmax(u_all) + 0.08 * span)
    for ax, ylim in zip(axes, [full, zoom][:ncols]):
        for i, c in enumerate(curves):
            color = _COLORS[i % len(_COLORS)]
            b = np.asarray(c.b, float)
            ax.plot(b, np.asarray(c.u, float) / scale, "-", color=color, lw=1.8,
                    label=f"{c.label}: optimal u")
            if c.limit is not None:
                ax.plot(b, np.asarray(c.limit, float) / scale, "--", color=color, lw=1.2,
                        label=f"{c.label}: HOCBF limit")
            _time_arrow(ax, b, np.asarray(c.u, float) / scale, color)
        _axis_time_arrow(ax)
        if u_bounds is not None:
            for j, value in enumerate(u_bounds):
                ax.axhline(value / scale, color="0.45", ls=":", lw=1.5,
                           label=bound_label if j == 0 else None)
        ax.set_ylim(*ylim)
        ax.set_xlim(max(np.nanmax(np.asarray(c.b, float)) for c in curves) * 1.02,
                    min(0.0, min(np.nanmin(np.asarray(c.b, float)) for c in curves)))
        ax.set_xlabel(f"{b_label}   (axis reversed: b falls as time runs)")
        ax.set_ylabel(f"u(t) ({unit})")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7.5, loc="lower left")
    if ncols == 2:
        axes[0].set_title("full range", fontsize=10)
        axes[1].set_title("zoom on the control bound", fontsize=10)
    if title:
        fig.suptitle(title, fontsize=11)
    if path is not None:
        save_figure(fig, path)
    return fig


def _time_arrow(ax, b, u, color):
    """An arrow head on the curve where u first falls to half its minimum."""
    if len(u) < 2 or not np.nanmin(u) < 0.0:
        return
    k = int(np.flatnonzero(u <= 0.5 * np.nanmin(u))[0])
    if k == 0:
        return
    ax.annotate("", xy=(b[k], u[k]), xytext=(b[k - 1], u[k - 1]),
                arrowprops=dict(arrowstyle="-|>", color=color, lw=1.2, shrinkA=0,
                                shrinkB=0, mutation_scale=14),
                annotation_clip=True)


def _axis_time_arrow(ax):
    """'time' with an arrow along the top of the axes, left to right."""
    ax.annotate("", xy=(0.62, 0.95), xytext=(0.38, 0.95), xycoords="axes fraction",
                arrowprops=dict(arrowstyle="-|>", color="0.25", lw=1.2))
    ax.text(0.5, 0.965, "time", transform=ax.transAxes, ha="center", va="bottom",
            fontsize=8, color="0.25")


def plot_barrier_chain(results, labels, *, orders=(0, 1), time_unit="s", title=None,
                       value_labels=None, path=None):
    """psi_i(x(t)) against time, one panel per order i (the paper's Fig. 2).

    Args:
        results: objects with `t` (N,) and `psi` (m, N) (e.g. SimulationResult).
        labels: one legend label per result.
        orders: which psi_i to draw (0 is b).
        time_unit: the unit of t.
        title: the figure title.
        value_labels: one y-axis label per order (default "psi_i(x(t))").
        path: where to save, or None.

    Returns:
        The Figure.
    """
    results, labels, orders = list(results), list(labels), list(orders)
    if len(results) != len(labels):
        raise ValueError(f"{len(results)} results but {len(labels)} labels")
    value_labels = (list(value_labels) if value_labels is not None
                    else [f"$\\psi_{i}(x(t))$" for i in orders])
    fig, axes = new_figure(nrows=len(orders), figsize=(7.0, 2.9 * len(orders)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, i, ylabel in zip(axes, orders, value_labels):
        for j, (r, label) in enumerate(zip(results, labels)):
            values = np.asarray(r.psi, float)[i]
            end = ("" if getattr(r, "feasible", True)
                   else f", QP infeasible at t = {r.infeasible_time:.1f} {time_unit}")
            ax.plot(r.t, values, color=_COLORS[(j + 1) % len(_COLORS)], lw=1.8,
                    label=f"{label} (min {np.min(values):.3g}{end})")
        ax.axhline(0.0, color="0.3", lw=0.8, ls=":")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel(f"t ({time_unit})")
    if title:
        fig.suptitle(title, fontsize=11)
    if path is not None:
        save_figure(fig, path)
    return fig


def _cell(value, fmt):
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return format(value, fmt) if fmt else str(value)


def format_table(rows, columns):
    """An aligned plain-text table.

    Args:
        rows: dicts.
        columns: (key, header, format spec) triples; a missing or None value
            prints "-", booleans print "yes"/"no".

    Returns:
        The table as one string (header, rule, one line per row).
    """
    cells = [[_cell(row.get(key), fmt) for key, _, fmt in columns] for row in rows]
    headers = [header for _, header, _ in columns]
    widths = [max([len(h)] + [len(c[j]) for c in cells]) for j, h in enumerate(headers)]
    lines = [headers, ["-" * w for w in widths], *cells]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(line, widths)).rstrip()
                     for line in lines)


# --- robot navigation (the paper's Fig. 3) -----------------------------------

__all__ += ["RobotPath", "plot_robot_paths"]

_PATH_COLORS = ("black", "tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange",
                "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")


@dataclass
class RobotPath:
    """One x-y trajectory in a robot navigation plot.

    Attributes:
        label: the legend text, or None for no legend entry.
        xy: (N, >= 2) positions (x, y) in m; further columns are ignored, so
            a RobotResult's `x` can be passed as it is.
        feasible: False if the run ended at an infeasible QP; its last point
            is then marked with a red cross ("QP infeasible, stopped here").
        stopped: True if the robot came to rest (v = 0) before the end of the
            run; its last point is marked with a square.
        color: a matplotlib colour, or None to take the next one of a cycle.
        linestyle: a matplotlib line style.
        linewidth: the line width (wider lines under narrower ones show
            paths that coincide).
    """

    label: str | None
    xy: np.ndarray
    feasible: bool = True
    stopped: bool = False
    color: str | None = None
    linestyle: str = "-"
    linewidth: float = 1.6


def _robot_xy(run):
    xy = np.asarray(run.xy, float)
    if xy.size == 0:
        return np.empty((0, 2))
    if xy.ndim != 2 or xy.shape[1] < 2:
        raise ValueError(f"run {run.label!r}: xy has shape {xy.shape}, expected (N, >= 2)")
    return xy


def plot_robot_paths(runs, *, title, obstacles, destinations, start=None,
                     obstacle_colors=None, style_key=None, legend_columns=1, xlim=None,
                     ylim=None, figsize=None, path=None):
    """Robot trajectories in the plane around circular obstacles (Fig. 3).

    Each obstacle is drawn twice: its barrier radius r (solid, the circle
    b = 0 of the HOCBF) and its actual size (dashed; r - 1 unless given).
    Starts are marked with a triangle, destinations with stars; a run whose
    QP became infeasible ends in a red cross, a run that came to rest ends
    in a square. The axes have equal aspect and are in metres.

    Args:
        runs: RobotPath objects.
        title: the figure title.
        obstacles: (xo, yo, r) or (xo, yo, r, r_actual) tuples.
        destinations: (xd, yd) tuples.
        start: (x, y) of a common start, or None to mark each run's first point.
        obstacle_colors: one colour per obstacle (default grey).
        style_key: (linestyle, text) pairs explained in the legend with grey
            lines (e.g. what solid and dashed mean), or None.
        legend_columns: columns of the legend.
        xlim, ylim: axis limits, or None to fit the data.
        figsize: the figure size in inches; None sizes it to the data's aspect.
        path: where to save, or None.

    Returns:
        The Figure.
    """
    runs, obstacles = list(runs), [tuple(float(v) for v in o) for o in obstacles]
    destinations = [tuple(float(v) for v in d) for d in destinations]
    if not runs:
        raise ValueError("plot_robot_paths needs at least one run")
    for o in obstacles:
        if len(o) not in (3, 4) or not o[2] > 0:
            raise ValueError(f"obstacle {o!r} must be (xo, yo, r) or (xo, yo, r, r_actual), r > 0")
    if obstacle_colors is not None and len(obstacle_colors) != len(obstacles):
        raise ValueError(f"{len(obstacle_colors)} obstacle colours for {len(obstacles)} obstacles")
    paths = [_robot_xy(run) for run in runs]
    if figsize is None:
        pts = np.vstack([xy[:, :2] for xy in paths] + [np.array(destinations).reshape(-1, 2)]
                        + [np.array([[o[0] - o[2], o[1] - o[2]], [o[0] + o[2], o[1] + o[2]]])
                           for o in obstacles])
        span_x = (xlim[1] - xlim[0]) if xlim is not None else np.ptp(pts[:, 0]) + 4.0
        span_y = (ylim[1] - ylim[0]) if ylim is not None else np.ptp(pts[:, 1]) + 4.0
        width = 6.5
        figsize = (width + 4.0, float(np.clip(width * span_y / span_x + 1.4, 3.5, 10.0)))
    fig, ax = new_figure(figsize=figsize)
    theta = np.linspace(0.0, 2.0 * np.pi, 361)
    for j, o in enumerate(obstacles):
        xo, yo, r = o[:3]
        actual = o[3] if len(o) == 4 else r - 1.0
        color = obstacle_colors[j] if obstacle_colors is not None else "0.35"
        ax.plot(xo + r * np.cos(theta), yo + r * np.sin(theta), "-", color=color, lw=1.3,
                label="barrier radius r (b = 0)" if j == 0 else None)
        if actual > 0:
            ax.fill(xo + actual * np.cos(theta), yo + actual * np.sin(theta),
                    color=color, alpha=0.08, lw=0)
            ax.plot(xo + actual * np.cos(theta), yo + actual * np.sin(theta), "--",
                    color=color, lw=1.0, label="actual obstacle size" if j == 0 else None)
    marked = {"infeasible": False, "stopped": False}
    run_handles, marker_handles = [], []
    for i, (run, xy) in enumerate(zip(runs, paths)):
        color = run.color or _PATH_COLORS[i % len(_PATH_COLORS)]
        z = 3.0 - i / len(runs)  # the first run on top
        if run.label is not None:  # the legend shows a solid line in the run's colour
            run_handles += ax.plot([], [], "-", color=color, lw=max(1.8, run.linewidth),
                                   label=run.label)
        if len(xy) == 0:
            continue
        ax.plot(xy[:, 0], xy[:, 1], linestyle=run.linestyle, color=color, lw=run.linewidth,
                zorder=z)
        if start is None:
            ax.plot(*xy[0, :2], "^", color=color, ms=7, zorder=z)
        if not run.feasible:
            marker_handles += ax.plot(
                *xy[-1, :2], "X", color="red", mec="black", mew=0.6, ms=11, zorder=5,
                label=None if marked["infeasible"] else "QP infeasible (run stops here)")
            marked["infeasible"] = True
        elif run.stopped:
            marker_handles += ax.plot(
                *xy[-1, :2], "s", color=color, mec="black", mew=0.6, ms=7, zorder=z + 2,
                label=None if marked["stopped"] else "came to rest (v = 0)")
            marked["stopped"] = True
    if start is not None:
        ax.plot(*start, "^", color="black", ms=9, label="start", zorder=6)
    for j, d in enumerate(destinations):
        ax.plot(*d, "*", color="gold", mec="black", mew=0.7, ms=13, zorder=6,
                label="destination" if j == 0 else None)
    key_handles = [ax.plot([], [], linestyle=style, color="0.4", lw=1.6, label=text)[0]
                   for style, text in style_key or ()]
    ax.set_aspect("equal", adjustable="box")
    if xlim is not None:
        ax.set_xlim(*xlim)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    first = run_handles + key_handles + marker_handles
    handles = first + [h for h in handles if h not in first]
    ax.legend(handles=[h for h in handles if not h.get_label().startswith("_")], fontsize=7,
              ncols=legend_columns, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.suptitle(title, fontsize=10)
    if path is not None:
        save_figure(fig, path)
    return fig
