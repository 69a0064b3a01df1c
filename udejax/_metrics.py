"""Quantities derived from a Trajectory, defined once for every user.

(The metrics of the Section IV reproduction and of the tuning join here.)
"""

from __future__ import annotations

import jax.numpy as jnp


def in_contact(traj) -> jnp.ndarray:
    """``(N,)`` bool: samples at which the wall pushes on the arm (f ≠ 0)."""
    return jnp.any(traj.f != 0, axis=-1)


def first_contact_time(traj) -> jnp.ndarray:
    """Time [s] of the first sample in contact; inf if the arm never touches."""
    touching = in_contact(traj)
    return jnp.where(jnp.any(touching), traj.t[jnp.argmax(touching)], jnp.inf)
