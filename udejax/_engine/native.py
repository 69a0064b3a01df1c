"""The native rollout: the fast path's closed loop in C++, called through XLA's FFI.

``native/rollout.cc`` steps the same closed loop as ``kernel`` and
``events`` (RK4 with the sin/cos shift, contact switches located and the
step split there, the health test, the records), the members in vectors of
one hardware register (eight doubles with AVX-512, four without).
``pip install -e .`` builds it (``setup.py``); where no compiler was
found, every rollout takes the JAX path instead, after one warning, and
with ``UDEJAX_NATIVE=0`` set, silently.

What it covers: Table I's ``Arm`` against the paper's ``Wall``, the
circle (28) as reference, constant, sinusoidal and spline schedules, any
filter up to ``NMAX`` states per axis, both feedback laws and the
computed-torque baseline, float64, on a CPU. Everything else (sampled-data
control, MJCF arms, ``from_function`` schedules, float32, accelerators)
keeps the JAX path; ``supports`` says which.

Under transformations:

- ``jax.vmap``: the call's leading axes are members (``broadcast_all``).
- ``jax.jvp``: ``udejax_rollout_jvp``, the same source with dual numbers,
  one tangent direction per member (the jvp rule in ``rules`` and
  ``forward_gradient`` seed one direction per member). The switching time
  is differentiated implicitly, as ``events.locate`` does.
- a second derivative (the jvp of that tangent): the JAX path's
  ``jvp(jvp(...))``, which differentiates as any JAX code.
- reverse mode: not here. The kernel's tangent cannot be transposed, so
  ``simulate`` and ``run_batch`` reach it through ``rules``, whose jvp
  rule transposes a contraction with forward columns, or takes the JAX
  path when there are too many of them.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._scenario import Scenario
from ..schedules import Circle, Constant, Sampled, Sinusoid
from .kernel import arm_constants, in_kernel
from .loop import Trajectory, controller_blocks, nominal_model, packed_initial_state

# Largest controller order per axis that the C++ source is instantiated for.
NMAX = 6
# The layout of a member's row, as rollout.cc's udejax_native_version gives it.
_VERSION = 2
_KINDS = {Constant: 0, Sinusoid: 1, Sampled: 2}
# Where ``pip install -e .`` puts the built library (setup.py).
LIBRARY_DIR = os.path.dirname(os.path.abspath(__file__))


def built_library_path(folder: str = LIBRARY_DIR) -> str | None:
    """The path of the library ``pip install -e .`` built into ``folder``, or None."""
    found = sorted(glob.glob(os.path.join(folder, "_native_rollout*.so")))
    return found[0] if found else None


@functools.lru_cache(maxsize=None)
def library(folder: str = LIBRARY_DIR):
    """The built library in ``folder``, registered with XLA, or None (with
    why, once per folder). ``UDEJAX_NATIVE=0`` gives None, silently; the
    answer is cached, so a change to it counts after ``library.cache_clear()``."""
    if os.environ.get("UDEJAX_NATIVE", "1") == "0":
        return None
    path = built_library_path(folder)
    if path is None:
        warnings.warn(
            "udejax: the native rollout was not built (no C++ compiler at install time?); rollouts take "
            "the JAX path, several times slower on a CPU. Reinstall with g++ on the PATH "
            "(pip install -e .) to build it.", RuntimeWarning, stacklevel=3)
        return None
    lib = ctypes.cdll.LoadLibrary(path)
    if lib.udejax_native_version() != _VERSION:
        warnings.warn(f"udejax: the native rollout in {path} is of another version; rebuild it "
                      "(pip install -e .). Rollouts take the JAX path.", RuntimeWarning, stacklevel=3)
        return None
    for name in ("udejax_rollout", "udejax_rollout_jvp"):
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
    return lib


def available() -> bool:
    """Whether the native rollout is built and enabled (``UDEJAX_NATIVE``)."""
    return library() is not None




def supports(s: Scenario, flags=None) -> bool:
    """Whether the native rollout models ``s`` (see the module's docstring);
    False also where it is not built or the default device is not a CPU.
    ``flags``: as in ``rollout``.

    Where it models ``s`` it is the faster path at every batch size
    measured (B = 1 to 4096 with vectors of eight, AVX-512; B = 12 to 1024
    with vectors of four, the kernel and XLA both limited to AVX2 on the
    same machine: 0.22x-0.85x the JAX path's time), so the size does not
    enter."""
    if s.sampling is not None or not in_kernel(s) or type(s.reference) is not Circle:
        return False
    if any(type(getattr(s, name)) not in _KINDS for name in ("Md", "Cd", "Kd")):
        return False
    if any(jnp.result_type(v) != jnp.float64 for v in jax.tree_util.tree_leaves(s)
           if jnp.issubdtype(jnp.result_type(v), jnp.inexact)):
        return False
    n = 0 if s.controller == "computed_torque" else _order(_member(s, flags))
    if n > NMAX or (n == 0 and s.controller != "computed_torque"):
        return False
    return jax.default_backend() == "cpu" and available()


def _order(s):
    return jax.eval_shape(controller_blocks, s).A.shape[0]


def _member(s: Scenario, flags) -> Scenario:
    """One member of ``s`` in shape only (its batched leaves as
    ShapeDtypeStructs without the batch axis): what the static layout reads."""
    if flags is None:
        return s
    leaves, treedef = jax.tree_util.tree_flatten(s)
    return treedef.unflatten([jax.ShapeDtypeStruct(jnp.shape(v)[1:], jnp.result_type(v)) if f else v
                              for v, f in zip(leaves, flags)])


# ------------------------------------------------------------------ packing


def _axes(v):
    """A per-axis pair of a schedule parameter: (2,) from () or (2,)."""
    return jnp.broadcast_to(v, (2,))


def _schedule_row(sched):
    if isinstance(sched, Constant):
        return [_axes(sched.value)]
    if isinstance(sched, Sinusoid):
        return [_axes(sched.amplitude), _axes(sched.frequency), _axes(sched.offset), _axes(sched.phase)]
    k = sched.times.shape[0]
    per_axis = lambda v: jnp.broadcast_to(v.reshape(k, -1), (k, 2)).T.reshape(-1)  # noqa: E731
    return [sched.times, per_axis(sched.values), per_axis(sched.curvature)]


def pack(s: Scenario):
    """One member's inputs as one row ``(p,)`` in rollout.cc's layout."""
    blocks = controller_blocks(s)
    arm_parts = _arm_row(s.arm)
    wall = s.wall
    parts = [arm_parts, jnp.stack([wall.position, wall.stiffness, wall.damping, wall.friction,
                                   1 / wall.slip_velocity]),
             _axes(s.Mx0), blocks.A.reshape(-1), blocks.B.reshape(-1), blocks.C, blocks.D]
    model = nominal_model(s, s.model)
    if model is not None:
        parts.append(_arm_row(model))
    parts.append(packed_initial_state(s))
    ref = s.reference
    parts.append(jnp.concatenate([ref.center, jnp.stack([ref.radius, ref.frequency])]))
    for name in ("Md", "Cd", "Kd"):
        parts.extend(_schedule_row(getattr(s, name)))
    return jnp.concatenate([jnp.ravel(jnp.asarray(p, jnp.float64)) for p in parts])


def _arm_row(arm):
    k = arm_constants(arm)
    return jnp.stack([k.l1, k.l2, k.m11_0, k.m22, k.h0, k.g1, k.g2, k.b[0], k.b[1]])


def _layout(s: Scenario, p: int):
    """The static integers rollout.cc reads: n, m, controller, each
    schedule's kind and knots, blocks, stride, the row's length."""
    blocks = jax.eval_shape(controller_blocks, s)
    n, m = blocks.B.shape
    out = [n, m, int(s.controller == "computed_torque")]
    for name in ("Md", "Cd", "Kd"):
        sched = getattr(s, name)
        out += [_KINDS[type(sched)], sched.times.shape[0] if isinstance(sched, Sampled) else 0]
    out += [s.n_steps // s.record_every, s.record_every, p]
    return np.asarray(out, np.int64)


def _rows(s: Scenario, flags):
    """``(B, p)``: every member's row (``flags``: None for one scenario, else
    one bool per leaf, True where the leaf carries a leading batch axis)."""
    if flags is None:
        return pack(s)[None]
    treedef = jax.tree_util.tree_structure(s)
    axes = treedef.unflatten([0 if f else None for f in flags])
    return jax.vmap(pack, in_axes=(axes,))(s)


# The Trajectory's fields that rollout.cc writes, in its order, between t
# and the diverged flag (as 1.0 / 0.0): each is one result buffer, so that
# the outputs reach the caller as written, without a copy.
_FIELDS = ("q", "qdot", "x", "xdot", "xd", "xd_dot", "e", "f", "F", "tau", "z")


def _out_shapes(s: Scenario, rows):
    """``(t, *fields, bad)``: t (B, N) [s], each field (B, N, 2), z (B, N, 2, n), bad (B,)."""
    n = _order(s)
    n_rec = s.n_steps // s.record_every + 1
    lead = rows.shape[:-1]
    shape = lambda *tail: jax.ShapeDtypeStruct(lead + tail, jnp.float64)  # noqa: E731
    fields = tuple(shape(n_rec, 2, n) if name == "z" else shape(n_rec, 2) for name in _FIELDS)
    return shape(n_rec), fields, shape()


# ``s`` in _layout, _out_shapes, _call and _call_jvp is one member
# (``_member``): they read its shapes and static fields only. Both calls
# return ``(t, fields, bad)``, and _call_jvp the fields' tangents too.


def _call(s: Scenario, rows):
    t, fields, bad = _out_shapes(s, rows)
    fn = jax.ffi.ffi_call("udejax_rollout", (t, *fields, bad), vmap_method="broadcast_all")
    out = fn(rows, layout=_layout(s, rows.shape[-1]), dt=np.float64(s.dt))
    return out[0], tuple(out[1:-1]), out[-1]


def _call_jvp(s: Scenario, rows, d_rows):
    t, fields, bad = _out_shapes(s, rows)
    fn = jax.ffi.ffi_call("udejax_rollout_jvp", (t, *fields, *fields, bad), vmap_method="broadcast_all")
    out = fn(rows, d_rows, layout=_layout(s, rows.shape[-1]), dt=np.float64(s.dt))
    n = len(_FIELDS)
    return out[0], tuple(out[1:1 + n]), tuple(out[1 + n:1 + 2 * n]), out[-1]


# -------------------------------------------------------- outputs and rules
#
# The rules below hand a derivative to the JAX path, whose batched
# Trajectory converts to the kernel's outputs with ``_outputs``.


def _outputs(traj: Trajectory):
    """A batched Trajectory ``(B, N, ...)`` as the kernel's ``(t, fields, bad)``."""
    t = jnp.broadcast_to(traj.t, traj.q.shape[:-1])
    return t, tuple(getattr(traj, name) for name in _FIELDS), traj.diverged.astype(jnp.float64)


def _trajectory(t, fields, bad, single: bool) -> Trajectory:
    traj = Trajectory(t=t, diverged=bad > 0.5, **dict(zip(_FIELDS, fields)))
    return jax.tree_util.tree_map(lambda v: v[0], traj) if single else traj


def _fallback_outputs(fallback, flags, s):
    traj = fallback(flags, s)
    if flags is None:
        traj = jax.tree_util.tree_map(lambda v: v[None], traj)
    return _outputs(traj)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _tangent(fallback, flags, s, ds):
    """``(t, fields, d fields, bad)`` of the rollout of ``s`` along ``ds``."""
    rows, d_rows = jax.jvp(lambda v: _rows(v, flags), (s,), (ds,))
    return _call_jvp(_member(s, flags), rows, d_rows)


def _second_order(fallback, flags, primals, tangents):
    # The jvp of (s, ds) -> (t, fields, d fields, bad): through the JAX
    # path, which differentiates as any JAX code does.
    def first(s, ds):
        (t, fields, bad), (_, d_fields, _) = jax.jvp(lambda v: _fallback_outputs(fallback, flags, v), (s,), (ds,))
        return t, fields, d_fields, bad

    return jax.jvp(first, primals, tangents)


_tangent.defjvp(_second_order)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _primal(fallback, flags, s):
    return _call(_member(s, flags), _rows(s, flags))


@_primal.defjvp
def _primal_jvp(fallback, flags, primals, tangents):
    # Forward mode only: the tangent comes from the dual kernel, which JAX
    # cannot transpose. Reverse mode reaches the rollout through ``rules``,
    # whose jvp rule pushes unit tangents forward (here) and transposes the
    # contraction with them, or takes the JAX path.
    t, fields, d_fields, bad = _tangent(fallback, flags, *primals, *tangents)
    return (t, fields, bad), (jnp.zeros_like(t), d_fields, jnp.zeros_like(bad))


def rollout(s: Scenario, flags, fallback) -> Trajectory:
    """The rollout of ``s`` through the native kernel.

    ``flags``: None for one scenario, else a tuple of one bool per leaf of
    ``s``, True where the leaf carries a leading batch axis. ``fallback``:
    ``fallback(flags, s)`` gives the same rollout through the JAX path (a
    module-level function, hashed by identity), for the derivatives that
    the kernel does not compute itself.
    """
    t, fields, bad = _primal(fallback, flags, s)
    return _trajectory(t, fields, bad, single=flags is None)
