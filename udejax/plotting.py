"""Matplotlib figures of a rollout. Time is on the horizontal axis throughout."""

from __future__ import annotations

import math

import jax
import numpy as np

from ._simulate import simulate
from .analysis import AXES
from .metrics import contact_events, contact_phase, free_rms_error, in_contact
from .plant import HalfSpace
from .tune import PARAMETERS

__all__ = ["plot_trajectory", "wall_exit", "plot_convergence", "parameter_lines", "plot_before_after",
           "plot_filter_maps"]


def plot_trajectory(traj, scenario, title: str | None = None):
    """A 2×3 overview of one rollout against the paper's wall; returns the
    matplotlib Figure.

    ``traj``: a Trajectory of one rollout (no batch axes), of which are read
    ``t (N,)`` [s], ``x, xd, e (N, 2)`` [m], ``f, F (N, 2)`` [N], ``tau
    (N, 2)`` [N m] and ``diverged``. ``scenario``: the Scenario it ran, of
    which only ``wall.position`` [m] is read.

    Panels: (a) the path in the plane against the wall and x_d (one lap of
    it); (b) x1 and x2 against x_d; (c) the tracking error e [mm] over free
    motion, outside every contact phase (``udejax.metrics.contact_phase``),
    with the phases shaded, its RMS that of ``free_rms_error`` and the
    first wall exit's e1 annotated; (d) the contact force; (e) the
    Cartesian control F; (f) the joint torques τ. The references x_d are
    drawn thin and dashed above the arm's wider, paler curves.
    """
    import matplotlib.pyplot as plt

    t = np.asarray(traj.t)
    x, xd = np.asarray(traj.x), np.asarray(traj.xd)
    f, F, tau = np.asarray(traj.f), np.asarray(traj.F), np.asarray(traj.tau)
    xw = float(scenario.wall.position)

    # The arm tracks x_d to a fraction of a millimetre off the wall: drawn
    # under the arm's curve, x_d would vanish (x_d2 under x_2). So x_d goes
    # on top, thin and dashed, and the arm's curve below it, wide and pale.
    arm = dict(lw=3.0, alpha=0.45, zorder=2)
    ref = dict(lw=1.4, ls="--", dashes=(5, 3), zorder=3)

    fig, ax = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    a = ax[0, 0]
    # x_d goes round its path once per period; drawn lap over lap, the
    # dashes of one lap fall into the gaps of the next and it looks solid.
    a.plot(*_one_lap(xd[:, 0], xd[:, 1]), color="k", label="$x_d$", **ref)
    a.plot(x[:, 0], x[:, 1], color="tab:blue", label="$x$", **arm)
    a.axvline(xw, color="tab:red", lw=2, label="wall")
    a.axvspan(xw, max(xw, xd[:, 0].max()) + 0.02, color="tab:red", alpha=0.1)
    a.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", title="(a) path", aspect="equal")
    a.legend(loc="lower left")

    a = ax[0, 1]
    for i, c in enumerate(("tab:blue", "tab:orange")):
        a.plot(t, xd[:, i], color=_darker(c), label=f"$x_{{d{i + 1}}}$", **ref)
        a.plot(t, x[:, i], color=c, label=f"$x_{i + 1}$", **arm)
    a.axhline(xw, color="tab:red", lw=0.8, ls=":")
    a.set(xlabel="t [s]", ylabel="position [m]", title="(b) positions")
    lo, hi = a.get_ylim()
    a.set_ylim(lo, hi + 0.3 * (hi - lo))  # room for the legend above the curves
    a.legend(ncol=4, loc="upper center", fontsize=9)

    _draw_free_error(ax[0, 2], traj, xw)

    a = ax[1, 0]
    a.plot(t, f[:, 0], label="$f_1$ (normal)")
    a.plot(t, f[:, 1], label="$f_2$ (friction)")
    a.set(xlabel="t [s]", ylabel="force [N]", title="(d) contact force on the arm")
    a.legend()

    a = ax[1, 1]
    a.plot(t, F[:, 0], label="$F_1$")
    a.plot(t, F[:, 1], label="$F_2$")
    a.set(xlabel="t [s]", ylabel="force [N]", title="(e) control input F")
    a.legend()

    a = ax[1, 2]
    a.plot(t, tau[:, 0], label=r"$\tau_1$")
    a.plot(t, tau[:, 1], label=r"$\tau_2$")
    a.set(xlabel="t [s]", ylabel="torque [N m]", title=r"(f) joint torques $\tau = J^T F$")
    a.legend()

    for a in ax.flat:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def _draw_free_error(a, traj, xw: float, settled: float = 1e-4):
    """Panel (c) of ``plot_trajectory`` on the axes ``a``: e [mm] outside
    every contact phase, the phases shaded, the first exit annotated.

    Masking only the samples with f ≠ 0 would leave the millisecond flights
    of an impact's bounces drawn: strokes of a few millimetres where the arm
    is off the wall while x_d1 is still beyond it, which read as tracking
    error. Whole contact phases are hidden instead, the samples that
    ``free_rms_error`` leaves out; what remains is free motion, whose
    largest error is the one the arm carries out of the wall at an exit.
    ``xw`` [m]: the wall's position. ``settled`` [m]: the |e1| the
    annotation says the error falls under after the exit."""
    t, e = np.asarray(traj.t), 1e3 * np.asarray(traj.e)
    inside, phases = _contact_phases(traj)
    rms = 1e3 * np.asarray(free_rms_error(traj))
    for i, c in enumerate(("tab:blue", "tab:orange")):
        a.plot(t, np.where(inside, np.nan, e[:, i]), color=c, lw=1.3,
               label=f"$e_{i + 1}$ (RMS {rms[i]:.2f} mm)")
    for j, (start, end) in enumerate(phases):
        a.axvspan(start, end, color="tab:red", alpha=0.12, lw=0,
                  label="contact phase (hidden)" if j == 0 else None)
    exit_ = wall_exit(traj, settled)
    if exit_ is not None:
        k, t_exit, e1 = exit_["index"], exit_["t"], 1e3 * exit_["e1"]
        beyond = 1e3 * (float(np.asarray(traj.xd)[k, 0]) - xw)
        lines = [f"wall exit, t = {t_exit:.3f} s: the arm leaves",
                 f"the wall with $x_{{d1}}$ {beyond:.2f} mm beyond it," if beyond > 0 else "the wall with",
                 f"$e_1$ = {e1:.2f} mm; " + (f"under {1e3 * settled:g} mm from {exit_['settled']:.2f} s"
                                            if exit_["settled"] is not None else
                                            f"not under {1e3 * settled:g} mm before the next contact")]
        others = 1e3 * exit_["all_e1"]
        if others.size > 1:
            # Alike when every exit's e1 rounds to the first's, as printed.
            lines.append(f"(alike at all {others.size} exits)" if np.all(np.round(others, 2) == round(e1, 2))
                         else f"($e_1$ from {others.min():.2f} to {others.max():.2f} mm over "
                              f"{others.size} exits)")
        a.plot([t_exit], [e1], "o", color="tab:blue", ms=5)
        # The note on the side of the exit with more room and the legend in
        # the lower corner on that side, so that neither hides the exit. The
        # note is about half the panel wide: its centre stays within the
        # middle half, so that it does not run off the panel.
        lo, hi = a.get_xlim()
        where = (t_exit - lo) / (hi - lo)
        right = where < 0.5
        centre = float(np.clip(where + (0.32 if right else -0.32), 0.27, 0.73))
        a.annotate("\n".join(lines), (t_exit, e1), xytext=(centre, 0.3), textcoords="axes fraction",
                   ha="center", multialignment="left",
                   fontsize=8.5, arrowprops=dict(arrowstyle="->", color="0.3", lw=0.8),
                   bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.7"))
        corner = "lower right" if right else "lower left"
    else:
        corner = "lower right"
    a.axhline(0.0, color="0.5", lw=0.6)
    a.set(xlabel="t [s]", ylabel="error $e = x - x_d$ [mm]",
          title="(c) tracking error outside contact phases")
    a.legend(loc=corner, fontsize=9)


def _contact_phases(traj):
    """``(inside, phases)``: ``inside (N,)`` bool, the samples within a
    contact phase (the wall pushes, or the arm is in one of an impact's
    millisecond flights), the samples ``free_rms_error`` leaves out; and
    ``phases``, each phase's ``(entry, exit)`` times [s]."""
    inside = np.asarray(contact_phase(traj)[0]) | np.asarray(in_contact(traj))
    entry, leave = (np.asarray(v) for v in contact_events(traj))
    t = np.asarray(traj.t)
    starts, ends = list(t[entry]), list(t[leave])
    ends += [t[-1]] * (len(starts) - len(ends))  # a phase still open at the end of the run
    return inside, list(zip(starts, ends))


def wall_exit(traj, settled: float = 1e-4) -> dict | None:
    """The first wall exit (``contact_events``) of one concrete trajectory,
    or None if the arm never leaves the wall.

    A dict of its sample ``index``, its time ``t`` [s], e1 there ``e1`` [m],
    the time ``settled`` [s] from which |e1| stays under ``settled`` [m] up
    to the next contact phase (None if it does not get there before it) and
    ``all_e1`` ``(n_exits,)`` [m], e1 at every exit. The arm leaves the wall
    while x_d1 is still beyond it, so the exit carries the largest error of
    free motion (the paper's scenario: -8.36 mm at t = 2.363 s); this says
    how large and how long. What ``plot_trajectory``'s panel (c) annotates, for a report to print
    beside it. NumPy, not traced, one trajectory (no batch axes).
    """
    t, e1 = np.asarray(traj.t), np.asarray(traj.e)[:, 0]
    entry, leave = (np.asarray(v) for v in contact_events(traj))
    if not leave.any():
        return None
    k = int(np.argmax(leave))
    # Up to the next entry: there x_d1 is beyond the wall again, and the
    # error is the wall's doing, not the exit's.
    later = np.flatnonzero(entry[k:])
    stop = k + int(later[0]) if later.size else len(t)
    big = np.flatnonzero(np.abs(e1[k:stop]) >= settled)
    last = k + (int(big[-1]) + 1 if big.size else 0)
    return dict(index=k, t=float(t[k]), e1=float(e1[k]), settled=float(t[last]) if last < stop else None,
                all_e1=e1[leave])


def _one_lap(x, y):
    """``(x, y)``, each ``(N,)``, cut after the sample where the path first
    comes back to its start once it has been away (all of it if it never
    does).

    "Back" is within a millimetre's fraction of the path's size, or within
    a step and a half of the path's sampling, whichever is wider, so that a
    coarsely sampled lap is not missed; then up to the nearest sample."""
    d = np.hypot(x - x[0], y - y[0])
    span = float(np.nanmax(d)) if d.size and np.isfinite(d).any() else 0.0
    if span == 0.0:
        return x, y
    step = float(np.nanmax(np.hypot(np.diff(x), np.diff(y)))) if d.size > 1 else 0.0
    near = d <= max(1e-3 * span, 1.5 * step)
    away = np.flatnonzero(d > 0.5 * span)  # it must have gone round, not just started
    back = np.flatnonzero(near[away[0]:]) if away.size else np.array([], int)
    if not back.size:
        return x, y
    k = int(away[0] + back[0])
    while k + 1 < d.size and d[k + 1] < d[k]:  # on to the sample nearest the start
        k += 1
    return x[:k + 1], y[:k + 1]


def _darker(color, by: float = 0.55):
    """``color`` (any matplotlib colour) as an RGB tuple scaled by ``by``."""
    from matplotlib.colors import to_rgb

    return tuple(by * c for c in to_rgb(color))


# ------------------------------------------------------------ tuning


def plot_convergence(result, grid_cost: float | None = None):
    """J per iteration for every start, the best so far, the paper's J (and
    the grid's best); returns the matplotlib Figure.

    ``result``: a ``udejax.tune.TuningResult``, of which its ``history`` is
    drawn. ``grid_cost``: the grid search's best J [-], drawn as a line
    (None: no line).

    Iterates with a non-zero Theorem 1 penalty are marked with a cross: the
    best-so-far line passes over them even where their J is lower, since a
    certified iterate is preferred to any uncertified one."""
    import matplotlib.pyplot as plt

    costs = np.asarray(result.history["costs"], float)
    # None (a run saved before iterates were marked) counts as certified: no mark.
    certified = np.array([[c is not False for c in row] for row in
                          result.history.get("certified", [[None] * costs.shape[1]] * costs.shape[0])])
    it = np.arange(costs.shape[0])
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for k in range(costs.shape[1]):
        line, = ax.plot(it, costs[:, k], lw=1, alpha=0.7, label=f"start {k}")
        off = ~certified[:, k]
        ax.plot(it[off], costs[off, k], "x", color=line.get_color(), ms=6, mew=1.5)
    if (~certified).any():
        ax.plot([], [], "x", color="0.3", ms=6, mew=1.5,
                label="not certified (Theorem 1 penalty > 0)")
    ax.plot(it, result.history["best"], "k", lw=2, label="best so far (certified first)")
    ax.axhline(result.initial_cost, color="tab:red", ls="--", lw=1, label="paper's schedule")
    if grid_cost is not None:
        ax.axhline(grid_cost, color="tab:green", ls=":", lw=1.5, label="grid search best")
    ax.set(xlabel="iteration", ylabel="J", yscale="log",
           title=f"Tuning {result.target}: {', '.join(result.tune)} (T = {result.horizon:g} s)")
    ax.grid(alpha=0.3, which="both")
    _label_log_axis(ax)
    ax.legend(fontsize=8)
    return fig


# Tick series per decade, coarse to fine, for ``_label_log_axis``.
_TICK_SERIES = ((1.0, 2.0, 5.0), (1.0, 1.5, 2.0, 3.0, 5.0, 7.0),
               (1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0),
               tuple(1.0 + 0.1 * k for k in range(90)))


def _label_log_axis(ax, least: int = 3, room: float = 1 / 20) -> None:
    """Label the logarithmic y axis of ``ax`` with plain numbers where its
    lines lie.

    Left to matplotlib, a J axis from 0.9 to 12 labels 1 and 10 alone, or
    2 x 10^0-style minor labels: nothing between 1 and 2, where the costs
    lie. Here the 1-2-5 ticks label the whole axis, and the coarsest series
    of ``_TICK_SERIES`` that puts ``least`` ticks in the lines' bulk (10th to
    90th percentile) adds its ticks there, each at least ``room`` of the
    axis' (log) length from the others."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    lo, hi = sorted(ax.get_ylim())
    values = np.concatenate([np.asarray(line.get_ydata(), float).ravel() for line in ax.get_lines()] + [[]])
    values = values[np.isfinite(values) & (values > 0)]
    if lo <= 0 or not values.size:
        return
    bulk = np.percentile(values, [10, 90])

    def ticks(subs, a, b):
        return [m * 10.0**d for d in range(math.floor(math.log10(a)), math.ceil(math.log10(b)) + 1)
                for m in subs if a <= m * 10.0**d <= b]

    level = next((k for k, subs in enumerate(_TICK_SERIES) if len(ticks(subs, *bulk)) >= least),
                 len(_TICK_SERIES) - 1)
    kept, gap = [], room * math.log10(hi / lo)
    for k in sorted({0, level}):  # coarse ticks first, then finer ones in the bulk
        for v in ticks(_TICK_SERIES[k], *((lo, hi) if k == 0 else bulk)):
            if all(abs(math.log10(v / w)) >= gap for w in kept):
                kept.append(v)
    if len(kept) < 2:  # a sliver of a decade: matplotlib's own linear ticks label it
        return
    ax.yaxis.set_major_locator(FixedLocator(sorted(kept)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


_SCHEDULE_UNITS = {"Kd": "N/m", "Cd": "N s/m"}  # of a tuned schedule's value


def parameter_lines(result) -> list:
    """The before/after box of a ``udejax.tune.TuningResult``, as a list of
    str: each schedule parameter and α with its unit, and J [-]."""

    joint = result.target not in _SCHEDULE_UNITS  # "Kd+Cd": a dict of parameters per schedule
    lines = []
    for name in (tuple(_SCHEDULE_UNITS) if joint else (result.target,)):
        unit = _SCHEDULE_UNITS[name]
        units = dict(amplitude=unit, frequency="rad/s", offset=unit, phase="rad")
        before, after = ((p[name] if joint else p) for p in (result.initial_params, result.params))
        prefix = f"{name} " if joint else ""
        if "values" in after:  # a spline: its knots' range, not one number per parameter
            v = np.asarray(after["values"])
            lines.append(f"{name} [{unit}]: spline, {v.size} knots in [{v.min():.4g}, {v.max():.4g}]")
            continue
        lines += [f"{prefix}{k} [{units[k]}]: paper {before[k]:.4g} -> tuned {after[k]:.4g}"
                  for k in PARAMETERS]
    if getattr(result, "filter_T", None) is not None:
        lines.append(f"filter T [s]: paper {result.initial_filter_T:.4g} -> tuned {result.filter_T:.4g}")
    return lines + [f"J [-]: {result.initial_cost:.4g} -> {result.final_cost:.4g}",
                    f"certified: {result.stability['feasible']} (alpha in "
                    f"[{result.stability['alpha_min']:.3g}, {result.stability['alpha_max']:.3g}] 1/s)"]


def _surface_frame(wall, m: int):
    """``(n, offset)`` of the paper's wall or a half-space: its unit normal
    ``(m,)`` into the solid and where it lies along it [m]."""
    if isinstance(wall, HalfSpace):
        return np.asarray(wall.normal), float(wall.offset)
    return np.eye(m)[0], float(wall.position)


def plot_before_after(result):
    """The starting schedule against the tuned one (one rollout each) on
    the scenario tuned: the position along the surface's normal, the
    noncontact errors along and across it, the normal force and the
    schedules. On the paper's wall these are x1, e1, e2 and f1. ``result``:
    a ``udejax.tune.TuningResult``; returns the matplotlib Figure."""
    import matplotlib.pyplot as plt

    base = result.base()
    runs = {"paper": base, "tuned": base.replace(**result.replacements())}
    names = list(result.schedules())
    right = ax_twin = None
    n, offset = _surface_frame(base.wall, base.arm.task_dim)
    fig, ax = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    for label, s in runs.items():
        tr = simulate(s)
        t, x, e, f = (np.asarray(v) for v in (tr.t, tr.x, tr.e, tr.f))
        free = ~np.asarray(in_contact(tr))
        e_n = e @ n
        e_t = e - e_n[:, None] * n
        # Across the surface: the signed e2 on the paper's plane, else its size.
        e_t = e_t[:, 1] if e.shape[1] == 2 else np.linalg.norm(e_t, axis=1)
        ax[0, 0].plot(t, x @ n, label=f"$n\\cdot x$ {label}")
        ax[0, 1].plot(t, np.where(free, e_n, np.nan) * 1e3, label=label)
        ax[0, 2].plot(t, np.where(free, e_t, np.nan) * 1e3, label=label)
        ax[1, 0].plot(t, f @ n, label=label)
        ax[1, 1].plot(t, np.asarray(jax.vmap(getattr(s, names[0]))(tr.t)), label=f"{names[0]} {label}")
        if len(names) > 1:  # C_d on its own axis: another unit
            ax_twin = ax[1, 1].twinx() if ax_twin is None else ax_twin
            right = ax_twin.plot(t, np.asarray(jax.vmap(getattr(s, names[1]))(tr.t)), "--",
                                 label=f"{names[1]} {label}")
    ax[0, 0].plot(t, np.asarray(tr.xd) @ n, "k--", lw=0.8, label="$n\\cdot x_d$")
    ax[0, 0].axhline(offset, color="tab:red", lw=1.5, label="surface")
    ax[0, 0].set(ylim=(offset - 0.03, offset + 0.01), xlabel="t [s]", ylabel="$n\\cdot x$ [m]",
                 title="(a) position along the normal ($x_1$ at the paper's wall)")
    ax[0, 1].set(xlabel="t [s]", ylabel="$n\\cdot e$ [mm]", title="(b) error along the normal, noncontact")
    across = "$e_2$" if base.arm.task_dim == 2 else "$|e_t|$"
    ax[0, 2].set(xlabel="t [s]", ylabel=f"{across} [mm]", title=f"(c) {across} across the normal, noncontact")
    ax[1, 0].set(xlabel="t [s]", ylabel="$f\\cdot n$ [N]", title="(d) normal contact force")
    ax[1, 1].set(xlabel="t [s]", ylabel=f"{names[0]} [{_SCHEDULE_UNITS[names[0]]}]",
                 title="(e) " + " and ".join(f"{n}(t)" for n in names))
    if right is not None:
        ax_twin.set(ylabel=f"{names[1]} [{_SCHEDULE_UNITS[names[1]]}] (dashed)")
        ax_twin.legend(fontsize=8, loc="lower right")
    a = ax[1, 2]
    a.axis("off")
    a.text(0.0, 0.9, "\n".join(parameter_lines(result)), va="top", family="monospace", fontsize=9)
    for a in ax.flat[:5]:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return fig


# ------------------------------------------------------------ filter maps


_BOUNDARY = "deepskyblue"  # colour of the linear model's stability boundary


def _cell_edges(values):
    """Edges of log-spaced cells centred on ``values`` (geometric midpoints)."""
    v = np.log(np.asarray(values, float))
    if v.size == 1:
        return np.exp(v + np.array([-0.5, 0.5]))
    mid = 0.5 * (v[1:] + v[:-1])
    return np.exp(np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]]))


def plot_filter_maps(maps, titles=None, marks=None, damping: float | None = 0.15):
    """Chatter and tracking heatmaps of ``FilterMap``s, one row per map.

    Left: ``rebounds`` (re-strikes of the wall per contact phase after the
    impact transient; white where the contact settles, grey where the arm
    does not hold the wall). Right: the tracking error outside the contact
    phases, ‖RMS e‖ [mm] of ``free_rms_error``. Black: the rollout diverged. Lines: where the linearised
    contact loop loses stability (growth = 0), solid for the two-axis model,
    dashed for the normal axis alone; dotted where the same loop off the
    wall does (free_growth = 0); dash-dotted where the least-damped mode in
    contact has the damping ratio ``damping`` (None: no such line); the
    default 0.15 is the margin the filter guide asks for (every simulated
    contact with ζ above it settled).
    ``titles``: one string per map. ``marks``: per map, a list of
    ``(x, y, label)`` points to mark (the paper's settings). Both axes are
    logarithmic. Returns the matplotlib Figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, LogNorm
    from matplotlib.patches import Patch


    maps = list(maps)
    titles = titles or [""] * len(maps)
    marks = marks or [[] for _ in maps]
    fig, axes = plt.subplots(len(maps), 2, figsize=(13, 4.8 * len(maps) + 0.8), squeeze=False,
                             layout="constrained")
    black, grey = ListedColormap(["black"]), ListedColormap(["0.7"])
    # YlOrRd without its palest third, so that one re-strike is not mistaken
    # for the white of a settled contact.
    chatter_cmap = ListedColormap(plt.get_cmap("YlOrRd")(np.linspace(0.35, 1.0, 256)))
    for row, (m, title, pts) in enumerate(zip(maps, titles, marks)):
        xe, ye = _cell_edges(m.x_values), _cell_edges(m.y_values)
        xc, yc = np.meshgrid(m.x_values, m.y_values)
        div = np.where(m.diverged, 1.0, np.nan)
        lost = np.where(m.no_contact, 1.0, np.nan)
        chat = np.where(m.diverged | (m.rebounds <= 0), np.nan, m.rebounds)
        track = np.where(m.diverged, np.nan, np.linalg.norm(m.rms_error, axis=-1) * 1e3)
        panels = (
            (chat, chatter_cmap, "re-strikes per contact phase (after 0.1 s)", "chatter"),
            (track, "viridis", "free-motion ‖RMS e‖ [mm]", "tracking"),
        )
        for col, (data, cmap, clabel, what) in enumerate(panels):
            ax = axes[row, col]
            ax.set_facecolor("white")
            finite = data[np.isfinite(data)]
            if finite.size:
                lo, hi = float(finite.min()), float(finite.max())
                norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
                pc = ax.pcolormesh(xe, ye, data, cmap=cmap, norm=norm, shading="flat")
                fig.colorbar(pc, ax=ax, label=clabel)
            ax.pcolormesh(xe, ye, div, cmap=black, shading="flat")
            if col == 0:
                ax.pcolormesh(xe, ye, lost, cmap=grey, shading="flat")
            for field, level, style in (("growth", 0.0, "-"), ("normal_growth", 0.0, "--"),
                                        ("free_growth", 0.0, ":"), ("damping", damping, "-.")):
                g = getattr(m, field)
                if level is not None and np.nanmin(g) < level < np.nanmax(g) and min(m.shape) > 1:
                    ax.contour(xc, yc, g, levels=[level], colors=_BOUNDARY, linestyles=style,
                               linewidths=2.0 if style == "-" else 1.3)
            for x, y, label in pts:
                ax.plot([x], [y], marker="*", ms=15, mec="black", mfc="gold", ls="none")
                ax.annotate(label, (x, y), xytext=(6, 6), textcoords="offset points", fontsize=8,
                            bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8))
            ax.set(xscale="log", yscale="log",
                   xlabel=f"{AXES[m.x_name].label} [{AXES[m.x_name].unit}]",
                   ylabel=f"{AXES[m.y_name].label} [{AXES[m.y_name].unit}]",
                   title=f"{title}: {what}" if title else what)
    handles = [Patch(fc="white", ec="0.6", label="settles (0 re-strikes)"),
               Patch(fc="0.7", label="does not hold the wall"), Patch(fc="black", label="diverged"),
               plt.Line2D([], [], color=_BOUNDARY, lw=2,
                          label="linear model: loop in contact loses stability"),
               plt.Line2D([], [], color=_BOUNDARY, lw=1.3, ls="--", label="same, normal axis alone"),
               plt.Line2D([], [], color=_BOUNDARY, lw=1.3, ls=":", label="same loop off the wall")]
    if damping is not None:
        handles.append(plt.Line2D([], [], color=_BOUNDARY, lw=1.3, ls="-.",
                                  label=f"contact-mode damping ratio ζ = {damping:g}"))
    handles.append(plt.Line2D([], [], marker="*", ms=12, mec="black", mfc="gold", ls="none",
                              label="the paper's settings"))
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=9)
    return fig
