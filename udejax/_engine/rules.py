"""One rollout's own rules under ``jax.vmap`` and ``jax.jvp``.

``rollout`` is ``fast.rollout_single`` with a custom_vmap rule (the members
go through ``fast.rollout_batch``) and a custom_jvp rule (forward-mode
Jacobian columns as batch members), as described below.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._scenario import Scenario
from .fast import rollout_batch, rollout_single
from .loop import Trajectory

# ``simulate`` is one rollout, but users batch it with jax.vmap and
# differentiate it with jax.grad. Left to JAX, both are slow: vmap turns the
# packed state (d,) into (B, d), an array of structures whose every row is
# a strided access, and reverse mode through the scan costs about 30 of its
# forward rollouts (83 of the native kernel's), while the native kernel
# cannot be reversed at all. ``rollout`` therefore carries two rules of its
# own:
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

    The batch goes through ``rollout_batch``, so to the native kernel where
    it runs, whose own rules (its dual kernel for this jvp, the JAX path for
    the jvp of that) let a jvp rule built on it compose with every
    transformation (grad of grad, jax.hessian); under vmap it is batched as
    any code is (the native call takes the extra axes as more members).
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
    return rollout_single(s)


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
        # Reverse mode transposes this, so it stays on the JAX path.
        return jax.jvp(functools.partial(rollout_single, native=False), (s,), (dense,))
    traj, columns = _tangent_columns(s, perturbed)
    direction = jnp.concatenate([jnp.ravel(t) for t, p in zip(t_leaves, perturbed) if p])

    def contract(v, c):
        if c is None:
            return _zero_tangent(v)
        return jnp.tensordot(direction.astype(c.dtype), c, axes=1)

    return traj, jax.tree_util.tree_map(contract, traj, columns, is_leaf=lambda c: c is None)


rollout.defjvp(_rollout_jvp, symbolic_zeros=True)


def rollout_members(s: Scenario, batched) -> Trajectory:
    """``rollout_batch(s, batched)`` with ``rollout``'s derivatives: the
    members as ``jax.vmap`` of ``rollout`` over the batched leaves (True in
    ``batched``), which its vmap rule hands to the batch path, and which
    differentiates in forward and reverse mode alike."""
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)
    return jax.vmap(rollout, in_axes=(axes,))(s)
rollout.__doc__ = """One rollout of ``s``, as ``rollout_single``, that vmaps through the batch
path and differentiates in forward mode for few parameters (see above)."""
