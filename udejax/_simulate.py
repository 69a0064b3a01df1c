"""Fixed-step RK4 rollout of the closed loop in ``lax.scan``.

The state is (q, q̇, z): joint angles and rates of the plant (1), and the
UDE controller's filter states z: (2, n). The joint dynamics are integrated
with the control τ = Jᵀ(q) F and the wall's force through Jᵀ(q) f.

Two paths compute the same rollout. ``_loop.closed_loop`` states the loop
in vectors and matrices, as _controller and _plant do, and
``_reference_rollout`` integrates it: that is the reference. Every rollout a
user gets (``simulate``, ``simulate_batch``) goes through ``_kernel``, the
same loop in scalars with the batch last; tests/test_kernel.py holds the two
together to 1e-9 m.

``rollout`` is the one rollout that ``simulate`` compiles: it carries its
own rules for vmap (the batch path) and for jvp (forward-mode Jacobian
columns), described where it is defined.

Steps are grouped in blocks of ``record_every``; one sample is kept per block
(memory grows with the number of samples, not steps), and each block is
``jax.checkpoint``-ed so that reverse-mode gradients store one state per
block and recompute the steps inside it.
"""

from __future__ import annotations

import warnings

import jax
import jax.flatten_util  # check_step_size ravels the state
import jax.numpy as jnp
import numpy as np

from . import _kernel
from ._events import batch_any, contact_mode, dense_weights, event_step
from ._loop import (
    State,
    Trajectory,
    axis_pair,
    closed_loop,
    controller_blocks,
    healthy,
    initial_state,
    nominal_model,
    trajectory,
)
from ._plant import forward_kinematics, jacobian
from ._pytree import is_concrete
from ._reference import reference_derivatives
from ._sampled import rollout as sampled_rollout
from ._scenario import Scenario, check_scenario
from ._wall import penetration

# Safety factor on the RK4 stability limit of the fastest linearised mode.
_STEP_SAFETY = 0.8


def _packed_initial_state(s: Scenario):
    """Initial state of one scenario, packed: ``(d,) = (q, q̇, z_axis1, z_axis2)``."""
    y0 = initial_state(s, controller_blocks(s))
    return jnp.concatenate([y0.q, y0.qdot, y0.z.reshape(-1)])


def _integrate(
    k, y0, time_terms, dt, n_blocks: int, stride: int, split: bool = False, checkpoint: bool = True,
    events: bool = True,
):
    """RK4 from the packed state ``y0: (d, ...)``, one record per ``stride`` steps.

    ``k``: the loop Constants. ``time_terms``: the triple that
    ``_time_terms_fn`` returns. Trailing axes of the state are the batch:
    each state component is one contiguous vector over the members.

    ``split``: see ``_kernel.rk4_step``. ``checkpoint``: each block of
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
        _, (x, xdot, f, F, tau) = _kernel.rhs(k, terms, y, _kernel.sincos(y))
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
            _rows(layout, *(None if g is None else g[i] for g in groups)) for i in range(3)
        )
        return _kernel.rk4_step(k, terms, y, dt, split)

    def step(y, inputs):
        y, flag = trial(y, inputs[1])
        return y, jnp.any(flag)

    def split_step(carry, inputs):
        # The steps of a block again: up to the first that may cross a
        # switch, the plain steps, recomputed; from it on, each step split
        # at the switches it crosses. Recomputing them in the few blocks
        # redone is cheaper than storing every step's state in all blocks
        # (a batch of 1024 ran about 20 % faster, measured).
        y, redo = carry
        t, groups = inputs
        y_plain, suspect = trial(y, groups)
        redo = redo | jnp.any(suspect)
        y = jax.lax.cond(batch_any(redo), lambda v: _kernel.split_step(k, terms_at, v, t, dt, split),
                         lambda _: y_plain, y)
        return (y, redo), None

    half_steps = jnp.arange(2 * stride + 1, dtype=y0.dtype) * 0.5

    def block(carry, i):
        y, bad = carry
        # The stage times of the block's steps: t_j, t_j + dt/2 and t_j + dt.
        ts = (i * stride + half_steps) * dt
        groups = time_terms(ts)
        rec = sample(ts[0], y, bad, _rows(layout, *(None if g is None else g[0] for g in groups)))
        per_step = tuple(None if g is None else jnp.stack([g[0:-1:2], g[1::2], g[2::2]], axis=1)
                         for g in groups)
        inputs = (ts[0:-1:2], per_step)
        y_new, suspect = jax.lax.scan(step, y, inputs)
        # A block in which some step may have crossed a contact switch is
        # redone, with those steps split at the switch (_events.py). Few
        # blocks are, so the common path pays one branch per block, not per
        # step.
        if events:
            y_new = jax.lax.cond(
                batch_any(suspect),
                lambda v: jax.lax.scan(split_step, (v, jnp.zeros((), bool)), inputs)[0][0],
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
    last = sample(t_end, y, bad, _rows(layout, *(None if g is None else g[0] for g in groups)))
    recs = {name: jnp.concatenate([v, last[name][None]]) for name, v in recs.items()}
    return recs, bad


def _time_terms_fn(s: Scenario, batched=None):
    """``time_terms`` for ``_integrate``, for a scenario or a batch of them.

    ``batched``: None for one scenario, else a Scenario-shaped pytree of
    bools saying which leaves carry a leading batch axis. Returns a function
    of the times ``ts: (n_t,)`` that gives ``(shared, per_member)``: the
    groups of ``_kernel.TERM_GROUPS`` that every member shares, stacked as
    ``(n_t, rows)``, and the others as ``(n_t, rows, B)`` (either can be
    None); the static ``layout``: for each of ``_kernel.TERM_ROWS``, in
    which of the two arrays and at which row it lies; and ``terms_at``, a
    function of one time per member (``()`` or ``(B,)``) that gives the
    TERM_ROWS there, as a tuple, for steps split at a contact switch.
    """
    shared, per_member, layout = [], [], []
    for field, fn, rows in _kernel.TERM_GROUPS:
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
        for field, fn, n_rows in _kernel.TERM_GROUPS:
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


def _rows(layout, shared, per_member):
    """The TERM_ROWS as a tuple, gathered from the two arrays (rows first)."""
    src = (shared, per_member)
    return tuple(src[which][row] for which, row in layout)


def _rollout(s: Scenario, checkpoint: bool = True, events: bool = True) -> Trajectory:
    """One rollout of ``s`` through ``_kernel`` (the fast path); traceable.

    A sampled-data scenario (``s.sampling`` set) goes to ``_sampled.rollout``.
    """
    if s.sampling is not None:
        return sampled_rollout(s)
    blocks = controller_blocks(s)
    k = _kernel.constants(s.arm, s.wall, axis_pair(s.Mx0, False), blocks, nominal_model(s, s.model))
    recs, bad = _integrate(
        k, _packed_initial_state(s), _time_terms_fn(s), s.dt, s.n_steps // s.record_every,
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


def rollout_batch(s: Scenario, batched) -> Trajectory:
    """Rollouts of a batched Scenario; fields come back ``(B, N, ...)``.

    ``batched`` is a Scenario-shaped pytree of bools: True leaves carry a
    leading batch axis B, False leaves are shared by every member, and what
    is computed from shared leaves alone (the arm's constants, the filter's
    realization, time terms) is computed once, not per member.

    More than BATCH_CHUNK members run as equal chunks, one after another
    (the last member is repeated to fill the last chunk, then dropped).
    """
    flags, treedef = jax.tree_util.tree_flatten(batched)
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
    """``rollout_batch`` in one pass of the kernel, whatever the batch size."""
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)
    if s.sampling is not None:
        return jax.vmap(sampled_rollout, in_axes=(axes,))(s)
    last = jax.tree_util.tree_map(lambda v, b: jnp.moveaxis(v, 0, -1) if b else v, s, batched)

    def any_batched(tree):
        return any(jax.tree_util.tree_leaves(tree))

    if any_batched((batched.filter, batched.tau_d)):
        blocks = jax.vmap(controller_blocks, in_axes=(axes,))(s)
        blocks = jax.tree_util.tree_map(lambda v: jnp.moveaxis(v, 0, -1), blocks)
    else:
        blocks = controller_blocks(s)
    k = _kernel.constants(last.arm, last.wall, axis_pair(s.Mx0, batched.Mx0), blocks,
                          nominal_model(s, last.model))
    y0 = jax.vmap(_packed_initial_state, in_axes=(axes,), out_axes=-1)(s)
    recs, bad = _integrate(
        k, y0, _time_terms_fn(s, batched), s.dt, s.n_steps // s.record_every, s.record_every,
        # Measured faster from B = 2 (the jvp rule's two columns) to 4096.
        split=True,
    )
    return trajectory(recs, bad)


# ------------------------------------------- one rollout under vmap and grad
#
# ``simulate`` is one rollout, but users batch it with jax.vmap and
# differentiate it with jax.grad. Left to JAX, both are slow: vmap turns the
# packed state (d,) into (B, d), an array of structures whose every row is
# a strided access, and reverse mode through the scan costs about 30 forward
# rollouts. ``rollout`` therefore carries two rules of its own:
#
# - under vmap (custom_vmap), the members go through ``rollout_batch``, the
#   structure-of-arrays batch path, with the leaves vmap did not batch
#   shared, as ``run_batch`` would;
# - under jvp, and so under grad (custom_jvp), the derivative with respect to
#   the perturbed leaves (JAX reports the others as symbolic zeros) comes
#   from forward mode: ``_tangent_columns`` rolls out one batch member per
#   perturbed scalar, each seeded with its unit direction, which gives the
#   trajectory's Jacobian columns J (k, N, ...). The tangent is then J · ṗ,
#   linear in ṗ with J a constant, so reverse mode transposes it to Jᵀ ḡ
#   for nothing. With more than FORWARD_COLUMNS perturbed scalars the
#   batch would cost more than reverse mode, and the rule falls back to the
#   plain jvp of the scan, which grad transposes into checkpointed reverse
#   mode.

# Most perturbed scalars for which the jvp rule builds Jacobian columns by
# forward mode; beyond it, reverse mode through the scan (see above).
FORWARD_COLUMNS = 16


def _zero_tangent(x):
    """A dense zero tangent for the leaf ``x`` (float0 for non-float leaves)."""
    if jnp.issubdtype(jnp.result_type(x), jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(jnp.shape(x), jax.dtypes.float0)


def _tangent_columns(s: Scenario, perturbed: tuple):
    """``(traj, columns)``: the rollout of ``s`` and its derivatives.

    ``perturbed``: one bool per leaf of ``s`` (static); the k scalars of the
    perturbed leaves, raveled in leaf order, are the directions. Rolls out k
    copies of ``s`` as one batch, member j with its j-th scalar seeded, and
    returns the Trajectory and a Trajectory of its derivatives with a
    leading axis k, ``(k, N, ...)`` (None for the ``diverged`` flag).

    This is plain JAX code, so that a jvp rule built on it composes with
    every transformation (grad of grad, jax.hessian); under vmap it is
    batched as any code is, not through the batch path.
    """
    leaves, treedef = jax.tree_util.tree_flatten(s)
    sizes = [int(np.prod(jnp.shape(v), dtype=int)) if p else 0 for v, p in zip(leaves, perturbed)]
    k = sum(sizes)
    dtype = jnp.result_type(*(v for v, p in zip(leaves, perturbed) if p))
    eye = jnp.eye(k, dtype=dtype)
    moving, seeds, offset = [], [], 0
    for v, p, n in zip(leaves, perturbed, sizes):
        if p:
            moving.append(jnp.broadcast_to(v, (k,) + jnp.shape(v)))
            seeds.append(eye[:, offset:offset + n].reshape((k,) + jnp.shape(v)))
            offset += n
    member_flags = treedef.unflatten(list(perturbed))

    def run(moving):
        # Only the perturbed leaves are jvp inputs: the others stay closed
        # over, so their tangents are symbolic zeros and cost nothing.
        it = iter(moving)
        full = [next(it) if p else v for v, p in zip(leaves, perturbed)]
        return rollout_batch(treedef.unflatten(full), member_flags)

    traj, tangent = jax.jvp(run, (moving,), (seeds,))
    first = jax.tree_util.tree_map(lambda v: v[0], traj)  # every member's primal is the same
    columns = jax.tree_util.tree_map(
        lambda c: None if c.dtype == jax.dtypes.float0 else c, tangent)
    return first, columns


@jax.custom_batching.custom_vmap
def _batchable(s: Scenario) -> Trajectory:
    return _rollout(s)


@_batchable.def_vmap
def _(size, in_batched, s):
    # in_batched is the Scenario-shaped tree of bools rollout_batch takes:
    # the leaves vmap did not batch stay shared by the members.
    traj = rollout_batch(s, in_batched[0])
    return traj, jax.tree_util.tree_map(lambda _: True, traj)


# custom_vmap alone does not differentiate; the custom_jvp above it does,
# and its rule never calls _batchable, so every derivative is plain JAX.
rollout = jax.custom_jvp(_batchable)


def _rollout_jvp(primals, tangents):
    (s,), (ts,) = primals, tangents
    is_zero = lambda v: isinstance(v, jax.custom_derivatives.SymbolicZero)  # noqa: E731
    leaves, treedef = jax.tree_util.tree_flatten(s)
    t_leaves = treedef.flatten_up_to(ts)
    perturbed = tuple(not is_zero(t) for t in t_leaves)
    k = sum(int(np.prod(jnp.shape(v), dtype=int)) for v, p in zip(leaves, perturbed) if p)
    if k == 0:
        traj = rollout(s)
        return traj, jax.tree_util.tree_map(_zero_tangent, traj)
    if k > FORWARD_COLUMNS:
        dense = treedef.unflatten([_zero_tangent(v) if is_zero(t) else t
                                   for v, t in zip(leaves, t_leaves)])
        return jax.jvp(_rollout, (s,), (dense,))
    traj, columns = _tangent_columns(s, perturbed)
    direction = jnp.concatenate([jnp.ravel(t) for t, p in zip(t_leaves, perturbed) if p])

    def contract(v, c):
        if c is None:
            return _zero_tangent(v)
        return jnp.tensordot(direction.astype(c.dtype), c, axes=1)

    return traj, jax.tree_util.tree_map(contract, traj, columns, is_leaf=lambda c: c is None)


rollout.defjvp(_rollout_jvp, symbolic_zeros=True)
rollout.__doc__ = """One rollout of ``s``, as ``_rollout``, that vmaps through the batch
path and differentiates in forward mode for few parameters (see above)."""


# ------------------------------------------------------- the reference path
#
# The closed loop exactly as _controller and _plant state it, in vectors and
# matrices, with the same contact-switch handling (_events.py). It is slower
# and exists to check the fast path (tests/test_kernel.py) and for readers.
def _rk4(s, blocks, t, y, dt, mode):
    """One RK4 step of ``closed_loop`` with the contact mode held, in the
    form ``_events.resolve`` takes: ``(y_end, stages_k, mode, stages)``."""
    def contact(v):
        x = forward_kinematics(s.arm, v.q)
        xdot = jacobian(s.arm, v.q) @ v.qdot
        depth, push = penetration(s.wall, x, xdot)
        return depth, xdot[0], push

    def add(v, c, kv):
        return jax.tree_util.tree_map(lambda a, b: a + c * b, v, kv)

    depth, _, push = first = contact(y)
    held = contact_mode(depth, push, mode)
    k1 = closed_loop(s, blocks, t, y, held)[0]
    y2 = add(y, 0.5 * dt, k1)
    k2 = closed_loop(s, blocks, t + 0.5 * dt, y2, held)[0]
    y3 = add(y, 0.5 * dt, k2)
    k3 = closed_loop(s, blocks, t + 0.5 * dt, y3, held)[0]
    y4 = add(y, dt, k3)
    k4 = closed_loop(s, blocks, t + dt, y4, held)[0]
    y_end = jax.tree_util.tree_map(
        lambda a, b1, b2, b3, b4: a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4), y, k1, k2, k3, k4)
    return y_end, (k1, k2, k3, k4), held, (first, contact(y2), contact(y3), contact(y4))


def _probe(s, y, ks, dt, theta):
    """``(δ, push)`` at θ along an RK4 step of the reference path."""
    b = dense_weights(theta)
    q = y.q + dt * sum(bi * ki.q for bi, ki in zip(b, ks))
    qdot = y.qdot + dt * sum(bi * ki.qdot for bi, ki in zip(b, ks))
    return penetration(s.wall, forward_kinematics(s.arm, q), jacobian(s.arm, q) @ qdot)


def _reference_rollout(s: Scenario) -> Trajectory:
    """The same rollout as ``_rollout``, through ``closed_loop``."""
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    dtype = jnp.result_type(s.q0)
    dt = jnp.asarray(s.dt, dtype)
    stride, n_blocks = s.record_every, s.n_steps // s.record_every

    def state_healthy(y: State):
        return healthy(jnp.concatenate([y.q, y.qdot, y.z.reshape(-1)]), s.dt)

    def sample(t, y, bad):
        _, out = closed_loop(s, blocks, t, y)
        xd, xd_dot, _ = reference_derivatives(s.reference, t)
        rec = dict(t=t, q=y.q, qdot=y.qdot, xd=xd, xd_dot=xd_dot, e=out["x"] - xd, z=y.z, **out)
        return {k: jnp.where(bad, jnp.nan, v) if k != "t" else v for k, v in rec.items()}

    def step(carry, _):
        i, y, bad = carry
        y_new = event_step(lambda v, tv, h, m: _rk4(s, blocks, tv, v, h, m), _probe, s, y,
                           i * dt, dt)
        bad = bad | ~state_healthy(y_new)
        y = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), y, y_new)
        return (i + 1, y, bad), None

    def block(carry, _):
        i, y, bad = carry
        rec = sample(i * dt, y, bad)
        carry, _ = jax.lax.scan(step, carry, None, length=stride)
        return carry, rec

    start = (jnp.zeros((), jnp.int32), y0, ~state_healthy(y0))
    (i, y, bad), recs = jax.lax.scan(block, start, None, length=n_blocks)
    last = sample(i * dt, y, bad)
    recs = {k: jnp.concatenate([v, last[k][None]]) for k, v in recs.items()}
    return Trajectory(diverged=bad, **recs)


_rollout_jit = jax.jit(rollout)


def simulate(scenario: Scenario, check: bool = True) -> Trajectory:
    """Roll out ``scenario`` and return its Trajectory.

    jit-compiled; a second call with a scenario of the same structure does
    not recompile. Works under ``jax.vmap``, ``jax.grad``, ``jax.jacfwd``
    and their compositions. Under ``jax.vmap`` the members run as one
    batch through the same path as ``simulate_batch``. Under ``jax.grad``
    and ``jax.jacfwd``, for up to FORWARD_COLUMNS (16) perturbed scalars,
    the rollout's Jacobian is built in forward mode, one batch member per
    scalar; beyond that, reverse mode through the checkpointed scan.

    With concrete inputs and ``check=True`` it first validates the scenario
    (``check_scenario``, ``check_step_size``), raising ValueError naming the
    field, and warns if the rollout diverged. Under a transformation the
    value checks are skipped and ``Trajectory.diverged`` reports failure.
    """
    check_scenario(scenario, numeric=check)
    concrete = is_concrete(scenario)
    if check and concrete:
        check_step_size(scenario)
    traj = _rollout_jit(scenario)
    if concrete and bool(traj.diverged):
        t = np.asarray(traj.t)[np.isnan(np.asarray(traj.x[:, 0]))]
        when = f" by t = {t[0]:.4g} s" if t.size else ""
        warnings.warn(
            f"udejax.simulate: the rollout diverged{when}; samples from then on are NaN "
            "(Trajectory.diverged is True)",
            RuntimeWarning,
            stacklevel=2,
        )
    return traj


# ----------------------------------------------------------- step-size check

# The loop is linearised at this many instants over the horizon.
_MODE_TIMES = 64
# Below this Re λ [1/s] a mode counts as decaying; slower ones set no step.
_DECAYING = -1e-9
# |h λ| at the limit that ``rk4_ray_limits`` finds is at least this, in
# every direction with Re λ < 0: the smallest is 2.6156, at arg λ ≈ 1.32π
# (tests/test_batch_checks.py scans the directions). A batch member whose
# spectral radius is small enough against it needs no eigenvalues.
RK4_MIN_RADIUS = 2.6


def _rk4_amplification(z):
    # np.power(z, 2.0), not z**2: on arrays numpy squares through a fast
    # path that rounds differently from the general power of its scalars,
    # and the limits are kept bitwise those of a loop over numpy scalars.
    return np.abs(1 + z + np.power(z, 2.0) / 2 + z**3 / 6 + z**4 / 24)


def _ray_start(lam):
    """The bisection's first bracket ``(lo, hi)`` [s] for each λ: [0, 3/|λ|],
    or [3/|λ|, 3/|λ|] (which halving keeps) where R is stable out there."""
    # hypot, as abs() of a numpy complex scalar rounds (np.abs differs).
    top = 3.0 / np.hypot(lam.real, lam.imag)
    return np.where(_rk4_amplification(top * lam) <= 1, top, 0.0), top


def _halve(lam, lo, hi, n: int):
    """``n`` bisection steps on each bracket: lo stays stable, hi not."""
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        ok = _rk4_amplification(mid * lam) <= 1
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return lo, hi


# The 60 bisection steps in rounds, brackets that cannot hold their
# member's smallest limit dropped between rounds (``_fastest_modes``).
_ROUNDS = (3, 3, 6, 12, 36)


def rk4_ray_limits(lam) -> np.ndarray:
    """Largest h [s] with |R(h λ)| ≤ 1 along the ray of each λ, R the
    amplification of classic RK4: 60 bisection steps on [0, 3/|λ|].

    lam: (N,) complex [1/s], each with Re λ < 0. Returns (N,) [s].
    """
    lam = np.asarray(lam, dtype=complex)
    return _halve(lam, *_ray_start(lam), sum(_ROUNDS))[0]


def _mode_times(s: Scenario):
    return jnp.linspace(0.0, s.t_final, _MODE_TIMES, dtype=jnp.result_type(s.q0))


@jax.jit
def _linearised_modes(s: Scenario, ts):
    """Closed-loop Jacobians at the initial state: (2 · len(ts), d, d).

    The first half is the loop in free space; the second half the same loop
    with the wall just engaged at the initial pose, so that its spring and
    damper enter the linearisation.
    """
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    flat, unravel = jax.flatten_util.ravel_pytree(y0)
    x0 = forward_kinematics(s.arm, s.q0)

    def jac(position, t):
        scn = s.replace(wall=s.wall.replace(position=position))

        def rhs(v):
            return jax.flatten_util.ravel_pytree(closed_loop(scn, blocks, t, unravel(v))[0])[0]

        return jax.jacfwd(rhs)(flat)

    positions = jnp.stack([s.wall.position, x0[0] - 1e-9])
    return jax.vmap(lambda p: jax.vmap(lambda t: jac(p, t))(ts))(positions).reshape(
        (-1, flat.shape[0], flat.shape[0])
    )


def _batch_modes(batch: Scenario, batched):
    """Every member's Jacobians ``(B, 2 · 64, d, d)`` and their elementwise
    largest magnitude ``(B, d, d)``, for a ``share_scenarios`` batch."""
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)
    jacs = jax.vmap(_linearised_modes, in_axes=(axes, None))(batch, _mode_times(batch))
    return jacs, jnp.max(jnp.abs(jacs), axis=1)


# One compile per sharing pattern, as the rollout.
_batch_modes_jit = jax.jit(_batch_modes, static_argnums=1)


def _fastest_modes(jacs: np.ndarray):
    """``(limit, λ)``, each (B,): per member of ``jacs: (B, m, d, d)``, the
    smallest RK4 limit [s] over the decaying eigenvalues of its m Jacobians
    and the first eigenvalue that has it (inf and NaN where none decays).

    The limits are ``rk4_ray_limits``' to the bit. Between rounds of the
    bisection an eigenvalue whose bracket lies wholly above another's of
    its member is dropped: its limit is larger than that member's smallest,
    so neither the smallest nor the first that has it changes.
    """
    lams = np.linalg.eigvals(jacs).reshape(jacs.shape[0], -1)
    decaying = lams.real < _DECAYING
    rows, cols = np.nonzero(decaying)
    lam = lams[rows, cols]
    lo, hi = _ray_start(lam)
    alive = np.arange(lam.size)
    for n in _ROUNDS:
        lo[alive], hi[alive] = _halve(lam[alive], lo[alive], hi[alive], n)
        ceiling = np.full(lams.shape[0], np.inf)
        np.minimum.at(ceiling, rows[alive], hi[alive])
        alive = alive[lo[alive] <= ceiling[rows[alive]]]
    limits = np.full(lams.shape, np.inf)
    limits[rows[alive], cols[alive]] = lo[alive]
    worst = np.argmin(limits, axis=1)
    at = np.arange(lams.shape[0]), worst
    return limits[at], np.where(decaying[at], lams[at], np.nan)


def step_size_error(dt: float, bound: float, lam: complex) -> ValueError:
    """The error for a step ``dt`` [s] over its ``bound`` [s], set by the
    mode ``lam`` [1/s]."""
    return ValueError(
        f"Scenario.dt: {dt:g} s is too large; the fastest closed-loop mode "
        f"(λ ≈ {lam.real:.4g}{lam.imag:+.4g}j 1/s, |λ| = {abs(lam):.4g}) needs "
        f"dt < {bound:.3g} s for a stable RK4 step ({_STEP_SAFETY} × its stability limit)"
    )


def check_step_size(s: Scenario) -> float:
    """Raise ValueError if ``s.dt`` is too large for RK4 to integrate stably.

    Linearises the closed loop at the initial state, free and in contact with
    the wall, at 64 times over the horizon, and finds the fastest decaying
    mode. Returns the largest stable step (times a 0.8 safety factor) [s].
    This is an estimate, since the loop is nonlinear and time-varying; the
    ``diverged`` flag catches what it misses.
    """
    jacs = np.asarray(_linearised_modes(s, _mode_times(s)), dtype=float)
    limit, lam = _fastest_modes(jacs[None])
    bound = _STEP_SAFETY * limit[0]
    if s.dt > bound:
        raise step_size_error(s.dt, bound, lam[0])
    return float(bound)


def _member_modes(batch: Scenario, batched):
    """``_batch_modes`` as numpy, or one member's when no leaf is batched
    (every member is then the same)."""
    if any(jax.tree_util.tree_leaves(batched)):
        jacs, peak = _batch_modes_jit(batch, batched)
    else:
        jacs = _linearised_modes(batch, _mode_times(batch))[None]
        peak = jnp.max(jnp.abs(jacs), axis=1)
    return np.asarray(jacs, dtype=float), np.asarray(peak, dtype=float)


def step_size_bounds(batch: Scenario, batched) -> tuple[np.ndarray, np.ndarray]:
    """``check_step_size`` for every member of a ``share_scenarios`` batch.

    Returns ``(bound, λ)``: (B,) the largest stable step of each member
    (0.8 × its RK4 limit) [s], inf where no mode decays, and (B,) complex
    the mode that sets it [1/s]. B is 1 when no leaf is batched.
    """
    limit, lam = _fastest_modes(_member_modes(batch, batched)[0])
    return _STEP_SAFETY * limit, lam


def _spectral_radius_bound(M: np.ndarray) -> np.ndarray:
    """An upper bound on the spectral radius of each nonnegative ``M:
    (B, d, d)``: the least of ||M^k||∞^(1/k) for k = 1, 2, 4, ..., 64.

    Powers of a nonnegative matrix add no cancellation, so the rounded
    values are within a few ulps of the exact bound; each power is
    rescaled to norm 1 so that nothing overflows. NaN for a non-finite M.
    """
    def norm(P):
        return P.sum(axis=-1).max(axis=-1)

    with np.errstate(all="ignore"):
        n = norm(M)
        best, log_scale = n, np.log(n)
        P = M / n[:, None, None]
        for p in range(1, 7):
            P = P @ P
            n = norm(P)
            P = P / n[:, None, None]
            log_scale = 2 * log_scale + np.log(n)
            # fmin: a zero matrix has bound 0 from its norm, and NaN after.
            best = np.fmin(best, np.exp(log_scale / 2**p))
    return np.where(np.isfinite(M).all(axis=(-2, -1)), best, np.nan)


def first_step_size_failure(batch: Scenario, batched, stop: int | None = None):
    """The lowest-index member of a ``share_scenarios`` batch whose step is
    too large, among the first ``stop`` (all by default): ``(i, error)``
    with the ValueError ``check_step_size`` raises for it, or None.

    Member i is clear without its eigenvalues when dt ρ ≤ 0.8 ·
    RK4_MIN_RADIUS, ρ a bound on the spectral radius of all its Jacobians:
    that of the elementwise max of |J| over them, which bounds ρ(J) for
    each (a nonnegative matrix's spectral radius grows with its entries).
    Every eigenvalue then has 0.8 × its RK4 limit ≥ dt, so check_step_size
    passes. The others get their eigenvalues and bounds as there. When no
    leaf is batched, member 0 stands for all.
    """
    jacs, peak = _member_modes(batch, batched)
    rho = _spectral_radius_bound(peak)
    with np.errstate(invalid="ignore"):
        clear = batch.dt * rho <= _STEP_SAFETY * RK4_MIN_RADIUS
    doubt = np.flatnonzero(~clear[:stop])
    if doubt.size == 0:
        return None
    limit, lam = _fastest_modes(jacs[doubt])
    bound = _STEP_SAFETY * limit
    bad = np.flatnonzero(batch.dt > bound)
    if bad.size == 0:
        return None
    j = bad[0]
    return int(doubt[j]), step_size_error(batch.dt, bound[j], lam[j])
