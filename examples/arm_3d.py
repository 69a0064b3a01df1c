"""A 7-DOF arm in 3-D: the paper's controller on the panda MJCF model.

    python examples/arm_3d.py [--horizon 4.0] [--payload 1.0] [--out DIR] [--figures DIR]
                              [--refresh-committed]

The panda (``udejax.plant.models.scenario("panda")``: the shipped MJCF model
through udejax's own rigid-body passes) starts at its ready pose and
traces the paper's circle (radius 0.15 m, ω = π/2 rad/s) in the vertical
x-z plane, against a compliant half-space x > x_w (k =
1000 N/m, b = 1 N s/m) that the circle passes by 4 cm, as the paper's
circle passes its wall: x_w = x(0) + 2r - 0.04 m, reached at about 1.5 s.
A null-space posture holds the arm's self-motion at the ready pose. Five
cases, the paper's filter (T = 0.01 s), schedules and M_x0 = 0.15 kg:

- UDE with the paper's K_d(t) = 10 sin(πt/2) + 20 (31), and with constant
  K_d = 10 and 30 N/m;
- with a payload at the flange (``--payload`` kg) that no controller
  knows: the UDE with K_d(t), and the computed-torque baseline whose model
  is the panda without it.

Theorem 1 is about the target impedance, not the arm, so
``check_stability`` certifies the schedules here unchanged; the script
prints its verdict for (29)-(31).

Writes into OUT (default: the repository's out/arm_3d) ``arm_3d.png`` (laid
out as the paper's Fig. 3: the path, the tracking error, the contact force
and K_d), ``metrics.md`` and ``summary.json``; ``--figures DIR`` puts the
figure elsewhere, ``--refresh-committed`` into examples/figures (the
committed one docs/arms.md shows). The UDE cases share one compiled
rollout of the matrix-form path and the baseline has its own.
``main(...)`` does the same from Python.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

import udejax as u  # imports JAX and MuJoCo only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "arm_3d")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what docs/arms.md shows
W = np.pi / 2


def scenario(horizon: float, **overrides) -> u.Scenario:
    """The panda scenario described above, with any field changed."""
    return u.plant.models.scenario("panda", t_final=horizon, **overrides)


def cases(horizon: float, payload: float) -> dict:
    """name -> Scenario. Constant stiffnesses are sinusoids of amplitude 0,
    so that the three UDE cases share one structure (one compile)."""
    base = scenario(horizon)
    heavy = base.arm.replace(payload=payload)
    return {
        "UDE, K_d(t) (31)": base,
        "UDE, K_d = 10": base.replace(Kd=u.sinusoid(0.0, W, 10.0)),
        "UDE, K_d = 30": base.replace(Kd=u.sinusoid(0.0, W, 30.0)),
        f"UDE, K_d(t), {payload:g} kg payload": base.replace(arm=heavy),
        f"computed torque, K_d(t), {payload:g} kg payload": base.replace(
            arm=heavy, controller="computed_torque", model=base.arm),
    }


def metrics(traj, s) -> dict:
    e = np.asarray(u.noncontact_rms_error(traj))
    return dict(noncontact_rms_error_mm=float(np.linalg.norm(e) * 1e3),
                peak_contact_force_N=float(u.peak_contact_force(traj, s.wall)),
                max_deformation_mm=float(u.metrics.max_wall_deformation(traj, s.wall) * 1e3),
                first_contact_s=float(u.metrics.first_contact_time(traj)),
                max_joint_deviation_rad=float(np.abs(np.asarray(traj.q) - np.asarray(u.plant.models.PANDA_HOME)).max()),
                diverged=bool(traj.diverged))


def figure(results: dict, path: str) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    (a, b), (c, d) = ax
    first = next(iter(results.values()))
    s0, tr0 = first
    xd = np.asarray(tr0.xd)
    a.plot(xd[:, 0], xd[:, 2], "k:", lw=1, label="x_d (28), x-z plane")
    a.axvline(float(s0.wall.offset), color="0.5", lw=2, label="surface")
    kds = [np.broadcast_to(np.asarray(s.Kd(tr.t)), np.shape(tr.t)) for s, tr in results.values()]
    for i, (name, (s, tr)) in enumerate(results.items()):
        x = np.asarray(tr.x)
        t = np.asarray(tr.t)
        line, = a.plot(x[:, 0], x[:, 2], lw=1, label=name)
        b.plot(t, np.linalg.norm(np.asarray(tr.e), axis=1) * 1e3, lw=1)
        c.plot(t, np.abs(np.asarray(tr.f) @ np.asarray(s.wall.normal)), lw=1)
        # Three cases share the paper's K_d(t): drawn one over the other,
        # wide to thin and the last dashed, so that each shows, not the last alone.
        shared = [j for j, k in enumerate(kds) if np.allclose(k, kds[i])]
        rank, n = shared.index(i), len(shared)
        d.plot(t, kds[i], color=line.get_color(), lw=1.5 + 2.5 * (n - 1 - rank), zorder=2 + rank,
               dashes=(4, 3) if n > 1 and rank == n - 1 else (None, None))
        if rank == n - 1 and n > 1:
            d.annotate(f"{n} cases share this K_d(t):\nwide to thin, the last dashed",
                       (t[len(t) * 3 // 8], kds[i][len(t) * 3 // 8]), xytext=(0.62, 0.72),
                       textcoords="axes fraction", fontsize=8,
                       arrowprops=dict(arrowstyle="->", color="0.4", lw=0.8))
    a.set(xlabel="x [m]", ylabel="z [m]", title="(a) end-effector path", aspect="equal")
    b.set(xlabel="t [s]", ylabel="|e| [mm]", title="(b) tracking error")
    c.set(xlabel="t [s]", ylabel="f_n [N]", title="(c) contact force along the normal")
    d.set(xlabel="t [s]", ylabel="K_d [N/m]", title="(d) stiffness schedule")
    # One legend for every panel, below them: inside (a) it covered the path.
    fig.legend(*a.get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle("The paper's controller on a 7-DOF arm (panda MJCF)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(horizon: float = 4.0, payload: float = 1.0, out: str = OUT, figures: str | None = None) -> dict:
    """Run the five cases; ``figures``: the folder for arm_3d.png, default ``out``."""
    figures = figures or out
    os.makedirs(out, exist_ok=True)
    os.makedirs(figures, exist_ok=True)
    t0 = time.perf_counter()
    base = scenario(horizon)
    report = u.check_stability(base.Md, base.Cd, base.Kd, horizon)
    print(f"Theorem 1 for (29)-(31) over {horizon:g} s: feasible={bool(report.feasible)} "
          f"(the certificate is about the target impedance; the arm does not enter it)", flush=True)
    todo = cases(horizon, payload)
    results = {}
    for i, (name, s) in enumerate(todo.items(), 1):
        tr = u.simulate(s)
        results[name] = (s, tr)
        print(f"[{i}/{len(todo)}] {name}: {time.perf_counter() - t0:.0f} s elapsed", file=sys.stderr, flush=True)
    table = {name: metrics(tr, s) for name, (s, tr) in results.items()}
    figure(results, os.path.join(figures, "arm_3d.png"))
    lines = ["| case | noncontact RMS error [mm] | peak contact force [N] | max deformation [mm] | "
             "first contact [s] | max joint deviation [rad] |", "|---|---|---|---|---|---|"]
    for name, m in table.items():
        lines.append(f"| {name} | {m['noncontact_rms_error_mm']:.2f} | {m['peak_contact_force_N']:.2f} | "
                     f"{m['max_deformation_mm']:.2f} | {m['first_contact_s']:.3f} | "
                     f"{m['max_joint_deviation_rad']:.2f} |")
    with open(os.path.join(out, "metrics.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    summary = dict(horizon_s=horizon, payload_kg=payload, theorem1_feasible=bool(report.feasible),
                   seconds=time.perf_counter() - t0, cases=table)
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    print("\n".join(lines))
    print(f"wrote {figures}/arm_3d.png, {out}/metrics.md and summary.json in {summary['seconds']:.0f} s")
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--horizon", type=float, default=4.0, help="seconds simulated per case (default 4)")
    p.add_argument("--payload", type=float, default=1.0, help="payload [kg] that no controller knows (default 1)")
    p.add_argument("--out", default=OUT, help="folder for metrics.md and summary.json (default: out/arm_3d)")
    p.add_argument("--figures", default=None, help="folder for arm_3d.png (default: --out)")
    p.add_argument("--refresh-committed", dest="figures", action="store_const", const=COMMITTED,
                   help="write the figure into examples/figures, the one docs/arms.md shows")
    return p


if __name__ == "__main__":
    args = build_parser().parse_args()
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    main(args.horizon, args.payload, args.out, args.figures)
