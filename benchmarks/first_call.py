"""What a new user waits for: each README idiom's first call, in a fresh process.

    python benchmarks/first_call.py [--repeats 3] [--mjcf] [--json PATH | --refresh-committed]

The README's idioms as it writes them, at its horizons:

- ``simulate``: the "Using it" block's ``u.simulate(s)`` (a Butterworth
  filter under output feedback (17), from rest, the default 16 s, checks on);
- ``value_and_grad``: ``jax.value_and_grad(cost, argnums=(0, 1))(10.0, π/2)``
  of the example cost over 4 s;
- ``vmap``: the peak force of three stiffness offsets through
  ``jax.vmap``, over 4 s.

``--mjcf`` adds the panda (``simulate(models.scenario("panda"))``, 16 s,
with its checks and without them), once per mode: its first call is tens
of seconds.

Each is timed in three fresh processes per repeat: ``cold``, as the README
runs it (no persistent cache; JAX compiles everything); ``cache, first``,
after ``udejax.enable_compilation_cache()`` into an empty folder (what the
first run of a script costs, writing included); and ``cache, second``, a
new process on that folder (what every later run costs). Each process
reports ``import udejax`` [s], the first call [s] (tracing, compiling and
running, until the result is ready) and a second call in the same process
[s]. Medians over ``--repeats`` are printed and saved with every run in
``out/benchmarks/first_call.json`` (``--refresh-committed``: the committed
``benchmarks/results/first_call.json`` that docs/performance.md quotes).
About a minute on a 2-core CPU, two more with ``--mjcf``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

IDIOMS = ("simulate", "value_and_grad", "vmap")
MJCF_IDIOMS = ("panda", "panda_unchecked")
MODES = ("cold", "cache, first", "cache, second")
FIELDS = ("import_s", "first_s", "second_s")
HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_JSON = os.path.join(os.path.dirname(HERE), "out", "benchmarks", "first_call.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "first_call.json")  # what docs/performance.md quotes


def _idiom(name: str):
    """The README idiom ``name`` as a function of no arguments."""
    # Imported here, in the child process that measures.
    import jax
    import jax.numpy as jnp
    import numpy as np
    import readme_example

    import udejax as u

    if name.startswith("panda"):
        s = u.plant.models.scenario("panda")
        return lambda: u.simulate(s, check=name == "panda").x
    if name == "simulate":
        s = u.paper_scenario(Kd=u.constant(10.0), filter=u.butterworth(0.001), feedback="output",
                             x0=(0.9, 0.6), start="rest")
        return lambda: u.simulate(s).x
    if name == "value_and_grad":
        return lambda: jax.value_and_grad(readme_example.cost(4.0), argnums=(0, 1))(10.0, np.pi / 2)
    offsets = jnp.array([15.0, 20.0, 30.0])
    return lambda: jax.vmap(lambda b: u.peak_contact_force(u.simulate(u.paper_scenario(
        Kd=u.sinusoid(10.0, np.pi / 2, b), t_final=4.0))))(offsets)


def measure(name: str, cache: str | None) -> dict:
    """import, first and second call [s] of one idiom, in this process."""
    start = time.perf_counter()
    import jax

    import udejax as u

    imported = time.perf_counter()
    if cache is not None:
        u.enable_compilation_cache(cache)
    f = _idiom(name)
    t0 = time.perf_counter()
    jax.block_until_ready(f())
    t1 = time.perf_counter()
    jax.block_until_ready(f())
    t2 = time.perf_counter()
    return dict(import_s=imported - start, first_s=t1 - t0, second_s=t2 - t1)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes per idiom and mode (default 3)")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to save the medians and every run (default: the repository's "
                             "out/benchmarks/first_call.json)")
    parser.add_argument("--refresh-committed", dest="json", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/first_call.json (committed, quoted in "
                             "docs/performance.md) instead of --json")
    parser.add_argument("--mjcf", action="store_true", help="also the panda, once per mode")
    parser.add_argument("--one", default=None, choices=IDIOMS + MJCF_IDIOMS, help=argparse.SUPPRESS)
    parser.add_argument("--cache", default=None, help=argparse.SUPPRESS)
    return parser


def _child(name: str, cache: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["UDEJAX_CACHE_DIR"] = "off"  # the cold runs: no cache, whatever the user's settings
    cmd = [sys.executable, __file__, "--one", name] + ([] if cache is None else ["--cache", cache])
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    args = build_parser().parse_args()
    if args.one:  # a child process: measure one idiom, print it as JSON
        print(json.dumps(measure(args.one, args.cache)))
        return
    plan = [IDIOMS] * args.repeats + ([MJCF_IDIOMS] if args.mjcf else [])
    runs = {name: {mode: [] for mode in MODES} for names in plan for name in names}
    total, start, k = sum(map(len, plan)) * len(MODES), time.perf_counter(), 0
    for names in plan:
        for name in names:  # in turn, so that the machine's drift hits each alike
            with tempfile.TemporaryDirectory() as folder:
                for mode in MODES:
                    k += 1
                    print(f"[{k}/{total}] {name}, {mode} ({time.perf_counter() - start:.0f} s elapsed)",
                          file=sys.stderr, flush=True)
                    runs[name][mode].append(_child(name, None if mode == "cold" else folder))
    medians = {name: {mode: {f: statistics.median(r[f] for r in rs) for f in FIELDS}
                      for mode, rs in modes.items()} for name, modes in runs.items()}
    print(f"{'idiom':<16}{'mode':<15}" + "".join(f"{f:>11}" for f in FIELDS))
    for name, modes in medians.items():
        for mode, m in modes.items():
            print(f"{name:<16}{mode:<15}" + "".join(f"{m[f]:>11.2f}" for f in FIELDS))
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(dict(date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                       repeats=args.repeats, mjcf=args.mjcf, load=list(os.getloadavg()), medians=medians,
                       runs=runs,
                       seconds=time.perf_counter() - start), fh, indent=1)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
