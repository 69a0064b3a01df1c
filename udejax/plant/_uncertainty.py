"""Random plants around Table I: the draw that the robustness Monte Carlo
and robust tuning share.

Each plant scales the link masses m1 and m2 by U[0.8, 1.2] each, adds a
payload of U[0, 1] kg at the end-effector, and puts the paper's wall at a
stiffness drawn log-uniformly from 300 to 3000 N/m (the paper's 1000 N/m
lies inside). The controller is not told: it still knows only M_x0, so
every draw is an unmodelled change of M_x, C_x, G_x and the contact.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float
from ._arm import table1_arm
from ._wall import paper_wall

PLANT_RANGES = {"m1_scale": (0.8, 1.2), "m2_scale": (0.8, 1.2), "payload": (0.0, 1.0),
                "stiffness": (300.0, 3000.0)}
"""``{name: (low, high)}`` of each quantity ``draw_plants`` draws:
``m1_scale`` and ``m2_scale`` [-], factors on Table I's link masses;
``payload`` [kg] at the end-effector; the wall's ``stiffness`` [N/m],
log-uniform. The others are uniform."""
_TABLE1_MASSES = (2.00, 0.85)  # m1, m2 of Table I [kg]


def draw_plants(n: int, seed=0) -> dict:
    """``n`` random plants as ``{name: (n,) array}`` over ``PLANT_RANGES``.

    ``seed``: an int, or a sequence of ints (``numpy.random.default_rng``'s
    seed), so that a second, disjoint stream (say ``(seed, 1)``) gives
    plants that an optimiser never saw. The same seed gives the same plants.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"draw_plants: n must be an int >= 1, got {n!r}")
    rng = np.random.default_rng(seed)
    (m1_lo, m1_hi), (m2_lo, m2_hi) = PLANT_RANGES["m1_scale"], PLANT_RANGES["m2_scale"]
    p_lo, p_hi = PLANT_RANGES["payload"]
    k_lo, k_hi = np.log10(PLANT_RANGES["stiffness"])
    # One stream, in this order: a draw of n plants starts as a draw of more would not,
    # but the same (n, seed) always gives the same plants.
    return {"m1_scale": rng.uniform(m1_lo, m1_hi, n), "m2_scale": rng.uniform(m2_lo, m2_hi, n),
            "payload": rng.uniform(p_lo, p_hi, n), "stiffness": 10 ** rng.uniform(k_lo, k_hi, n)}


def plant_batch(draws: dict):
    """``(arm, wall)``: Table I's arm and the paper's wall, n of each stacked
    (every leaf has a leading axis of n), for ``jax.vmap`` over plants.
    ``draws`` as ``draw_plants`` gives it."""
    missing = set(PLANT_RANGES) - set(draws)
    if missing:
        raise ValueError(f"plant_batch: draws lacks {sorted(missing)}")
    n = np.shape(draws["stiffness"])[0]
    arm, wall = jax.tree_util.tree_map(lambda leaf: jnp.broadcast_to(leaf, (n,) + jnp.shape(leaf)),
                                       (table1_arm(), paper_wall()))
    m1, m2 = _TABLE1_MASSES
    arm = dataclasses.replace(arm, m1=as_float(m1 * np.asarray(draws["m1_scale"])),
                              m2=as_float(m2 * np.asarray(draws["m2_scale"])),
                              payload=as_float(draws["payload"]))
    return arm, dataclasses.replace(wall, stiffness=as_float(draws["stiffness"]))
