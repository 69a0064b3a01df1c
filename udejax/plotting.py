"""Matplotlib figures of a rollout. Time is on the horizontal axis throughout."""

from __future__ import annotations

import jax
import numpy as np

from ._filter_maps import AXES
from ._metrics import in_contact
from ._simulate import simulate
from ._tuning_names import PARAMETERS
from ._wall import HalfSpace


def plot_trajectory(traj, scenario, title: str | None = None):
    """A 2×3 overview of one rollout; returns the matplotlib Figure.

    Panels: the path in the plane against the wall and x_d; x1 and x2 against
    x_d; the tracking error in the noncontact phase; the contact force; the
    Cartesian control F; the joint torques τ.
    """
    import matplotlib.pyplot as plt

    t = np.asarray(traj.t)
    x, xd, e = np.asarray(traj.x), np.asarray(traj.xd), np.asarray(traj.e)
    f, F, tau = np.asarray(traj.f), np.asarray(traj.F), np.asarray(traj.tau)
    free = ~np.asarray(in_contact(traj))
    xw = float(scenario.wall.position)

    fig, ax = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(xd[:, 0], xd[:, 1], "k--", lw=1, label="$x_d$")
    a.plot(x[:, 0], x[:, 1], lw=1.5, label="$x$")
    a.axvline(xw, color="tab:red", lw=2, label="wall")
    a.axvspan(xw, max(xw, xd[:, 0].max()) + 0.02, color="tab:red", alpha=0.1)
    a.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", title="(a) path", aspect="equal")
    a.legend(loc="lower left")

    a = ax[0, 1]
    for i, c in enumerate(("tab:blue", "tab:orange")):
        a.plot(t, xd[:, i], "--", color=c, lw=1, label=f"$x_{{d{i + 1}}}$")
        a.plot(t, x[:, i], color=c, lw=1.5, label=f"$x_{i + 1}$")
    a.axhline(xw, color="tab:red", lw=0.8, ls=":")
    a.set(xlabel="t [s]", ylabel="position [m]", title="(b) positions")
    a.legend(ncol=2)

    a = ax[0, 2]
    masked = np.where(free[:, None], e, np.nan)
    a.plot(t, masked[:, 0] * 1e3, label="$e_1$")
    a.plot(t, masked[:, 1] * 1e3, label="$e_2$")
    a.set(xlabel="t [s]", ylabel="error [mm]", title="(c) tracking error, noncontact phase")
    a.legend()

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


# ------------------------------------------------------------ tuning


def plot_convergence(result, grid_cost: float | None = None):
    """J per iteration for every start, the best so far, the paper's J (and
    the grid's best); returns the matplotlib Figure.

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
    ax.legend(fontsize=8)
    return fig


_SCHEDULE_UNITS = {"Kd": "N/m", "Cd": "N s/m"}  # of a tuned schedule's value


def parameter_lines(result) -> list:
    """The before/after box: each schedule parameter and α with its unit, and J."""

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
    schedules. On the paper's wall these are x1, e1, e2 and f1."""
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
