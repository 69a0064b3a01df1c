"""Tune the stiffness schedule K_d(t) = a sin(ωt + φ) + b with optax.

    python tuning/optimize_stiffness.py [--out DIR] [--resume DIR] [--steps N]
        [--arm table1|panda] [--horizon S] [--tune phase,offset] [--w-track W] [--w-force W]
        [--w-stab W] [--grid N] [--measure-gradients] [--refresh-committed]

C_d and M_d stay at the paper's (29) and (30). Defaults tune a and ω (as
Section IV-C's cases C1 and C2 vary them) over the paper's 16 s horizon from 4 starts,
20 Adam iterations; ``--arm panda`` tunes on the 7-DOF arm's scenario instead
(``udejax.plant.models.scenario("panda")``, 4 s by default). The machinery is
``udejax.tune.tune_schedule``; the flags are in ``_cli.py``.
Writes into the repository's out/tune_stiffness (out/tune_stiffness_panda
with --arm panda) unless --out says otherwise;
``--refresh-committed`` also rewrites examples/figures/tuning_before_after.png.
"""

from __future__ import annotations

import os

os.environ["MPLBACKEND"] = "Agg"  # figures to files; set, not imported, so that --help stays quick

import _cli  # noqa: E402  (tuning/_cli.py, beside this script)


def main(**kwargs):
    """Keyword form of the command line (same names, ``tune`` a tuple): e.g.
    ``main(out="out/k", steps=5, horizon=4.0, grid=5)``."""
    return _cli.script_main("Kd", **kwargs)


if __name__ == "__main__":
    _cli.run_script("Kd")
