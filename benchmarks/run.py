"""udejax's speed on every path a user can take, side by side with baselines.

    python benchmarks/run.py [--quick | --full] [--json PATH] [--refresh-committed]

One process measures, in the same run so that ratios are fair on a shared
and noisy machine (every timing is the median of several runs after a
warm-up; compile time is reported apart):

- **the paths** a user takes for a batch, at B = 256 and 1024 over the same
  horizon, each as docs/performance.md writes it: ``jax.jit(jax.vmap(simulate))``,
  ``simulate_batch`` with its checks and without, and ``run_batch`` (the
  batch path they all reach), on one device; ``run_batch`` over every local
  device too (one per CPU core: this script sets
  ``--xla_force_host_platform_device_count`` unless XLA_FLAGS is given);
  the NumPy baseline (``baselines.rk4_batch``, vectorised over the batch)
  at the same batch sizes; and the native C baseline
  (``native_baseline.rk4_batch``: the same algorithm in plain C, one thread,
  vectorised over members), the limit every path's rate is divided by;
- **one rollout** of the paper's 16 s: ``simulate`` with checks and
  without, float64 and float32, and ``solve_ivp``; beside them, in float64,
  ``run_batch`` of 12 members and the native baseline for 1 and for 12
  members over the same horizon;
- **throughput** of ``run_batch`` at B = 16 to 4096, on one device and on
  all, in env-steps per second (one RK4 step, dt = 1e-4 s, of one rollout),
  the paper scenario swept over its stiffness offset;
- **gradients** of the README's example cost (noncontact tracking + peak
  force, in K_d's amplitude and frequency) at 4 s and 16 s, as multiples of
  the forward cost: ``jax.value_and_grad`` as the README calls it (not
  jitted) and jitted, ``jax.jacfwd``, ``forward_gradient``, and reverse mode
  through the scan with and without per-block checkpointing (what ``jax.grad``
  falls back to beyond 16 parameters), each mode in a process of its own so
  that its peak RSS is its own;
- float32 against float64: speed, and the error on the trajectory.

Before timing, the baselines and the fast path are checked against udejax's
reference path on a horizon with wall contact, and the native baseline
against the reference and fast paths before the first contact (to 1e-12 m:
it does not locate contact switches, so it differs after). The ratios to the
native baseline depend on the CPU and the compiler, which the report names. Prints tables and writes
``out/benchmarks/run.json`` (``--refresh-committed``: the committed
``benchmarks/results/run.json`` that docs/performance.md quotes). The default takes
about 10 minutes on a 2-core CPU (559 s and 641 s in the last two runs), ``--quick`` about 3; ``--full`` adds
gradients over 160 s.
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

# JAX, NumPy, SciPy and the baselines are imported in the functions that use
# them, after the arguments are parsed, so that --help answers at once.
import udejax as u  # noqa: E402  (imports JAX only when first used)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)  # baselines, native_baseline, readme_example

DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "run.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "run.json")  # what docs/performance.md quotes
OFFSET_SPAN = 5.0  # members' stiffness offsets dK span [0, OFFSET_SPAN] N/m
# The native baseline does not locate contact switches inside a step, so it
# matches udejax only before the first contact (t ≈ 1.59 s): it is compared
# on the samples before BEFORE_CONTACT_S [s], to NATIVE_TOL [m].
BEFORE_CONTACT_S = 1.5
NATIVE_TOL = 1e-12
# Members of the small batch timed beside one rollout (time_single).
SMALL_BATCH = 12
NATIVE = "native C"  # the native baseline's name in the tables and the JSON

# Horizons [s], so that one timed run takes about 0.3-3 s.
MODES = {
    "default": dict(
        path_batches=[256, 1024], path_horizon=1.0, path_repeats=5,
        numpy_horizon={256: 0.05, 1024: 0.02},
        batches=[16, 256, 1024, 4096], jax_horizon={16: 2.0, 256: 0.5, 1024: 0.2, 4096: 0.05},
        single_horizon=16.0, repeats=5, f32_batches=[1024],
        check_horizon=4.0, check_batch=3, ivp_horizon=1.0,
        # One timed run after the compiling one for the reverse modes (10-30 s
        # each); three for the others.
        grad_horizons=[4.0, 16.0], grad_repeats=3,
    ),
    "quick": dict(
        path_batches=[256, 1024], path_horizon=0.1, path_repeats=3,
        numpy_horizon={256: 0.02, 1024: 0.01},
        batches=[16, 1024], jax_horizon={16: 0.5, 1024: 0.05},
        single_horizon=4.0, repeats=3, f32_batches=[],
        check_horizon=2.0, check_batch=2, ivp_horizon=0.5,
        grad_horizons=[2.0], grad_repeats=3,
    ),
}
MODES["full"] = dict(MODES["default"], grad_horizons=[4.0, 16.0, 160.0])


# ------------------------------------------------------------------ helpers


def _median_time(fn, repeats):
    """``(median, times, first)`` of ``fn()``, as ``interleaved`` times one function."""
    return interleaved({0: fn}, repeats)[0]


def stiffness_offsets(batch):
    """``(B,)`` stiffness offsets [N/m], evenly spread over [0, OFFSET_SPAN]."""
    import numpy as np

    return np.linspace(0.0, OFFSET_SPAN, batch)


def paper_members(batch, horizon, dtype=None):
    """``batch`` paper scenarios over ``horizon`` [s] at ``stiffness_offsets``,
    cast to ``dtype`` (None: float64)."""
    import jax.numpy as jnp

    dtype = jnp.float64 if dtype is None else dtype
    base = u.paper_scenario(t_final=horizon)
    kd = base.Kd
    return [base.replace(Kd=kd.replace(offset=kd.offset + d)).astype(dtype) for d in stiffness_offsets(batch)]


def one_device_mesh():
    import jax
    import numpy as np

    return jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.batch.BATCH_AXIS,))


def _record(impl, batch, horizon, median, times, first, devices=1, dtype="float64", **extra):
    steps = batch * int(round(horizon / 1e-4))
    return dict(impl=impl, devices=devices, dtype=dtype, batch=batch, horizon_s=horizon,
                compile_s=max(first - median, 0.0), run_s=median, runs_s=times,
                steps_per_s=steps / median, **extra)


# ------------------------------------------------------------------ the paths


def interleaved(fns, repeats):
    """``{name: (median, times, first)}`` for each ``fns[name]()``: one warm-up
    each (``first``: compile + one run [s]), then ``repeats`` rounds that time
    every function in turn, so that the machine's drift hits each alike."""
    first, times = {}, {name: [] for name in fns}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        fn()
        first[name] = time.perf_counter() - t0
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: (statistics.median(times[name]), times[name], first[name]) for name in fns}


def _over_native(row, native_row):
    """``row`` with ``over_native``: its rate over the native baseline's
    (below 1: slower than the C limit), and the native row's batch size."""
    return dict(row, over_native=row["steps_per_s"] / native_row["steps_per_s"],
                native_batch=native_row["batch"])


def time_paths(batch, horizon, repeats, mesh_all, numpy_horizon):
    """Every way to roll out ``batch`` members, as a user writes it, and the
    baselines, timed in the same rounds: ``(rows, numpy_row)``.

    ``jax.vmap(simulate)`` under jit, ``simulate_batch`` with and without its
    checks, and ``run_batch`` (the batch path they reach), each on one
    device and returning the whole Trajectory, so that each does the same
    work; ``run_batch`` over ``mesh_all``; the native C baseline over the
    same horizon, recording the same trajectory (its row is the last of
    ``rows``, and every row, ``numpy_row`` included, carries its rate over
    the native one as ``over_native``); and ``baselines.rk4_batch`` over the
    shorter ``numpy_horizon`` (its rate per env-step does not depend on the
    horizon, and a long one would take minutes).
    """
    import baselines
    import jax
    import jax.numpy as jnp
    import native_baseline

    jax.clear_caches()
    one = one_device_mesh()
    members = paper_members(batch, horizon)
    batch_s, batched = u.batch.share_scenarios(members)
    base = u.paper_scenario(t_final=horizon)
    offsets = jnp.asarray(base.Kd.offset + stiffness_offsets(batch))

    def one_member(k):
        return u.simulate(base.replace(Kd=base.Kd.replace(offset=k)))

    vmapped = jax.jit(jax.vmap(one_member))  # one jit: it runs on the default device
    paths = {
        ("run_batch", 1, None): lambda: u.batch.run_batch(batch_s, batched, one),
        ("jit(vmap(simulate))", 1, None): lambda: vmapped(offsets),
        ("simulate_batch", 1, True): lambda: u.simulate_batch(members, mesh=one),
        ("simulate_batch", 1, False): lambda: u.simulate_batch(members, check=False, mesh=one),
    }
    if mesh_all.size > 1:
        paths[("run_batch", mesh_all.size, None)] = lambda: u.batch.run_batch(batch_s, batched, mesh_all)
    fns = {key: (lambda fn=fn: jax.block_until_ready(fn())) for key, fn in paths.items()}
    fns[NATIVE] = lambda: native_baseline.rk4_batch(stiffness_offsets(batch), horizon)
    fns["numpy"] = lambda: baselines.rk4_batch(stiffness_offsets(batch), numpy_horizon)
    timed = interleaved(fns, repeats)
    median, times, _ = timed["numpy"]
    native = _record(NATIVE, batch, horizon, *timed[NATIVE])
    rows = [_record(impl, batch, horizon, *timed[(impl, devices, checks)], devices,
                    **({} if checks is None else dict(checks=checks)))
            for impl, devices, checks in paths]
    return ([_over_native(r, native) for r in rows + [native]],
            _over_native(_record("numpy", batch, numpy_horizon, median, times, median), native))


def time_single(horizon, dtype, repeats):
    """One rollout as a user calls it: ``udejax.simulate``, checks on and off.

    In float64, timed in the same rounds: ``run_batch`` of SMALL_BATCH members
    (``paper_members``) on one device, and the native C baseline for one member
    and for SMALL_BATCH, all over ``horizon`` [s]. ``simulate``'s rows carry
    their rate over the one-member native run, ``run_batch``'s over the
    SMALL_BATCH one (``over_native``).
    """
    import jax
    import jax.numpy as jnp
    import native_baseline

    jax.clear_caches()
    s = u.paper_scenario(t_final=horizon).astype(dtype)
    fns = {check: (lambda c=check: u.simulate(s, check=c).x.block_until_ready()) for check in (True, False)}
    with_baselines = jnp.dtype(dtype) == jnp.float64
    if with_baselines:
        batch_s, batched = u.batch.share_scenarios(paper_members(SMALL_BATCH, horizon))
        one = one_device_mesh()
        fns["run_batch"] = lambda: jax.block_until_ready(u.batch.run_batch(batch_s, batched, one))
        for b in (1, SMALL_BATCH):
            fns[(NATIVE, b)] = lambda b=b: native_baseline.rk4_batch(stiffness_offsets(b), horizon)
    timed = interleaved(fns, repeats)
    rows = [_record("simulate", 1, horizon, *timed[check], dtype=jnp.dtype(dtype).name,
                    checks=check) for check in (True, False)]
    if not with_baselines:
        return rows
    native = {b: _record(NATIVE, b, horizon, *timed[(NATIVE, b)]) for b in (1, SMALL_BATCH)}
    small = _record("run_batch", SMALL_BATCH, horizon, *timed["run_batch"])
    return ([_over_native(r, native[1]) for r in rows] + [_over_native(small, native[SMALL_BATCH])]
            + list(native.values()))


def time_batch(batch, horizon, dtype, repeats, mesh):
    """``batch`` members through ``udejax.batch.run_batch`` over ``mesh``."""
    import jax
    import jax.numpy as jnp

    jax.clear_caches()
    batch_s, batched = u.batch.share_scenarios(paper_members(batch, horizon, dtype))
    median, times, first = _median_time(
        lambda: u.batch.run_batch(batch_s, batched, mesh).x.block_until_ready(), repeats)
    return _record("run_batch", batch, horizon, median, times, first, mesh.size,
                   jnp.dtype(dtype).name)


def time_solve_ivp(horizon, repeats, method="RK45"):
    """One solve_ivp rollout; its rate in RK4-equivalent steps (dt = 1e-4 s) per second."""
    import baselines
    import numpy as np

    t_eval = np.arange(int(round(horizon / 1e-3)) + 1) * 1e-3
    median, times, _ = _median_time(lambda: baselines.solve_ivp_single(0.0, t_eval, method=method),
                                    repeats)
    return _record(f"solve_ivp[{method}]", 1, horizon, median, times, median)


# --------------------------------------------------------------- agreement


def check_native(t, records, ref_x, fast):
    """The native baseline against udejax before the first contact.

    ``t: (N,)`` [s] and ``records: (B, N, 20)`` from ``native_baseline.rk4_batch``;
    ``ref_x: (B, N, 2)`` [m] the reference path's end-effector; ``fast`` the
    fast batch path's Trajectory of the same members. On the samples with
    t < BEFORE_CONTACT_S (where no member has touched the wall), returns the
    max |Δx| [m] from the reference path and, per recorded quantity, the max
    difference from the fast path (in its unit); raises if x differs from
    either by more than NATIVE_TOL.
    """
    import baselines
    import native_baseline
    import numpy as np

    before = t < BEFORE_CONTACT_S
    if np.any(ref_x[:, before, 0] > baselines.WALL_X):
        raise AssertionError(f"a member touches the wall before {BEFORE_CONTACT_S} s")
    out = dict(horizon_s=float(t[before][-1]), batch=int(records.shape[0]),
               x_from_reference_m=float(np.abs(native_baseline.field(records, "x")[:, before]
                                               - ref_x[:, before]).max()))
    fields = {}
    for name in native_baseline.FIELDS:
        theirs = np.asarray(getattr(fast, name))
        if name == "z":  # (B, N, 2, n) with n = 1 for the first-order filter
            theirs = theirs[..., 0]
        fields[name] = float(np.abs(native_baseline.field(records, name)[:, before] - theirs[:, before]).max())
    out["from_fast_path"] = fields
    worst = max(out["x_from_reference_m"], fields["x"])
    if not worst <= NATIVE_TOL:
        raise AssertionError(f"native baseline: max |Δx| {worst:.3e} m before contact, over {NATIVE_TOL:g} m")
    return out


def check_agreement(horizon, batch):
    """Max end-effector differences [m] from udejax's reference path (float64),
    and the native baseline's before contact (``check_native``, as ``native``)."""
    import baselines
    import jax.numpy as jnp
    import native_baseline
    import numpy as np

    from udejax import _testing as H

    members = paper_members(batch, horizon)
    ref = np.stack([np.asarray(H.compiled_reference_rollout(s).x) for s in members])
    fast_traj = u.simulate_batch(members, check=False, mesh=one_device_mesh())
    fast = np.asarray(fast_traj.x)
    single = np.asarray(u.simulate(members[0], check=False).x)
    t, x_np, _ = baselines.rk4_batch(stiffness_offsets(batch), horizon)
    t_native, native = native_baseline.rk4_batch(stiffness_offsets(batch), horizon)
    x_ivp, _ = baselines.solve_ivp_single(0.0, t)
    x32 = np.asarray(u.simulate(members[0].astype(jnp.float32), check=False).x, dtype=float)
    return dict(
        horizon_s=horizon, batch=batch, wall_contact=bool(np.any(ref[..., 0] > baselines.WALL_X)),
        fast_batch_max_abs_m=float(np.abs(fast - ref).max()),
        fast_single_max_abs_m=float(np.abs(single - ref[0]).max()),
        numpy_rk4_max_abs_m=float(np.abs(x_np - ref).max()),
        # Over the whole horizon, contact included: it differs where udejax
        # locates the switches (and agrees with NumPy's RK4 to rounding).
        native_rk4_max_abs_m=float(np.abs(native_baseline.field(native, "x") - ref).max()),
        solve_ivp_max_abs_m=float(np.abs(x_ivp - ref[0]).max()),
        float32_max_abs_m=float(np.abs(x32 - ref[0]).max()),
        native=check_native(t_native, native, ref, fast_traj),
    )


# ---------------------------------------------------------------- gradients

GRAD_MODES = ("readme_forward", "readme_value_and_grad", "forward", "value_and_grad", "jacfwd",
              "forward_gradient", "reverse", "reverse_no_checkpoint")


def _grad_fn(mode, horizon):
    """``(fn, args)``: one gradient mode of the README's cost at its point.

    ``readme_*`` are the README's calls, not jitted (``simulate`` checks its
    input each call); the others are jitted. ``reverse*`` differentiate the
    scan itself in reverse mode (``H.fast_rollout``, no jvp rule): what
    ``jax.grad`` does beyond ``H.FORWARD_COLUMNS`` parameters.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    import readme_example

    from udejax import _testing as H

    cost = readme_example.cost(horizon)
    point = (10.0, np.pi / 2)

    def make(p):
        return readme_example.scenario(p[0], p[1], horizon)

    def scan_cost(p, checkpoint=True):
        return readme_example.metric(H.jax_path_rollout(make(p), checkpoint=checkpoint))

    vector = jnp.asarray(point)
    fns = {
        "readme_forward": (cost, point),
        "readme_value_and_grad": (jax.value_and_grad(cost, argnums=(0, 1)), point),
        "forward": (jax.jit(cost), point),
        "value_and_grad": (jax.jit(jax.value_and_grad(cost, argnums=(0, 1))), point),
        "jacfwd": (jax.jit(jax.jacfwd(cost, argnums=(0, 1))), point),
        "forward_gradient": (lambda p: u.forward_gradient(make, readme_example.metric, p), (vector,)),
        "reverse": (jax.jit(jax.value_and_grad(scan_cost)), (vector,)),
        "reverse_no_checkpoint": (
            jax.jit(jax.value_and_grad(lambda p: scan_cost(p, checkpoint=False))), (vector,)),
    }
    return fns[mode]


_GRAD_CHILD = """
import json, statistics, sys, time
sys.path.insert(0, {here!r})
import jax, numpy as np, run
fn, args = run._grad_fn({mode!r}, {horizon!r})
base, base_args = run._grad_fn({base!r}, {horizon!r})
value = None
def once(f, a):
    global value
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*a))
    if f is fn:
        value = out
    return time.perf_counter() - t0
first = once(fn, args)
once(base, base_args)
# The mode and its forward cost in alternating rounds, so that the
# machine's drift hits both alike.
times, base_times = [], []
for _ in range({repeats!r}):
    times.append(once(fn, args))
    base_times.append(once(base, base_args))
run_s = statistics.median(times)
over_forward = run_s / statistics.median(base_times)
# The gradient, to check that the modes agree (empty for a forward cost).
grad = [float(v) for leaf in jax.tree_util.tree_leaves(value)[1:] for v in np.ravel(leaf)]
# VmHWM, not ru_maxrss: the latter keeps the parent's size from before exec.
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps(dict(run_s=run_s, runs_s=times, compile_s=first - run_s, peak_rss_mib=hwm / 1024,
                      gradient=grad, over_forward=over_forward, forward_runs_s=base_times)))
"""


def _forward_of(mode):
    """The forward cost a gradient mode is measured against: the README's
    call for the README's modes, the jitted cost for the others."""
    return "readme_forward" if mode.startswith("readme") else "forward"


def time_gradient(mode, horizon, repeats):
    """Run time [s], peak RSS [MiB] and multiple of the forward cost of one
    gradient mode, in a fresh process.

    A process of its own gives each mode its own peak memory (its forward
    cost, timed in the same process, adds one rollout's); it runs on one
    device, like the rollout it is compared with.
    """
    reps = 1 if mode.startswith("reverse") else repeats
    code = _GRAD_CHILD.format(here=HERE, mode=mode, base=_forward_of(mode), horizon=horizon, repeats=reps)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=3600)
    if res.returncode != 0:
        tail = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "failed"
        return dict(error=tail)
    return json.loads(res.stdout.strip().splitlines()[-1])


def time_gradients(horizon, repeats):
    """Every gradient mode at ``horizon`` [s], each with its ratio to its
    forward cost (``_forward_of``) timed beside it in its own process."""
    return {mode: time_gradient(mode, horizon, repeats) for mode in GRAD_MODES}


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


def _ratios(results, paths):
    """The ratios docs/performance.md quotes, from rates measured in this run."""
    by = {(r["impl"], r["devices"], r["dtype"], r["batch"]): r for r in results}
    n_dev = max(r["devices"] for r in results)
    out = {"paths": {}, "all_devices_over_one": {}, "float32_over_float64": {}}
    for b, rows in paths.items():
        rate = {(r["impl"], r["devices"], r.get("checks")): r["steps_per_s"] for r in rows}
        numpy = by[("numpy", 1, "float64", b)]["steps_per_s"]
        batch = rate[("run_batch", 1, None)]
        out["paths"][str(b)] = dict(
            vmap_over_run_batch=rate[("jit(vmap(simulate))", 1, None)] / batch,
            vmap_over_numpy=rate[("jit(vmap(simulate))", 1, None)] / numpy,
            simulate_batch_checked_over_run_batch=rate[("simulate_batch", 1, True)] / batch,
            simulate_batch_unchecked_over_run_batch=rate[("simulate_batch", 1, False)] / batch,
            run_batch_over_numpy=batch / numpy,
            run_batch_all_devices_over_numpy=rate.get(("run_batch", n_dev, None), batch) / numpy,
            # Each path's rate over the native C baseline's, at the same B.
            over_native={_label(r): r["over_native"] for r in rows if r["impl"] != NATIVE},
            numpy_over_native=numpy / rate[(NATIVE, 1, None)],
        )
    for (impl, dev, dtype, b), r in by.items():
        if impl == "run_batch" and dtype == "float64" and dev == n_dev and n_dev > 1:
            one = by.get(("run_batch", 1, "float64", b))
            if one:
                out["all_devices_over_one"][str(b)] = r["steps_per_s"] / one["steps_per_s"]
        if dtype == "float32" and (impl, dev, "float64", b) in by:
            key = f"{impl} B={b}, devices={dev}"
            out["float32_over_float64"][key] = r["steps_per_s"] / by[(impl, dev, "float64", b)]["steps_per_s"]
    single = next(r for r in results if r["impl"] == "simulate" and r["dtype"] == "float64"
                  and not r["checks"])
    ivp = next(r for r in results if r["impl"].startswith("solve_ivp"))
    out["simulate_over_solve_ivp"] = single["steps_per_s"] / ivp["steps_per_s"]
    # One rollout over the one-member native run, run_batch of SMALL_BATCH
    # over the SMALL_BATCH-member one (time_single).
    out["single_over_native"] = {_label(r): r["over_native"] for r in results
                                 if "over_native" in r and r["impl"] != "numpy"}
    return out


def _label(r):
    """A row's name in the ratios: path, devices, checks, B (and dtype if not float64)."""
    checks = {True: ", checks on", False: ", checks off"}.get(r.get("checks"), "")
    dtype = "" if r["dtype"] == "float64" else f", {r['dtype']}"
    return f"{r['impl']} (devices={r['devices']}{checks}, B={r['batch']}{dtype})"


def _machine_lines(cpu, cc):
    """What the ratios to the native baseline depend on, one line each."""
    return [f"cpu: {cpu['model_name']} (family {cpu['family']}, model {cpu['model']}), "
            f"{os.cpu_count()} logical cores",
            f"native baseline: {cc['version']}; {cc['flags']}; -march=native resolves to {cc['march_native']}; "
            f"{cc['chunk']} members per chunk, one thread"]


def _print_report(results, paths, ratios, agreement, grads, machine_lines=()):
    for line in machine_lines:
        print(line)
    # "x native": the row's rate over the native C baseline's (at its own B,
    # or B = native_batch where the row says so), blank where not measured.
    head = (f"{'path':<22}{'devices':>8}{'dtype':>9}{'checks':>7}{'B':>6}{'horizon s':>10}"
            f"{'compile s':>10}{'run s':>9}{'M env-steps/s':>15}{'x native':>10}")

    def row(r):
        checks = {True: "on", False: "off", None: ""}[r.get("checks")]
        native = "" if "over_native" not in r or r["impl"] == NATIVE else f"{r['over_native']:.3f}"
        if native and r.get("native_batch") != r["batch"]:
            native += f" (B={r['native_batch']})"
        print(f"{r['impl']:<22}{r['devices']:>8}{r['dtype']:>9}{checks:>7}{r['batch']:>6}"
              f"{r['horizon_s']:>10.3g}{r['compile_s']:>10.2f}{r['run_s']:>9.3f}"
              f"{r['steps_per_s'] / 1e6:>15.3f}{native:>10}")

    print("\nthe paths a user takes, side by side:\n" + head)
    for rows in paths.values():
        for r in rows:
            row(r)
    for b, q in ratios["paths"].items():
        print(f"B={b}: vmap / run_batch {q['vmap_over_run_batch']:.2f}x, vmap / NumPy "
              f"{q['vmap_over_numpy']:.1f}x, simulate_batch (checks on) / run_batch "
              f"{q['simulate_batch_checked_over_run_batch']:.2f}x (off: "
              f"{q['simulate_batch_unchecked_over_run_batch']:.2f}x), run_batch / NumPy "
              f"{q['run_batch_over_numpy']:.1f}x (all devices {q['run_batch_all_devices_over_numpy']:.1f}x), "
              f"NumPy / native C {q['numpy_over_native']:.4f}x")
    print("\none rollout, throughput and baselines:\n" + head)
    for r in results:
        row(r)
    if ratios["all_devices_over_one"]:
        print("run_batch, all devices / one: "
              + ", ".join(f"B={b}: {v:.2f}x" for b, v in ratios["all_devices_over_one"].items()))
    print("float32 / float64: "
          + ", ".join(f"{b}: {v:.2f}x" for b, v in ratios["float32_over_float64"].items()))
    print(f"simulate (checks off) / solve_ivp[RK45]: {ratios['simulate_over_solve_ivp']:.0f}x")
    print(f"\nagreement over {agreement['horizon_s']} s (wall contact: {agreement['wall_contact']}), "
          "max |Δx| [m] from udejax's reference path:")
    for k, v in agreement.items():
        if k.endswith("_max_abs_m"):
            print(f"  {k[: -len('_max_abs_m')]:<22}{v:.3e}")
    nat = agreement["native"]
    print(f"native C before contact (t <= {nat['horizon_s']:.3g} s, B={nat['batch']}): max |Δx| from the "
          f"reference path {nat['x_from_reference_m']:.3e} m; max difference from the fast path per field:")
    print("  " + ", ".join(f"{k} {v:.2e}" for k, v in nat["from_fast_path"].items()))
    for horizon, g in grads.items():
        print(f"\ngradient of the README's cost (2 parameters), {horizon} s horizon:")
        print(f"  {'mode':<24}{'run s':>9}{'x forward':>11}{'compile s':>11}{'peak RSS MiB':>14}")
        for mode, r in g.items():
            if "error" in r:
                print(f"  {mode:<24}failed: {r['error']}")
                continue
            print(f"  {mode:<24}{r['run_s']:>9.3f}{r.get('over_forward', float('nan')):>11.2f}"
                  f"{r['compile_s']:>11.1f}{r['peak_rss_mib']:>14.0f}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--quick", action="store_true", help="a short run (about 3 minutes on a 2-core machine)")
    group.add_argument("--full", action="store_true", help="also the 160 s gradients")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to write the results (default: the repository's "
                             "out/benchmarks/run.json)")
    parser.add_argument("--refresh-committed", dest="json", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/run.json (committed, quoted in docs/performance.md) "
                             "instead of --json")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    import baselines
    import jax
    import jax.numpy as jnp
    import native_baseline
    import numpy as np
    import scipy

    from udejax import _testing as H

    mode = "quick" if args.quick else "full" if args.full else "default"
    cfg = MODES[mode]
    started = time.perf_counter()
    all_devices = u.batch.default_mesh()
    load_before = list(os.getloadavg())

    print(f"devices: {jax.local_devices()}", flush=True)
    # Builds the native baseline (once per source and compiler), so that its
    # compile is not in a timing.
    cpu, cc = native_baseline.cpu_model(), native_baseline.compiler_info()
    machine_lines = _machine_lines(cpu, cc)
    for line in machine_lines:
        print(line, flush=True)
    n_stages = (1 + len(cfg["path_batches"]) + 2 + len(cfg["batches"])
                + len(cfg["f32_batches"]) + 1 + len(cfg["grad_horizons"]))
    done = iter(range(1, n_stages + 1))

    def stage(what):
        """A progress line: which stage of how many, and the time since the start."""
        print(f"[{next(done)}/{n_stages}] {what} ... ({time.perf_counter() - started:.0f} s elapsed)",
              flush=True)

    stage(f"agreement check ({cfg['check_horizon']} s; native C before contact)")
    agreement = check_agreement(cfg["check_horizon"], cfg["check_batch"])

    results, paths = [], {}
    for b in cfg["path_batches"]:
        stage(f"the paths, native C and NumPy, B={b}, {cfg['path_horizon']} s")
        paths[b], numpy_row = time_paths(b, cfg["path_horizon"], cfg["path_repeats"], all_devices,
                                         cfg["numpy_horizon"][b])
        results.append(numpy_row)
    for dtype in (jnp.float64, jnp.float32):
        stage(f"one rollout, {cfg['single_horizon']} s, {jnp.dtype(dtype).name}"
              + (f" (and run_batch B={SMALL_BATCH}, native C B=1 and {SMALL_BATCH})" if dtype == jnp.float64 else ""))
        results.extend(time_single(cfg["single_horizon"], dtype, cfg["repeats"]))
    for b in cfg["batches"]:
        stage(f"run_batch B={b}")
        results.append(time_batch(b, cfg["jax_horizon"][b], jnp.float64, cfg["repeats"],
                                  one_device_mesh()))
        if all_devices.size > 1:
            results.append(time_batch(b, cfg["jax_horizon"][b], jnp.float64, cfg["repeats"],
                                      all_devices))
    for b in cfg["f32_batches"]:
        stage(f"run_batch B={b} float32")
        for mesh in (one_device_mesh(), all_devices):
            results.append(time_batch(b, cfg["jax_horizon"][b], jnp.float32, cfg["repeats"], mesh))
    stage("solve_ivp")
    results.append(time_solve_ivp(cfg["ivp_horizon"], cfg["repeats"]))

    grads = {}
    for horizon in cfg["grad_horizons"]:
        stage(f"gradients, {horizon} s")
        grads[horizon] = time_gradients(horizon, cfg["grad_repeats"])

    ratios = _ratios(results, paths)
    _print_report(results, paths, ratios, agreement, grads, machine_lines)
    total = time.perf_counter() - started
    print(f"\ntotal wall time {total:.1f} s")

    report = dict(
        benchmark="run", mode=mode,
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        git_commit=_git_commit(),
        machine=dict(cpu_count=os.cpu_count(), cpu=cpu, native_compiler=cc, platform=platform.platform(),
                     processor=platform.processor(), python=platform.python_version(),
                     jax=jax.__version__, devices=[str(d) for d in jax.local_devices()],
                     numpy=np.__version__, scipy=scipy.__version__,
                     xla_flags=os.environ.get("XLA_FLAGS"),
                     load_average_before=load_before, load_average_after=list(os.getloadavg())),
        settings=dict(dt_s=baselines.DT, record_every=10, offsets_span_N_per_m=OFFSET_SPAN,
                      forward_columns=H.FORWARD_COLUMNS,
                      timing="median of `repeats` runs after one warm-up; compile apart", **cfg),
        agreement=agreement, paths={str(b): rows for b, rows in paths.items()}, results=results,
        ratios=ratios, gradients={str(h): g for h, g in grads.items()},
        total_wall_s=total,
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(report, fh, indent=2, default=str)
    print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
