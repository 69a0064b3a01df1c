"""Forward-mode gradients of a rollout cost, with the directions as a batch.

``forward_gradient`` rolls out k copies of the scenario as one batch
(``_engine.rollout_batch``, batch last) and seeds member j with the j-th
unit direction: the primal and all k tangents then share the step's
kernels. ``jax.grad`` and ``jax.jacfwd`` through ``simulate`` now do the
same inside the rollout's jvp rule (``_engine.rollout``), so the two give
the same gradient at about the same cost; ``forward_gradient`` remains for
costs with auxiliary outputs and for callers who want the mode spelled out.
``benchmarks/run.py`` measures both against one rollout.

It is jit-compiled inside, keyed on ``make_scenario``, ``cost`` and
``has_aux`` (by identity) and on the shape and dtype of ``params``: a loop
that calls it again at new parameter values reuses the compiled rollout.
Pass the same function objects each time (not a fresh ``lambda`` per call),
or the cache misses and every call compiles again.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from ._engine import rollout_batch


def forward_gradient(make_scenario: Callable, cost: Callable, params, has_aux: bool = False):
    """``(cost(simulate(make_scenario(params))), ∂cost/∂params)``.

    Args:
      make_scenario: ``p (k,) -> Scenario``, traceable in p.
      cost: ``Trajectory -> ()``, traceable (e.g. built from udejax metrics);
        with ``has_aux``, ``Trajectory -> ((), aux)``.
      params: ``(k,)`` the point [any units].

    Returns ``(value (), gradient (k,))``, and ``aux`` third with
    ``has_aux``. Equal to ``jax.jacfwd`` of the same composition
    (tests/test_gradient.py). Compiled on the first call for given
    ``make_scenario``, ``cost`` and params shape; later calls at other
    values reuse it. Traceable: works under jit and vmap.
    """
    params = jnp.asarray(params)
    if params.ndim != 1:
        raise ValueError(f"forward_gradient: params must be a vector (k,), got shape {params.shape}")
    return compiled_forward_gradient(make_scenario, cost, has_aux, params)


# The functions are static (hashed by identity), the point is traced: a new
# point of the same shape reuses the compilation. Under an outer jit or vmap
# this inner jit is traced inline.
@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def compiled_forward_gradient(make_scenario, cost, has_aux, params):
    k = params.shape[0]
    template = jax.eval_shape(make_scenario, params)
    batched = jax.tree_util.tree_map(lambda _: True, template)

    def costs(P):
        traj = rollout_batch(jax.vmap(make_scenario)(P), batched)
        out = jax.vmap(cost)(traj)
        return out if has_aux else (out, None)

    P = jnp.broadcast_to(params, (k, k))
    values, tangents, aux = jax.jvp(costs, (P,), (jnp.eye(k, dtype=params.dtype),), has_aux=True)
    # Member j moved only along direction j, so its tangent is ∂cost/∂p_j.
    if not has_aux:
        return values[0], tangents
    return values[0], tangents, jax.tree_util.tree_map(lambda a: a[0], aux)
