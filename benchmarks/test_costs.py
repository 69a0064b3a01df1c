"""Where the test suite's time goes: per test file, its tests, their time and
the JAX programs they compile.

    python benchmarks/test_costs.py [--out PATH | --refresh-committed] [-- pytest args]

Runs the README's test command with an empty, private compilation cache
(so that every program is compiled, as in a clean clone) and with
``UDEJAX_TEST_COSTS`` set, so that each test's compiled programs and the
seconds spent tracing, lowering and compiling them are recorded
(tests/conftest.py); pytest's ``--durations=0`` gives each test's time.
Prints one row per file, slowest first, and writes them as JSON. Several
minutes: the whole suite.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DEFAULT_JSON = os.path.join(ROOT, "out", "benchmarks", "test_costs.json")  # ignored by git
COMMITTED_JSON = os.path.join(HERE, "results", "test_costs.json")
# pytest's --durations lines: "12.34s call     tests/test_x.py::test_y[case]"
DURATION = re.compile(r"^\s*([0-9.]+)s\s+(setup|call|teardown)\s+(\S+)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=DEFAULT_JSON,
                        help="where to write the table as JSON (default: the repository's "
                             "out/benchmarks/test_costs.json)")
    parser.add_argument("--refresh-committed", dest="out", action="store_const", const=COMMITTED_JSON,
                        help="write benchmarks/results/test_costs.json, which docs/architecture.md quotes")
    parser.add_argument("pytest_args", nargs="*", help="more arguments for pytest (after --)")
    return parser


def main(argv=None) -> dict:
    args = build_parser().parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, UDEJAX_TEST_COSTS=os.path.join(tmp, "costs"),
                   JAX_COMPILATION_CACHE_DIR=os.path.join(tmp, "xla-cache"))
        cmd = [sys.executable, "-m", "pytest", "-q", "-n", "auto", "--dist", "loadfile", "--durations=0",
               "--durations-min=0", "-p", "no:cacheprovider", *args.pytest_args]
        start = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        costs = {}
        for path in glob.glob(os.path.join(tmp, "costs", "costs-*.json")):
            with open(path) as fh:
                costs.update(json.load(fh))
    files = collections.defaultdict(lambda: dict(tests=0, seconds=0.0, programs=0, trace_s=0.0, lower_s=0.0,
                                                 compile_s=0.0))
    tests = set()
    for line in done.stdout.splitlines():
        m = DURATION.match(line)
        if m:
            seconds, _, nodeid = m.groups()
            files[nodeid.split("::")[0]]["seconds"] += float(seconds)
            tests.add(nodeid)
    for nodeid in tests:
        files[nodeid.split("::")[0]]["tests"] += 1
    for nodeid, row in costs.items():
        f = files[nodeid.split("::")[0]]
        for key in ("programs", "trace_s", "lower_s", "compile_s"):
            f[key] += row[key]
    summary = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr[-500:]
    print(f"{summary}\nwall {wall:.1f} s (pytest exit {done.returncode})\n")
    print(f"{'file':<36}{'tests':>6}{'test s':>9}{'programs':>10}{'trace s':>9}{'lower s':>9}{'compile s':>11}")
    rows = sorted(files.items(), key=lambda kv: -kv[1]["seconds"])
    for name, r in rows:
        print(f"{name:<36}{r['tests']:>6}{r['seconds']:>9.1f}{r['programs']:>10}{r['trace_s']:>9.1f}"
              f"{r['lower_s']:>9.1f}{r['compile_s']:>11.1f}")
    total = {k: sum(r[k] for _, r in rows) for k in ("tests", "seconds", "programs", "trace_s", "lower_s",
                                                        "compile_s")}
    print(f"{'total':<36}{total['tests']:>6}{total['seconds']:>9.1f}{total['programs']:>10}"
          f"{total['trace_s']:>9.1f}{total['lower_s']:>9.1f}{total['compile_s']:>11.1f}")
    out = dict(date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), wall_s=wall, exit=done.returncode,
               summary=summary, files=dict(rows), total=total)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
