"""Robustness: the UDE law (16) against a computed-torque baseline under plant uncertainty.

    python examples/robustness.py [--samples N] [--quick] [--out DIR] [--figures DIR]
                                  [--refresh-committed]

Three studies on the paper's scenario (Section IV-B), each a batched rollout:

1. Payload sweep: the noncontact tracking error (RMS of |e| before first
   contact, t < 1.5 s) of the UDE (which knows only M_x0 = 0.15 kg) and of the
   computed-torque baseline (whose model is Table I, without the payload),
   against a payload at the end-effector. Reports the payload at which each
   controller's error doubles from its payload-free value.
2. Monte Carlo over link masses (m1, m2 each × U[0.8, 1.2]), payload
   (U[0, 1] kg) and wall stiffness (log-uniform 300 to 3000 N/m), through one
   contact phase (3 s): tracking error, peak force, wall deformation and
   divergence, per controller, as a table.
3. Divergence map of the sampled-data UDE (``udejax.controller.sampled_control``):
   first-order filter T against the controller rate, through first contact
   (2 s). Cells whose rate is below the filter bandwidth are run anyway
   (``check=False``): the map shows where that rule of thumb is too strict
   or too loose.

Writes into OUT (default: the repository's out/robustness) ``summary.json``,
``monte_carlo.csv`` and ``robustness.png``; ``--figures DIR`` puts the
figure elsewhere, ``--refresh-committed`` into examples/figures (the
committed one docs/robustness.md shows). ``--quick`` shrinks every study.
``main(...)`` does the same from Python.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
import warnings

import numpy as np

import udejax as u  # imports JAX only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "robustness")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what docs/robustness.md shows
CONTROLLERS = ("ude", "computed_torque")
LABELS = {"ude": "UDE (16), M_x0 only", "computed_torque": "computed torque, Table I model"}


def _norm_rms(traj):
    """[m]: |noncontact RMS error| over both axes, per member."""
    return np.linalg.norm(np.asarray(u.noncontact_rms_error(traj)), axis=-1)


class Progress:
    """One line on stderr per batched rollout: how many of how many, what it
    was, and the time since the run began."""

    def __init__(self, total: int):
        self.total, self.done, self.t0 = total, 0, time.perf_counter()

    def __call__(self, what: str):
        self.done += 1
        print(f"[{self.done}/{self.total}] {what}, {time.perf_counter() - self.t0:.0f} s elapsed",
              file=sys.stderr, flush=True)


def _silent(what: str):
    pass


def doubling_point(xs, ys):
    """The smallest x at which ys reaches 2 ys[0] (linear interpolation); None if never."""
    target = 2 * ys[0]
    for i in range(1, len(xs)):
        if ys[i] >= target:
            return float(xs[i - 1] + (target - ys[i - 1]) * (xs[i] - xs[i - 1]) / (ys[i] - ys[i - 1]))
    return None


def payload_sweep(payloads, t_final=1.5, progress=_silent):
    """Noncontact error [m] per controller against ``payloads`` [kg]."""
    base = u.paper_scenario(t_final=t_final)
    out = {}
    for c in CONTROLLERS:
        scs = [base.replace(controller=c, arm=u.table1_arm(payload=p)) for p in payloads]
        out[c] = _norm_rms(u.simulate_batch(scs))
        progress(f"payload sweep, {c}: {len(scs)} rollouts of {t_final:g} s")
    return out


def monte_carlo(n, seed=0, t_final=3.0, progress=_silent):
    """Samples and per-controller metrics of ``n`` random plants and walls."""
    draws = u.plant.draw_plants(n, seed)  # the draw robust tuning trains and tests on
    base = u.paper_scenario(t_final=t_final)
    rows = [dict((k, float(v[i])) for k, v in draws.items()) for i in range(n)]
    for c in CONTROLLERS:
        scs = [
            base.replace(
                controller=c,
                arm=u.table1_arm(m1=2.0 * r["m1_scale"], m2=0.85 * r["m2_scale"], payload=r["payload"]),
                wall=u.paper_wall(stiffness=r["stiffness"]),
            )
            for r in rows
        ]
        traj = u.simulate_batch(scs)
        walls = u.stack_scenarios(scs).wall
        # One value per member, from the whole batch at once.
        metrics = dict(rms=_norm_rms(traj), peak_force=np.asarray(u.peak_contact_force(traj)),
                       deformation=np.asarray(u.metrics.max_wall_deformation(traj, walls)),
                       diverged=np.asarray(traj.diverged))
        for i, r in enumerate(rows):
            for k, v in metrics.items():
                r[f"{c}_{k}"] = v[i].item()
        progress(f"Monte Carlo, {c}: {n} rollouts of {t_final:g} s")
    return rows


def divergence_map(Ts, periods, t_final=2.0, progress=_silent):
    """``(len(periods), len(Ts))`` bool: the sampled UDE diverged; and which
    cells the bandwidth check would refuse."""
    base = u.paper_scenario(t_final=t_final, record_every=50)  # records every 5 ms
    diverged = np.zeros((len(periods), len(Ts)), bool)
    refused = np.zeros_like(diverged)
    for i, period in enumerate(periods):
        sampling = u.controller.sampled_control(period=period)
        scs = [base.replace(filter=u.first_order(T), sampling=sampling) for T in Ts]
        for j, s in enumerate(scs):
            try:
                u.check_scenario(s)
            except ValueError:
                refused[i, j] = True
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            traj = u.simulate_batch(scs, check=False)
        diverged[i] = np.asarray(traj.diverged)
        progress(f"divergence map, {1 / period:.0f} Hz: {len(scs)} rollouts of {t_final:g} s")
    return diverged, refused


def plot_studies(payloads, sweep, rows, Ts, periods, diverged, refused):
    """The figure: payload sweep; Monte Carlo error and peak force against the
    payload, coloured by the wall stiffness; the divergence map, its rate
    rising upward."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.4))
    ax = [axes[0, 0], axes[0, 1], axes[1, 1], axes[1, 0]]
    for c in CONTROLLERS:
        ax[0].plot(payloads, sweep[c] * 1e3, "o-", label=LABELS[c])
    ax[0].set(xlabel="payload [kg]", ylabel="noncontact RMS |e| [mm]", yscale="log",
              title="payload sweep (t < 1.5 s)")
    ax[0].legend()
    stiffness = np.array([r["stiffness"] for r in rows])
    norm = LogNorm(vmin=stiffness.min(), vmax=stiffness.max())
    markers = dict(zip(CONTROLLERS, ("o", "s")))
    for a, key, ylabel, title in (
            (ax[1], "rms", "noncontact RMS |e| [mm]", ""),
            (ax[3], "peak_force", "peak contact force [N]", ": contact")):
        for c in CONTROLLERS:
            ok = [r for r in rows if not r[f"{c}_diverged"]]
            scale = 1e3 if key == "rms" else 1.0
            points = a.scatter([r["payload"] for r in ok], [r[f"{c}_{key}"] * scale for r in ok],
                               c=[r["stiffness"] for r in ok], norm=norm, cmap="viridis",
                               marker=markers[c], s=18, edgecolors="k", linewidths=0.3)
        a.set(xlabel="payload [kg]", ylabel=ylabel, yscale="log",
              title=f"Monte Carlo, {len(rows)} plants and walls{title}")
        a.legend(handles=[Line2D([], [], ls="", marker=markers[c], color="0.6", mec="k", mew=0.3,
                                 label=LABELS[c]) for c in CONTROLLERS])
        fig.colorbar(points, ax=a, label="wall stiffness k_w [N/m]")
    # Rows from the lowest controller rate (bottom) to the highest (top).
    order = np.argsort(1 / np.asarray(periods))
    ax[2].imshow(diverged[order].astype(float), origin="lower", cmap="Reds", vmin=0, vmax=1.5,
                 aspect="auto")
    for row, i in enumerate(order):
        for j in range(len(Ts)):
            ax[2].text(j, row, ("✗" if diverged[i, j] else "✓") + ("*" if refused[i, j] else ""),
                       ha="center", va="center")
    ax[2].set_xticks(range(len(Ts)), [f"{T:.0e}" for T in Ts], rotation=45)
    ax[2].set_yticks(range(len(periods)), [f"{1 / periods[i]:.0f}" for i in order])
    ax[2].set(xlabel="filter T [s]", ylabel="controller rate [Hz]",
              title="sampled UDE: ✗ diverged, * refused by the check")
    return fig


def _table(rows):
    out = {}
    for c in CONTROLLERS:
        ok = [r for r in rows if not r[f"{c}_diverged"]]
        pick = lambda k: np.array([r[f"{c}_{k}"] for r in ok])  # noqa: E731, B023 (used in this pass)
        out[c] = dict(
            members=len(rows), diverged=len(rows) - len(ok),
            rms_median_mm=float(np.median(pick("rms")) * 1e3) if ok else None,
            rms_p95_mm=float(np.percentile(pick("rms"), 95) * 1e3) if ok else None,
            peak_force_median_N=float(np.median(pick("peak_force"))) if ok else None,
            deformation_max_mm=float(pick("deformation").max() * 1e3) if ok else None,
        )
    return out


def main(samples=64, quick=False, out=OUT, figures=None):
    """Run the three studies; returns the summary dict (also written to OUT).

    ``figures``: the folder for robustness.png, default ``out``."""
    import jax
    import matplotlib.pyplot as plt

    figures = figures or out
    if quick and os.path.abspath(figures) == COMMITTED:
        raise ValueError("figures: a quick run's figure would replace the committed one of the full studies")
    t0 = time.time()
    payloads = np.linspace(0.0, 2.0, 5 if quick else 11)
    Ts = np.geomspace(1e-4, 1e-1, 4 if quick else 7)
    periods = np.array([1e-4, 5e-4, 1e-3, 2.5e-3, 5e-3] if not quick else [1e-4, 1e-3, 5e-3])
    progress = Progress(2 * len(CONTROLLERS) + len(periods))  # one step per batched rollout
    sweep = payload_sweep(payloads, progress=progress)
    t_sweep = time.time() - t0
    rows = monte_carlo(8 if quick else samples, t_final=2.5 if quick else 3.0, progress=progress)
    t_mc = time.time() - t0 - t_sweep
    diverged, refused = divergence_map(Ts, periods, t_final=1.0 if quick else 2.0, progress=progress)
    t_map = time.time() - t0 - t_sweep - t_mc

    summary = dict(
        payload_kg=payloads.tolist(),
        noncontact_rms_m={c: sweep[c].tolist() for c in CONTROLLERS},
        payload_doubling_kg={c: doubling_point(payloads, sweep[c]) for c in CONTROLLERS},
        monte_carlo=_table(rows),
        divergence_map=dict(T_s=Ts.tolist(), period_s=periods.tolist(),
                            diverged=diverged.tolist(), refused_by_check=refused.tolist()),
        seconds=dict(payload_sweep=t_sweep, monte_carlo=t_mc, divergence_map=t_map),
        device=str(jax.devices()[0]),
    )
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    with open(os.path.join(out, "monte_carlo.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    fig = plot_studies(payloads, sweep, rows, Ts, periods, diverged, refused)
    fig.tight_layout()
    os.makedirs(figures, exist_ok=True)
    fig.savefig(os.path.join(figures, "robustness.png"), dpi=100)
    plt.close(fig)
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=64, help="Monte Carlo plants and walls (default 64)")
    p.add_argument("--quick", action="store_true",
                   help="shrink every study (8 samples, coarser sweep and map, shorter runs)")
    p.add_argument("--out", default=OUT,
                   help="folder for summary.json, monte_carlo.csv and (by default) the figure "
                        "(default: the repository's out/robustness)")
    p.add_argument("--figures", default=None, help="folder for robustness.png (default: --out)")
    p.add_argument("--refresh-committed", dest="figures", action="store_const", const=COMMITTED,
                   help="write examples/figures/robustness.png (committed, shown in docs/robustness.md)")
    return p


if __name__ == "__main__":
    a = build_parser().parse_args()
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    res = main(samples=a.samples, quick=a.quick, out=a.out, figures=a.figures)
    print(json.dumps({k: res[k] for k in ("payload_doubling_kg", "monte_carlo", "seconds")}, indent=2))
