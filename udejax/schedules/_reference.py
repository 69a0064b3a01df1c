"""Desired end-effector trajectories x_d(t).

A reference is a pytree callable ``ref(t) -> (m,)`` [m], m the task
space's dimension (2 for the paper). Its velocity and
acceleration come from forward-mode autodiff in t (``reference_derivatives``),
never from finite differences.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from .._pytree import as_float, is_concrete, pytree_dataclass, static_field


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
class PlaneCircle:
    """The circle (28) in any plane of the task space:
    x_d(t) = center + radius · (-cos(ωt) u + sin(ωt) v).

    center: (m,) [m]. radius [m]. frequency ω [rad/s]. u, v: (m,)
    orthonormal vectors that span the plane (``circle_in_plane`` makes them so).
    """

    center: jax.Array
    radius: jax.Array
    frequency: jax.Array
    u: jax.Array
    v: jax.Array

    def __call__(self, t):
        wt = self.frequency * t
        return self.center + self.radius * (-jnp.cos(wt) * self.u + jnp.sin(wt) * self.v)


@pytree_dataclass
class FunctionReference:
    """A reference from a JAX-traceable ``fn(t) -> (m,)`` [m] (static), t [s]
    a scalar and m the task space's dimension."""

    fn: Callable = static_field()

    def __call__(self, t):
        return as_float(self.fn(t))


def circle(center=(1.0, 1.0), radius=0.2, frequency=jnp.pi / 2) -> Circle:
    """The paper's reference (28), by default; each argument can be changed:
    ``center: (2,)`` [m], ``radius`` [m], ``frequency`` ω [rad/s]."""
    return Circle(as_float(center), as_float(radius), as_float(frequency))


def circle_in_plane(center, radius=0.2, frequency=jnp.pi / 2, plane=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))) -> PlaneCircle:
    """The circle (28) about ``center: (m,)`` in the plane spanned by the two
    vectors ``plane`` (by default the x-z plane of a 3-D task space, a
    vertical plane under MuJoCo's gravity along -z). The first vector sets
    where x_d starts (center - radius u); the second, made orthogonal to
    it, the direction of travel. With u = e1 and v = e2 in the plane, this
    is ``circle``. ``center: (m,)`` [m]; ``radius`` [m]; ``frequency`` ω
    [rad/s]; ``plane``: two ``(m,)`` directions, of any length, not parallel."""
    c = as_float(center)
    u, v = (as_float(w) for w in plane)
    if not (u.shape == v.shape == c.shape and c.ndim == 1):
        raise ValueError(f"circle_in_plane: center and the plane's vectors must share one shape (m,), got "
                         f"{c.shape}, {u.shape}, {v.shape}")
    u = u / jnp.linalg.norm(u)
    v = v - (v @ u) * u
    # Under jit or vmap the vectors may be traced; their values are checked where they are values.
    if is_concrete(v) and not float(jnp.linalg.norm(v)) > 1e-12:
        raise ValueError("circle_in_plane: the plane's two vectors must not be parallel")
    return PlaneCircle(c, as_float(radius), as_float(frequency), u, v / jnp.linalg.norm(v))


def reference_derivatives(ref, t):
    """``(x_d, ẋ_d, ẍ_d)`` of the reference ``ref`` at time ``t`` [s], each
    ``(m,)`` [m, m/s, m/s²]."""

    def velocity(tt):
        return jax.jvp(ref, (tt,), (jnp.ones_like(tt),))

    (xd, vd), (_, ad) = jax.jvp(velocity, (t,), (jnp.ones_like(t),))
    return xd, vd, ad
