"""Simulate the paper's Section IV-B scenario and draw it.

    python examples/quickstart.py [--out DIR] [--t-final S]

Writes DIR/quickstart.png (default out/) and prints a short summary.
"""

from __future__ import annotations

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

import udejax as u  # noqa: E402
from udejax.plotting import plot_trajectory  # noqa: E402


def main(out: str = "out", t_final: float = 16.0) -> str:
    scenario = u.paper_scenario(t_final=t_final)
    start = time.perf_counter()
    traj = u.simulate(scenario)
    traj.x.block_until_ready()
    seconds = time.perf_counter() - start

    rms = 1e3 * np.asarray(u.noncontact_rms_error(traj))
    print(f"simulated {t_final:g} s in {seconds:.2f} s (compilation included)")
    print(f"first contact at t = {float(u.first_contact_time(traj)):.3f} s")
    print(f"peak contact force {float(u.peak_contact_force(traj)):.3f} N, max wall deformation "
          f"{1e3 * float(u.max_wall_deformation(traj, scenario.wall)):.3f} mm")
    print(f"noncontact RMS error e1 = {rms[0]:.3f} mm, e2 = {rms[1]:.3f} mm")
    if bool(traj.diverged):
        print("the rollout DIVERGED")

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "quickstart.png")
    fig = plot_trajectory(traj, scenario, title="UDE variable impedance control, Section IV-B")
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out", help="output folder (default: out)")
    parser.add_argument("--t-final", type=float, default=16.0, help="horizon [s] (default: 16)")
    args = parser.parse_args()
    main(out=args.out, t_final=args.t_final)
