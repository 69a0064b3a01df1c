"""Tune the stiffness K_d(t) and the damping C_d(t) together with optax,
each a sin(ωt + φ) + b.

    python tuning/optimize_impedance.py [--out DIR] [--resume DIR] [--steps N]
        [--arm table1|panda] [--horizon S] [--tune phase,offset] [--w-track W] [--w-force W]
        [--w-stab W] [--grid N] [--measure-gradients] [--refresh-committed]

M_d stays at the paper's (29). Defaults tune the amplitude and frequency of
both schedules (θ holds K_d's four entries, then C_d's, then log α) over the
paper's 16 s from 4 starts, 20 Adam iterations, with Theorem 1's penalty on
both schedules. The flags are the single-schedule scripts' (``_cli.py``);
``--tune phase,offset`` adds those of both. Writes into the repository's
out/tune_impedance unless --out says otherwise; ``--refresh-committed`` also
rewrites examples/figures/tuning_impedance_before_after.png.
"""

from __future__ import annotations

import os

os.environ["MPLBACKEND"] = "Agg"  # figures to files; set, not imported, so that --help stays quick

import _cli  # noqa: E402  (tuning/_cli.py, beside this script)


def main(**kwargs):
    """Keyword form of the command line (same names, ``tune`` a tuple): e.g.
    ``main(out="out/kc", steps=5, horizon=4.0)``."""
    return _cli.script_main("Kd+Cd", **kwargs)


if __name__ == "__main__":
    _cli.run_script("Kd+Cd")
