"""Time the full Section IV reproduction end to end, compilation included.

    python benchmarks/reproduce_section_iv.py [--t-final S] [--case B1 ...] [--json PATH]
                                              [--refresh-committed]

Run it as its own process (a fresh one: nothing compiled, no JAX cache in
memory). It imports ``examples/reproduce_section_iv.py``, calls its
``main(out=<tmpdir>, quiet=True)`` once, prints a small table and writes
``out/benchmarks/reproduce_section_iv.json`` with the timings and the
machine (``--refresh-committed``: the committed
``benchmarks/results/reproduce_section_iv.json`` that docs/reproduction.md
quotes). The project's goal: all cases, 16 s each, in under 60 s on a 2-core
CPU.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
EXAMPLE = os.path.join(ROOT, "examples", "reproduce_section_iv.py")
DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "reproduce_section_iv.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "reproduce_section_iv.json")  # what docs/reproduction.md quotes
GOAL_S = 60.0


def _git_commit():
    """The checkout's HEAD commit, with ``+dirty`` for local changes (or None)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def run(t_final=16.0, cases=None) -> dict:
    """Import the example and run its ``main`` once into a temporary folder.

    Returns the result: wall-clock seconds of the import (JAX and udejax),
    of each part of ``main`` and of everything, plus the machine.
    """
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    start = time.perf_counter()
    spec = importlib.util.spec_from_file_location("reproduce_section_iv", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)  # imports jax and udejax
    imported = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        # A line per case on stderr; the example's table and summary are not printed.
        result = example.main(cases=cases, out=out, t_final=t_final, quiet=True, progress=True)
    end = time.perf_counter()

    import jax
    import jaxlib

    timings = result["timings"]
    return {
        "benchmark": "reproduce_section_iv",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": _git_commit(),
        "cases": list(timings["per_case"]),
        "t_final_s": t_final,
        "members": len(result["rows"]),
        "diverged": sum(bool(r.get("diverged")) for r in result["rows"]),
        "seconds": {
            "import": imported - start,
            "simulate": timings["simulate"],
            "metrics_alongside": timings["metrics"],
            "figures_alongside": timings["plot"],
            "after_last_rollout": timings["finish"],
            "main_total": timings["total"],
            "end_to_end": end - start,
            "per_case": timings["per_case"],
        },
        "goal_s": GOAL_S,
        "goal_met": (end - start) < GOAL_S,
        "machine": {
            "cpu_count": os.cpu_count(),
            "load_average_before": load_before,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "jaxlib": jaxlib.__version__,
            "jax_backend": jax.default_backend(),
            "jax_devices": [str(d) for d in jax.devices()],
            "x64": bool(jax.config.jax_enable_x64),
        },
    }


def print_table(res):
    """A small table of the timings."""
    s = res["seconds"]
    rows = [("import jax + udejax", s["import"]), ("simulate (compile included)", s["simulate"]),
            ("metrics + Theorem 1 (*)", s["metrics_alongside"]),
            ("figures (*)", s["figures_alongside"]),
            ("finishing after last rollout", s["after_last_rollout"]),
            ("main() total", s["main_total"]), ("end to end", s["end_to_end"])]
    machine = res["machine"]
    print(f"reproduce_section_iv: {len(res['cases'])} cases, {res['members']} runs of "
          f"{res['t_final_s']:g} s, {machine['cpu_count']} CPUs, jax {machine['jax']}")
    print(f"{'part':<32}{'seconds':>10}")
    print("-" * 42)
    for name, value in rows:
        print(f"{name:<32}{value:>10.1f}")
    print("-" * 42)
    print("(*) in a worker thread, overlapping the simulation")
    print("simulate per case: " + ", ".join(f"{k} {v:.1f}" for k, v in s["per_case"].items()))
    verdict = "met" if res["goal_met"] else "NOT met"
    print(f"goal: end to end under {res['goal_s']:g} s -> {verdict}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-final", type=float, default=16.0, help="horizon [s] (default: 16)")
    parser.add_argument("--case", nargs="+", default=None, metavar="NAME",
                        help="cases (default: all)")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to write the result (default: the repository's "
                             "out/benchmarks/reproduce_section_iv.json)")
    parser.add_argument("--refresh-committed", dest="json", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/reproduce_section_iv.json (committed, quoted "
                             "in docs/reproduction.md) instead of --json")
    return parser


if __name__ == "__main__":
    args = build_parser().parse_args()
    result = run(t_final=args.t_final, cases=args.case)
    print_table(result)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as fh:
        json.dump(result, fh, indent=2)
        fh.write("\n")
    print(f"wrote {args.json}")
    sys.exit(0)
