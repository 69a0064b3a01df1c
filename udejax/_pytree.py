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
