"""Batched rollouts: many scenarios that differ only in numbers, one compile.

Scenarios are stacked leaf by leaf into one batched Scenario (leading axis
B) and rolled out under ``jax.vmap``. Every member is checked first, so a bad
input still raises naming its field and member; a member that diverges
only sets its own ``diverged`` flag.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ._scenario import Scenario, check_scenario
from ._simulate import Trajectory, _rollout, check_step_size


def stack_scenarios(scenarios) -> Scenario:
    """One Scenario whose every leaf has a leading batch axis ``B``.

    All members must share their structure: the same schedule and filter
    types, filter order, feedback mode, horizon, step and stride. (Write a
    constant schedule as ``sinusoid(0.0, w, value)`` to batch it with
    sinusoids.)
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("stack_scenarios: no scenarios given")
    first = jax.tree_util.tree_structure(scenarios[0])
    for i, s in enumerate(scenarios[1:], start=1):
        if jax.tree_util.tree_structure(s) != first:
            raise ValueError(
                f"stack_scenarios: scenario {i} differs in structure from scenario 0 "
                "(schedule or filter type, filter order, feedback, start, t_final, dt or "
                "record_every); such members need separate batches"
            )
        for a, b in zip(jax.tree_util.tree_leaves(scenarios[0]), jax.tree_util.tree_leaves(s)):
            if jnp.shape(a) != jnp.shape(b):
                raise ValueError(
                    f"stack_scenarios: scenario {i} has a leaf of shape {jnp.shape(b)} where "
                    f"scenario 0 has {jnp.shape(a)}"
                )
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *scenarios)


_batched_rollout = jax.jit(jax.vmap(_rollout))


def simulate_batch(scenarios, check: bool = True) -> Trajectory:
    """Roll out a list of scenarios as one vmapped batch.

    Returns a Trajectory whose fields have a leading batch axis:
    ``t (B, N)``, ``x (B, N, 2)``, ..., ``diverged (B,)``. With ``check``,
    every member is validated first; errors name the member. Members that
    diverge are flagged (and warned about), the others are unaffected.
    """
    scenarios = list(scenarios)
    if check:
        for i, s in enumerate(scenarios):
            try:
                check_scenario(s)
                check_step_size(s)
            except ValueError as err:
                raise ValueError(f"scenario {i}: {err}") from None
    traj = _batched_rollout(stack_scenarios(scenarios))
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
    return [jax.tree_util.tree_map(lambda x: x[i], traj) for i in range(n)]
