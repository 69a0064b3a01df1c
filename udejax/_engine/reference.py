"""The reference path: the closed loop as the paper writes it, stepped.

The closed loop exactly as ``controller._law`` and ``plant._arm`` state it, in
vectors and matrices (``loop.closed_loop``), integrated by RK4 with the same
contact-switch handling (``events``) and the same records as the fast path.
It is slower, and exists to check the fast path (the tests hold the two
together to 1e-9 m), for readers, and to roll out a plant other than Table
I's ``Arm``: it reaches the arm only through the ``Plant`` interface, where
the fast path's scalar kernel is written for the 2-link arm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._pytree import vary_with
from .._scenario import Scenario
from ..plant import contact_mode, penetration, surface
from ..schedules import reference_derivatives
from .events import dense_weights, resolve
from .loop import RK4_A, RK4_C, State, Trajectory, closed_loop, controller_blocks, healthy, initial_state, measure


def _rk4(s, blocks, t, y, dt, mode):
    """One RK4 step of ``closed_loop`` with the contact mode held, in the
    form ``events.resolve`` takes: ``(y_end, stages_k, mode, stages)``.

    The four stages are one ``lax.scan`` over the tableau, so the compiled
    step holds one copy of the closed loop and of the contact measurement
    instead of four: for an MJCF arm, each copy is thousands of MJX
    operations, and this cut the compile severalfold.
    """
    def contact(v):
        x, xdot, _, _ = measure(s, v.q, v.qdot)
        depth, rate = surface(s.wall, x, xdot)
        return depth, rate, penetration(s.wall, x, xdot)[1]

    def add(v, c, kv):
        return jax.tree_util.tree_map(lambda a, b: a + c * b, v, kv)

    def stage(carry, coefficients):
        v, held, first = carry
        c, a = coefficients
        probe = contact(v)
        # Stage 1 measures the step's start, which sets the mode held.
        held = jnp.where(first, contact_mode(probe[0], probe[2], mode), held)
        k = closed_loop(s, blocks, t + c * dt, v, held)[0]
        return (add(y, a * dt, k), held, jnp.zeros_like(first)), (k, probe)

    dtype = jnp.result_type(dt)
    start = (y, vary_with(jnp.zeros(jnp.shape(mode), bool), y), jnp.ones((), bool))
    (_, held, _), (ks, probes) = jax.lax.scan(stage, start, (jnp.asarray(RK4_C, dtype), jnp.asarray(RK4_A, dtype)))
    k1, k2, k3, k4 = (jax.tree_util.tree_map(lambda a, i=i: a[i], ks) for i in range(4))
    y_end = jax.tree_util.tree_map(
        lambda a, b1, b2, b3, b4: a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4), y, k1, k2, k3, k4)
    stages = tuple(tuple(p[i] for p in probes) for i in range(4))
    return y_end, (k1, k2, k3, k4), held, stages


def _probe(s, y, ks, dt, theta):
    """``(δ, push)`` at θ along an RK4 step of the reference path."""
    b = dense_weights(theta)
    q = y.q + dt * sum(bi * ki.q for bi, ki in zip(b, ks))
    qdot = y.qdot + dt * sum(bi * ki.qdot for bi, ki in zip(b, ks))
    x, xdot, _, _ = measure(s, q, qdot)
    return penetration(s.wall, x, xdot)


def reference_rollout(s: Scenario) -> Trajectory:
    """The same rollout as ``rollout_single``, through ``closed_loop``."""
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    dtype = jnp.result_type(s.q0)
    dt = jnp.asarray(s.dt, dtype)
    stride, n_blocks = s.record_every, s.n_steps // s.record_every

    def state_healthy(y: State):
        return healthy(jnp.concatenate([y.q, y.qdot, y.z.reshape(-1)]), s.dt, s.arm.n_joints)

    def sample(t, y, bad):
        _, out = closed_loop(s, blocks, t, y)
        xd, xd_dot, _ = reference_derivatives(s.reference, t)
        rec = dict(t=t, q=y.q, qdot=y.qdot, xd=xd, xd_dot=xd_dot, e=out["x"] - xd, z=y.z, **out)
        return {k: jnp.where(bad, jnp.nan, v) if k != "t" else v for k, v in rec.items()}

    def step(carry, _):
        i, y, bad = carry
        # Each step through ``resolve``, whose first pass is the plain step,
        # so the compiled loop holds one copy of the RK4 step, not a trial
        # step outside ``resolve`` besides the one in it (compiles about 40 %
        # faster; runs about 20 % slower, measured over 4 s).
        y_new = resolve(lambda v, tv, h, m: _rk4(s, blocks, tv, v, h, m), _probe, s, y, i * dt, dt)
        bad = bad | ~state_healthy(y_new)
        y = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), y, y_new)
        return (i + 1, y, bad), None

    def block(carry, _):
        i, y, bad = carry
        rec = sample(i * dt, y, bad)
        carry, _ = jax.lax.scan(step, carry, None, length=stride)
        return carry, rec

    # y0 and bad start as batched (and as perturbed) as the steps make them.
    start = (jnp.zeros((), jnp.int32), *vary_with((y0, ~state_healthy(y0)), s))
    (i, y, bad), recs = jax.lax.scan(block, start, None, length=n_blocks)
    last = sample(i * dt, y, bad)
    recs = {k: jnp.concatenate([v, last[k][None]]) for k, v in recs.items()}
    return Trajectory(diverged=bad, **recs)
