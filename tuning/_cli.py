"""The command line shared by optimize_stiffness.py, optimize_damping.py and
optimize_impedance.py (K_d and C_d together).

Every flag maps onto ``udejax.tune.tune_schedule`` and ``udejax.tune.grid_search``;
this module only parses, prints and writes files.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shutil

from udejax.plotting import plot_before_after, plot_convergence
from udejax.tune import (
    ARMS,
    DEFAULT_TUNE,
    FORCE_METRICS,
    GRADIENT_MODES,
    PARAMETERS,
    TuningProblem as Problem,
    TuningResult,
    TuningWeights as Weights,
    grid_search,
    measure_gradient_modes,
    tune_schedule,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Where a run writes without --out (ignored by git), per target.
OUT = {"Kd": os.path.join(ROOT, "out", "tune_stiffness"), "Cd": os.path.join(ROOT, "out", "tune_damping"),
       "Kd+Cd": os.path.join(ROOT, "out", "tune_impedance")}
# The horizon [s] a run takes unless --horizon says otherwise, per --arm: the
# paper's 16 s, and one turn of the panda's circle.
HORIZON = {"table1": 16.0, "panda": 4.0}
# The committed figure docs/tuning.md shows, per target that has one.
COMMITTED = {"Kd": os.path.join(ROOT, "examples", "figures", "tuning_before_after.png"),
             "Kd+Cd": os.path.join(ROOT, "examples", "figures", "tuning_impedance_before_after.png")}


def _number(cast, low: float, strict: bool):
    """An argparse type: ``cast(text)``, finite and > low (or >= low)."""
    word = {int: "an integer", float: "a number"}[cast]

    def parse(text):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {word}, got {text!r}") from None
        if not (math.isfinite(v) and (v > low if strict else v >= low)):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low:g}, got {text}")
        return v

    return parse


_weight = _number(float, 0.0, strict=False)
_positive_float = _number(float, 0.0, strict=True)
_positive_int = _number(int, 1, strict=False)


def _names(text):
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for n in names:
        if n not in PARAMETERS:
            raise argparse.ArgumentTypeError(
                f"unknown parameter {n!r}; choose from {', '.join(PARAMETERS)}")
    return names


def build_parser(target: str):
    """The command line shared by the three tuning scripts; ``target``: "Kd", "Cd" or "Kd+Cd"."""
    what = {"Kd": "stiffness K_d(t)", "Cd": "damping C_d(t)",
            "Kd+Cd": "stiffness K_d(t) and the damping C_d(t), each"}[target]
    p = argparse.ArgumentParser(
        description=f"Tune the {what} = a sin(wt + phi) + b of the paper's scenario with optax.")
    w = Weights()
    default_out = os.path.relpath(OUT[target], ROOT)
    p.add_argument("--out", help="directory for result.json, state.npz and the figures "
                                 f"(default: --resume's, else the repository's {default_out})")
    p.add_argument("--resume", help="continue the run saved in this directory")
    p.add_argument("--steps", type=_positive_int, default=20, help="optimiser iterations")
    p.add_argument("--starts", type=_positive_int, default=4, help="starting points (vmapped)")
    p.add_argument("--arm", choices=ARMS, default="table1",
                   help="table1: the paper's scenario (default); panda: the 7-DOF arm's circle in a "
                        "vertical plane against a compliant half-space (udejax.models.scenario)")
    p.add_argument("--horizon", type=_positive_float, default=None,
                   help="rollout horizon [s] (default: the paper's 16 on table1, 4 on panda)")
    p.add_argument("--tune", type=_names, default=(),
                   help="extra parameters to tune besides amplitude,frequency: phase,offset")
    p.add_argument("--w-track", type=_weight, default=w.track,
                   help="weight of the squared noncontact RMS error [1/m^2]")
    p.add_argument("--w-force", type=_weight, default=w.force,
                   help="weight of the squared peak force [1/N^2] (or deformation [1/m^2])")
    p.add_argument("--w-stab", type=_weight, default=w.stab,
                   help="weight of the Theorem 1 penalty")
    p.add_argument("--force-metric", choices=FORCE_METRICS, default="force",
                   help="what --w-force weighs: the peak contact force or the wall deformation")
    p.add_argument("--learning-rate", type=_positive_float, default=0.15,
                   help="Adam's initial rate, cosine-decayed over --steps (default 0.15)")
    p.add_argument("--gradient-mode", choices=GRADIENT_MODES, default="forward",
                   help="forward: forward_gradient (default); grad: jax.value_and_grad through simulate")
    p.add_argument("--grid", type=int, default=0,
                   help="also run a vmapped grid search with N points per tuned parameter")
    p.add_argument("--measure-gradients", action="store_true",
                   help="time the two gradient modes first")
    p.add_argument("--no-progress", action="store_true", help="do not print a line per iteration")
    if target in COMMITTED:
        p.add_argument("--refresh-committed", action="store_true",
                       help=f"also copy before_after.png to {os.path.relpath(COMMITTED[target], ROOT)} "
                            "(committed, shown in docs/tuning.md)")
    return p


def _flat(params: dict) -> dict:
    """A result's parameters, one level: {"Kd": {"amplitude": ...}} as {"Kd.amplitude": ...}."""
    out = {}
    for k, v in params.items():
        out.update({f"{k}.{n}": x for n, x in v.items()} if isinstance(v, dict) else {k: v})
    return out


def run_script(target: str, argv=None) -> TuningResult:
    """Parse ``argv`` with ``build_parser(target)`` and call ``script_main``."""
    parser = build_parser(target)
    args = parser.parse_args(argv)
    if args.grid and args.grid < 2:
        parser.error(f"argument --grid: must be >= 2 points per parameter, got {args.grid}")
    if getattr(args, "refresh_committed", False) and args.arm != "table1":
        parser.error("argument --refresh-committed: the committed figure is the paper scenario's (--arm table1)")
    default_out = OUT[target] + ("" if args.arm == "table1" else f"_{args.arm}")
    return script_main(target, out=args.out or args.resume or default_out, resume=args.resume,
                       steps=args.steps, arm=args.arm,
                       starts=args.starts, horizon=args.horizon or HORIZON[args.arm],
                       tune=DEFAULT_TUNE + tuple(n for n in args.tune if n not in DEFAULT_TUNE),
                       w_track=args.w_track, w_force=args.w_force, w_stab=args.w_stab,
                       force_metric=args.force_metric, learning_rate=args.learning_rate,
                       gradient_mode=args.gradient_mode, grid=args.grid,
                       measure_gradients=args.measure_gradients, progress=not args.no_progress,
                       refresh_committed=getattr(args, "refresh_committed", False))


def script_main(target: str, *, out=None, resume=None, steps=20, starts=4, horizon=16.0, arm="table1",
                tune=DEFAULT_TUNE, w_track=Weights.track, w_force=Weights.force,
                w_stab=Weights.stab, force_metric="force", learning_rate=0.15,
                gradient_mode="forward", grid=0, measure_gradients=False,
                progress=True, refresh_committed=False) -> TuningResult:
    """What the two scripts do: tune, optionally grid-search, save and plot.

    ``out``: where to save (None: ``resume``'s folder, or nowhere); the
    command line defaults it to ``OUT[target]``. ``refresh_committed``: also
    copy ``before_after.png`` to ``COMMITTED[target]``."""
    if refresh_committed and (target not in COMMITTED or (out is None and resume is None)):
        raise ValueError(f"refresh_committed: needs out, and a target with a committed figure "
                         f"({sorted(COMMITTED)}), got out={out!r}, target={target!r}")
    problem = Problem(target=target, tune=tuple(tune), horizon=horizon,
                      weights=Weights(w_track, w_force, w_stab), force_metric=force_metric, arm=arm)
    out = out if out is not None else resume
    timings = None
    if measure_gradients:
        timings = measure_gradient_modes(problem, starts=1)
        print(f"gradients, 1 start, T = {horizon:g} s: " + ", ".join(
            f"{m} {timings[m]['run_s']:.2f} s/call (compile {timings[m]['compile_s']:.1f} s)"
            for m in GRADIENT_MODES) + f"; max rel. difference {timings['max_rel_diff']:.2e}")
    result = tune_schedule(problem, steps=steps, starts=starts, learning_rate=learning_rate,
                           gradient_mode=gradient_mode, out=out, resume=resume, progress=progress)
    drop = 100 * (1 - result.final_cost / result.initial_cost)
    print(f"{target} on {arm}: J {result.initial_cost:.5g} (paper's schedule) -> {result.final_cost:.5g} "
          f"({drop:.1f} % lower) in {result.iterations} iterations, {result.rollouts} rollouts, "
          f"{result.seconds:.0f} s [{result.gradient_mode} mode]")
    print("  tuned: " + ", ".join(f"{k} = {v:.5g}" for k, v in _flat(result.params).items())
          + f", alpha = {result.alpha:.4g} 1/s")
    st = result.stability
    print(f"  Theorem 1: {'feasible' if st['feasible'] else 'NOT feasible'}, alpha in "
          f"[{st['alpha_min']:.4g}, {st['alpha_max']:.4g}] 1/s, margin {st['margin']:.3g}")
    grid_res = None
    if grid:
        grid_res = grid_search(problem, grid, progress=progress)
        print(f"  grid search: best J {grid_res.cost:.5g} with {grid_res.rollouts} rollouts "
              f"({grid_res.seconds:.0f} s) at " + ", ".join(
                  f"{k} = {_flat(grid_res.params)[k]:.4g}" for k in problem.labels())
              + f"; optimiser {result.final_cost:.5g} with {result.rollouts} rollouts")
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        extra = {}
        if grid_res is not None:
            extra["grid"] = dataclasses.asdict(grid_res)
        if timings is not None:
            extra["gradient_timings"] = timings
        result.save(os.path.join(out, "result.json"), **extra)
        fig = plot_convergence(result, grid_res.cost if grid_res else None)
        fig.savefig(os.path.join(out, "convergence.png"), dpi=110)
        plt.close(fig)
        fig = plot_before_after(result)
        fig.savefig(os.path.join(out, "before_after.png"), dpi=110)
        plt.close(fig)
        print(f"  wrote {out}/result.json, convergence.png, before_after.png")
        if refresh_committed:
            shutil.copyfile(os.path.join(out, "before_after.png"), COMMITTED[target])
            print(f"  rewrote {os.path.relpath(COMMITTED[target], ROOT)} (committed)")
    return result
