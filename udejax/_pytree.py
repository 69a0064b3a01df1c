"""Frozen dataclasses registered as JAX pytrees.

A field is a pytree leaf (traced: vmap and grad reach it) unless it is marked
``static_field()``. Static fields hold structure only: sizes, modes, step
counts, callables. An array in a static field is a bug.
"""

from __future__ import annotations

import dataclasses
import numbers

import jax
import jax.numpy as jnp
import numpy as np


def static_field(**kwargs):
    """A dataclass field that is part of the pytree structure, not a leaf."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and register it as a pytree node."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)

    def replace(self, **changes):
        """A copy with the named fields changed.

        Plain numbers and numpy arrays given for a leaf become JAX float
        arrays, as the constructors make them, so that a changed value does
        not change the abstract signature (and force a recompile).
        """
        changes = {
            k: as_float(v) if k in data and is_plain_number(v) else v for k, v in changes.items()
        }
        return dataclasses.replace(self, **changes)

    if "replace" not in cls.__dict__:
        cls.replace = replace
    return cls


def is_plain_number(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (numbers.Number, np.ndarray, np.generic)):
        return True
    return isinstance(value, (list, tuple)) and all(
        isinstance(v, numbers.Number) and not isinstance(v, bool) for v in value
    )


def short_repr(values) -> str:
    """An array's values for an error message, elided past a few entries."""
    return np.array2string(np.asarray(values), threshold=8, precision=6, separator=", ")


def check_finite_leaves(tree, where: str) -> None:
    """Raise ValueError for a non-finite floating leaf of ``tree``, naming
    it: ``where`` and the leaf's path (``Scenario.Kd`` and ``.frequency``,
    say). A traced leaf has no value to check and is passed over."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if isinstance(leaf, jax.core.Tracer):
            continue
        arr = np.asarray(leaf)
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise ValueError(f"{where}{jax.tree_util.keystr(path)}: must be finite, got {short_repr(arr)}")


def is_concrete(*trees) -> bool:
    """True when every leaf of ``trees`` is a concrete value, not a tracer.

    Value checks run only then; under jit, vmap or grad they are skipped and
    the rollout's ``diverged`` flag covers what they would have caught.
    """
    leaves = jax.tree_util.tree_leaves(trees)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def as_float(value):
    """``value`` as a JAX array of a floating dtype.

    Python numbers and integer arrays become the default float (float64 once
    x64 is on); floating arrays, tracers included, keep their dtype, so a
    float32 scenario stays float32.

    A Python number, or a tuple or list of them, gives the same (immutable)
    array object each time it recurs: scenarios built member by member then
    share every leaf they did not change, and a batch sees that by identity
    instead of comparing 1024 copies of each default.
    """
    if type(value) in (int, float):
        number = (type(value), value)  # 1 and 1.0 apart
    elif type(value) in (tuple, list) and all(type(v) in (int, float) for v in value):
        number = (type(value), tuple((type(v), v) for v in value))
    else:
        return _as_float(value)
    key = (number, jax.config.jax_enable_x64)
    arr = _NUMBERS.get(key)
    if arr is None:
        arr = _as_float(value)
        # Under jit the array is a tracer, which must not outlive its trace.
        if not isinstance(arr, jax.core.Tracer) and len(_NUMBERS) < _MAX_NUMBERS:
            _NUMBERS[key] = arr
    return arr


# as_float's arrays for Python numbers and their tuples and lists, by
# (type and value, x64).
_NUMBERS: dict = {}
_MAX_NUMBERS = 4096


def _as_float(value):
    arr = jnp.asarray(value)
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    return arr


def vary_with(tree, ref):
    """``tree`` with its values unchanged, traced as depending on ``ref``:
    under vmap each leaf is batched wherever a leaf of ``ref`` is, and under
    jvp each inexact leaf has a (zero) tangent wherever one of ``ref`` has.

    For the starting carry of a loop. ``lax.scan`` and ``lax.while_loop``
    find which parts of their carry are batched, and which have tangents,
    by a fixed point: a carry that starts unbatched and comes out of the
    body batched makes them trace the body again, and nested loops
    multiply that (2^depth traces of the innermost body). For a 7-DOF
    arm's forward-mode rollout that was most of a minute of tracing. A
    carry that starts as it will end needs one trace.

    The dependence is an exact zero, 0 · (each inexact leaf of ``ref``,
    non-finite entries replaced by 0), added to float leaves, to integer
    ones as an integer and or-ed into boolean ones.
    """
    leaves = [v for v in jax.tree_util.tree_leaves(ref) if jnp.issubdtype(jnp.result_type(v), jnp.inexact)]
    if not leaves:
        return tree
    zero = sum(jnp.sum(0.0 * jnp.where(jnp.isfinite(v), v, 0.0)) for v in leaves)

    def seed(a):
        a = jnp.asarray(a)
        if a.dtype == bool:
            return a | (zero != 0)
        if jnp.issubdtype(a.dtype, jnp.integer):
            return a + zero.astype(a.dtype)
        return a + zero.astype(a.dtype)

    return jax.tree_util.tree_map(seed, tree)
