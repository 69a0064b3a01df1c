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
