"""The test-only hook: every internal that udejax's tests and benchmarks reach.

Nothing here is public API, and nothing in udejax imports this module. A
test that holds one internal to another (the fast path to the reference
path, a right-hand side to the matrix form, a search to a curve with a
known switch) takes both from here, by name, instead of reassembling the
pipeline from private pieces; so this module is also the list of what the
tests depend on beyond the public API.
"""

from __future__ import annotations

import contextlib
import functools
import os

import jax
import jax.numpy as jnp

from ._cache import ENV as _CACHE_ENV, machine_key as machine_key
from ._engine import fast, native
from ._engine.events import batch_any as batch_any, dense_weights as dense_weights, locate as locate, suspect as suspect
from ._engine.kernel import (
    MAX_STEP_ANGLE as MAX_STEP_ANGLE,
    constants,
    rhs,
    sin_cos as sin_cos,
    sincos,
    sincos_shift as sincos_shift,
)
from ._engine.loop import axis_pair, controller_blocks, healthy as healthy, nominal_model
from ._engine.reference import reference_rollout as reference_rollout
from ._engine.rules import FORWARD_COLUMNS as FORWARD_COLUMNS
from ._engine.sampled import zoh as zoh
from ._engine.step_size import (
    RK4_MIN_RADIUS as RK4_MIN_RADIUS,
    fastest_modes as fastest_modes,
    first_step_size_failure as first_step_size_failure,
    linearised_modes as linearised_modes,
    member_modes as member_modes,
    rk4_ray_limits as rk4_ray_limits,
    spectral_radius_bound as spectral_radius_bound,
    step_size_bounds as step_size_bounds,
    without_horizon as without_horizon,
)
from ._gradient import compiled_forward_gradient as compiled_forward_gradient
from ._pytree import pytree_dataclass as pytree_dataclass, vary_with as vary_with
from ._simulate import compiled_rollout as compiled_rollout
from .analysis._filter_maps import step_for as step_for
from .batch import _check_members, _share_with_kinds
from .controller._filters import characteristic_polynomial as characteristic_polynomial, is_hurwitz as is_hurwitz
from .metrics import _tied_max
from .tune._cost import (
    batched_cost_and_grad as batched_cost_and_grad,
    certificate as certificate,
    cost as cost,
    penalty_term as penalty_term,
)
from .tune._problem import (
    decode as decode,
    decode_schedules as decode_schedules,
    decode_theta as decode_theta,
    encode as encode,
    encode_schedules as encode_schedules,
    encode_theta as encode_theta,
    scenario_of as scenario_of,
    schedule_of as schedule_of,
    schedule_params as schedule_params,
)
from .tune._search import (
    Progress as Progress,
    frequency_step_scale as frequency_step_scale,
    grid_axes as grid_axes,
    initial_theta as initial_theta,
    start_points as start_points,
    theta_of as theta_of,
)

# Private helpers of the core's public modules, under the names the tests use.
check_members, share_with_kinds, tied_max = _check_members, _share_with_kinds, _tied_max

compiled_reference_rollout = jax.jit(reference_rollout)
# The scan of the fast path without the rollout's vmap and jvp rules (its
# ``checkpoint`` and ``events`` switches measure what each costs).
fast_rollout = fast.rollout_single
# The native kernel: whether it is built, what it models, the library (of
# another folder, to see the fallback), and the fast path without it.
CACHE_ENV = _CACHE_ENV  # the variable that moves or turns off the compilation cache
native_available = native.available
native_supports = native.supports
native_library = native.library
jax_path_rollout = functools.partial(fast.rollout_single, native=False)
jax_path_batch = functools.partial(fast.rollout_batch, native=False)


@contextlib.contextmanager
def on_the_jax_path():
    """Rollouts traced inside take the JAX path, as with ``UDEJAX_NATIVE=0``
    (what a jitted function traced inside keeps after it)."""
    before = os.environ.get("UDEJAX_NATIVE")
    os.environ["UDEJAX_NATIVE"] = "0"
    native.library.cache_clear()
    try:
        yield
    finally:
        if before is None:
            del os.environ["UDEJAX_NATIVE"]
        else:
            os.environ["UDEJAX_NATIVE"] = before
        native.library.cache_clear()


def kernel_rhs(s, t, y):
    """The fast path's right-hand side at one instant: ``(ẏ, (x, ẋ, f, F, τ))``.

    ``y``: a ``State`` of one scenario ``s``; ``ẏ`` is packed as the kernel
    packs the state, ``(q̇, q̈, ż)`` with ż flattened axis by axis.
    """
    blocks = controller_blocks(s)
    k = constants(s.arm, s.wall, axis_pair(s.Mx0, False), blocks, nominal_model(s, s.model))
    time_terms, layout, _ = fast.time_terms_fn(s)
    terms = fast.rows(layout, *(None if g is None else g[0] for g in time_terms(jnp.array([t]))))
    packed = jnp.concatenate([y.q, y.qdot, y.z.reshape(-1)])
    return rhs(k, terms, packed, sincos(packed))


def time_term_arrays(batch, batched, times):
    """``(shared, per_member)``: the time terms of a ``share_scenarios`` batch
    at ``times: (n_t,)``, those every member shares ``(n_t, rows)`` and the
    others ``(n_t, rows, B)`` (either may be None)."""
    time_terms, _, _ = fast.time_terms_fn(batch, batched)
    return time_terms(jnp.asarray(times))


@contextlib.contextmanager
def batch_chunk(members: int):
    """Within the block, batches run in chunks of at most ``members``
    (``BATCH_CHUNK``), so that a test can cross chunk edges with a few."""
    saved = fast.BATCH_CHUNK
    fast.BATCH_CHUNK = members
    try:
        yield
    finally:
        fast.BATCH_CHUNK = saved
