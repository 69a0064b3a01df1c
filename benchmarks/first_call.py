"""What the first call of each README idiom costs: tracing, lowering, compiling.

    python benchmarks/first_call.py [--horizon 0.3] [--repeats 3] [--json PATH | --refresh-committed]

Each idiom of the README's "Differentiate and batch a rollout" block, on the
paper scenario over ``--horizon`` seconds: ``simulate``, ``jax.value_and_grad``
of the example cost, ``jax.vmap(simulate)`` over three stiffness offsets, and
``jax.vmap(jax.grad(cost))`` over two amplitudes. Each runs in a fresh
process, so that no trace or compile is cached from another, ``--repeats``
times; the medians of the three phases of ``jax.jit(f).trace(...)``,
``.lower()`` and ``.compile()`` [s] are printed, and saved with every run
in ``out/benchmarks/first_call.json`` (``--refresh-committed``: the committed
``benchmarks/results/first_call.json`` that docs/performance.md quotes). The
rollout itself is not timed here (``benchmarks/run.py`` does that). About 3
minutes on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

IDIOMS = ("simulate", "value_and_grad", "vmap", "vmap_of_grad")
PHASES = ("trace", "lower", "compile")
HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_JSON = os.path.join(os.path.dirname(HERE), "out", "benchmarks", "first_call.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "first_call.json")  # what docs/performance.md quotes


def _idiom(name: str, horizon: float):
    """``(f, args)``: the README idiom ``name`` as a function to jit."""
    # Imported here, in the child process that measures: the parent that
    # starts the children never loads JAX.
    import jax
    import jax.numpy as jnp
    import numpy as np
    import readme_example

    import udejax as u

    cost = readme_example.cost(horizon)

    def positions(offset):
        return u.simulate(u.paper_scenario(Kd=u.sinusoid(10.0, np.pi / 2, offset), t_final=horizon)).x

    return {
        "simulate": (positions, (20.0,)),
        "value_and_grad": (jax.value_and_grad(cost, argnums=(0, 1)), (10.0, np.pi / 2)),
        "vmap": (jax.vmap(positions), (jnp.array([15.0, 20.0, 30.0]),)),
        "vmap_of_grad": (jax.vmap(jax.grad(cost, argnums=(0, 1)), in_axes=(0, None)),
                         (jnp.array([5.0, 10.0]), np.pi / 2)),
    }[name]


def measure(name: str, horizon: float) -> dict:
    """The three phases [s] of one idiom, in this process."""
    import jax

    f, args = _idiom(name, horizon)
    start = time.perf_counter()
    traced = jax.jit(f).trace(*args)
    traced_at = time.perf_counter()
    lowered = traced.lower()
    lowered_at = time.perf_counter()
    lowered.compile()
    done = time.perf_counter()
    return dict(trace=traced_at - start, lower=lowered_at - traced_at, compile=done - lowered_at)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=0.3, help="t_final [s] (default 0.3)")
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes per idiom (default 3)")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to save the medians and every run (default: the repository's "
                             "out/benchmarks/first_call.json)")
    parser.add_argument("--refresh-committed", dest="json", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/first_call.json (committed, quoted in "
                             "docs/performance.md) instead of --json")
    parser.add_argument("--one", default=None, choices=IDIOMS, help=argparse.SUPPRESS)
    return parser


def main() -> None:
    args = build_parser().parse_args()
    if args.one:  # a child process: measure one idiom, print it as JSON
        print(json.dumps(measure(args.one, args.horizon)))
        return
    runs = {name: [] for name in IDIOMS}
    total, start = args.repeats * len(IDIOMS), time.perf_counter()
    for r in range(args.repeats):
        for i, name in enumerate(IDIOMS):  # in turn, so that the machine's drift hits each alike
            print(f"[{r * len(IDIOMS) + i + 1}/{total}] {name}, a fresh process "
                  f"({time.perf_counter() - start:.0f} s elapsed)", file=sys.stderr, flush=True)
            out = subprocess.run([sys.executable, __file__, "--one", name, "--horizon", str(args.horizon)],
                                 check=True, capture_output=True, text=True).stdout
            runs[name].append(json.loads(out.strip().splitlines()[-1]))
    medians = {name: {p: statistics.median(r[p] for r in rs) for p in PHASES} for name, rs in runs.items()}
    print(f"{'idiom':<16}" + "".join(f"{p + ' [s]':>13}" for p in PHASES))
    for name, m in medians.items():
        print(f"{name:<16}" + "".join(f"{m[p]:>13.2f}" for p in PHASES))
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(dict(horizon=args.horizon, repeats=args.repeats, medians=medians, runs=runs), fh, indent=1)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
