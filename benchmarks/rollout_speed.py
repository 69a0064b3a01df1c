"""Rollout speed: udejax against a NumPy RK4 baseline and scipy's solve_ivp.

    python benchmarks/rollout_speed.py [--quick] [--json PATH]

Measures, in one process and side by side, env-steps per second (one RK4
step, dt = 1e-4 s, of one rollout) for:

- udejax: ``jax.jit(jax.vmap(...))`` of ``udejax.simulate`` over the
  stiffness offset of ``paper_scenario()``, at several batch sizes, in
  float64 and (at some sizes) float32; plus unbatched ``udejax.simulate``;
- the NumPy baseline (``baselines.rk4_batch``) at the same batch sizes;
- ``solve_ivp`` (``baselines.solve_ivp_single``) for one rollout, reported as
  wall time per simulated second and as RK4-equivalent steps per second.

Compile time is reported apart from run time. Each timing is the median of
``repeats`` runs after one warm-up run. Big batches use short horizons (the
rate is what counts; udejax evaluates the wall's branches with ``where``, so
a step costs the same in and out of contact). Before timing, the baselines
are checked against udejax on one horizon that includes wall contact.

Prints a table and writes ``benchmarks/results/rollout_speed.json``.
``--quick`` runs in about a minute, the default in a few minutes.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy

import udejax as u

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import baselines  # noqa: E402

DEFAULT_JSON = os.path.join(HERE, "results", "rollout_speed.json")
OFFSET_SPAN = 5.0  # members' stiffness offsets dK span [0, OFFSET_SPAN] N/m

# Horizons [s] per batch size: multiples of record_every * dt = 1 ms, chosen
# so that one timed run takes about 0.5-4 s on a 2-core CPU.
MODES = {
    "default": dict(
        batches=[1, 16, 256, 1024, 4096],
        jax_horizon={1: 4.0, 16: 2.0, 256: 0.25, 1024: 0.1, 4096: 0.025},
        numpy_horizon={1: 0.2, 16: 0.2, 256: 0.05, 1024: 0.02, 4096: 0.01},
        jax_repeats=5,
        numpy_repeats=3,
        f32_batches=[1, 256],
        check_horizon=4.0,
        check_batch=3,
        ivp_methods=["RK45", "DOP853"],
        ivp_horizon=1.0,
        ivp_repeats=3,
    ),
    "quick": dict(
        batches=[1, 16, 256],
        jax_horizon={1: 1.0, 16: 0.5, 256: 0.05},
        numpy_horizon={1: 0.05, 16: 0.05, 256: 0.02},
        jax_repeats=3,
        numpy_repeats=3,
        f32_batches=[1],
        check_horizon=2.0,
        check_batch=2,
        ivp_methods=["RK45"],
        ivp_horizon=0.5,
        ivp_repeats=3,
    ),
}


# ------------------------------------------------------------------ udejax


def _positions(base, dk):
    """End-effector positions ``(N, 2)`` [m] of ``base`` with K_d offset by ``dk`` [N/m]."""
    kd = base.Kd.replace(offset=base.Kd.offset + dk)
    return u.simulate(base.replace(Kd=kd), check=False).x


_batched_positions = jax.jit(jax.vmap(_positions, in_axes=(None, 0)))


def _offsets(batch, dtype=np.float64):
    """``(B,)`` stiffness offsets [N/m], evenly spread over [0, OFFSET_SPAN]."""
    return np.linspace(0.0, OFFSET_SPAN, batch).astype(dtype)


def _scenario(horizon, dtype):
    return u.paper_scenario(t_final=horizon).astype(dtype)


def _median_time(fn, repeats):
    """Warm up once, then the median and all of ``repeats`` wall times [s] of ``fn()``."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def time_udejax(batch, horizon, dtype, repeats):
    """Compile once, then time ``batch`` vmapped rollouts of ``horizon`` seconds.

    JAX's in-memory caches are cleared first, so that the compile time is a
    cold one even when the agreement check compiled the same shape.
    """
    jax.clear_caches()
    base = _scenario(horizon, dtype)
    dks = jnp.asarray(_offsets(batch), dtype)
    t0 = time.perf_counter()
    compiled = _batched_positions.lower(base, dks).compile()
    compile_s = time.perf_counter() - t0
    median, times = _median_time(lambda: compiled(base, dks).block_until_ready(), repeats)
    steps = batch * base.n_steps
    return dict(impl="udejax", dtype=jnp.dtype(dtype).name, batch=batch, horizon_s=horizon,
                repeats=repeats, compile_s=compile_s, run_s=median, runs_s=times,
                steps_per_s=steps / median)


def time_udejax_simulate(horizon, repeats):
    """Unbatched ``udejax.simulate`` (check=False), as a user calls it for one rollout.

    Its jit compiles on the first call, so compile time here is the first
    call's time less the median run.
    """
    jax.clear_caches()
    s = _scenario(horizon, jnp.float64)

    def run():
        u.simulate(s, check=False).x.block_until_ready()

    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    median, times = _median_time(run, repeats)
    return dict(impl="udejax.simulate", dtype="float64", batch=1, horizon_s=horizon,
                repeats=repeats, compile_s=first - median, run_s=median, runs_s=times,
                steps_per_s=s.n_steps / median)


# --------------------------------------------------------------- baselines


def time_numpy(batch, horizon, repeats):
    """Time ``baselines.rk4_batch`` for ``batch`` members over ``horizon`` seconds."""
    dks = _offsets(batch)
    median, times = _median_time(lambda: baselines.rk4_batch(dks, horizon), repeats)
    steps = batch * int(round(horizon / baselines.DT))
    return dict(impl="numpy", dtype="float64", batch=batch, horizon_s=horizon, repeats=repeats,
                compile_s=0.0, run_s=median, runs_s=times, steps_per_s=steps / median)


def time_solve_ivp(method, horizon, repeats):
    """Time one ``solve_ivp`` rollout; rate in RK4-equivalent steps (dt = 1e-4 s) per second."""
    t_eval = np.arange(int(round(horizon / 1e-3)) + 1) * 1e-3
    nfev = []

    def run():
        nfev.append(baselines.solve_ivp_single(0.0, t_eval, method=method)[1].nfev)

    median, times = _median_time(run, repeats)
    return dict(impl=f"solve_ivp[{method}]", dtype="float64", batch=1, horizon_s=horizon,
                repeats=repeats, compile_s=0.0, run_s=median, runs_s=times,
                steps_per_s=horizon / baselines.DT / median, s_per_sim_s=median / horizon,
                nfev=nfev[-1])


# --------------------------------------------------------------- agreement


def check_agreement(horizon, batch, ivp_methods):
    """Max end-effector differences [m] of the baselines and float32 from udejax float64."""
    dks = _offsets(batch)
    base = _scenario(horizon, jnp.float64)
    x_jax = np.asarray(_batched_positions(base, jnp.asarray(dks)))  # (B, N, 2)
    t, x_np, _ = baselines.rk4_batch(dks, horizon)
    out = dict(horizon_s=horizon, batch=batch, offsets=dks.tolist(),
               wall_contact=bool(np.any(x_jax[..., 0] > baselines.WALL_X)),
               numpy_rk4_max_abs_m=float(np.abs(x_jax - x_np).max()))
    for method in ivp_methods:
        x_ivp, _ = baselines.solve_ivp_single(dks[0], t, method=method)
        out[f"solve_ivp[{method}]_max_abs_m"] = float(np.abs(x_jax[0] - x_ivp).max())
    base32 = _scenario(horizon, jnp.float32)
    x32 = np.asarray(_batched_positions(base32, jnp.asarray(dks[:1], jnp.float32)))
    out["float32_max_abs_m"] = float(np.abs(x_jax[:1] - x32.astype(np.float64)).max())
    return out


# -------------------------------------------------------------------- main


def _git_commit():
    """HEAD commit, with ``+dirty`` for local changes (or None)."""
    try:
        run = dict(cwd=ROOT, capture_output=True, text=True, check=True)
        head = subprocess.run(["git", "rev-parse", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], **run).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def _ratios(results, ivp):
    """udejax / NumPy rate per batch size, float32 / float64, and udejax vs solve_ivp."""
    by = {(r["impl"], r["dtype"], r["batch"]): r["steps_per_s"] for r in results}
    out = {"udejax_over_numpy": {}, "float32_over_float64": {}, "udejax_B1_over_solve_ivp": {}}
    for (impl, dtype, b), rate in by.items():
        if impl == "udejax" and dtype == "float64" and ("numpy", "float64", b) in by:
            out["udejax_over_numpy"][str(b)] = rate / by[("numpy", "float64", b)]
        if impl == "udejax" and dtype == "float32" and ("udejax", "float64", b) in by:
            out["float32_over_float64"][str(b)] = rate / by[("udejax", "float64", b)]
    single = by.get(("udejax.simulate", "float64", 1), by.get(("udejax", "float64", 1)))
    for r in ivp:
        out["udejax_B1_over_solve_ivp"][r["impl"]] = single / r["steps_per_s"]
    return out


def _print_table(results, ratios, agreement):
    print(f"\n{'impl':<20}{'dtype':<9}{'B':>6}{'horizon s':>11}{'compile s':>11}"
          f"{'run s':>10}{'steps/s':>14}")
    for r in results:
        print(f"{r['impl']:<20}{r['dtype']:<9}{r['batch']:>6}{r['horizon_s']:>11.3g}"
              f"{r['compile_s']:>11.2f}{r['run_s']:>10.3f}{r['steps_per_s']:>14,.0f}")
    print("\nudejax / NumPy (env-steps/s): "
          + ", ".join(f"B={b}: {v:.1f}x" for b, v in ratios["udejax_over_numpy"].items()))
    print("float32 / float64 (udejax):   "
          + ", ".join(f"B={b}: {v:.2f}x" for b, v in ratios["float32_over_float64"].items()))
    print("udejax one rollout / solve_ivp: "
          + ", ".join(f"{k}: {v:.0f}x" for k, v in ratios["udejax_B1_over_solve_ivp"].items()))
    print(f"\nagreement with udejax float64 over {agreement['horizon_s']} s "
          f"(wall contact: {agreement['wall_contact']}), max |Δx| [m]:")
    for k, v in agreement.items():
        if k.endswith("_max_abs_m"):
            print(f"  {k[: -len('_max_abs_m')]:<22}{v:.3e}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short run (about a minute)")
    parser.add_argument("--json", default=DEFAULT_JSON, help="where to write the results")
    args = parser.parse_args(argv)
    mode = "quick" if args.quick else "default"
    cfg = MODES[mode]
    started = time.perf_counter()

    print(f"agreement check ({cfg['check_horizon']} s) ...", flush=True)
    agreement = check_agreement(cfg["check_horizon"], cfg["check_batch"], cfg["ivp_methods"])

    results = []
    for b in cfg["batches"]:
        print(f"udejax B={b} ...", flush=True)
        results.append(time_udejax(b, cfg["jax_horizon"][b], jnp.float64, cfg["jax_repeats"]))
        if b in cfg["f32_batches"]:
            results.append(time_udejax(b, cfg["jax_horizon"][b], jnp.float32, cfg["jax_repeats"]))
    print("udejax.simulate (unbatched) ...", flush=True)
    results.append(time_udejax_simulate(cfg["jax_horizon"][1], cfg["jax_repeats"]))
    for b in cfg["batches"]:
        print(f"numpy B={b} ...", flush=True)
        results.append(time_numpy(b, cfg["numpy_horizon"][b], cfg["numpy_repeats"]))
    ivp = []
    for method in cfg["ivp_methods"]:
        print(f"solve_ivp {method} ...", flush=True)
        ivp.append(time_solve_ivp(method, cfg["ivp_horizon"], cfg["ivp_repeats"]))
    results += ivp

    ratios = _ratios(results, ivp)
    _print_table(results, ratios, agreement)
    total = time.perf_counter() - started
    print(f"\ntotal wall time {total:.1f} s")

    report = dict(
        benchmark="rollout_speed",
        mode=mode,
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        git_commit=_git_commit(),
        machine=dict(cpu_count=os.cpu_count(), platform=platform.platform(),
                     processor=platform.processor(), python=platform.python_version(),
                     jax=jax.__version__, jax_devices=[str(d) for d in jax.devices()],
                     numpy=np.__version__, scipy=scipy.__version__,
                     xla_flags=os.environ.get("XLA_FLAGS")),
        settings=dict(dt_s=baselines.DT, record_every=10, offsets_span_N_per_m=OFFSET_SPAN,
                      timing="median of `repeats` runs after one warm-up run; compile apart",
                      solve_ivp=dict(rtol=1e-8, atol=1e-10, max_step_s=1e-3), **cfg),
        agreement=agreement,
        results=results,
        ratios=ratios,
        total_wall_s=total,
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(report, fh, indent=2, default=str)
    print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
