"""udejax's speed, side by side with what a user would write instead.

    python benchmarks/run.py [--quick | --full] [--json PATH] [--refresh-committed]

One process measures, in the same run so that ratios are fair on a shared
and noisy machine (every rollout timing is the median of several runs after
a warm-up, each gradient mode one run after its compiling one; compile time
is reported apart):

- rollout throughput, in env-steps per second (one RK4 step, dt = 1e-4 s, of
  one rollout), of the paper scenario swept over its stiffness offset, at
  batch sizes 1, 16, 256, 1024 and 4096: B = 1 through ``udejax.simulate``,
  larger batches through ``udejax.run_batch`` on one device and split over
  every local device (one per CPU core: this script sets
  ``--xla_force_host_platform_device_count`` unless XLA_FLAGS is given);
- the NumPy baseline (``baselines.rk4_batch``, vectorised over the batch) at
  the same batch sizes, and ``solve_ivp`` for one rollout;
- the cost of the gradient of a tuning cost (tracking + peak force) with
  respect to 4 schedule parameters, as a ratio to one forward rollout:
  ``jax.jacfwd``, ``udejax.forward_gradient`` and ``jax.grad`` with and
  without per-block checkpointing, each in a process of its own so that its
  peak RSS is its own, at 16 s (and 160 s with ``--full``);
- float32 against float64: speed, and the error on the trajectory.

Before timing, the baselines and the fast path are checked against udejax's
reference path on a horizon with wall contact. Prints a table and writes
``out/benchmarks/run.json`` (``--refresh-committed``: the committed
``benchmarks/results/run.json`` that the README quotes). The default takes about 4 minutes on a
2-core CPU; ``--quick`` about 2 (115 s measured on a 2-core machine; it
varies); ``--full`` adds the 160 s gradients (about 10 more minutes).
"""

from __future__ import annotations

import os

if "XLA_FLAGS" not in os.environ:  # one XLA device per core, before JAX starts
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count() or 1}"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

import udejax as u  # noqa: E402
from udejax import _simulate  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import baselines  # noqa: E402

DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "run.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "run.json")  # what the README quotes
OFFSET_SPAN = 5.0  # members' stiffness offsets dK span [0, OFFSET_SPAN] N/m

# Horizons [s] per batch size, so that one timed run takes about 0.3-3 s.
MODES = {
    "default": dict(
        batches=[1, 16, 256, 1024, 4096],
        jax_horizon={1: 16.0, 16: 2.0, 256: 0.5, 1024: 0.2, 4096: 0.05},
        numpy_horizon={1: 0.2, 16: 0.2, 256: 0.05, 1024: 0.02, 4096: 0.01},
        repeats=3, numpy_repeats=3,
        f32_batches=[1, 1024],
        check_horizon=4.0, check_batch=3,
        ivp_horizon=1.0, ivp_repeats=3,
        # One timed run after the compiling one: the reverse modes take
        # 10-30 s each, and a second run would push the whole past 5 min.
        grad_horizons=[16.0], grad_repeats=1,
    ),
    "quick": dict(
        batches=[1, 16, 256, 1024],
        jax_horizon={1: 4.0, 16: 0.5, 256: 0.1, 1024: 0.05},
        numpy_horizon={1: 0.05, 16: 0.05, 256: 0.02, 1024: 0.01},
        repeats=3, numpy_repeats=3,
        f32_batches=[1],
        check_horizon=2.0, check_batch=2,
        ivp_horizon=0.5, ivp_repeats=3,
        grad_horizons=[2.0], grad_repeats=3,
    ),
}
MODES["full"] = dict(MODES["default"], grad_horizons=[16.0, 160.0])

GRAD_MODES = ("forward", "jacfwd", "forward_gradient", "grad", "grad_no_checkpoint")


# ------------------------------------------------------------------ helpers


def _median_time(fn, repeats):
    """Warm up once, then the median and all of ``repeats`` wall times [s] of ``fn()``."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _offsets(batch):
    """``(B,)`` stiffness offsets [N/m], evenly spread over [0, OFFSET_SPAN]."""
    return np.linspace(0.0, OFFSET_SPAN, batch)


def _members(batch, horizon, dtype=jnp.float64):
    base = u.paper_scenario(t_final=horizon)
    kd = base.Kd
    return [base.replace(Kd=kd.replace(offset=kd.offset + d)).astype(dtype) for d in _offsets(batch)]


def _one_device_mesh():
    return jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.BATCH_AXIS,))


# ------------------------------------------------------------------ udejax


def time_single(horizon, dtype, repeats):
    """One rollout through ``udejax.simulate``'s compiled function (no checks)."""
    jax.clear_caches()
    s = u.paper_scenario(t_final=horizon).astype(dtype)
    t0 = time.perf_counter()
    compiled = _simulate._rollout_jit.lower(s).compile()
    compile_s = time.perf_counter() - t0
    median, times = _median_time(lambda: compiled(s).x.block_until_ready(), repeats)
    return dict(impl="udejax", devices=1, dtype=jnp.dtype(dtype).name, batch=1, horizon_s=horizon,
                compile_s=compile_s, run_s=median, runs_s=times, steps_per_s=s.n_steps / median)


def time_batch(batch, horizon, dtype, repeats, mesh):
    """``batch`` members through ``udejax.run_batch`` over ``mesh``."""
    jax.clear_caches()
    batch_s, batched = u.share_scenarios(_members(batch, horizon, dtype))
    t0 = time.perf_counter()
    u.run_batch(batch_s, batched, mesh).x.block_until_ready()  # compiles
    first = time.perf_counter() - t0
    median, times = _median_time(lambda: u.run_batch(batch_s, batched, mesh).x.block_until_ready(),
                                 repeats)
    n_steps = int(round(horizon / 1e-4))
    return dict(impl="udejax", devices=mesh.size, dtype=jnp.dtype(dtype).name, batch=batch,
                horizon_s=horizon, compile_s=first - median, run_s=median, runs_s=times,
                steps_per_s=batch * n_steps / median)


def time_numpy(batch, horizon, repeats):
    median, times = _median_time(lambda: baselines.rk4_batch(_offsets(batch), horizon), repeats)
    steps = batch * int(round(horizon / baselines.DT))
    return dict(impl="numpy", devices=1, dtype="float64", batch=batch, horizon_s=horizon,
                compile_s=0.0, run_s=median, runs_s=times, steps_per_s=steps / median)


def time_solve_ivp(horizon, repeats, method="RK45"):
    """One solve_ivp rollout; its rate in RK4-equivalent steps (dt = 1e-4 s) per second."""
    t_eval = np.arange(int(round(horizon / 1e-3)) + 1) * 1e-3
    median, times = _median_time(lambda: baselines.solve_ivp_single(0.0, t_eval, method=method),
                                 repeats)
    return dict(impl=f"solve_ivp[{method}]", devices=1, dtype="float64", batch=1,
                horizon_s=horizon, compile_s=0.0, run_s=median, runs_s=times,
                steps_per_s=horizon / baselines.DT / median)


# --------------------------------------------------------------- agreement


def check_agreement(horizon, batch):
    """Max end-effector differences [m] from udejax's reference path (float64)."""
    members = _members(batch, horizon)
    ref = np.stack([np.asarray(jax.jit(_simulate._reference_rollout)(s).x) for s in members])
    fast = np.asarray(u.simulate_batch(members, check=False, mesh=_one_device_mesh()).x)
    single = np.asarray(u.simulate(members[0], check=False).x)
    t, x_np, _ = baselines.rk4_batch(_offsets(batch), horizon)
    x_ivp, _ = baselines.solve_ivp_single(0.0, t)
    x32 = np.asarray(u.simulate(members[0].astype(jnp.float32), check=False).x, dtype=float)
    return dict(
        horizon_s=horizon, batch=batch, wall_contact=bool(np.any(ref[..., 0] > baselines.WALL_X)),
        fast_batch_max_abs_m=float(np.abs(fast - ref).max()),
        fast_single_max_abs_m=float(np.abs(single - ref[0]).max()),
        numpy_rk4_max_abs_m=float(np.abs(x_np - ref).max()),
        solve_ivp_max_abs_m=float(np.abs(x_ivp - ref[0]).max()),
        float32_max_abs_m=float(np.abs(x32 - ref[0]).max()),
    )


# ---------------------------------------------------------------- gradients


def _grad_problem(horizon):
    """The tuning cost of 4 schedule parameters and the point to differentiate at."""
    base = u.paper_scenario(t_final=horizon)

    def make(p):
        return base.replace(Kd=u.sinusoid(p[0], p[1], 20.0), Cd=u.sinusoid(p[2], p[3], 1.0))

    def metric(traj):
        return (1.5e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2)
                + 1.5 * u.peak_contact_force(traj) ** 2)

    return make, metric, jnp.array([10.0, np.pi / 2, 0.5, np.pi / 2])


def _grad_fn(mode, horizon):
    make, metric, p = _grad_problem(horizon)

    def cost(q, checkpoint=True):
        return metric(_simulate._rollout(make(q), checkpoint=checkpoint))

    fns = {
        "forward": cost,
        "jacfwd": jax.jacfwd(cost),
        "forward_gradient": lambda q: u.forward_gradient(make, metric, q),
        "grad": jax.grad(cost),
        "grad_no_checkpoint": jax.grad(lambda q: cost(q, checkpoint=False)),
    }
    return jax.jit(fns[mode]), p


_GRAD_CHILD = """
import json, statistics, sys, time
sys.path.insert(0, {here!r})
import jax, run
fn, p = run._grad_fn({mode!r}, {horizon!r})
t0 = time.perf_counter()
jax.block_until_ready(fn(p))
first = time.perf_counter() - t0
times = []
for _ in range({repeats!r}):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(p))
    times.append(time.perf_counter() - t0)
run_s = statistics.median(times)
# VmHWM, not ru_maxrss: the latter keeps the parent's size from before exec.
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps(dict(run_s=run_s, runs_s=times, compile_s=first - run_s, peak_rss_mib=hwm / 1024)))
"""


def time_gradient(mode, horizon, repeats):
    """Run time [s] and peak RSS [MiB] of one gradient mode, in a fresh process.

    A process of its own gives each mode's own peak memory; it runs on one
    device, like the rollout it is compared with.
    """
    code = _GRAD_CHILD.format(here=HERE, mode=mode, horizon=horizon, repeats=repeats)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=3600)
    if res.returncode != 0:
        tail = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "failed"
        return dict(error=tail)
    return json.loads(res.stdout.strip().splitlines()[-1])


def time_gradients(horizon, repeats):
    """Every gradient mode at ``horizon`` [s], with its ratio to the forward rollout."""
    out = {mode: time_gradient(mode, horizon, repeats) for mode in GRAD_MODES}
    for r in out.values():
        if "run_s" in r and "run_s" in out["forward"]:
            r["over_forward"] = r["run_s"] / out["forward"]["run_s"]
    return out


# -------------------------------------------------------------------- main


def _git_commit():
    """HEAD commit, with ``+dirty`` for local changes (or None)."""
    try:
        kw = dict(cwd=ROOT, capture_output=True, text=True, check=True)
        head = subprocess.run(["git", "rev-parse", "HEAD"], **kw).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], **kw).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def _ratios(results):
    by = {(r["impl"], r["devices"], r["dtype"], r["batch"]): r["steps_per_s"] for r in results}
    n_dev = max(r["devices"] for r in results)
    out = {"udejax_over_numpy": {}, "all_devices_over_one": {}, "float32_over_float64": {}}
    for (impl, dev, dtype, b), rate in by.items():
        if impl != "udejax" or dtype != "float64":
            continue
        best = by.get(("udejax", n_dev, "float64", b), rate)
        if dev == 1 and ("numpy", 1, "float64", b) in by:
            out["udejax_over_numpy"][str(b)] = max(rate, best) / by[("numpy", 1, "float64", b)]
        if dev == n_dev and n_dev > 1 and ("udejax", 1, "float64", b) in by:
            out["all_devices_over_one"][str(b)] = rate / by[("udejax", 1, "float64", b)]
    for (impl, dev, dtype, b), rate in by.items():
        if impl == "udejax" and dtype == "float32" and ("udejax", dev, "float64", b) in by:
            out["float32_over_float64"][f"B={b}, devices={dev}"] = rate / by[("udejax", dev, "float64", b)]
    single = by[("udejax", 1, "float64", 1)]
    ivp = next(r for r in results if r["impl"].startswith("solve_ivp"))
    out["udejax_single_over_solve_ivp"] = single / ivp["steps_per_s"]
    out["udejax_single_16s_rollout_s"] = next(
        r["run_s"] * 16.0 / r["horizon_s"] for r in results
        if r["impl"] == "udejax" and r["batch"] == 1 and r["dtype"] == "float64")
    return out


def _print_report(results, ratios, agreement, grads):
    print(f"\n{'impl':<18}{'devices':>8}{'dtype':>9}{'B':>6}{'horizon s':>11}{'compile s':>11}"
          f"{'run s':>9}{'env-steps/s':>15}")
    for r in results:
        print(f"{r['impl']:<18}{r['devices']:>8}{r['dtype']:>9}{r['batch']:>6}{r['horizon_s']:>11.3g}"
              f"{r['compile_s']:>11.2f}{r['run_s']:>9.3f}{r['steps_per_s']:>15,.0f}")
    print("\nudejax (best of 1 and all devices) / NumPy: "
          + ", ".join(f"B={b}: {v:.1f}x" for b, v in ratios["udejax_over_numpy"].items()))
    if ratios["all_devices_over_one"]:
        print("all devices / one device:                   "
              + ", ".join(f"B={b}: {v:.2f}x" for b, v in ratios["all_devices_over_one"].items()))
    print("float32 / float64:                          "
          + ", ".join(f"{b}: {v:.2f}x" for b, v in ratios["float32_over_float64"].items()))
    print(f"one 16 s rollout: {ratios['udejax_single_16s_rollout_s']:.3f} s, "
          f"{ratios['udejax_single_over_solve_ivp']:.0f}x solve_ivp[RK45]")
    print(f"\nagreement over {agreement['horizon_s']} s (wall contact: {agreement['wall_contact']}), "
          "max |Δx| [m] from udejax's reference path:")
    for k, v in agreement.items():
        if k.endswith("_max_abs_m"):
            print(f"  {k[: -len('_max_abs_m')]:<22}{v:.3e}")
    for horizon, g in grads.items():
        print(f"\ngradient of a tuning cost in 4 parameters, {horizon} s horizon:")
        print(f"  {'mode':<20}{'run s':>9}{'x forward':>11}{'compile s':>11}{'peak RSS MiB':>14}")
        for mode, r in g.items():
            if "error" in r:
                print(f"  {mode:<20}failed: {r['error']}")
                continue
            print(f"  {mode:<20}{r['run_s']:>9.3f}{r.get('over_forward', float('nan')):>11.2f}"
                  f"{r['compile_s']:>11.1f}{r['peak_rss_mib']:>14.0f}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--quick", action="store_true", help="a short run (about 2 minutes on a 2-core machine)")
    group.add_argument("--full", action="store_true", help="also the 160 s gradients")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to write the results (default: the repository's "
                             "out/benchmarks/run.json)")
    parser.add_argument("--refresh-committed", dest="json", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/run.json (committed, quoted in the README) "
                             "instead of --json")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    mode = "quick" if args.quick else "full" if args.full else "default"
    cfg = MODES[mode]
    started = time.perf_counter()
    all_devices = u.default_mesh()

    print(f"devices: {jax.local_devices()}", flush=True)
    n_stages = (1 + sum(1 + (b in cfg["f32_batches"]) for b in cfg["batches"]) + len(cfg["batches"])
                + 1 + len(cfg["grad_horizons"]))
    done = iter(range(1, n_stages + 1))

    def stage(what):
        """A progress line: which stage of how many, and the time since the start."""
        print(f"[{next(done)}/{n_stages}] {what} ... ({time.perf_counter() - started:.0f} s elapsed)",
              flush=True)

    stage(f"agreement check ({cfg['check_horizon']} s)")
    agreement = check_agreement(cfg["check_horizon"], cfg["check_batch"])

    results = []
    for b in cfg["batches"]:
        h = cfg["jax_horizon"][b]
        dtypes = [jnp.float64] + ([jnp.float32] if b in cfg["f32_batches"] else [])
        for dtype in dtypes:
            stage(f"udejax B={b} {jnp.dtype(dtype).name}")
            if b == 1:
                results.append(time_single(h, dtype, cfg["repeats"]))
                continue
            results.append(time_batch(b, h, dtype, cfg["repeats"], _one_device_mesh()))
            if all_devices.size > 1:
                results.append(time_batch(b, h, dtype, cfg["repeats"], all_devices))
    for b in cfg["batches"]:
        stage(f"numpy B={b}")
        results.append(time_numpy(b, cfg["numpy_horizon"][b], cfg["numpy_repeats"]))
    stage("solve_ivp")
    results.append(time_solve_ivp(cfg["ivp_horizon"], cfg["ivp_repeats"]))

    grads = {}
    for horizon in cfg["grad_horizons"]:
        stage(f"gradients, {horizon} s")
        grads[horizon] = time_gradients(horizon, cfg["grad_repeats"])

    ratios = _ratios(results)
    _print_report(results, ratios, agreement, grads)
    total = time.perf_counter() - started
    print(f"\ntotal wall time {total:.1f} s")

    report = dict(
        benchmark="run", mode=mode,
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        git_commit=_git_commit(),
        machine=dict(cpu_count=os.cpu_count(), platform=platform.platform(),
                     processor=platform.processor(), python=platform.python_version(),
                     jax=jax.__version__, devices=[str(d) for d in jax.local_devices()],
                     numpy=np.__version__, scipy=scipy.__version__,
                     xla_flags=os.environ.get("XLA_FLAGS"),
                     load_average_before=list(os.getloadavg())),
        settings=dict(dt_s=baselines.DT, record_every=10, offsets_span_N_per_m=OFFSET_SPAN,
                      timing="median of `repeats` runs after one warm-up; compile apart", **cfg),
        agreement=agreement, results=results, ratios=ratios,
        gradients={str(h): g for h, g in grads.items()},
        total_wall_s=total,
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(report, fh, indent=2, default=str)
    print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
