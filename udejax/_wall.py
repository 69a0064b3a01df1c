"""The compliant, push-only wall x1 = position.

Kelvin–Voigt contact: with penetration δ = x1 - position, the normal force is
f_n = max(0, k δ + b δ̇) while δ > 0, else 0. The force on the arm is
f = (-f_n, -μ f_n tanh(ẋ2 / v_ε)): it pushes the arm back out of the wall,
and with μ > 0 resists sliding along it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._pytree import as_float, pytree_dataclass


def in_contact(depth, push):
    """The wall law's mode: ``depth`` δ > 0 [m] and ``push`` k_w δ + b_w δ̇ > 0 [N]."""
    return (depth > 0) & (push > 0)


def contact_mode(depth, push, mode=None):
    """The mode a right-hand side uses: the law's (``in_contact``) for
    ``mode`` None or -1, else the mode held (1 or True in contact, 0 out)."""
    law = in_contact(depth, push)
    return law if mode is None else jnp.where(mode < 0, law, mode > 0)


def switching_value(depth, push):
    """g = min(δ, k_w δ + b_w δ̇): contact iff g > 0; the root that is bracketed."""
    return jnp.minimum(depth, push)


@pytree_dataclass
class Wall:
    """Wall parameters; every field is a scalar leaf that can be vmapped.

    position [m]: the plane x1 = position. stiffness k_w [N/m]. damping b_w
    [N s/m]. friction μ [-]. slip_velocity v_ε [m/s]: the tanh width of the
    friction law.
    """

    position: jax.Array
    stiffness: jax.Array
    damping: jax.Array
    friction: jax.Array
    slip_velocity: jax.Array


def paper_wall(**overrides) -> Wall:
    """The default wall: x_w = 1.16 m, k_w = 1000 N/m, b_w = 1 N s/m, μ = 0."""
    values = dict(position=1.16, stiffness=1000.0, damping=1.0, friction=0.0, slip_velocity=1e-3)
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(f"paper_wall: unknown field(s) {sorted(unknown)}; known: {sorted(values)}")
    values.update(overrides)
    return Wall(**{k: as_float(v) for k, v in values.items()})


def penetration(wall: Wall, x, xdot):
    """``(δ, push)``: the depth δ = x1 - position [m] and k_w δ + b_w δ̇ [N]."""
    depth = x[0] - wall.position
    return depth, wall.stiffness * depth + wall.damping * xdot[0]


def normal_force(wall: Wall, x, xdot, mode=None) -> jax.Array:
    """Normal force f_n [N] that the wall exerts; ``x, xdot: (2,)``.

    ``mode=None`` (or -1): the law as written, f_n = max(0, push) while
    δ > 0, else 0. Otherwise the contact mode held through an integration
    step (1 or True: f_n = push, 0: f_n = 0), which keeps the force smooth
    within the step; the rollout splits steps where the mode changes.
    """
    depth, push = penetration(wall, x, xdot)
    return jnp.where(contact_mode(depth, push, mode), push, 0.0)


def contact_force(wall: Wall, x, xdot, mode=None) -> jax.Array:
    """Force ``f: (2,)`` [N] that the wall exerts on the end-effector; ``mode``
    as in ``normal_force``."""
    fn = normal_force(wall, x, xdot, mode)
    return jnp.stack([-fn, -wall.friction * fn * jnp.tanh(xdot[1] / wall.slip_velocity)])
