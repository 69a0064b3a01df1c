"""Desired end-effector trajectories x_d(t).

A reference is a pytree callable ``ref(t) -> (2,)`` [m]. Its velocity and
acceleration come from forward-mode autodiff in t (``reference_derivatives``),
never from finite differences.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from ._pytree import as_float, pytree_dataclass, static_field


@pytree_dataclass
class Circle:
    """The circle (28): x_d(t) = center + radius · (-cos(ωt), sin(ωt)).

    center: (2,) [m]. radius [m]. frequency ω [rad/s].
    """

    center: jax.Array
    radius: jax.Array
    frequency: jax.Array

    def __call__(self, t):
        wt = self.frequency * t
        return self.center + self.radius * jnp.stack([-jnp.cos(wt), jnp.sin(wt)])


@pytree_dataclass
class FunctionReference:
    """A reference from a JAX-traceable ``fn(t) -> (2,)`` [m] (static)."""

    fn: Callable = static_field()

    def __call__(self, t):
        return as_float(self.fn(t))


def circle(center=(1.0, 1.0), radius=0.2, frequency=jnp.pi / 2) -> Circle:
    """The paper's reference (28), by default; each argument can be changed."""
    return Circle(as_float(center), as_float(radius), as_float(frequency))


def reference_derivatives(ref, t):
    """``(x_d, ẋ_d, ẍ_d)`` at time t, each ``(2,)`` [m, m/s, m/s²]."""

    def velocity(tt):
        return jax.jvp(ref, (tt,), (jnp.ones_like(tt),))

    (xd, vd), (_, ad) = jax.jvp(velocity, (t,), (jnp.ones_like(t),))
    return xd, vd, ad
