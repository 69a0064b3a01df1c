"""Every tuned schedule side by side: the nominal cost, fresh plants, the
three stability tests and the wall time of each run.

    python tuning/compare.py [--held-out M] [--run LABEL=DIR ...] [--out DIR]
        [--refresh-committed] [--no-progress]

Reads the ``result.json`` of each tuning run (the defaults are where the
scripts write without --out: ``out/tune_stiffness``, ``out/tune_damping``,
``out/tune_impedance``, ``..._robust``, ``..._filter``, ``..._spline8``,
``..._floquet``) and
evaluates each schedule, with the paper's (29)–(31) as the first row, on:

- the nominal plant: J_sim = w_track ‖e_rms‖² + w_force f_peak² at the
  default weights (the penalty left out: it is not a property of the
  plant, and the certificates have their own columns);
- the same M fresh random plants for every row (``udejax.tune.evaluate_held_out``,
  the stream no robust run trains on): mean and 95th percentile of J_sim;
- Theorem 1 (``check_stability`` over the horizon), Kronander–Billard
  (which needs a constant M_d: the paper's varies, so it says why it does
  not apply) and Floquet: over the schedules' common period when they have
  one, else over the horizon with the schedules repeated from its start
  (marked "horizon"), as the log of the largest multiplier's modulus;
- the contact loop's least-damped ζ (``udejax.tune.contact_damping``).

A run that is not there is listed with the command that makes it. Writes
``table.md``, ``summary.json`` and ``compare.png`` (schedules, force and
noncontact error of each row on the nominal plant, and each row's held-out
costs) into OUT (default out/tuning_compare); ``--refresh-committed`` also
copies the figure to examples/figures/tuning_compare.png.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil

import numpy as np

import udejax as u  # imports JAX only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "tuning_compare")
COMMITTED = os.path.join(ROOT, "examples", "figures", "tuning_compare.png")
# (label, folder of its result.json, the command that writes it)
ROWS = (
    ("K_d alone", "out/tune_stiffness", "python tuning/optimize_stiffness.py"),
    ("C_d alone", "out/tune_damping", "python tuning/optimize_damping.py"),
    ("K_d + C_d", "out/tune_impedance", "python tuning/optimize_impedance.py"),
    ("K_d + C_d robust", "out/tune_impedance_robust", "python tuning/optimize_impedance.py --robust 8"),
    ("K_d + C_d + filter", "out/tune_impedance_filter", "python tuning/optimize_impedance.py --tune-filter"),
    ("spline K_d + C_d", "out/tune_impedance_spline8",
     "python tuning/optimize_impedance.py --schedule spline:8 --starts 1"),
    ("K_d + C_d, Floquet penalty", "out/tune_impedance_floquet",
     "python tuning/optimize_impedance.py --certificate floquet"),
)
PAPER = "paper (29)-(31)"


def certificates(s, horizon: float) -> dict:
    """Theorem 1, Kronander–Billard and Floquet on scenario ``s``'s schedules."""
    r = u.check_stability(s.Md, s.Cd, s.Kd, horizon)
    out = dict(theorem1=bool(r.feasible), alpha=[float(r.alpha_min), float(r.alpha_max)])
    try:
        kb = u.analysis.check_kronander_billard(s.Md, s.Cd, s.Kd, horizon)
        out["kronander_billard"] = bool(kb.feasible)
    except ValueError as err:  # the paper's M_d varies: the conditions do not apply
        out["kronander_billard"] = f"n/a: {str(err).split(';')[0]}"
    try:
        fl, over = u.analysis.check_floquet(s.Md, s.Cd, s.Kd), "period"
    except ValueError:  # no common period (incommensurate, or a spline): over the horizon
        fl, over = u.analysis.check_floquet(s.Md, s.Cd, s.Kd, period=horizon), "horizon"
    out.update(floquet=bool(fl.feasible), floquet_log_mu=fl.log_max_multiplier,
               floquet_decay_rate=fl.decay_rate, floquet_over=over, floquet_period=fl.period)
    return out


def load_rows(runs: dict) -> list:
    """``[(label, result or None, folder, command)]`` with the paper's first (result None)."""
    rows = [(PAPER, None, None, None)]
    for label, folder, command in ROWS:
        folder = os.path.join(ROOT, runs.get(label, folder))  # an absolute folder stays as it is
        path = os.path.join(folder, "result.json")
        rows.append((label, u.tune.TuningResult.load(path) if os.path.exists(path) else None, folder, command))
    return rows


def evaluate(rows, held_out: int, progress=print) -> list:
    """One dict per row that has a result: its numbers for the table."""
    # The default weights and horizon; the cost is the same for every target.
    problem = u.tune.TuningProblem(target="Kd+Cd")
    found = [(label, r) for label, r, _, _ in rows if label == PAPER or r is not None]
    for label, r in found:
        if r is not None and r.arm != "table1":  # every row is scored on the paper's scenario
            raise ValueError(f"{label}: a run on arm {r.arm!r}; the comparison is of the paper's scenario")
    repl = {label: ({} if r is None else r.replacements()) for label, r in found}
    progress(f"held out: {len(found)} schedules on {held_out} fresh plants")
    held = u.tune.evaluate_held_out(problem, repl, held_out)
    folders = {label: folder for label, _, folder, _ in rows}
    out = []
    for label, r in found:
        s = problem.base().replace(**repl[label])
        progress(f"{label}: nominal rollout and certificates")
        row = dict(label=label, nominal=u.tune.rollout_cost(problem, repl[label]),
                   held_out=dict(mean=held[label]["mean"], p95=held[label]["p95"], max=held[label]["max"],
                                 diverged=held[label]["diverged"], costs=held[label]["costs"]),
                   certificates=certificates(s, problem.horizon),
                   contact_damping=float(u.tune.contact_damping(problem, s)),
                   filter_T=float(s.filter.den[0]))
        if r is not None:
            row.update(seconds=r.seconds, final_cost=r.final_cost, params=r.params, target=r.target,
                       plants=r.plants, schedule_form=r.schedule_form)
            if r.plants:  # its nominal run came first
                nominal = os.path.join(folders[label], "nominal", "result.json")
                if os.path.exists(nominal):
                    row["nominal_run_seconds"] = u.tune.TuningResult.load(nominal).seconds
        out.append(row)
    return out


def _verdict(c) -> str:
    t1 = "certified" if c["theorem1"] else "not certified"
    kb = c["kronander_billard"]
    kb = ("holds" if kb else "fails") if isinstance(kb, bool) else "n/a (M_d varies)"
    fl = f"ln|mu| {c['floquet_log_mu']:.4g} over {c['floquet_over']} {c['floquet_period']:.4g} s"
    return f"{t1} | {kb} | {'stable' if c['floquet'] else 'NOT stable'}, {fl}"


def table(evaluated, missing) -> str:
    """The markdown table of ``evaluate``'s rows; ``missing``: (label, command) not run."""
    lines = ["| schedule | nominal J | held-out mean J | held-out p95 J | run time | Theorem 1 | "
             "Kronander-Billard | Floquet | contact ζ |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in evaluated:
        h = r["held_out"]
        secs = r.get("seconds")
        time = "-" if secs is None else f"{secs:.0f} s"
        if "nominal_run_seconds" in r:
            time += f" (+ {r['nominal_run_seconds']:.0f} s nominal run)"
        div = f" ({h['diverged']} diverged)" if h["diverged"] else ""
        lines.append(f"| {r['label']} | {r['nominal']['J']:.4g} | {h['mean']:.4g}{div} | {h['p95']:.4g} | {time} | "
                     f"{_verdict(r['certificates'])} | {r['contact_damping']:.3f} |")
    for label, command in missing:
        lines.append(f"| {label} | not run: `{command}` | | | | | | | |")
    return "\n".join(lines)


def plot(evaluated, rows):
    """Schedules, normal force and noncontact error on the nominal plant, and the held-out costs."""
    import jax
    import matplotlib.pyplot as plt

    problem = u.tune.TuningProblem(target="Kd+Cd")
    results = {label: r for label, r, _, _ in rows}
    fig, ax = plt.subplots(2, 3, figsize=(16, 8.5), constrained_layout=True)
    t_show = 8.0  # four passes of the schedules' slowest variation are enough to see them
    for row in evaluated:
        r = results[row["label"]]
        s = problem.base().replace(**({} if r is None else r.replacements()))
        tr = u.simulate(s)
        t = np.asarray(tr.t)
        keep = t <= t_show
        free = ~np.asarray(u.metrics.in_contact(tr))
        style = dict(lw=2.2, color="k", ls="--") if r is None else dict(lw=1.2)
        ax[0, 0].plot(t[keep], np.asarray(jax.vmap(s.Kd)(tr.t))[keep], label=row["label"], **style)
        ax[0, 1].plot(t[keep], np.asarray(jax.vmap(s.Cd)(tr.t))[keep], label=row["label"], **style)
        ax[1, 0].plot(t[keep], np.asarray(tr.f)[keep, 0], label=row["label"], **style)
        err = np.linalg.norm(np.asarray(tr.e), axis=1) * 1e3
        ax[1, 1].plot(t[keep], np.where(free, err, np.nan)[keep], label=row["label"], **style)
        costs = np.sort(np.asarray(row["held_out"]["costs"]))
        ax[0, 2].plot(costs, (np.arange(costs.size) + 1) / costs.size, drawstyle="steps-post",
                      label=row["label"], **style)
    ax[0, 0].set(xlabel="t [s]", ylabel="$K_d$ [N/m]", title="(a) stiffness $K_d(t)$")
    ax[0, 1].set(xlabel="t [s]", ylabel="$C_d$ [N s/m]", title="(b) damping $C_d(t)$")
    ax[1, 0].set(xlabel="t [s]", ylabel="$f_1$ [N]", title="(c) contact force, nominal plant")
    # From 1 µm: the error starts at exactly 0 (the controller starts on the reference).
    ax[1, 1].set(xlabel="t [s]", ylabel="|e| [mm]", yscale="log", ylim=(1e-3, None),
                 title="(d) noncontact |e|, nominal plant")
    ax[0, 2].set(xlabel="$J_{sim}$ on a held-out plant", ylabel="fraction of plants", xscale="log",
                 title=f"(e) held-out plants ({len(evaluated[0]['held_out']['costs'])}), cumulative")
    a = ax[1, 2]
    a.axis("off")
    text = [f"{'schedule':<20} {'J':>7} {'mean':>7} {'p95':>7}"]
    text += [f"{r['label']:<20} {r['nominal']['J']:7.3f} {r['held_out']['mean']:7.3f} {r['held_out']['p95']:7.3f}"
             for r in evaluated]
    a.text(0.0, 0.95, "\n".join(text), va="top", family="monospace", fontsize=9)
    a.set_title("(f) J_sim: nominal plant; held-out mean, p95")
    for a in ax.flat[:5]:
        a.grid(alpha=0.3, which="both")
    ax[0, 0].legend(fontsize=8)
    return fig


def main(held_out=32, runs=None, out=OUT, refresh_committed=False, progress=True):
    """The comparison, from Python: returns ``evaluate``'s rows."""
    import matplotlib.pyplot as plt

    say = print if progress else (lambda *_: None)
    rows = load_rows(runs or {})
    missing = [(label, command) for label, r, _, command in rows if label != PAPER and r is None]
    evaluated = evaluate(rows, held_out, progress=say)
    os.makedirs(out, exist_ok=True)
    md = table(evaluated, missing)
    with open(os.path.join(out, "table.md"), "w") as fh:
        fh.write(md + "\n")
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(dict(held_out_plants=held_out, rows=evaluated, missing=missing), fh, indent=2,
                  default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else str(v))
    fig = plot(evaluated, rows)
    fig.savefig(os.path.join(out, "compare.png"), dpi=110)
    plt.close(fig)
    print(md)
    print(f"wrote {out}/table.md, summary.json, compare.png")
    if refresh_committed:
        shutil.copyfile(os.path.join(out, "compare.png"), COMMITTED)
        print(f"rewrote {os.path.relpath(COMMITTED, ROOT)} (committed)")
    return evaluated


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Compare the tuned schedules: nominal cost, held-out plants, "
                                            "certificates, wall time.")
    p.add_argument("--held-out", type=int, default=32, help="fresh plants per schedule (default 32)")
    p.add_argument("--run", action="append", default=[], metavar="LABEL=DIR",
                   help="read a row from another folder, e.g. 'K_d + C_d=out/tune_impedance_robust/nominal'")
    p.add_argument("--out", default=OUT, help="output folder (default out/tuning_compare)")
    p.add_argument("--refresh-committed", action="store_true",
                   help="also copy compare.png to examples/figures/tuning_compare.png")
    p.add_argument("--no-progress", action="store_true", help="do not print what is being evaluated")
    return p


def cli(argv=None):
    """The command line: parse ``argv`` (default sys.argv) and run ``main``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    labels = {label for label, _, _ in ROWS}
    runs = {}
    for spec in args.run:
        label, sep, folder = spec.partition("=")
        if not sep or label not in labels:
            parser.error(f"argument --run: expected LABEL=DIR with LABEL one of {sorted(labels)}, got {spec!r}")
        runs[label] = folder
    if args.held_out < 1:
        parser.error(f"argument --held-out: must be >= 1, got {args.held_out}")
    return main(args.held_out, runs, args.out, args.refresh_committed, progress=not args.no_progress)


if __name__ == "__main__":
    cli()
