"""The fast path: fixed-step RK4 of the scalar kernel in ``lax.scan``.

The state is (q, q̇, z): joint angles and rates of the plant (1), and the
UDE controller's filter states z: (2, n), packed as one vector ``(d,)``, or
``(d, B)`` for a batch of B members (structure of arrays: each component is
one contiguous vector over the members). ``kernel`` gives the closed loop's
right-hand side in scalars; this module steps it, records it, checks its
health and redoes the blocks that may cross a contact switch.

Steps are grouped in blocks of ``record_every``; one sample is kept per block
(memory grows with the number of samples, not steps), and each block is
``jax.checkpoint``-ed so that reverse-mode gradients store one state per
block and recompute the steps inside it.

``rollout_single`` is one rollout, ``rollout_batch`` a batch with shared
leaves; ``rules.rollout`` wraps the first with rules for vmap and jvp. The
kernel holds Table I's ``Arm`` in scalars, so both hand a scenario whose
arm is any other ``Plant`` to the matrix-form rollout (``reference``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._scenario import Scenario
from . import kernel, native as native_kernel
from .events import batch_any
from .loop import Trajectory, axis_pair, controller_blocks, healthy, nominal_model, packed_initial_state, trajectory
from .reference import reference_rollout
from .sampled import rollout as sampled_rollout


def integrate(
    k, y0, time_terms, dt, n_blocks: int, stride: int, split: bool = False, checkpoint: bool = True,
    events: bool = True,
):
    """RK4 from the packed state ``y0: (d, ...)``, one record per ``stride`` steps.

    ``k``: the loop Constants. ``time_terms``: the triple that
    ``time_terms_fn`` returns. Trailing axes of the state are the batch:
    each state component is one contiguous vector over the members.

    ``split``: see ``kernel.rk4_step``. ``checkpoint``: each block of
    ``stride`` steps is ``jax.checkpoint``-ed, so that reverse mode stores one
    state per block and recomputes the steps inside it (turned off only to
    measure what it saves). ``events``: blocks that may cross a contact
    switch are redone with the steps split there (turned off only to measure
    what that costs: each step then holds its start's contact mode).

    Returns the records (component-major, batch last, stacked over the
    n_blocks + 1 sample times) and the per-member ``diverged`` flag.
    """
    n_z = (y0.shape[0] - 4) // 2
    dt_value = dt
    dt = jnp.asarray(dt, y0.dtype)

    time_terms, layout, terms_at = time_terms

    def sample(t, y, bad, terms):
        _, (x, xdot, f, F, tau) = kernel.rhs(k, terms, y, kernel.sincos(y))
        vec = lambda pair: jnp.stack([jnp.broadcast_to(v, y.shape[1:]) for v in pair])  # noqa: E731
        ref = terms[0:6]
        rec = dict(
            q=y[0:2], qdot=y[2:4], x=vec(x), xdot=vec(xdot), xd=vec(ref[0:2]),
            xd_dot=vec(ref[2:4]), f=vec(f), F=vec(F), tau=vec(tau),
            z=y[4:].reshape((2, n_z) + y.shape[1:]),
        )
        rec["e"] = rec["x"] - rec["xd"]
        rec = {name: jnp.where(bad, jnp.nan, v) for name, v in rec.items()}
        rec["t"] = t
        return rec

    def trial(y, groups):
        # groups: (shared, per_member), each (3, rows[, B]): the time terms
        # at t, t + dt/2 and t + dt.
        terms = tuple(
            rows(layout, *(None if g is None else g[i] for g in groups)) for i in range(3)
        )
        return kernel.rk4_step(k, terms, y, dt, split)

    def step(y, inputs):
        y, flag = trial(y, inputs[1])
        return y, jnp.any(flag)

    def split_step(y, t):
        # The steps of a block again, each split at the switches it crosses
        # (``events.resolve``). Its first pass is the plain step itself, so
        # a step that crosses none costs little more than that; and the
        # compiled rollout holds two copies of the RK4 step, not three
        # (redoing the steps before the first suspect one as plain steps
        # took 2.2 s of compiling against 1.35 s, for the same results).
        return kernel.split_step(k, terms_at, y, t, dt, split), None

    half_steps = jnp.arange(2 * stride + 1, dtype=y0.dtype) * 0.5

    def block(carry, i):
        y, bad = carry
        # The stage times of the block's steps: t_j, t_j + dt/2 and t_j + dt.
        ts = (i * stride + half_steps) * dt
        groups = time_terms(ts)
        rec = sample(ts[0], y, bad, rows(layout, *(None if g is None else g[0] for g in groups)))
        per_step = tuple(None if g is None else jnp.stack([g[0:-1:2], g[1::2], g[2::2]], axis=1)
                         for g in groups)
        inputs = (ts[0:-1:2], per_step)
        y_new, suspect = jax.lax.scan(step, y, inputs)
        # A block in which some step may have crossed a contact switch is
        # redone, with those steps split at the switch (``events``). Few
        # blocks are, so the common path pays one branch per block, not per
        # step.
        if events:
            y_new = jax.lax.cond(
                batch_any(suspect),
                lambda v: jax.lax.scan(split_step, v, inputs[0])[0],
                lambda _: y_new, y)
        # Health is checked once per block, where samples are taken: a NaN
        # or inf anywhere in the block reaches its end. The last healthy
        # state is held, so no inf/NaN feeds later blocks.
        bad = bad | ~healthy(y_new, dt_value)
        return (jnp.where(bad, y, y_new), bad), rec

    start = (y0, ~healthy(y0, dt_value))
    body = jax.checkpoint(block) if checkpoint else block
    (y, bad), recs = jax.lax.scan(body, start, jnp.arange(n_blocks, dtype=y0.dtype))
    t_end = n_blocks * stride * dt
    groups = time_terms(t_end[None])
    last = sample(t_end, y, bad, rows(layout, *(None if g is None else g[0] for g in groups)))
    recs = {name: jnp.concatenate([v, last[name][None]]) for name, v in recs.items()}
    return recs, bad


def time_terms_fn(s: Scenario, batched=None):
    """``time_terms`` for ``integrate``, for a scenario or a batch of them.

    ``batched``: None for one scenario, else a Scenario-shaped pytree of
    bools saying which leaves carry a leading batch axis. Returns a function
    of the times ``ts: (n_t,)`` that gives ``(shared, per_member)``: the
    groups of ``kernel.TERM_GROUPS`` that every member shares, stacked as
    ``(n_t, rows)``, and the others as ``(n_t, rows, B)`` (either can be
    None); the static ``layout``: for each of ``kernel.TERM_ROWS``, in
    which of the two arrays and at which row it lies; and ``terms_at``, a
    function of one time per member (``()`` or ``(B,)``) that gives the
    TERM_ROWS there, as a tuple, for steps split at a contact switch.
    """
    shared, per_member, layout = [], [], []
    for field, fn, rows in kernel.TERM_GROUPS:
        flags = () if batched is None else jax.tree_util.tree_leaves(getattr(batched, field))
        target = per_member if any(flags) else shared
        offset = sum(r for _, r in target)
        layout.extend((int(any(flags)), offset + i) for i in range(rows))
        target.append((fn, rows))

    axes = None if batched is None else jax.tree_util.tree_map(lambda b: 0 if b else None, batched)

    def time_terms(ts):
        def stack(group, member_axes):
            if not group:
                return None
            def one(sc, t):
                return jnp.concatenate([fn(sc, t) for fn, _ in group])
            at_times = lambda sc: jax.vmap(lambda t: one(sc, t))(ts)  # noqa: E731
            if member_axes is None:
                return at_times(s)
            return jax.vmap(at_times, in_axes=(member_axes,), out_axes=-1)(s)

        return stack(shared, None), stack(per_member, axes)

    def terms_at(t):
        rows = []
        for field, fn, n_rows in kernel.TERM_GROUPS:
            flags = () if batched is None else jax.tree_util.tree_leaves(getattr(batched, field))
            t_axis = 0 if jnp.ndim(t) else None
            if any(flags):
                v = jax.vmap(fn, in_axes=(axes, t_axis), out_axes=-1)(s, t)
            elif t_axis is None:
                v = fn(s, t)
            else:
                v = jax.vmap(lambda tt: fn(s, tt), out_axes=-1)(t)  # noqa: B023 (called at once)
            rows.extend(v[i] for i in range(n_rows))
        return tuple(rows)

    return time_terms, tuple(layout), terms_at


def rows(layout, shared, per_member):
    """The TERM_ROWS as a tuple, gathered from the two arrays (rows first)."""
    src = (shared, per_member)
    return tuple(src[which][row] for which, row in layout)


def rollout_single(s: Scenario, checkpoint: bool = True, events: bool = True, native: bool = True) -> Trajectory:
    """One rollout of ``s`` through the fast path; traceable.

    Where the native kernel models ``s`` (``native.supports``) it runs
    there, unless ``native`` is False or ``checkpoint`` or ``events`` is
    turned off (switches that only the JAX path has); else through
    ``kernel`` in ``lax.scan``. A sampled-data scenario (``s.sampling`` set)
    goes to ``sampled.rollout``; one the kernel does not model (another arm
    or surface, ``in_kernel``) to ``reference.reference_rollout``
    (``checkpoint`` and ``events`` are then unused).
    """
    if native and checkpoint and events and native_kernel.supports(s):
        return native_kernel.rollout(s, None, _jax_rollout)
    if s.sampling is not None:
        return sampled_rollout(s)
    if not kernel.in_kernel(s):
        return reference_rollout(s)
    blocks = controller_blocks(s)
    k = kernel.constants(s.arm, s.wall, axis_pair(s.Mx0, False), blocks, nominal_model(s, s.model))
    recs, bad = integrate(
        k, packed_initial_state(s), time_terms_fn(s), s.dt, s.n_steps // s.record_every,
        s.record_every, checkpoint=checkpoint, events=events,
    )
    return trajectory(recs, bad)


# Most members one pass of the kernel carries: a larger batch runs as a
# sequence of chunks of at most this many, each over the whole horizon.
# Every step's intermediates are vectors over the members, and at 256 of
# them they stay in this machine's 4 MiB L2 cache: measured side by side at
# B = 1024 over 1 s, one chunk ran at 4.4-5.8 M env-steps/s, four of 256 at
# 8.2-9.1 M, and chunks of 128 or 512 in between.
BATCH_CHUNK = 256


def _jax_rollout(flags, s: Scenario) -> Trajectory:
    """The JAX path's rollout of ``s`` (``flags``: None for one scenario, else
    which leaves are batched, one bool per leaf): what the native kernel
    hands its second derivatives to."""
    if flags is None:
        return rollout_single(s, native=False)
    batched = jax.tree_util.tree_structure(s).unflatten(list(flags))
    return _rollout_members(s, batched)


def rollout_batch(s: Scenario, batched, native: bool = True) -> Trajectory:
    """Rollouts of a batched Scenario; fields come back ``(B, N, ...)``.

    ``batched`` is a Scenario-shaped pytree of bools: True leaves carry a
    leading batch axis B, False leaves are shared by every member, and what
    is computed from shared leaves alone (the arm's constants, the filter's
    realization, time terms) is computed once, not per member.

    More than BATCH_CHUNK members run as equal chunks, one after another
    (the last member is repeated to fill the last chunk, then dropped), on
    the JAX path; the native kernel takes the batch in one call, where it
    models ``s`` (``native.supports``).
    ``native``: as in ``rollout_single``. The native kernel differentiates
    in forward mode only; ``rules.rollout_members`` is this batch with the
    derivatives of every mode.
    """
    flags, treedef = jax.tree_util.tree_flatten(batched)
    member_flags = tuple(bool(f) for f in flags)
    if native and native_kernel.supports(s, member_flags):
        return native_kernel.rollout(s, member_flags, _jax_rollout)
    leaves = treedef.flatten_up_to(s)
    size = next((jnp.shape(v)[0] for v, b in zip(leaves, flags) if b), 1)
    n_chunks = -(-size // BATCH_CHUNK)
    if n_chunks <= 1:
        return _rollout_members(s, batched)
    chunk = -(-size // n_chunks)

    def split(v):
        v = jnp.concatenate([v, jnp.repeat(v[-1:], n_chunks * chunk - size, axis=0)])
        return v.reshape((n_chunks, chunk) + v.shape[1:])

    def one(members):
        it = iter(members)
        return _rollout_members(treedef.unflatten([next(it) if b else v for v, b in zip(leaves, flags)]),
                                batched)

    out = jax.lax.map(one, [split(v) for v, b in zip(leaves, flags) if b])
    return jax.tree_util.tree_map(lambda v: v.reshape((n_chunks * chunk,) + v.shape[2:])[:size], out)


def _rollout_members(s: Scenario, batched) -> Trajectory:
    """``rollout_batch`` on the JAX path in one pass of the kernel, whatever the batch size."""
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)
    if s.sampling is not None:
        return jax.vmap(sampled_rollout, in_axes=(axes,))(s)
    if not kernel.in_kernel(s):
        return jax.vmap(reference_rollout, in_axes=(axes,))(s)
    last = jax.tree_util.tree_map(lambda v, b: jnp.moveaxis(v, 0, -1) if b else v, s, batched)

    def any_batched(tree):
        return any(jax.tree_util.tree_leaves(tree))

    if any_batched((batched.filter, batched.tau_d)):
        blocks = jax.vmap(controller_blocks, in_axes=(axes,))(s)
        blocks = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, 0, -1), blocks)
    else:
        blocks = controller_blocks(s)
    k = kernel.constants(last.arm, last.wall, axis_pair(s.Mx0, batched.Mx0), blocks,
                          nominal_model(s, last.model))
    y0 = jax.vmap(packed_initial_state, in_axes=(axes,), out_axes=-1)(s)
    recs, bad = integrate(
        k, y0, time_terms_fn(s, batched), s.dt, s.n_steps // s.record_every, s.record_every,
        # Measured faster from B = 2 (the jvp rule's two columns) to 4096.
        split=True,
    )
    return trajectory(recs, bad)
