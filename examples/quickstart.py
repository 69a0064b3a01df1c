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
    exit_ = u.plotting.wall_exit(traj)
    if exit_ is not None:
        settled = ("not under 0.1 mm before the next contact" if exit_["settled"] is None
                   else f"|e1| < 0.1 mm from t = {exit_['settled']:.3f} s")
        print(f"first wall exit at t = {exit_['t']:.3f} s with e1 = {1e3 * exit_['e1']:.3f} mm; {settled}")
    if bool(traj.diverged):
        print("the rollout DIVERGED")

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "quickstart.png")
    fig = u.plotting.plot_trajectory(traj, scenario, title="UDE variable impedance control, Section IV-B")
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return path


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
