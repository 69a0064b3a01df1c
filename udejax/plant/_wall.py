"""Compliant, push-only surfaces: the paper's wall x1 = position, and a
half-space of any normal in a task space of 2 or 3 axes.

Kelvin–Voigt contact: a surface is a plane n·x = offset, with n the unit
normal pointing into the solid. With penetration δ = n·x - offset, the
normal force is f_n = max(0, k δ + b δ̇) while δ > 0, else 0. The force on
the arm is f = -f_n n - μ f_n tanh(|v_t| / v_ε) v_t / |v_t|, where
v_t = ẋ - (n·ẋ) n is the velocity along the surface: it pushes the arm back
out, and with μ > 0 resists sliding. The paper's ``Wall`` is the half-space
n = e1, offset = position, in the plane, where the friction term reads
-μ f_n tanh(ẋ2 / v_ε) along x2; the fast path's kernel models that one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._pytree import as_float, is_concrete, pytree_dataclass


def in_contact(depth, push):
    """The wall law's mode: ``depth`` δ > 0 [m] and ``push`` k_w δ + b_w δ̇ > 0 [N]."""
    return (depth > 0) & (push > 0)


def contact_mode(depth, push, mode=None):
    """The mode a right-hand side uses, a bool array: the law's
    (``depth`` δ > 0 [m] and ``push`` k δ + b δ̇ > 0 [N], as ``penetration`` gives them)
    for ``mode`` None or -1, else the mode held (1 or True in contact, 0
    out). Elementwise, in the broadcast shape of its arguments (scalars for
    one rollout)."""
    law = in_contact(depth, push)
    return law if mode is None else jnp.where(mode < 0, law, mode > 0)


def switching_value(depth, push):
    """g = min(δ, k_w δ + b_w δ̇) from ``depth`` δ [m] and ``push`` [N]
    (``penetration``), elementwise: contact iff g > 0; the root that is
    bracketed. g is δ [m] or push [N], whichever is smaller, so only its
    sign and its zero mean anything."""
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


@pytree_dataclass
class HalfSpace:
    """A compliant, push-only half-space in a task space of 2 or 3 axes;
    every field is a leaf. Build it with ``half_space``.

    normal: (m,) unit normal n, pointing into the solid. offset [m]: the
    surface is n·x = offset. stiffness k [N/m], damping b [N s/m],
    friction μ [-] and slip_velocity v_ε [m/s], as for ``Wall``.
    """

    normal: jax.Array
    offset: jax.Array
    stiffness: jax.Array
    damping: jax.Array
    friction: jax.Array
    slip_velocity: jax.Array


def half_space(normal, offset, stiffness=1000.0, damping=1.0, friction=0.0, slip_velocity=1e-3) -> HalfSpace:
    """A half-space n·x > offset of the task space, its normal scaled to unit
    length; the other defaults are the paper wall's. ``half_space((1, 0),
    1.16)`` is the paper's wall.

    ``normal``: (2,) or (3,), any length but 0; ``offset`` [m];
    ``stiffness`` k [N/m]; ``damping`` b [N s/m]; ``friction`` μ [-];
    ``slip_velocity`` v_ε [m/s].
    """
    n = as_float(normal)
    if n.ndim != 1 or n.shape[0] not in (2, 3):
        raise ValueError(f"half_space: normal must have shape (2,) or (3,), got {n.shape}")
    size = jnp.linalg.norm(n)
    # Under jit or vmap the normal may be traced; its value is checked where it is a value.
    if is_concrete(size) and not float(size) > 0:
        raise ValueError(f"half_space: normal must be non-zero, got {normal!r}")
    return HalfSpace(n / size, *(as_float(v) for v in (offset, stiffness, damping, friction, slip_velocity)))


def engaged_at(env, x, depth=1e-9):
    """The surface moved along its normal so that ``x: (m,)`` [m] is ``depth``
    [m] inside it: ``env``, a ``Wall`` or a ``HalfSpace``, with its
    ``position`` (a Wall's) or its ``offset`` (a HalfSpace's) set so."""
    if isinstance(env, HalfSpace):
        return env.replace(offset=env.normal @ x - depth)
    return env.replace(position=x[0] - depth)


def paper_wall(**overrides) -> Wall:
    """The default wall: x_w = 1.16 m, k_w = 1000 N/m, b_w = 1 N s/m, μ = 0."""
    values = dict(position=1.16, stiffness=1000.0, damping=1.0, friction=0.0, slip_velocity=1e-3)
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(f"paper_wall: unknown field(s) {sorted(unknown)}; known: {sorted(values)}")
    values.update(overrides)
    return Wall(**{k: as_float(v) for k, v in values.items()})


def surface(wall, x, xdot):
    """``(δ, δ̇)``, scalars: the depth δ = n·x - offset [m] (x1 - position
    for the paper's wall) and its rate n·ẋ [m/s], at the end-effector's
    ``x, xdot: (m,)`` [m, m/s]; ``wall``: a ``Wall`` or a ``HalfSpace``."""
    if isinstance(wall, HalfSpace):
        return wall.normal @ x - wall.offset, wall.normal @ xdot
    return x[0] - wall.position, xdot[0]


def penetration(wall, x, xdot):
    """``(δ, push)``, scalars: the depth δ [m] and k δ + b δ̇ [N] at ``x,
    xdot: (m,)`` [m, m/s] (``surface``), for a ``Wall`` or a ``HalfSpace``."""
    depth, rate = surface(wall, x, xdot)
    return depth, wall.stiffness * depth + wall.damping * rate


def normal_force(wall, x, xdot, mode=None) -> jax.Array:
    """Normal force f_n [N], a scalar, that the wall (a ``Wall`` or ``HalfSpace``)
    exerts at ``x, xdot: (m,)`` [m, m/s].

    ``mode=None`` (or -1): the law as written, f_n = max(0, push) while
    δ > 0, else 0. Otherwise the contact mode held through an integration
    step (1 or True: f_n = push, 0: f_n = 0), which keeps the force smooth
    within the step; the rollout splits steps where the mode changes.
    """
    depth, push = penetration(wall, x, xdot)
    return jnp.where(contact_mode(depth, push, mode), push, 0.0)


def contact_force(wall, x, xdot, mode=None) -> jax.Array:
    """Force ``f: (m,)`` [N] that the surface exerts on the end-effector;
    ``x, xdot: (m,)``, ``mode`` as in ``normal_force``."""
    fn = normal_force(wall, x, xdot, mode)
    if not isinstance(wall, HalfSpace):  # n = e1 in the plane: v_t = ẋ2 e2
        return jnp.stack([-fn, -wall.friction * fn * jnp.tanh(xdot[1] / wall.slip_velocity)])
    n = wall.normal
    v_t = xdot - (n @ xdot) * n
    # tanh(|v_t| / v_ε) / |v_t|, which tends to 1 / v_ε at v_t = 0; the
    # double where keeps its gradient finite there.
    speed2 = v_t @ v_t
    safe = jnp.sqrt(jnp.where(speed2 > 0, speed2, 1.0))
    slip = jnp.where(speed2 > 0, jnp.tanh(safe / wall.slip_velocity) / safe, 1.0 / wall.slip_velocity)
    return -fn * n - wall.friction * fn * slip * v_t
