"""The engine against its limit: the native kernel, the XLA path and a plain C loop.

    python benchmarks/engine.py [--repeats 5] [--out out/benchmarks/engine.json] [--refresh-committed]

In one process, on one device, every workload is timed three ways in
interleaved rounds (medians; the first call, compile included, apart):

- ``udejax``: udejax as a user calls it, so the native kernel
  (``udejax/_engine/native``) for every workload here;
- ``xla``: the JAX path (``lax.scan``), the native kernel off, as
  ``UDEJAX_NATIVE=0`` gives and as earlier releases ran;
- ``C``: ``native_baseline.rk4_batch``, the same algorithm in plain C, one
  thread, which does not locate contact switches (an upper bound).

``x C`` is a path's median over C's; ``x C min`` over C's fastest round,
the stricter of the two. C writes its records into a fresh NumPy array,
which NumPy backs with huge pages where it can; at B = 1024 its rounds
fall into two or three modes (about 140, 195 and 400+ ms: huge pages,
4 KiB pages, and huge pages after the kernel had to compact memory for
them), so its median depends on which modes a run drew.

Workloads: B = 64, 256 and 1024 members over 1 s (``run_batch``), B = 12 over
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
import sys
import time

# JAX, NumPy and the baselines are imported in the functions that use them,
# after the arguments are parsed, so that --help answers at once. udejax
# (which imports JAX only when first used) comes before run, as it did: it
# sets XLA_FLAGS, so run's default device count does not apply here.
import udejax as u

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from run import interleaved, paper_members, stiffness_offsets  # noqa: E402

DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "engine.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "engine.json")
DT = 1e-4  # [s], the paper scenario's step
# (name, members, horizon [s]) of the batch workloads.
BATCHES = (("B=64, 1 s", 64, 1.0), ("B=256, 1 s", 256, 1.0), ("B=1024, 1 s", 1024, 1.0), ("B=12, 16 s", 12, 16.0))
SINGLE_HORIZON = 16.0
GRAD_HORIZON = 4.0


def time_rounds(fns: dict, repeats: int) -> dict:
    """``{name: dict(median_s, runs_s, first_s)}``: run.py's ``interleaved``
    rounds (a first call each, compile included, then ``repeats`` rounds
    that time every function in turn), each call waited for."""
    import jax

    timed = interleaved({name: (lambda fn=fn: jax.block_until_ready(fn())) for name, fn in fns.items()}, repeats)
    return {name: dict(median_s=m, runs_s=runs, first_s=first) for name, (m, runs, first) in timed.items()}


def batch_workload(batch, horizon, repeats):
    """``run_batch`` as a user calls it, the JAX path's
    batch (``rollout_batch`` with the native kernel off: the program
    ``run_batch`` compiled before it) and the C loop."""
    import jax
    import native_baseline
    import numpy as np

    from udejax import _testing as H

    one = jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.batch.BATCH_AXIS,))
    batch_s, batched = u.batch.share_scenarios(paper_members(batch, horizon))
    native = jax.jit(lambda s: u.batch.run_batch(s, batched, one))
    xla = jax.jit(lambda s: H.jax_path_batch(s, batched))
    return time_rounds({"udejax": lambda: native(batch_s), "xla": lambda: xla(batch_s),
                        "C": lambda: native_baseline.rk4_batch(stiffness_offsets(batch), horizon)}, repeats)


def single_workload(horizon, repeats):
    """``simulate`` (checks off, jitted), the JAX path's rollout (the
    program ``simulate`` compiled before the native kernel) and the C loop."""
    import jax
    import native_baseline
    import numpy as np

    from udejax import _testing as H

    s = u.paper_scenario(t_final=horizon)
    native = jax.jit(lambda s: u.simulate(s, check=False))
    xla = jax.jit(H.jax_path_rollout)
    timed = time_rounds({"udejax": lambda: native(s), "xla": lambda: xla(s),
                         "C": lambda: native_baseline.rk4_batch(stiffness_offsets(1), horizon)}, repeats)
    # The two udejax paths over the whole horizon, contact included.
    timed["udejax"]["x_from_xla_m"] = float(np.abs(np.asarray(native(s).x) - np.asarray(xla(s).x)).max())
    return timed


def readme_cost(amplitude, frequency, horizon=GRAD_HORIZON):
    """The README's cost: noncontact tracking error plus peak contact force."""
    import jax.numpy as jnp

    s = u.paper_scenario(Kd=u.sinusoid(amplitude, frequency, 20.0), t_final=horizon)
    traj = u.simulate(s)
    return 1e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2) + u.peak_contact_force(traj) ** 2


def gradient_workload(repeats):
    """The README's ``value_and_grad`` (not jitted, as it calls it) and its
    forward cost, timed in the same rounds; once with the native kernel,
    once on the JAX path (each after clearing JAX's caches, since the
    programs inside ``simulate`` are cached by function, not by path: these
    two phases run one after the other, not interleaved)."""
    import jax
    import numpy as np

    from udejax import _testing as H

    point = (10.0, np.pi / 2)
    out = {}
    for path in ("xla", "udejax"):
        jax.clear_caches()
        with H.on_the_jax_path() if path == "xla" else contextlib.nullcontext():
            timed = time_rounds({"value_and_grad": lambda: jax.value_and_grad(readme_cost, argnums=(0, 1))(*point),
                                 "forward": lambda: readme_cost(*point)}, repeats)
        out[path] = timed
    jax.clear_caches()
    return out


def native_lanes() -> int:
    """Members per vector of the built native kernel (8 with AVX-512, else 4)."""
    from udejax import _testing as H

    return int(H.native_library().udejax_native_lanes())


def _steps_per_s(batch, horizon, seconds):
    return batch * round(horizon / DT) / seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each (default: %(default)s)")
    parser.add_argument("--out", default=DEFAULT_JSON,
                        help="where to write the results (default: the repository's out/benchmarks/engine.json)")
    parser.add_argument("--refresh-committed", action="store_true",
                        help="write benchmarks/results/engine.json, which docs/performance.md quotes")
    args = parser.parse_args(argv)
    import native_baseline

    from udejax import _testing as H

    if not H.native_available():
        raise SystemExit("the native kernel is not built (pip install -e . with g++ on the PATH)")
    cpu, cc = native_baseline.cpu_model(), native_baseline.compiler_info()
    machine = dict(cpu=cpu["model_name"], cpu_family=cpu["family"], cpu_model=cpu["model"], cores=os.cpu_count(),
                   avx512=native_lanes() == 8, march_native=cc["march_native"],
                   compiler=cc["version"], load_before=list(os.getloadavg()))
    print(f"cpu: {cpu['model_name']} (family {cpu['family']}, model {cpu['model']}), {os.cpu_count()} logical cores; "
          f"native kernel: {native_lanes()} members per vector; gcc's -march=native = {cc['march_native']}; "
          f"{cc['version']}; load {machine['load_before']}", flush=True)
    started = time.perf_counter()
    results = {}
    print(f"\n{'workload':<14}{'path':>8}{'median s':>11}{'first s':>10}{'M env-steps/s':>15}"
          f"{'x C':>8}{'x C min':>9}{'x xla':>8}")
    for name, batch, horizon in BATCHES + (("one 16 s", 1, SINGLE_HORIZON),):
        timed = (single_workload(horizon, args.repeats) if batch == 1
                 else batch_workload(batch, horizon, args.repeats))
        for path, r in timed.items():
            r["steps_per_s"] = _steps_per_s(batch, horizon, r["median_s"])
            r["time_over_C"] = r["median_s"] / timed["C"]["median_s"]
            r["time_over_C_min"] = r["median_s"] / min(timed["C"]["runs_s"])
            r["time_over_xla"] = r["median_s"] / timed["xla"]["median_s"]
            print(f"{name:<14}{path:>8}{r['median_s']:>11.4f}{r['first_s']:>10.2f}"
                  f"{r['steps_per_s'] / 1e6:>15.2f}{r['time_over_C']:>8.2f}{r['time_over_C_min']:>9.2f}"
                  f"{r['time_over_xla']:>8.3f}", flush=True)
        results[name] = dict(batch=batch, horizon_s=horizon, paths=timed)
        if "x_from_xla_m" in timed["udejax"]:
            print(f"{'':<14}max |x(udejax) - x(xla)| over {horizon:g} s: {timed['udejax']['x_from_xla_m']:.2e} m")
    grads = gradient_workload(args.repeats)
    print(f"\nREADME value_and_grad, {GRAD_HORIZON:g} s horizon:")
    for path in ("udejax", "xla"):
        g, f = grads[path]["value_and_grad"], grads[path]["forward"]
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
