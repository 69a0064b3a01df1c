"""Batched rollouts: many scenarios that differ only in numbers, one compile.

``simulate_batch`` finds which leaves the members share and which they
differ in. Differing leaves are stacked along a batch axis B; shared ones
stay single, so that what depends on them alone (the arm's constants, the
filter's realization, the reference) is computed once per step for the
whole batch. The batch runs through the structure-of-arrays fast path of
``_engine`` and, given several devices, is split over them with
``jax.shard_map``.

Every member is checked first, so a bad input still raises naming its field
and member; the checks, too, run on the batch (once per distinct value of
what each reads, the step-size linearisation in one compiled call). A
member that diverges only sets its own ``diverged`` flag.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ._engine import Trajectory, first_step_size_failure, rollout_members
from ._scenario import Scenario, check_scenario, first_failing_member

__all__ = [
    "simulate_batch",
    "stack_scenarios",
    "unstack",
    "share_scenarios",
    "run_batch",
    "BATCH_AXIS",
    "default_mesh",
]

BATCH_AXIS = "batch"
"""The name of the mesh axis that a sweep's batch is split over, a str
(``default_mesh``, ``run_batch``'s ``mesh``)."""


def _describe(value) -> str:
    if value is None or isinstance(value, (str, int, float, bool)):
        return repr(value)
    return f"a {type(value).__name__}"


def _first_difference(a, b, path: str = "Scenario"):
    """Where two scenarios first differ in structure: ``(path, a's, b's)``,
    descriptions of what each holds there, or None.

    Dataclasses are compared field by field (a static field by value, as
    the treedef compares it); arrays and numbers are leaves, equal in
    structure whatever their values; a tuple or a list by length, then
    entry by entry."""
    if dataclasses.is_dataclass(a) or dataclasses.is_dataclass(b):
        if type(a) is not type(b):
            return path, _describe(a), _describe(b)
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if f.metadata.get("static") and not _same_static(x, y):
                return f"{path}.{f.name}", _describe(x), _describe(y)
            found = _first_difference(x, y, f"{path}.{f.name}")
            if found:
                return found
        return None
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        if len(a) != len(b):
            return path, f"{len(a)} entries", f"{len(b)} entries"
        for k, (x, y) in enumerate(zip(a, b)):
            found = _first_difference(x, y, f"{path}[{k}]")
            if found:
                return found
        return None
    if (a is None) != (b is None):
        return path, _describe(a), _describe(b)
    return None


def _same_static(x, y) -> bool:
    try:
        return bool(x == y)
    except Exception:  # a static value with no plain equality: let the treedef decide
        return True


def _check_same_structure(scenarios) -> list:
    """Raise unless every member has scenario 0's structure and leaf shapes,
    naming the first field that differs; returns each member's leaves."""
    first_paths, first = jax.tree_util.tree_flatten_with_path(scenarios[0])
    first_leaves = [v for _, v in first_paths]
    shapes = [jnp.shape(a) for a in first_leaves]
    columns = [first_leaves]
    for i, s in enumerate(scenarios[1:], start=1):
        leaves, treedef = jax.tree_util.tree_flatten(s)
        if treedef != first:
            found = _first_difference(scenarios[0], s)
            where = (f"{found[0]} is {found[1]} in scenario 0 and {found[2]} in scenario {i}"
                     if found else "their pytree structures differ")
            raise ValueError(
                f"stack_scenarios: scenario {i} differs in structure from scenario 0: {where}; "
                "members of different structure need separate batches"
            )
        for (path, first_leaf), a, b in zip(first_paths, shapes, leaves):
            if b is not first_leaf and jnp.shape(b) != a:
                raise ValueError(
                    f"stack_scenarios: scenario {i} differs in shape from scenario 0: "
                    f"Scenario{jax.tree_util.keystr(path)} has shape {jnp.shape(b)} in scenario {i} "
                    f"and {a} in scenario 0"
                )
        columns.append(leaves)
    return columns


def stack_scenarios(scenarios) -> Scenario:
    """One Scenario whose every leaf has a leading batch axis ``B``.

    All members must share their structure: the same schedule and filter
    types, filter order, feedback mode, horizon, step and stride. (Write a
    constant schedule as ``sinusoid(0.0, w, value)`` to batch it with
    sinusoids.) The result works with ``jax.vmap(udejax.simulate)``.
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("stack_scenarios: no scenarios given")
    _check_same_structure(scenarios)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *scenarios)


def share_scenarios(scenarios) -> tuple[Scenario, Scenario]:
    """``(batch, batched)``: the members stacked where they differ.

    ``batch`` is a Scenario whose leaves are stacked along a leading axis B
    where the members' values differ, and are scenario 0's where all members
    agree; ``batched`` is the same tree of bools (True: stacked).
    """
    batch, batched, _ = _share_with_kinds(list(scenarios))
    return batch, batched


def _share_with_kinds(scenarios: list):
    """``share_scenarios``, and the first member of each distinct set of leaf
    dtypes (ascending): what the members' structure checks can still differ
    in, once their structure and shapes agree."""
    if not scenarios:
        raise ValueError("simulate_batch: no scenarios given")
    leaves, flags, dtypes = [], [], []
    for column in zip(*_check_same_structure(scenarios)):
        # Members made by .replace share the leaves they did not change:
        # those need no comparison.
        shared = all(v is column[0] for v in column[1:])
        if not shared:
            # One device_get for the column: it cost about a third of a
            # copy per member (np.asarray) or of a stack on the device.
            values = [np.asarray(v) for v in jax.device_get(list(column))]
            dtypes.append([v.dtype for v in values])
            host = np.stack(values)
            shared = bool(np.all(host == host[:1]))
        leaves.append(jnp.asarray(column[0]) if shared else jnp.asarray(host))
        flags.append(not shared)
    treedef = jax.tree_util.tree_structure(scenarios[0])
    kinds = {}
    for i, kind in enumerate(zip(*dtypes) if dtypes else [()] * len(scenarios)):
        kinds.setdefault(kind, i)
    return (jax.tree_util.tree_unflatten(treedef, leaves), jax.tree_util.tree_unflatten(treedef, flags),
            sorted(kinds.values()))


def default_mesh() -> Mesh:
    """A 1-D mesh over every local device, with the axis ``"batch"``.

    On a CPU, XLA shows one device unless told otherwise: set
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` before JAX is
    imported to split a sweep over N cores.
    """
    return Mesh(np.array(jax.local_devices()), (BATCH_AXIS,))


@functools.partial(jax.jit, static_argnums=1)
def _run_batch(batch, batched):
    return rollout_members(batch, batched)


@functools.lru_cache(maxsize=None)
def _sharded_runner(batched, mesh: Mesh):
    """The batch rollout, split over ``mesh``'s batch axis (one compile per
    sharing pattern and mesh)."""
    specs = jax.tree_util.tree_map(lambda b: PartitionSpec(BATCH_AXIS) if b else PartitionSpec(), batched)
    run = jax.shard_map(
        lambda s: rollout_members(s, batched), mesh=mesh, in_specs=(specs,),
        out_specs=PartitionSpec(BATCH_AXIS),
        # No collectives: each device rolls out its own members. Without the
        # check, a carry that starts shared (the initial state when q0 is)
        # may become per-device inside the loop.
        check_vma=False,
    )
    return jax.jit(run)


def _pad(batch, batched, size: int, target: int):
    """The batch with its last member repeated up to ``target`` members."""
    def pad(v, b):
        if not b or target == size:
            return v
        return jnp.concatenate([v, jnp.repeat(v[-1:], target - size, axis=0)])

    return jax.tree_util.tree_map(pad, batch, batched)


def run_batch(batch: Scenario, batched: Scenario, mesh: Mesh | None = None) -> Trajectory:
    """Roll out a ``share_scenarios`` batch without checks; traceable inputs.

    With a ``mesh`` of more than one device the batch is split over its
    ``"batch"`` axis (padded to a multiple of the device count and trimmed
    back); the result equals the unsplit one.
    """
    flags = jax.tree_util.tree_leaves(batched)
    if not any(flags):
        raise ValueError("run_batch: no leaf is batched; use udejax.simulate for one scenario")
    size = next(jnp.shape(v)[0] for v, b in zip(jax.tree_util.tree_leaves(batch), flags) if b)
    if mesh is None or mesh.size == 1:
        return _run_batch(batch, batched)
    if BATCH_AXIS not in mesh.axis_names or len(mesh.axis_names) != 1:
        raise ValueError(f"mesh: expected a 1-D mesh with the axis {BATCH_AXIS!r}, got axes "
                         f"{mesh.axis_names}")
    n = mesh.size
    target = -(-size // n) * n
    traj = _sharded_runner(batched, mesh)(_pad(batch, batched, size, target))
    if target == size:
        return traj  # still laid out over the mesh
    return jax.tree_util.tree_map(lambda v: v[:size], traj)


def _check_members(scenarios: list, batch: Scenario, batched, kinds: list) -> None:
    """``check_scenario`` and ``check_step_size`` for every member, raising
    what the lowest-index failing member alone raises, prefixed with its index.

    ``kinds``: ``_share_with_kinds``'s members whose structure checks stand for the
    rest. The checks run in the order that checking one member runs them:
    structure, values (``first_failing_member``), step size
    (``first_step_size_failure``), each only on the members below the
    lowest failure found so far. So the member named is the lowest that
    fails any check, and its error is the first it fails, as alone.
    """
    found = None
    for i in kinds:
        try:
            check_scenario(scenarios[i], numeric=False)
        except ValueError as err:
            found = (i, err)
            break
    stop = len(scenarios) if found is None else found[0]
    if stop:
        found = first_failing_member(batch, batched, stop) or found
        stop = len(scenarios) if found is None else found[0]
    if stop:
        found = first_step_size_failure(batch, batched, stop) or found
    if found is not None:
        i, err = found
        raise ValueError(f"scenario {i}: {err}") from None


def simulate_batch(scenarios, check: bool = True, mesh: Mesh | None = None) -> Trajectory:
    """Roll out a list of scenarios as one batch.

    Returns a Trajectory whose fields have a leading batch axis:
    ``t (B, N)``, ``x (B, N, m)``, ..., ``diverged (B,)``, member i being
    what ``simulate(scenarios[i])`` gives (to rounding). With ``check``, every
    member is validated first (``check_scenario``, ``check_step_size``), as
    one batch: the ValueError is the one the lowest-index failing member
    raises alone, prefixed ``scenario i: ``; a member that fails several
    checks reports the first of them in the single-member order. Members
    whose structure differs from scenario 0's are refused first. Members
    that diverge are flagged (and warned about), the others are unaffected.

    ``mesh``: a ``jax.sharding.Mesh`` with one axis named ``"batch"`` to split
    the batch over its devices; by default every local device
    (``default_mesh()``). A single scenario is allowed (B = 1).
    """
    scenarios = list(scenarios)
    batch, batched, kinds = _share_with_kinds(scenarios)
    if check:
        _check_members(scenarios, batch, batched, kinds)
    if not any(jax.tree_util.tree_leaves(batched)):
        # Give the members a batch axis on a leaf every scenario has.
        batch = batch.replace(q0=jnp.broadcast_to(batch.q0, (len(scenarios),) + batch.q0.shape))
        batched = batched.replace(q0=True)
    traj = run_batch(batch, batched, default_mesh() if mesh is None else mesh)
    bad = np.flatnonzero(np.asarray(traj.diverged))
    if bad.size:
        warnings.warn(
            f"udejax.simulate_batch: member(s) {bad.tolist()} diverged; their samples are NaN "
            "from the divergence on",
            RuntimeWarning,
            stacklevel=2,
        )
    return traj


def unstack(traj) -> list:
    """A batched Trajectory (or any pytree) as a list of its B members."""
    n = jax.tree_util.tree_leaves(traj)[0].shape[0]
    return [jax.tree_util.tree_map(lambda x: x[i], traj) for i in range(n)]  # noqa: B023 (called at once)
