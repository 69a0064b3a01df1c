"""Simulate the paper's Section IV-B scenario and draw it.

    python examples/quickstart.py [--out DIR] [--t-final S] [--refresh-committed]

Writes DIR/quickstart.png (default: the repository's out/) and prints a short
summary. ``--refresh-committed`` writes examples/figures/quickstart.png
instead, the figure the README shows.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import udejax as u  # imports JAX and matplotlib only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what the README shows


def main(out: str = OUT, t_final: float = 16.0) -> str:
    scenario = u.paper_scenario(t_final=t_final)
    start = time.perf_counter()
    traj = u.simulate(scenario)
    traj.x.block_until_ready()
    seconds = time.perf_counter() - start

    rms = 1e3 * np.asarray(u.noncontact_rms_error(traj))
    free_rms = 1e3 * np.asarray(u.metrics.free_rms_error(traj))
    print(f"simulated {t_final:g} s in {seconds:.2f} s (compilation included)")
    print(f"first contact at t = {float(u.metrics.first_contact_time(traj)):.3f} s")
    print(f"peak contact force {float(u.peak_contact_force(traj)):.3f} N, max wall deformation "
          f"{1e3 * float(u.metrics.max_wall_deformation(traj, scenario.wall)):.3f} mm")
    print(f"noncontact RMS error (every sample with f = 0) e1 = {rms[0]:.3f} mm, e2 = {rms[1]:.3f} mm")
    print(f"free-motion RMS error (outside contact phases, as drawn) e1 = {free_rms[0]:.3f} mm, "
          f"e2 = {free_rms[1]:.3f} mm")
    exit_ = first_exit(traj)
    if exit_ is not None:
        print(f"first wall exit at t = {exit_['t']:.3f} s with e1 = {exit_['e1']:.3f} mm; "
              f"|e1| < 0.1 mm from t = {exit_['settled']:.3f} s")
    if bool(traj.diverged):
        print("the rollout DIVERGED")

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "quickstart.png")
    fig = u.plotting.plot_trajectory(traj, scenario, title="UDE variable impedance control, Section IV-B")
    redraw_references(fig)
    redraw_error_panel(fig.axes[2], traj, free_rms, exit_)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return path


def contact_phases(traj):
    """``(inside (N,) bool, [(entry, exit), ...] [s])``: the samples within a
    contact phase (the wall pushes, or the arm is in one of an impact's
    millisecond flights) and each phase's interval."""
    inside = np.asarray(u.metrics.contact_phase(traj)[0]) | np.asarray(u.metrics.in_contact(traj))
    entry, leave = (np.asarray(v) for v in u.metrics.contact_events(traj))
    t = np.asarray(traj.t)
    starts, ends = list(t[entry]), list(t[leave])
    ends += [t[-1]] * (len(starts) - len(ends))  # a phase still open at the end of the run
    return inside, list(zip(starts, ends))


def first_exit(traj, settled=1e-4):
    """The first wall exit: its time [s], e1 there [mm] and the time [s] from
    which |e1| stays under ``settled`` [m] until the next contact phase;
    None if the arm never leaves the wall."""
    t, e1 = np.asarray(traj.t), np.asarray(traj.e)[:, 0]
    inside, _ = contact_phases(traj)
    leave = np.asarray(u.metrics.contact_events(traj)[1])
    if not leave.any():
        return None
    k = int(np.argmax(leave))
    # Up to the next phase: there the reference is beyond the wall again.
    following = np.flatnonzero(inside[k:])
    stop = k + (following[0] if following.size else len(t) - k)
    big = np.flatnonzero(np.abs(e1[k:stop]) >= settled)
    last = min(k + (big[-1] + 1 if big.size else 0), len(t) - 1)
    return dict(t=float(t[k]), e1=1e3 * float(e1[k]), settled=float(t[last]))


def redraw_references(fig):
    """Panels (a) and (b): draw the references x_d thin and dashed on top of
    the arm's wider, paler path, so that they stay visible where the arm
    tracks them to a fraction of a millimetre (x_d2 under x_2, x_d under the
    path off the wall)."""
    for a in fig.axes[:2]:
        for line in a.get_lines():
            label = line.get_label()
            if label.startswith("$x_d") or label.startswith("$x_{d"):
                line.set(lw=1.4, dashes=(5, 3), zorder=3, color=_darker(line.get_color()))
            elif label.startswith("$x"):
                line.set(lw=3.0, alpha=0.45, zorder=2)
    # The path's x_d goes round its circle once per period; drawn four times
    # over, the laps' dashes fall into each other's gaps and it looks solid.
    xd = next(ln for ln in fig.axes[0].get_lines() if ln.get_label() == "$x_d$")
    xd.set_data(*one_lap(np.asarray(xd.get_xdata()), np.asarray(xd.get_ydata())))
    a = fig.axes[1]
    lo, hi = a.get_ylim()
    a.set_ylim(lo, hi + 0.3 * (hi - lo))  # room for the legend above the curves
    a.legend(ncol=4, loc="upper center", fontsize=9)
    fig.axes[0].legend(loc="lower left")


def one_lap(x, y):
    """``(x, y)`` up to the sample where the path first comes back to its
    start (all of it if it never does)."""
    d = np.hypot(x - x[0], y - y[0])
    near = d <= 1e-3 * max(d.max(), 1e-12)
    away = np.flatnonzero(~near)
    back = np.flatnonzero(near[away[0]:]) if away.size else np.array([], int)
    end = away[0] + back[0] + 1 if back.size else len(x)
    return x[:end], y[:end]


def _darker(color, by=0.55):
    from matplotlib.colors import to_rgb

    return tuple(by * c for c in to_rgb(color))


def redraw_error_panel(a, traj, free_rms, exit_):
    """Panel (c) again, with every contact phase masked and shaded.

    The library's panel masks only the samples where the wall pushes on the
    arm (f ≠ 0), so the millisecond flights of an impact's bounces show as
    strokes of a few millimetres: there the arm is off the wall while x_d1 is
    already beyond it. Here whole contact phases are hidden, as in
    ``free_rms_error``; what remains is free motion, whose largest error is
    the one the arm carries out of the wall at each exit (annotated)."""
    t, e = np.asarray(traj.t), np.asarray(traj.e) * 1e3
    inside, phases = contact_phases(traj)
    a.cla()
    for i, c in enumerate(("tab:blue", "tab:orange")):
        a.plot(t, np.where(inside, np.nan, e[:, i]), color=c, lw=1.3,
               label=f"$e_{i + 1}$ (RMS {free_rms[i]:.2f} mm)")
    for j, (start, end) in enumerate(phases):
        a.axvspan(start, end, color="tab:red", alpha=0.12, lw=0,
                  label="contact phase (hidden)" if j == 0 else None)
    if exit_ is not None:
        a.plot([exit_["t"]], [exit_["e1"]], "o", color="tab:blue", ms=5)
        a.annotate(f"wall exit, t = {exit_['t']:.3f} s: the arm leaves\n"
                   f"the wall with $x_{{d1}}$ {-exit_['e1']:.2f} mm beyond it,\n"
                   f"$e_1$ = {exit_['e1']:.2f} mm; under 0.1 mm from {exit_['settled']:.2f} s\n"
                   "(alike at every exit)",
                   (exit_["t"], exit_["e1"]), xytext=(0.3, 0.3), textcoords="axes fraction",
                   fontsize=8.5, arrowprops=dict(arrowstyle="->", color="0.3", lw=0.8),
                   bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.7"))
    a.axhline(0.0, color="0.5", lw=0.6)
    a.set(xlabel="t [s]", ylabel="error $e = x - x_d$ [mm]",
          title="(c) tracking error outside contact phases")
    a.legend(loc="lower right", fontsize=9)
    a.grid(alpha=0.3)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=OUT, help="output folder (default: the repository's out/)")
    parser.add_argument("--t-final", type=float, default=16.0, help="horizon [s] (default: 16)")
    parser.add_argument("--refresh-committed", dest="out", action="store_const", const=COMMITTED,
                        help="write examples/figures/quickstart.png (committed, shown in the "
                             "README) instead of into --out")
    return parser


if __name__ == "__main__":
    args = build_parser().parse_args()
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    main(out=args.out, t_final=args.t_final)
