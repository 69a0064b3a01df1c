"""Contact switches inside a fixed RK4 step: find them and split the step there.

The wall's normal force f_n = max(0, k_w δ + b_w δ̇) for δ > 0 is not smooth
where contact starts or ends: on entry through δ = 0 it even jumps, by
b_w δ̇. Fixed-step RK4 that steps through such a point loses its order (it
converges at below first order where the arm chatters). So every rollout
integrates each step in one contact *mode*, with a right-hand side that is
smooth in it, and splits the step where the mode changes:

1. The mode at the step's start is the wall law's: in contact iff
   g = min(δ, k_w δ + b_w δ̇) > 0. A trial RK4 step holds it fixed
   (f_n = k_w δ + b_w δ̇ in contact, 0 out of it) through all four stages.
2. A switch is *suspected* if a stage's state lies on the other side of
   g = 0, or if the hull of the cubic Hermite curve of δ between the first
   and last stage (from δ and δ̇ there, both already computed) reaches
   across δ = 0: that catches grazes, contacts entered and left within one
   step. The test costs a few multiplications. A block of steps with no
   suspect step in any member costs nothing more; one with a suspect step
   is redone with the steps below (``lax.cond`` once per block, in
   ``fast.integrate``).
3. Where a switch is suspected, g is probed along the step's continuous
   extension (RK4's third-order dense output, from the four stages; no new
   right-hand sides) at ``PROBES`` points. The first sign change is refined
   by ``REFINE`` Illinois (regula falsi) steps on the same curve.
4. The step is redone as RK4 up to the switch in the old mode, and RK4
   from it to the step's end in the new one. The remainder is checked in
   turn, up to ``MAX_SWITCHES`` switches per step.

The step count and the record grid are unchanged. Per member every choice
is a select; a branch (``lax.cond``) is skipped only where no member of the
batch needs it, also under ``jax.vmap`` (``batch_any``). So the rollout
stays a ``lax.scan`` that vmaps and differentiates. The switching time is a
smooth function of the state wherever the crossing is transversal, and is
differentiated implicitly (``locate``), not through the search.

This module holds the control flow only. The two rollout paths supply
their own RK4 stages and probes: the scalar kernel (``kernel``) and the
matrix reference path (``reference``); ``tests/test_kernel.py`` holds them
together and ``tests/test_reference.py`` checks both against an
independent event-located integration.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from .._pytree import vary_with
from ..plant import contact_mode, switching_value

# Points at which g is probed along a suspect step, as fractions of it.
PROBES = 8
# Illinois steps that refine the first sign change found by the probes.
REFINE = 6
# Switches resolved within one step; a further one is stepped through.
MAX_SWITCHES = 2


@custom_vmap
def batch_any(flags):
    """``jnp.any(flags)``, and under ``jax.vmap`` the any over the mapped
    members too, unbatched.

    A ``lax.cond`` whose predicate is batched becomes a select that runs
    both branches for every member: every block of a vmapped rollout would
    be redone. With this predicate the branch is taken, for all members at
    once, only where one of them needs it, as in an explicit batch.
    """
    return jnp.any(flags)


@batch_any.def_vmap
def _batch_any_vmap(axis_size, in_batched, flags):
    del axis_size, in_batched
    # batch_any again, not jnp.any: under nested vmaps the flags are still
    # batched along the outer axes here, and a plain any would leave the
    # predicate batched there (a vmap over starts of a vmapped rollout ran
    # every pass and search of every step, 8× slower on the 7-DOF arm).
    return batch_any(flags), False


def dense_weights(theta):
    """Weights (b1, b2, b3, b4) of RK4's continuous extension of order 3.

    y(t + θh) ≈ y(t) + h Σ b_i(θ) k_i, with the classic stages k_i; at θ = 1
    they are RK4's own (1/6, 1/3, 1/3, 1/6).
    """
    t2, t3 = theta * theta, theta * theta * theta
    b1 = theta - 1.5 * t2 + (2.0 / 3.0) * t3
    b23 = t2 - (2.0 / 3.0) * t3
    b4 = -0.5 * t2 + (2.0 / 3.0) * t3
    return b1, b23, b23, b4


def _cubic_bounds(d0, s0, d1, s1):
    """Bounds on θ ∈ [0, 1] of the cubic Hermite curve with p(0) = d0,
    p'(0) = s0, p(1) = d1, p'(1) = s1: its Bernstein control points are
    d0, d0 + s0/3, d1 - s1/3, d1, and the curve lies in their hull (no
    division and no root: this runs on every step)."""
    c1, c2 = d0 + s0 / 3, d1 - s1 / 3
    lo = jnp.minimum(jnp.minimum(d0, d1), jnp.minimum(c1, c2))
    hi = jnp.maximum(jnp.maximum(d0, d1), jnp.maximum(c1, c2))
    return lo, hi


def suspect(mode, stages, h):
    """Per member: may the trial step in ``mode`` have crossed g = 0?

    ``stages``: the four ``(δ, δ̇, push)`` triples at the stage states (the
    first at the step's start, the last at y + h k3, near its end); ``h``
    the step [s].
    """
    flip = False
    for depth, _, push in stages[1:]:
        flip = flip | (contact_mode(depth, push) != mode)
    (d0, v0, _), (d3, v3, _) = stages[0], stages[3]
    lo, hi = _cubic_bounds(d0, h * v0, d3, h * v3)
    # Out of contact from δ ≤ 0, entry needs δ to rise through 0; in
    # contact, δ falling to 0 is an exit.
    graze = jnp.where(mode, lo <= 0, (hi > 0) & (d0 <= 0))
    return flip | graze


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def locate(probe, mode, g0, args):
    """First switch of ``mode`` along a step, as a fraction θ of it.

    ``probe(*args, θ)`` gives ``(δ, push)`` on the step's continuous
    extension; ``g0`` is g at θ = 0. Returns ``(θ, found)``; θ = 1 where
    none is found. Differentiated implicitly (``_locate_jvp``), not through
    the search.
    """
    return _bracket_and_refine(lambda th: probe(*args, th), mode, g0)


@locate.defjvp
def _locate_jvp(probe, primals, tangents):
    # θ solves g(θ, args) = 0, so dθ = -(∂g/∂args · d args) / (∂g/∂θ): one
    # probe's derivative instead of the search's 14.
    mode, g0, args = primals
    d_args = tangents[2]
    theta, found = locate(probe, mode, g0, args)

    def g(th, a):
        return switching_value(*probe(*a, th))

    _, dg_args = jax.jvp(lambda a: g(theta, a), (args,), (d_args,))
    _, dg_theta = jax.jvp(lambda th: g(th, args), (theta,), (jnp.ones_like(theta),))
    ok = found & (dg_theta != 0)
    d_theta = jnp.where(ok, -dg_args / jnp.where(ok, dg_theta, 1.0), 0.0)
    return (theta, found), (d_theta, np.zeros(np.shape(found), jax.dtypes.float0))


def _bracket_and_refine(probe, mode, g0):
    """``locate``'s search: ``probe(θ)`` gives ``(δ, push)``.

    One loop of PROBES + REFINE probes, so that the probe is compiled once:
    first the grid θ = 1/PROBES, ..., 1, which brackets the first sign
    change, then Illinois steps (regula falsi that halves the value kept at
    an end that survived the last step too, so that neither end sticks).
    """
    def body(j, carry):
        theta_a, g_a, theta_b, g_b, found, prev_t, prev_g, last = carry
        on_grid = j < PROBES
        th = jnp.where(on_grid, jnp.full_like(g0, 1.0) * (j + 1) / PROBES,
                       _secant(theta_a, g_a, theta_b, g_b))
        depth, push = probe(th)
        g = switching_value(depth, push)
        same = contact_mode(depth, push) == mode
        # Grid: a bracket needs its left end on the mode's side (a remainder
        # that starts a rounding error short of the switch it follows is
        # not one).
        take = on_grid & ~same & ~found & ((prev_g > 0) == mode)
        # Illinois: replace the end on the probe's side.
        refine = ~on_grid & found
        to_a, to_b = refine & same, refine & ~same
        g_a_new = jnp.where(take, prev_g, jnp.where(to_a, g, g_a))
        g_b_new = jnp.where(take | to_b, g, g_b)
        return (jnp.where(take, prev_t, jnp.where(to_a, th, theta_a)),
                jnp.where(to_b & (last < 0), 0.5 * g_a_new, g_a_new),
                jnp.where(take | to_b, th, theta_b),
                jnp.where(to_a & (last > 0), 0.5 * g_b_new, g_b_new),
                found | take, th, g,
                jnp.where(to_a, 1.0, jnp.where(to_b, -1.0, last)))

    zero, one = vary_with((jnp.zeros_like(g0), jnp.ones_like(g0)), g0)
    start = (zero, g0, one, g0, vary_with(jnp.zeros(jnp.shape(g0), bool), g0), zero, g0, zero)
    theta_a, g_a, theta_b, g_b, found, *_ = jax.lax.fori_loop(0, PROBES + REFINE, body, start)
    return jnp.where(found, _secant(theta_a, g_a, theta_b, g_b), 1.0), found


def _secant(theta_a, g_a, theta_b, g_b):
    """The root of the chord through (θa, ga) and (θb, gb), kept in [θa, θb]
    (the midpoint where the chord is flat)."""
    denom = g_b - g_a
    flat = denom == 0
    th = theta_a - g_a * (theta_b - theta_a) / jnp.where(flat, 1.0, denom)
    return jnp.clip(jnp.where(flat, 0.5 * (theta_a + theta_b), th), theta_a, theta_b)


def _select(cond, a, b):
    return jax.tree_util.tree_map(lambda u, v: jnp.where(cond, u, v), a, b)


def resolve(rk4, probe, context, y, t, h):
    """One step of size h [s] from ``y`` at time ``t``, split at contact switches.

    ``rk4(y, t, h, mode)`` takes one RK4 step with the contact mode held and
    returns ``(y_end, stages_k, mode, stages)``: the stage derivatives
    (opaque, for ``probe``), the mode it held (a bool per member) and the
    four ``(δ, δ̇, push)`` triples of ``suspect``. ``mode`` is an int per
    member: 1 in contact, 0 out of it, -1 the wall law's mode at ``y``.
    ``probe(context, y, stages_k, h, θ)`` gives ``(δ, push)`` at θ along
    that step; it is a plain function, and ``context`` (a pytree: the loop's
    constants) is what it needs besides. ``y`` is a pytree whose leaves end
    in the batch's shape (or are unbatched); ``t`` and ``h`` broadcast
    against it.

    The step is a fixed sequence of 2 MAX_SWITCHES + 1 RK4 steps, written
    once: a *trial* of what is left of the step, in its mode, then, if the
    trial switches, a step *to* the switch, after which the mode flips and
    the next trial starts. A member whose step is done idles (h = 0), and
    a pass in which every member idles is skipped, as is the search in a
    pass with no suspect trial.
    """
    def stage(_, carry):
        y, t, h_rest, h_to, mode, trial, left = carry
        # Members with work: a step to a switch, or a trial with some of the
        # step left. When none has any, the pass is skipped (most steps are
        # done after the first).
        busy = ~trial | (h_rest > 0)
        return jax.lax.cond(batch_any(busy), work, lambda c: c, carry)

    def work(carry):
        y, t, h_rest, h_to, mode, trial, left = carry
        h_now = jnp.where(trial, h_rest, h_to)
        y_end, ks, held, stages = rk4(y, t, h_now, mode)
        need = trial & (left > 0) & suspect(held, stages, h_now)

        def search(_):
            g0 = switching_value(stages[0][0], stages[0][2])
            return locate(probe, held, g0, (context, y, ks, h_now))

        theta, found = jax.lax.cond(
            batch_any(need), search,
            lambda _: (jnp.ones_like(h_now), jnp.zeros(jnp.shape(h_now), bool)), None)
        found = found & need
        # A trial that does not switch finishes the step (later trials of
        # the h = 0 left idle); one that does is thrown away for a step to
        # the switch. A step to the switch advances to it, flips the mode
        # and asks for a new trial.
        advance = ~(trial & found)
        y = _select(advance, y_end, y)
        t = jnp.where(advance, t + h_now, t)
        h_rest = jnp.where(advance, h_rest - h_now, h_rest)
        h_to = jnp.where(trial & found, theta * h_rest, h_to)
        mode = jnp.where(trial, held.astype(mode.dtype), 1 - held.astype(mode.dtype))
        left = jnp.where(trial, left, left - 1)
        return y, t, h_rest, h_to, mode, advance, left

    # The batch's shape: the first leaf's axes after its component axis.
    leaf = jax.tree_util.tree_leaves(y)[0]
    batch = jnp.shape(leaf)[1:]
    h = jnp.broadcast_to(jnp.asarray(h, leaf.dtype), batch)
    count = jnp.zeros(batch, jnp.int32)
    # Every part of the carry starts as the passes make it: batched, and
    # with tangents, wherever the state is.
    start = (y, *vary_with((jnp.broadcast_to(jnp.asarray(t, leaf.dtype), batch), h, jnp.zeros_like(h),
                            count - 1, jnp.ones(batch, bool), count + MAX_SWITCHES), y))
    y, *_ = jax.lax.fori_loop(0, 2 * MAX_SWITCHES + 1, stage, start)
    return y
