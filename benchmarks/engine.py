"""The engine against its limit: the native kernel, the XLA path and a plain C loop.

    python benchmarks/engine.py [--repeats 5] [--out out/benchmarks/engine.json] [--refresh-committed]

In one process, on one device, every workload is timed three ways in
interleaved rounds (medians; the first call, compile included, apart):

- ``native``: udejax as a user calls it, where the native kernel runs it
  (``udejax/_engine/native``);
- ``xla``: the same call with the native kernel switched off
  (``UDEJAX_NATIVE=0``), the ``lax.scan`` path of earlier releases;
- ``C``: ``native_baseline.rk4_batch``, the same algorithm in plain C, one
  thread, which does not locate contact switches (an upper bound).

Workloads: B = 256 and 1024 members over 1 s (``run_batch``), B = 12 over
16 s (a tuning iteration's members), one 16 s rollout (``simulate``,
checks off), and the README's ``value_and_grad`` over 4 s beside its
forward rollout. The report names the CPU and what ``-march=native``
resolved to, since every ratio depends on them. Writes
``out/benchmarks/engine.json`` (``--refresh-committed``: the committed
``benchmarks/results/engine.json`` that docs/performance.md quotes).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import udejax as u
from udejax import _testing as H

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import native_baseline  # noqa: E402
from run import paper_members, stiffness_offsets  # noqa: E402

DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "engine.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "engine.json")
DT = 1e-4  # [s], the paper scenario's step
# (name, members, horizon [s]) of the batch workloads.
BATCHES = (("B=256, 1 s", 256, 1.0), ("B=1024, 1 s", 1024, 1.0), ("B=12, 16 s", 12, 16.0))
SINGLE_HORIZON = 16.0
GRAD_HORIZON = 4.0


def _first(fn, xla: bool):
    """Call ``fn`` once (its compile), on the path asked for: [s]."""
    t0 = time.perf_counter()
    with H.on_the_jax_path() if xla else contextlib.nullcontext():
        jax.block_until_ready(fn())
    return time.perf_counter() - t0


def time_rounds(fns: dict, xla: set, repeats: int) -> dict:
    """``{name: dict(median_s, runs_s, first_s)}``: each of ``fns`` compiled
    once (``xla``: the names traced on the JAX path), then timed in turn,
    ``repeats`` rounds, so that the machine's drift hits each alike."""
    first = {name: _first(fn, name in xla) for name, fn in fns.items()}
    runs = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            runs[name].append(time.perf_counter() - t0)
    return {name: dict(median_s=statistics.median(runs[name]), runs_s=runs[name], first_s=first[name])
            for name in fns}


def batch_workload(batch, horizon, repeats):
    one = jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.batch.BATCH_AXIS,))
    batch_s, batched = u.batch.share_scenarios(paper_members(batch, horizon))
    # Two jit objects, so that each keeps the program traced on its path.
    runners = {path: jax.jit(lambda s: u.batch.run_batch(s, batched, one)) for path in ("native", "xla")}
    fns = {path: (lambda r=r: r(batch_s)) for path, r in runners.items()}
    fns["C"] = lambda: native_baseline.rk4_batch(stiffness_offsets(batch), horizon)
    return time_rounds(fns, {"xla"}, repeats)


def single_workload(horizon, repeats):
    s = u.paper_scenario(t_final=horizon)
    runners = {path: jax.jit(lambda s: u.simulate(s, check=False).x) for path in ("native", "xla")}
    fns = {path: (lambda r=r: r(s)) for path, r in runners.items()}
    fns["C"] = lambda: native_baseline.rk4_batch(stiffness_offsets(1), horizon)
    return time_rounds(fns, {"xla"}, repeats)


def readme_cost(amplitude, frequency, horizon=GRAD_HORIZON):
    """The README's cost: noncontact tracking error plus peak contact force."""
    s = u.paper_scenario(Kd=u.sinusoid(amplitude, frequency, 20.0), t_final=horizon)
    traj = u.simulate(s)
    return 1e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2) + u.peak_contact_force(traj) ** 2


def gradient_workload(repeats):
    point = (10.0, np.pi / 2)
    fns, xla = {}, set()
    for path in ("native", "xla"):
        grad = jax.jit(jax.value_and_grad(readme_cost, argnums=(0, 1)))
        forward = jax.jit(readme_cost)
        fns[f"value_and_grad {path}"] = lambda g=grad: g(*point)
        fns[f"forward {path}"] = lambda f=forward: f(*point)
        if path == "xla":
            xla |= {f"value_and_grad {path}", f"forward {path}"}
    return time_rounds(fns, xla, repeats)


def _steps_per_s(batch, horizon, seconds):
    return batch * round(horizon / DT) / seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=DEFAULT_JSON)
    parser.add_argument("--refresh-committed", action="store_true",
                        help="write benchmarks/results/engine.json, which docs/performance.md quotes")
    args = parser.parse_args(argv)
    if not H.native_available():
        raise SystemExit("the native kernel is not built (pip install -e . with g++ on the PATH)")
    cpu, cc = native_baseline.cpu_model(), native_baseline.compiler_info()
    machine = dict(cpu=cpu["model_name"], cores=os.cpu_count(), march_native=cc["march_native"],
                   compiler=cc["version"], load_before=list(os.getloadavg()))
    print(f"cpu: {cpu['model_name']}, {os.cpu_count()} logical cores; -march=native = {cc['march_native']}; "
          f"{cc['version']}; load {machine['load_before']}", flush=True)
    started = time.perf_counter()
    results = {}
    print(f"\n{'workload':<14}{'path':>8}{'median s':>11}{'first s':>10}{'M env-steps/s':>15}"
          f"{'x C':>8}{'x xla':>8}")
    for name, batch, horizon in BATCHES + (("one 16 s", 1, SINGLE_HORIZON),):
        timed = (single_workload(horizon, args.repeats) if batch == 1
                 else batch_workload(batch, horizon, args.repeats))
        for path, r in timed.items():
            r["steps_per_s"] = _steps_per_s(batch, horizon, r["median_s"])
            r["time_over_C"] = r["median_s"] / timed["C"]["median_s"]
            r["time_over_xla"] = r["median_s"] / timed["xla"]["median_s"]
            print(f"{name:<14}{path:>8}{r['median_s']:>11.4f}{r['first_s']:>10.2f}"
                  f"{r['steps_per_s'] / 1e6:>15.2f}{r['time_over_C']:>8.2f}{r['time_over_xla']:>8.3f}", flush=True)
        results[name] = dict(batch=batch, horizon_s=horizon, paths=timed)
    grads = gradient_workload(args.repeats)
    print(f"\nREADME value_and_grad, {GRAD_HORIZON:g} s horizon:")
    for path in ("native", "xla"):
        g, f = grads[f"value_and_grad {path}"], grads[f"forward {path}"]
        print(f"  {path:<7} value_and_grad {g['median_s']:.4f} s (first {g['first_s']:.2f} s), forward "
              f"{f['median_s']:.4f} s (first {f['first_s']:.2f} s): {g['median_s'] / f['median_s']:.2f}x forward")
    results["value_and_grad"] = grads
    machine["load_after"] = list(os.getloadavg())
    out = dict(date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine, repeats=args.repeats, seconds=time.perf_counter() - started, results=results)
    path = COMMITTED_JSON if args.refresh_committed else args.out
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"\nwrote {os.path.relpath(path, ROOT)} ({out['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
