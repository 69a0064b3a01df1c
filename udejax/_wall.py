"""The compliant, push-only wall x1 = position (design/model.md).

Kelvin–Voigt contact: with penetration δ = x1 - position, the normal force is
f_n = max(0, k δ + b δ̇) while δ > 0, else 0. The force on the arm is
f = (-f_n, -μ f_n tanh(ẋ2 / v_ε)): it pushes the arm back out of the wall,
and with μ > 0 resists sliding along it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._pytree import as_float, pytree_dataclass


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


def normal_force(wall: Wall, x, xdot) -> jax.Array:
    """Normal force f_n ≥ 0 [N] that the wall exerts; ``x, xdot: (2,)``."""
    depth = x[0] - wall.position
    push = wall.stiffness * depth + wall.damping * xdot[0]
    return jnp.where(depth > 0, jnp.maximum(push, 0.0), 0.0)


def contact_force(wall: Wall, x, xdot) -> jax.Array:
    """Force ``f: (2,)`` [N] that the wall exerts on the end-effector."""
    fn = normal_force(wall, x, xdot)
    return jnp.stack([-fn, -wall.friction * fn * jnp.tanh(xdot[1] / wall.slip_velocity)])
