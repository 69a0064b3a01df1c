"""Convergence in dt against an event-located SciPy reference, and what the
contact-switch handling costs.

    python benchmarks/convergence.py [--out FILE] [--repeats N]

Two scenarios, each simulated by ``udejax.simulate`` at dt = 1e-4, 5e-5 and
2.5e-5 s and compared, on the 1 ms record grid all of them share, with
``tests/reference_model.py`` (NumPy/SciPy, DOP853 at rtol 1e-10, every
contact switch located by an event):

- ``paper``: Section IV-B's scenario, 16 s (first-order filter, smooth
  contact);
- ``chatter``: Butterworth (32) with T1 = 1e-3, 3 s: the arm chatters on the
  wall, dozens of contact switches.

Then the paper scenario's rollout is timed with the switch handling on and
off (``H.fast_rollout(..., events=False)``: each step holds its start's
contact mode), in the same run, median of ``--repeats``. Writes a JSON file
(default ``out/convergence.json``) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import udejax as u  # imports JAX only when first used: --help answers at once

# For tests/reference_model.py (NumPy/SciPy), which the functions below
# import when they run, so that --help answers without it.
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

STEPS = (1e-4, 5e-5, 2.5e-5)  # s
CASES = ("paper", "chatter")


def case(name: str) -> tuple[dict, dict]:
    """``(paper_scenario overrides, ReferenceLoop keywords)`` of the case ``name``."""
    import reference_model as R

    return {
        "paper": (dict(), dict()),
        "chatter": (dict(filter=u.butterworth(0.001), t_final=3.0), dict(filter=R.butterworth(0.001))),
    }[name]


def errors(name: str) -> dict:
    """max |x - x_ref| [m] over the 1 ms grid, for each dt."""
    import numpy as np
    import reference_model as R

    overrides, loop_kw = case(name)
    t_final = overrides.get("t_final", 16.0)
    t0 = time.perf_counter()
    ref = R.ReferenceLoop(**loop_kw).simulate(np.arange(int(round(t_final * 1000)) + 1) * 1e-3)
    out = dict(switches=len(ref["switches"]), reference_s=round(time.perf_counter() - t0, 2))
    for dt in STEPS:
        s = u.paper_scenario(dt=dt, record_every=int(round(1e-3 / dt)), **overrides)
        tr = u.simulate(s)
        out[f"{dt:g}"] = float(np.abs(np.asarray(tr.x) - ref["x"]).max())
        print(f"  {name:8s} dt = {dt:g} s: max|dx| = {out[f'{dt:g}']:.2e} m", flush=True)
    return out


def cost(repeats: int) -> dict:
    """Median wall time [s] of the paper rollout, with and without the switch handling."""
    import jax
    import numpy as np

    from udejax import _testing as H

    s = u.paper_scenario()
    runs = {
        "events": jax.jit(H.fast_rollout),
        "no_events": jax.jit(lambda sc: H.fast_rollout(sc, events=False)),
    }
    times = {k: [] for k in runs}
    compile_s = {}
    for k, f in runs.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(s).x)
        compile_s[k] = round(time.perf_counter() - t0, 2)
    for _ in range(repeats):  # interleaved, so that load affects both alike
        for k, f in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(s).x)
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return dict(median_s=med, first_call_s=compile_s, ratio=med["events"] / med["no_events"],
                repeats=repeats)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/convergence.json",
                   help="JSON file to write (default: %(default)s, from the working folder)")
    p.add_argument("--repeats", type=int, default=9, help="timed runs of each variant (default 9)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    result = dict(errors={name: errors(name) for name in CASES}, cost=cost(args.repeats))
    c = result["cost"]
    print(f"  paper rollout: {c['median_s']['events']:.3f} s with switch handling, "
          f"{c['median_s']['no_events']:.3f} s without (x{c['ratio']:.2f}, median of "
          f"{c['repeats']})")
    result["total_s"] = round(time.perf_counter() - t0, 1)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"wrote {args.out} ({result['total_s']} s)")
    return result


if __name__ == "__main__":
    main()
