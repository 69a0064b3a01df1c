"""Matplotlib figures of a rollout. Time is on the horizontal axis throughout."""

from __future__ import annotations

import numpy as np

from ._metrics import in_contact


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
    the grid's best); returns the matplotlib Figure."""
    import matplotlib.pyplot as plt

    costs = np.asarray(result.history["costs"], float)
    it = np.arange(costs.shape[0])
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for k in range(costs.shape[1]):
        ax.plot(it, costs[:, k], lw=1, alpha=0.7, label=f"start {k}")
    ax.plot(it, result.history["best"], "k", lw=2, label="best so far (certified)")
    ax.axhline(result.initial_cost, color="tab:red", ls="--", lw=1, label="paper's schedule")
    if grid_cost is not None:
        ax.axhline(grid_cost, color="tab:green", ls=":", lw=1.5, label="grid search best")
    ax.set(xlabel="iteration", ylabel="J", yscale="log",
           title=f"Tuning {result.target}: {', '.join(result.tune)} (T = {result.horizon:g} s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig


def plot_before_after(result):
    """The paper's schedule against the tuned one (one rollout each): x1 at
    the wall, the noncontact errors, the normal force and the schedules."""
    import matplotlib.pyplot as plt

    import jax

    from ._scenario import paper_scenario
    from ._simulate import simulate
    from ._tuning import PARAMETERS

    base = paper_scenario(t_final=result.horizon)
    runs = {"paper": base, "tuned": base.replace(**{result.target: result.schedule()})}
    fig, ax = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    for label, s in runs.items():
        tr = simulate(s)
        t, x, e, f = (np.asarray(v) for v in (tr.t, tr.x, tr.e, tr.f))
        free = ~np.asarray(in_contact(tr))
        ax[0, 0].plot(t, x[:, 0], label=f"$x_1$ {label}")
        for i in range(2):
            ax[0, 1 + i].plot(t, np.where(free, e[:, i], np.nan) * 1e3, label=label)
        ax[1, 0].plot(t, f[:, 0], label=label)
        ax[1, 1].plot(t, np.asarray(jax.vmap(getattr(s, result.target))(tr.t)), label=label)
    ax[0, 0].plot(t, np.asarray(tr.xd[:, 0]), "k--", lw=0.8, label="$x_{d1}$")
    ax[0, 0].axhline(float(base.wall.position), color="tab:red", lw=1.5, label="wall")
    ax[0, 0].set(ylim=(float(base.wall.position) - 0.03, float(base.wall.position) + 0.01),
                 xlabel="t [s]", ylabel="$x_1$ [m]", title="(a) position at the wall")
    ax[0, 1].set(xlabel="t [s]", ylabel="$e_1$ [mm]", title="(b) $e_1$, noncontact phase")
    ax[0, 2].set(xlabel="t [s]", ylabel="$e_2$ [mm]", title="(c) $e_2$, noncontact phase")
    ax[1, 0].set(xlabel="t [s]", ylabel="$f_1$ [N]", title="(d) normal contact force")
    unit = "N/m" if result.target == "Kd" else "N s/m"
    ax[1, 1].set(xlabel="t [s]", ylabel=f"{result.target} [{unit}]", title=f"(e) {result.target}(t)")
    a = ax[1, 2]
    a.axis("off")
    lines = [f"{k}: paper {result.initial_params[k]:.4g} -> tuned {result.params[k]:.4g}"
             for k in PARAMETERS]
    lines += [f"J: {result.initial_cost:.4g} -> {result.final_cost:.4g}",
              f"certified: {result.stability['feasible']} "
              f"(alpha in [{result.stability['alpha_min']:.3g}, {result.stability['alpha_max']:.3g}])"]
    a.text(0.0, 0.9, "\n".join(lines), va="top", family="monospace", fontsize=9)
    for a in ax.flat[:5]:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return fig
