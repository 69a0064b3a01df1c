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

# The names the parser needs import no JAX, so that --help answers at once;
# the rest is reached through ``tuning`` when a run needs it.
import udejax
from udejax import tune as tuning
from udejax.tune import (
    ARMS,
    CERTIFICATES,
    DEFAULT_TUNE,
    FORCE_METRICS,
    GRADIENT_MODES,
    PARAMETERS,
    TuningWeights as Weights,
    spline_knots,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Where a run writes without --out (ignored by git), per target.
OUT = {"Kd": os.path.join(ROOT, "out", "tune_stiffness"), "Cd": os.path.join(ROOT, "out", "tune_damping"),
       "Kd+Cd": os.path.join(ROOT, "out", "tune_impedance")}
# The horizon [s] a run takes unless --horizon says otherwise, per --arm: the
# paper's 16 s, and one turn of the panda's circle.
HORIZON = {"table1": 16.0, "panda": 4.0}
# Adam's initial rate: for a nominal run, and for a robust one, whose mean
# over plants has the cliffs of the plants that chatter (measured: from the
# nominal optimum, 0.15 overshot after one step and 0.05 kept descending).
LEARNING_RATE = 0.15
ROBUST_LEARNING_RATE = 0.05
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


def _fraction(text):
    v = _positive_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"must be a fraction in (0, 1], got {text}")
    return v


def _schedule_form(text):
    try:
        spline_knots(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("schedule: ")) from None
    return text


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
    p.add_argument("--steps", type=_positive_int, default=20, help="optimiser iterations (default: %(default)s)")
    p.add_argument("--starts", type=_positive_int, default=None,
                   help="starting points (vmapped; default 4, or 1 with --robust: the nominal optimum)")
    p.add_argument("--arm", choices=ARMS, default="table1",
                   help="table1: the paper's scenario (default); panda: the 7-DOF arm's circle in a "
                        "vertical plane against a compliant half-space (udejax.plant.models.scenario)")
    p.add_argument("--horizon", type=_positive_float, default=None,
                   help="rollout horizon [s] (default: the paper's 16 on table1, 4 on panda)")
    p.add_argument("--tune", type=_names, default=(),
                   help="extra parameters to tune besides amplitude,frequency: phase,offset (default: none)")
    p.add_argument("--w-track", type=_weight, default=w.track,
                   help="weight of the squared noncontact RMS error [1/m^2] (default: %(default)g)")
    p.add_argument("--w-force", type=_weight, default=w.force,
                   help="weight of the squared peak force [1/N^2] (or deformation [1/m^2]) (default: %(default)g)")
    p.add_argument("--w-stab", type=_weight, default=w.stab,
                   help="weight of the Theorem 1 penalty (default: %(default)g)")
    p.add_argument("--force-metric", choices=FORCE_METRICS, default="force",
                   help="what --w-force weighs: the peak contact force or the wall deformation (default: %(default)s)")
    p.add_argument("--learning-rate", type=_positive_float, default=None,
                   help=f"Adam's initial rate, cosine-decayed over --steps (default {LEARNING_RATE}, or "
                        f"{ROBUST_LEARNING_RATE} for the robust run of --robust)")
    p.add_argument("--gradient-mode", choices=GRADIENT_MODES, default="forward",
                   help="forward: forward_gradient (default); grad: jax.value_and_grad through simulate")
    p.add_argument("--grid", type=int, default=0,
                   help="also run a vmapped grid search with N points per tuned parameter (default: 0, none)")
    p.add_argument("--measure-gradients", action="store_true",
                   help="time the two gradient modes first")
    p.add_argument("--schedule", type=_schedule_form, default="sinusoid", metavar="FORM",
                   help="sinusoid (default), or spline:K: a C2 spline through K knots evenly over the "
                        "horizon, every knot's value tuned (starting from the paper's, sampled there)")
    p.add_argument("--tune-filter", action="store_true",
                   help="also tune the first-order filter's T, keeping the linearised contact loop's "
                        "least-damped mode at damping ratio >= --zeta-margin")
    p.add_argument("--zeta-margin", type=_positive_float, default=0.15,
                   help="with --tune-filter: the contact damping ratio to keep (default 0.15)")
    p.add_argument("--certificate", choices=CERTIFICATES, default="theorem1",
                   help="the stability test of the penalty: theorem1 (default; certifies), or floquet (the "
                        "exact test of the target impedance with the horizon's schedules repeated; a result "
                        "is then stable, and certified only if Theorem 1 also holds)")
    p.add_argument("--min-decay-rate", type=_positive_float, default=1.0,
                   help="with --certificate floquet: the slowest mode's least mean decay rate [1/s] (default 1)")
    p.add_argument("--robust", type=_positive_int, default=0, metavar="N",
                   help="tune for the mean cost over N random plants (masses x0.8-1.2, payload 0-1 kg, "
                        "wall 300-3000 N/m), starting from the nominal run's optimum (see --nominal; default: 0, "
                        "a nominal run)")
    p.add_argument("--cvar", type=_fraction, default=1.0, metavar="Q",
                   help="with --robust: tune for the mean of the worst Q fraction of the plants instead "
                        "(default: %(default)g, all of them)")
    p.add_argument("--held-out", type=_positive_int, default=0, metavar="M",
                   help="evaluate the tuned, the nominally tuned and the paper's schedules on M fresh "
                        "plants (default 32 with --robust)")
    p.add_argument("--nominal", metavar="DIR",
                   help="with --robust: the nominal run (its result.json) to start from and compare with "
                        "(default: run it first, into OUT/nominal, resumable)")
    p.add_argument("--plant-seed", type=int, default=0,
                   help="seed of the training plants (held-out: a second stream; default: %(default)s)")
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


def _nominal_run(problem, nominal, out, **kwargs) -> tuning.TuningResult:
    """The nominal optimum a robust run starts from: ``nominal``'s result.json
    (which must be of the same problem), or a nominal run into ``out/nominal``
    (resumed if a killed one is there)."""
    if nominal is not None:
        r = tuning.TuningResult.load(os.path.join(nominal, "result.json"))
        mine = dict(target=problem.target, tune=problem.tune, horizon=problem.horizon, arm=problem.arm,
                    plants=0, weights=dict(dataclasses.asdict(problem.weights), force_metric=problem.force_metric))
        theirs = dict(target=r.target, tune=tuple(r.tune), horizon=r.horizon, arm=r.arm, plants=r.plants,
                      weights=r.weights)
        diff = sorted(k for k in mine if mine[k] != theirs[k])
        if diff:
            raise ValueError(f"nominal: {nominal}/result.json is of another problem (differs in {diff})")
        return r
    folder = None if out is None else os.path.join(out, "nominal")
    resume = folder if folder is not None and os.path.exists(os.path.join(folder, "state.npz")) else None
    print(f"nominal run first (the robust run starts from its optimum){'' if folder is None else ' into ' + folder}")
    return tuning.tune_schedule(problem, out=folder, resume=resume, starts=4, **kwargs)


def _shown(name, value) -> str:
    """One tuned parameter as printed: a number, or a spline's knot values as their range."""
    if isinstance(value, list):
        return f"{name} in [{min(value):.5g}, {max(value):.5g}] ({len(value)} knots)"
    return f"{name} = {value:.5g}"


def run_script(target: str, argv=None) -> tuning.TuningResult:
    """Parse ``argv`` with ``build_parser(target)`` and call ``script_main``."""
    parser = build_parser(target)
    args = parser.parse_args(argv)
    udejax.enable_compilation_cache()  # keep the compiled programs for the next run
    if args.grid and args.grid < 2:
        parser.error(f"argument --grid: must be >= 2 points per parameter, got {args.grid}")
    if getattr(args, "refresh_committed", False) and args.arm != "table1":
        parser.error("argument --refresh-committed: the committed figure is the paper scenario's (--arm table1)")
    if (args.robust or args.held_out) and args.arm != "table1":
        parser.error("argument --robust/--held-out: the random plants are Table I's arm and the paper's wall "
                     "(--arm table1)")
    for flag in ("cvar", "nominal"):
        if getattr(args, flag) not in (None, 1.0) and not args.robust:
            parser.error(f"argument --{flag}: needs --robust N")
    if args.tune_filter and args.arm != "table1":
        parser.error("argument --tune-filter: the linearised contact model is of the paper's wall (--arm table1)")
    if args.schedule != "sinusoid" and (args.tune or args.grid):
        parser.error("argument --schedule: a spline tunes its knots; --tune and --grid are for sinusoids")
    if args.zeta_margin >= 1:
        parser.error(f"argument --zeta-margin: must be a damping ratio below 1, got {args.zeta_margin}")
    # Each variant writes into its own folder unless --out says otherwise.
    default_out = OUT[target] + "".join(
        suffix for on, suffix in ((args.arm != "table1", f"_{args.arm}"),
                                  (args.schedule != "sinusoid", "_" + args.schedule.replace(":", "")),
                                  (args.tune_filter, "_filter"), (args.certificate != "theorem1", "_floquet"),
                                  (bool(args.robust), "_robust")) if on)
    return script_main(target, out=args.out or args.resume or default_out, resume=args.resume,
                       steps=args.steps, arm=args.arm, robust=args.robust, cvar=args.cvar,
                       held_out=args.held_out or (32 if args.robust else 0), nominal=args.nominal,
                       plant_seed=args.plant_seed, schedule=args.schedule, tune_filter=args.tune_filter,
                       zeta_margin=args.zeta_margin, certificate=args.certificate,
                       min_decay_rate=args.min_decay_rate,
                       starts=args.starts or (1 if args.robust else 4), horizon=args.horizon or HORIZON[args.arm],
                       tune=DEFAULT_TUNE + tuple(n for n in args.tune if n not in DEFAULT_TUNE),
                       w_track=args.w_track, w_force=args.w_force, w_stab=args.w_stab,
                       force_metric=args.force_metric, learning_rate=args.learning_rate,
                       gradient_mode=args.gradient_mode, grid=args.grid,
                       measure_gradients=args.measure_gradients, progress=not args.no_progress,
                       refresh_committed=getattr(args, "refresh_committed", False))


def script_main(target: str, *, out=None, resume=None, steps=20, starts=4, horizon=16.0, arm="table1",
                tune=DEFAULT_TUNE, w_track=Weights.track, w_force=Weights.force,
                w_stab=Weights.stab, force_metric="force", learning_rate=None,
                gradient_mode="forward", grid=0, measure_gradients=False,
                progress=True, refresh_committed=False, robust=0, cvar=1.0, held_out=0, nominal=None,
                plant_seed=0, schedule="sinusoid", tune_filter=False, zeta_margin=0.15,
                certificate="theorem1", min_decay_rate=1.0) -> tuning.TuningResult:
    """What the scripts do: tune, optionally grid-search, save and plot.

    ``robust`` N > 0: tune for the risk-weighted cost over N random plants
    (``cvar``: the worst fraction), starting from the nominal run's optimum:
    ``nominal``'s result.json, or a nominal run with the same settings made
    first into ``out/nominal``. ``learning_rate`` None: ``LEARNING_RATE``,
    or ``ROBUST_LEARNING_RATE`` for the robust run (its nominal run keeps
    ``LEARNING_RATE``). ``held_out`` M > 0: then evaluate the
    tuned, the nominally tuned (with ``robust``) and the paper's schedules
    on M fresh plants, into the result's ``held_out``.

    ``out``: where to save (None: ``resume``'s folder, or nowhere); the
    command line defaults it to ``OUT[target]``. ``refresh_committed``: also
    copy ``before_after.png`` to ``COMMITTED[target]``."""
    if refresh_committed and (target not in COMMITTED or (out is None and resume is None)):
        raise ValueError(f"refresh_committed: needs out, and a target with a committed figure "
                         f"({sorted(COMMITTED)}), got out={out!r}, target={target!r}")
    problem = tuning.TuningProblem(target=target, tune=tuple(tune), horizon=horizon,
                      weights=Weights(w_track, w_force, w_stab), force_metric=force_metric, arm=arm,
                      plants=robust, cvar=cvar, seed=plant_seed, schedule=schedule, tune_filter=tune_filter,
                      zeta_margin=zeta_margin, certificate=certificate, min_decay_rate=min_decay_rate)
    out = out if out is not None else resume
    start = None
    if robust:
        start = _nominal_run(dataclasses.replace(problem, plants=0, cvar=1.0), nominal, out, steps=steps,
                             learning_rate=learning_rate or LEARNING_RATE, gradient_mode=gradient_mode,
                             progress=progress)
    if learning_rate is None:
        learning_rate = ROBUST_LEARNING_RATE if robust else LEARNING_RATE
    timings = None
    if measure_gradients:
        timings = tuning.measure_gradient_modes(problem, starts=1)
        print(f"gradients, 1 start, T = {horizon:g} s: " + ", ".join(
            f"{m} {timings[m]['run_s']:.2f} s/call (compile {timings[m]['compile_s']:.1f} s)"
            for m in GRADIENT_MODES) + f"; max rel. difference {timings['max_rel_diff']:.2e}")
    result = tuning.tune_schedule(problem, steps=steps, starts=starts, learning_rate=learning_rate,
                           gradient_mode=gradient_mode, out=out, resume=resume, progress=progress,
                           start=start)
    if held_out:
        candidates = {"tuned": result.replacements(), "paper": {}}
        if start is not None:
            candidates["nominal_tuned"] = start.replacements()
        stats = tuning.evaluate_held_out(problem, candidates, held_out)
        result = dataclasses.replace(result, held_out=dict(
            plants=held_out, seed=list(tuning.held_out_seed(problem)),
            **{k: v["mean"] for k, v in stats.items()}, p95={k: v["p95"] for k, v in stats.items()},
            diverged={k: v["diverged"] for k, v in stats.items()}, costs={k: v["costs"] for k, v in stats.items()}))
    drop = 100 * (1 - result.final_cost / result.initial_cost)
    start_label = "paper's schedule" if schedule == "sinusoid" else "paper's, sampled at the knots"
    print(f"{target} on {arm}: J {result.initial_cost:.5g} ({start_label}) -> {result.final_cost:.5g} "
          f"({abs(drop):.1f} % {'lower' if drop >= 0 else 'higher'}) in {result.iterations} iterations, "
          f"{result.rollouts} rollouts, "
          f"{result.seconds:.0f} s [{result.gradient_mode} mode]")
    print("  tuned: " + ", ".join(_shown(k, v) for k, v in _flat(result.params).items()
                                  if not k.endswith("times")) + f", alpha = {result.alpha:.4g} 1/s")
    st = result.stability
    print(f"  Theorem 1{' (not the penalty)' if certificate == 'floquet' else ''}: "
          f"{'feasible' if st['feasible'] else 'NOT feasible'}, alpha in "
          f"[{st['alpha_min']:.4g}, {st['alpha_max']:.4g}] 1/s, margin {st['margin']:.3g}")
    if certificate == "floquet":
        print(f"  Floquet, the horizon's schedules repeated: "
              f"{'stable' if st['floquet_stable'] else 'NOT stable'} for the target impedance (4), decay rate "
              f"{st['floquet_decay_rate']:.4g} 1/s (least asked {min_decay_rate:g}); tuned under Floquet, so "
              f"{'also certified by Theorem 1' if st['feasible'] else 'NOT certified by Theorem 1'}")
    if result.filter_T is not None:
        print(f"  filter T {result.initial_filter_T:.4g} -> {result.filter_T:.4g} s; contact damping ratio "
              f"{st['contact_damping']:.3f} ({'meets' if st['contact_damping_ok'] else 'BELOW'} {zeta_margin:g})")
    if result.held_out:
        h = result.held_out
        print(f"  held out, {h['plants']} fresh plants (mean / 95th percentile of J_sim): " + "; ".join(
            f"{k} {h[k]:.4g} / {h['p95'][k]:.4g}" for k in ("tuned", "nominal_tuned", "paper") if k in h))
    grid_res = None
    if grid:
        grid_res = tuning.grid_search(problem, grid, progress=progress)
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
        fig = udejax.plotting.plot_convergence(result, grid_res.cost if grid_res else None)
        fig.savefig(os.path.join(out, "convergence.png"), dpi=110)
        plt.close(fig)
        fig = udejax.plotting.plot_before_after(result)
        fig.savefig(os.path.join(out, "before_after.png"), dpi=110)
        plt.close(fig)
        print(f"  wrote {out}/result.json, convergence.png, before_after.png")
        if refresh_committed:
            shutil.copyfile(os.path.join(out, "before_after.png"), COMMITTED[target])
            print(f"  rewrote {os.path.relpath(COMMITTED[target], ROOT)} (committed)")
    return result
