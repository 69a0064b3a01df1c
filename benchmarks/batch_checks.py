"""What ``simulate_batch``'s checks cost against the rollout they guard.

    python benchmarks/batch_checks.py [--batch 1024] [--horizon 1.0] [--repeats 5]

The paper scenario swept over its stiffness offset (B members, dt = 1e-4 s),
on one XLA device. Prints the first ``simulate_batch(check=True)`` of the
process (compiles included), then the median of ``--repeats`` runs, taken in
turn so that the machine's drift hits each alike, of: ``run_batch`` on a
ready batch; ``run_batch(*share_scenarios(members))``; ``simulate_batch``
with and without checks; and the checks alone.
"""

from __future__ import annotations

import argparse
import statistics
import time

import udejax as u  # imports JAX only when first used: --help answers at once


def _seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024, help="members B (default 1024)")
    parser.add_argument("--horizon", type=float, default=1.0, help="t_final [s] (default 1)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each (default 5)")
    return parser


def main() -> None:
    args = build_parser().parse_args()
    import numpy as np

    from udejax import _testing as H

    base = u.paper_scenario(t_final=args.horizon)
    members = [base.replace(Kd=base.Kd.replace(offset=base.Kd.offset + d))
               for d in np.linspace(0.0, 5.0, args.batch)]
    first = _seconds(lambda: u.simulate_batch(members).x.block_until_ready())
    print(f"B = {args.batch}, {args.horizon:g} s: first simulate_batch(check=True) {first:.2f} s")

    batch, batched = u.batch.share_scenarios(members)

    def checks():
        b, flags, kinds = H.share_with_kinds(members)
        H.check_members(members, b, flags, kinds)

    runs = {
        "run_batch": lambda: u.batch.run_batch(batch, batched).x.block_until_ready(),
        "share + run_batch":
            lambda: u.batch.run_batch(*u.batch.share_scenarios(members)).x.block_until_ready(),
        "simulate_batch, checked": lambda: u.simulate_batch(members).x.block_until_ready(),
        "simulate_batch, unchecked": lambda: u.simulate_batch(members, check=False).x.block_until_ready(),
        "checks alone": checks,
    }
    times = {name: [] for name in runs}
    for _ in range(args.repeats):
        for name, fn in runs.items():
            times[name].append(_seconds(fn))
    median = {name: statistics.median(t) for name, t in times.items()}
    for name, t in median.items():
        print(f"  {name:26s} {t:7.3f} s   (runs: {', '.join(f'{v:.3f}' for v in times[name])})")
    print(f"speed of simulate_batch(check=True) / run_batch: "
          f"{median['run_batch'] / median['simulate_batch, checked']:.2f}x; checks / run_batch: "
          f"{median['checks alone'] / median['run_batch']:.3f}")


if __name__ == "__main__":
    main()
