"""Choosing the filter: chatter and tracking maps over bandwidth, wall and mismatch.

    python examples/filter_maps.py [--maps kw mismatch md] [--grid N] [--quick]
                                   [--out DIR] [--figures DIR] [--t-final S]
                                   [--refresh-committed]

Sweeps the paper's scenario (Section IV-B) over a 2-D grid per map, each map
ONE batched rollout (``udejax.analysis.filter_map``): the filter's time constant
(first-order T, Butterworth T1) against

- ``kw``: the wall stiffness k_w, 10 to 10⁴ N/m;
- ``mismatch``: M_x0,1 / M_x11, the nominal inertia along the wall's normal
  against the arm's true Cartesian inertia at first contact (0.15 / 2.52 =
  0.060 in the paper);
- ``md``: the target inertia M_d, the offset of (29) with its amplitude
  scaled alongside.

Each map is drawn as heatmaps of the chatter metric (``contact_chatter``'s
re-strikes) and the tracking error in free motion (``free_rms_error``: the
noncontact phase, without the flights of chatter), with the linearised contact
loop's stability boundary over them (``contact_stability``). Writes into OUT
(default: the repository's out/filter_maps) ``filter_map_<map>.png``, the
``.npz`` of every map, ``cells.csv`` (every grid cell) and ``summary.json``
(per map: timing, step, how often the prediction matches; and the paper's
own settings, each simulated once). ``--figures DIR`` puts the PNGs
elsewhere; ``--refresh-committed`` puts them into examples/figures, the
committed ones docs/filter_maps.md shows. ``--quick`` runs 6 × 6 grids.
``main(...)`` does the same from Python.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

import numpy as np

import udejax as u  # imports JAX and matplotlib only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "filter_maps")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what docs/filter_maps.md shows
DPI = 100
FILTERS = {"T": (1e-4, 1e-1), "T1": (1e-4, 1e0)}  # filter axes and their ranges [s]
PARAMETERS = {  # map name -> (axis, low, high)
    "kw": ("kw", 1e1, 1e4),
    "mismatch": ("mismatch", 1e-2, 1e0),
    "md": ("Md", 1e-4, 1e-1),
}
FILTER_TITLES = {"T": "first-order 1/(Ts + 1)", "T1": "Butterworth (32)"}


def paper_marks(y_name, mx11):
    """Per filter axis, the paper's own settings on a map with y axis ``y_name``."""
    y = {"kw": 1000.0, "mismatch": 0.15 / mx11, "Md": 0.001}[y_name]
    return {"T": [(0.01, y, "IV-B, C: T = 0.01 s")],
            "T1": [(0.001, y, "IV-D, E: T1 = 0.001 s"), (0.1, y, "IV-D: T1 = 0.1 s")]}


def paper_settings(t_final):
    """The paper's own filters, each as the paper runs it (label, Scenario)."""
    return [
        ("IV-B: first order T = 0.01 s", u.paper_scenario(t_final=t_final)),
        ("IV-D: Butterworth T1 = 0.1 s, x(0) = (0.9, 0.6) m",
         u.paper_scenario(t_final=t_final, filter=u.butterworth(0.1), x0=(0.9, 0.6))),
        ("IV-D: Butterworth T1 = 0.001 s, x(0) = (0.9, 0.6) m",
         u.paper_scenario(t_final=t_final, filter=u.butterworth(0.001), x0=(0.9, 0.6))),
        # From rest, as section_iv_cases' case E (which says why).
        ("IV-E: output feedback (17), Butterworth T1 = 0.001 s",
         u.paper_scenario(t_final=t_final, filter=u.butterworth(0.001), feedback="output",
                          start="rest")),
    ]


def check_paper_settings(t_final):
    """Simulate each of the paper's settings once; chatter metric and linear verdict."""
    rows = []
    for label, s in paper_settings(t_final):
        traj = u.simulate(s)
        ch = u.metrics.contact_chatter(traj)
        lin = u.analysis.contact_stability(s, u.analysis.contact_times(s))
        rms = 1e3 * np.asarray(u.metrics.free_rms_error(traj))
        rms_f0 = 1e3 * np.asarray(u.noncontact_rms_error(traj))
        rows.append(dict(
            setting=label, rebounds=float(ch.rebounds), ripple=float(ch.ripple),
            steady_contact_s=float(ch.steady_time),
            frequency_hz=float(ch.frequency), diverged=bool(ch.diverged),
            free_rms_e1_mm=float(rms[0]), free_rms_e2_mm=float(rms[1]),
            noncontact_rms_e1_mm=float(rms_f0[0]), noncontact_rms_e2_mm=float(rms_f0[1]),
            linear_stable=bool(lin.stable), linear_growth=float(lin.growth),
            linear_damping=float(lin.damping), linear_frequency_hz=float(lin.frequency)))
    return rows


# The contact-mode damping ratio the guide asks for (ζ > 0.15: every grid
# point above it settled); the figures draw it dash-dotted.
SAFE_DAMPING = 0.15


def map_stats(m):
    """What a map says, in numbers: counts, agreement, frequencies."""
    pred = m.predicted()
    stats = dict(x=m.x_name, y=m.y_name, shape=list(m.shape), rollouts=int(np.prod(m.shape)),
                 seconds=round(m.seconds, 2), dt=m.dt, t_final=m.t_final,
                 frozen_times=[round(float(t), 4) for t in m.times],
                 settles=int(m.settles.sum()), predicted_to_settle=int(pred.sum()),
                 **m.agreement())
    stats["match_contact_loop_only"] = float(np.mean(m.stable == m.settles))
    stats["match_normal_axis_only"] = float(np.mean(
        ((m.normal_growth < 0) & (m.free_growth < 0)) == m.settles))
    safe = m.predicted(SAFE_DAMPING)
    stats[f"damping_above_{SAFE_DAMPING}"] = dict(
        cells=int(safe.sum()), of_which_settle=int((safe & m.settles).sum()),
        settling_cells_flagged=int((m.settles & ~safe).sum()))
    both = m.chatters & ~pred & ~m.diverged & (m.frequency > 0)
    if both.any():
        ratio = m.frequency[both] / m.mode_frequency[both]
        stats["chatter_over_linear_frequency"] = dict(
            median=float(np.median(ratio)), q10=float(np.quantile(ratio, 0.1)),
            q90=float(np.quantile(ratio, 0.9)))
    missed = ~m.settles & pred
    if missed.any():
        stats["missed_max_damping"] = float(m.damping[missed].max())
        stats["missed_max_rebounds"] = float(m.rebounds[missed].max())
    false = m.settles & ~pred
    if false.any():
        stats["false_alarm_max_growth"] = float(np.maximum(m.growth, m.free_growth)[false].max())
    return stats


def cell_rows(name, m):
    """One CSV row per grid cell of map ``name``."""
    rows = []
    for j, y in enumerate(m.y_values):
        for i, x in enumerate(m.x_values):
            rows.append({
                "map": name, "x_name": m.x_name, "x": x, "y_name": m.y_name, "y": y,
                "rebounds": m.rebounds[j, i], "ripple": m.ripple[j, i],
                "frequency_hz": m.frequency[j, i], "steady_contact_s": m.steady_time[j, i],
                "free_rms_e1_mm": 1e3 * m.rms_error[j, i, 0],
                "free_rms_e2_mm": 1e3 * m.rms_error[j, i, 1],
                "noncontact_rms_e1_mm": 1e3 * m.noncontact_rms[j, i, 0],
                "noncontact_rms_e2_mm": 1e3 * m.noncontact_rms[j, i, 1],
                "diverged": bool(m.diverged[j, i]), "linear_stable": bool(m.stable[j, i]),
                "linear_free_growth": m.free_growth[j, i],
                "linear_growth": m.growth[j, i], "linear_damping": m.damping[j, i],
                "linear_frequency_hz": m.mode_frequency[j, i],
                "normal_axis_growth": m.normal_growth[j, i], "dt": m.dt,
            })
    return rows


def main(maps=("kw", "mismatch", "md"), grid=20, quick=False, out=OUT,
         figures=None, t_final=4.0, replot=False) -> dict:
    """Compute, draw and tabulate the maps. Returns the summary dict.

    ``figures``: where the PNGs go; default ``out``, so that a run leaves
    the committed figures (``COMMITTED``) alone.
    ``replot``: read the maps from ``out``'s .npz instead of computing them
    (the timings then are those of the run that wrote them).
    """
    import jax

    n = 6 if quick else int(grid)
    figures = figures or out
    if quick and os.path.abspath(figures) == COMMITTED:
        raise ValueError("figures: a quick run's 6 × 6 maps would replace the committed 20 × 20 ones")
    unknown = [k for k in maps if k not in PARAMETERS]
    if unknown:
        raise ValueError(f"unknown map(s) {unknown}; maps are {list(PARAMETERS)}")
    os.makedirs(out, exist_ok=True)
    os.makedirs(figures, exist_ok=True)
    base = u.paper_scenario(t_final=t_final)
    pose = u.analysis.contact_pose(base, u.analysis.contact_times(base)[0])
    mx11 = float(u.analysis.normal_inertia(base.arm, pose))
    summary = {"grid": n, "t_final": t_final, "M_x11_first_contact": mx11, "maps": {},
               "jax_devices": [str(d) for d in jax.devices()]}
    rows = []
    total = len(maps) * len(FILTERS)
    k = 0
    start_all = time.perf_counter()
    for name in maps:
        y_name, lo, hi = PARAMETERS[name]
        ys = np.logspace(np.log10(lo), np.log10(hi), n)
        drawn, titles, marks = [], [], []
        for f_name, (f_lo, f_hi) in FILTERS.items():
            k += 1
            xs = np.logspace(np.log10(f_lo), np.log10(f_hi), n)
            print(f"[{k}/{total}] {f_name} × {y_name}: {n}×{n} = {n * n} rollouts of "
                  f"{t_final:g} s ...", end=" ", flush=True)
            key = f"{f_name}_{y_name}"
            t0 = time.perf_counter()
            if replot:
                m = u.analysis.FilterMap.load(os.path.join(out, f"{key}.npz"))
                wall = math.nan  # not measured: the map was loaded
            else:
                m = u.analysis.filter_map(base, f_name, xs, y_name, ys, t_final=t_final)
                wall = time.perf_counter() - t0
                m.save(os.path.join(out, f"{key}.npz"))
            stats = map_stats(m)
            stats["seconds_total"] = None if replot else round(wall, 2)
            summary["maps"][key] = stats
            rows += cell_rows(key, m)
            print(("loaded" if replot else f"{wall:.1f} s") +
                  f" (rollouts and metrics {m.seconds:.1f} s, dt = {m.dt:g} s): "
                  f"{stats['settles']} settle, {stats['chatter']} chatter, "
                  f"{stats['no_contact']} do not hold the wall, {stats['diverged']} diverge; "
                  f"{stats['predicted_to_settle']} predicted to settle, "
                  f"prediction matches {100 * stats['match']:.1f} %; "
                  f"{time.perf_counter() - start_all:.0f} s elapsed", flush=True)
            drawn.append(m)
            titles.append(f"{FILTER_TITLES[f_name]}, vs {u.analysis.AXES[y_name].label}")
            marks.append(paper_marks(y_name, mx11)[f_name])
        fig = u.plotting.plot_filter_maps(drawn, titles, marks, damping=SAFE_DAMPING)
        fig.suptitle(f"Paper scenario, {t_final:g} s: chatter and tracking over the filter and "
                     f"{u.analysis.AXES[y_name].label}", fontsize=13)
        path = os.path.join(figures, f"filter_map_{name}.png")
        fig.savefig(path, dpi=DPI)
        summary["maps"][f"T_{y_name}"]["figure"] = path
        summary["maps"][f"T1_{y_name}"]["figure"] = path
    summary["seconds_maps"] = round(time.perf_counter() - start_all, 2)

    print("the paper's own settings, one rollout each ...", flush=True)
    t0 = time.perf_counter()
    summary["paper_settings"] = check_paper_settings(t_final)
    summary["seconds_paper_settings"] = round(time.perf_counter() - t0, 2)
    for r in summary["paper_settings"]:
        verdict = "chatters" if r["rebounds"] > 0 else (
            "settles" if r["steady_contact_s"] >= u.metrics.MIN_STEADY_TIME else "does not hold the wall")
        print(f"  {r['setting']}: {verdict} (re-strikes {r['rebounds']:.0f}, ripple "
              f"{r['ripple']:.2f}); linear model {'stable' if r['linear_stable'] else 'UNSTABLE'} "
              f"(growth {r['linear_growth']:.1f} 1/s, damping {r['linear_damping']:.3f})")

    with open(os.path.join(out, "cells.csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    print(f"wrote {out}/summary.json, {out}/cells.csv and the figures in {figures}/")
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--maps", nargs="+", default=list(PARAMETERS), choices=list(PARAMETERS),
                   help="which maps to compute (default: all)")
    p.add_argument("--grid", type=int, default=20, help="points per axis (default 20)")
    p.add_argument("--quick", action="store_true", help="6 × 6 grids")
    p.add_argument("--out", default=OUT,
                   help="folder for the maps, tables and (by default) figures "
                        "(default: the repository's out/filter_maps)")
    p.add_argument("--figures", default=None, help="folder for the figures (default: --out)")
    p.add_argument("--refresh-committed", dest="figures", action="store_const", const=COMMITTED,
                   help="write the figures into examples/figures (committed, shown in "
                        "docs/filter_maps.md): filter_map_<map>.png for each of --maps")
    p.add_argument("--t-final", type=float, default=4.0, help="horizon [s] of every rollout (default 4)")
    p.add_argument("--replot", action="store_true",
                   help="redraw and retabulate the maps saved in --out, without simulating")
    return p


if __name__ == "__main__":
    a = build_parser().parse_args(sys.argv[1:])
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    main(maps=a.maps, grid=a.grid, quick=a.quick, out=a.out, figures=a.figures, t_final=a.t_final,
         replot=a.replot)
