"""Impedance schedules M_d(t), C_d(t), K_d(t) of the target model (4).

A schedule is a pytree with ``schedule(t)`` returning its value at time
``t`` [s]: a scalar (the same on every axis), a vector ``(n,)`` (a diagonal
matrix, one entry per Cartesian axis) or, for the offline checks of Theorem 1
only, a full symmetric matrix ``(n, n)``. Units are those of the quantity:
kg for M_d, N s/m for C_d, N/m for K_d.

Time derivatives (K̇_d, Ṁ_d, M̈_d, ...) come from forward-mode autodiff of the
schedule in ``t`` (``derivatives``), never from finite differences.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float, pytree_dataclass, static_field


class Schedule:
    """Base class: a time-varying impedance parameter.

    ``schedule(t)``, at a time ``t`` [s] (a scalar), is its value: a scalar,
    ``(m,)`` (one entry per task axis) or, for the offline checks of
    Theorem 1 only, ``(m, m)``, in the unit of the quantity (kg for M_d,
    N s/m for C_d, N/m for K_d).
    """

    def __call__(self, t):  # pragma: no cover - every subclass overrides it
        raise NotImplementedError(type(self).__name__)

    @property
    def shape(self) -> tuple:
        """Shape of one value: ``()``, ``(m,)`` (per task axis) or ``(m, m)``."""
        return jax.eval_shape(self, jnp.zeros(())).shape

    def minimum(self, t_final: float) -> tuple[float, float]:
        """Smallest value (smallest eigenvalue for a matrix) on [0, t_final].

        Returns ``(value, time)``. Needs concrete parameters. The default
        samples a dense grid; subclasses with a closed form override it.
        """
        ts = np.linspace(0.0, float(t_final), 4001)
        return _grid_minimum(self, ts)

    def fastest_period(self) -> float:
        """Shortest period [s] over which the schedule varies (inf if constant).

        Used to size sampling grids: checks take several points per period.
        """
        return float("inf")


def _smallest(values: np.ndarray) -> np.ndarray:
    """Per-time smallest entry (vector) or smallest eigenvalue (matrix)."""
    if values.ndim == 1:
        return values
    if values.ndim == 2:
        return values.min(axis=1)
    return np.linalg.eigvalsh(0.5 * (values + np.swapaxes(values, 1, 2))).min(axis=1)


def _grid_minimum(schedule, ts: np.ndarray) -> tuple[float, float]:
    values = np.asarray(jax.vmap(schedule)(jnp.asarray(ts)))
    worst = _smallest(values)
    i = int(np.argmin(worst))
    return float(worst[i]), float(ts[i])


def derivatives(schedule, t, order: int = 1):
    """Value and time derivatives of ``schedule`` at the time ``t`` [s], a
    scalar, by forward-mode AD.

    Returns a tuple ``(s(t), ṡ(t), ..., s^(order)(t))``, each of the
    schedule's value shape; the k-th entry is in [unit / s^k].
    """
    t = as_float(t)
    out = [schedule(t)]
    f = schedule
    for _ in range(order):
        f = _time_derivative(f)
        out.append(f(t))
    return tuple(out)


def _time_derivative(f):
    def df(t):
        return jax.jvp(f, (t,), (jnp.ones_like(t),))[1]

    return df


@pytree_dataclass
class Constant(Schedule):
    """``s(t) = value``: ``value`` a scalar, ``(m,)`` (one entry per task
    axis) or ``(m, m)``, in the unit of the quantity (kg for M_d, N s/m for
    C_d, N/m for K_d)."""

    value: jax.Array

    def __call__(self, t):
        return self.value + 0.0 * t

    def minimum(self, t_final):
        """``(value, 0.0)``: the smallest entry (smallest eigenvalue for a
        matrix), at any time; t = 0 [s] is reported."""
        v = _smallest(np.asarray(self.value)[None])
        return float(v[0]), 0.0


@pytree_dataclass
class Sinusoid(Schedule):
    """``s(t) = amplitude · sin(frequency · t + phase) + offset``.

    ``frequency`` is angular [rad/s], as the paper writes it: (31) is
    ``sinusoid(10.0, np.pi / 2, 20.0)``. ``amplitude`` and ``offset`` are in
    the unit of the quantity, ``phase`` in [rad]. Each field is a scalar or
    per task axis ``(m,)``.
    """

    amplitude: jax.Array
    frequency: jax.Array
    offset: jax.Array
    phase: jax.Array

    def __call__(self, t):
        return self.amplitude * jnp.sin(self.frequency * t + self.phase) + self.offset

    def minimum(self, t_final):
        """``(offset - |amplitude|, t)``: the lowest value over the axes, which
        every period reaches (whatever ``t_final``), and the first time
        t ≥ 0 [s] at which it is reached."""
        # offset - |amplitude| is reached within every period; the schedule
        # "can reach" it, so we report it rather than the horizon's minimum.
        a = np.abs(np.asarray(self.amplitude))
        b = np.asarray(self.offset)
        w = np.broadcast_to(np.asarray(self.frequency), np.broadcast(a, b).shape)
        p = np.broadcast_to(np.asarray(self.phase), w.shape)
        low = np.broadcast_to(b - a, w.shape)
        i = int(np.argmin(low)) if low.ndim else 0
        low_i, w_i, p_i = low.reshape(-1)[i], w.reshape(-1)[i], p.reshape(-1)[i]
        # First time at which sin(w t + p) reaches -sign(amplitude).
        sign = np.sign(np.broadcast_to(np.asarray(self.amplitude), w.shape).reshape(-1)[i])
        target = -0.5 * np.pi if sign >= 0 else 0.5 * np.pi
        t_at = ((target - p_i) % (2 * np.pi)) / w_i if w_i > 0 else 0.0
        return float(low_i), float(t_at)

    def fastest_period(self):
        """2π / max |frequency| [s]; inf if every frequency is 0."""
        w = np.abs(np.asarray(self.frequency)).max()
        return float(2 * np.pi / w) if w > 0 else float("inf")


@pytree_dataclass
class Sampled(Schedule):
    """A natural cubic spline through user samples ``(times[k], values[k])``.

    ``times: (K,)`` strictly increasing [s]; ``values: (K,)`` or ``(K, m)``,
    in the unit of the quantity. The spline is C², so Ṁ_d and M̈_d exist
    everywhere inside the samples. Before the first or after the last sample
    it holds the end value.
    ``curvature`` holds the spline's second derivatives at the knots; it is
    computed by ``sampled`` and not meant to be set by hand.
    """

    times: jax.Array
    values: jax.Array
    curvature: jax.Array

    def __call__(self, t):
        ts, ys, ms = self.times, self.values, self.curvature
        # Not jnp.clip: its gradient is split in half at a tie, which would
        # halve the derivative at the first and last knot.
        tc = jnp.where(t < ts[0], ts[0], jnp.where(t > ts[-1], ts[-1], t))
        i = jnp.clip(jnp.searchsorted(ts, tc, side="right") - 1, 0, ts.shape[0] - 2)
        t0, t1 = ts[i], ts[i + 1]
        h = t1 - t0
        a, b = t1 - tc, tc - t0
        y0, y1, m0, m1 = ys[i], ys[i + 1], ms[i], ms[i + 1]
        return (
            (m0 * a**3 + m1 * b**3) / (6 * h)
            + (y0 / h - m0 * h / 6) * a
            + (y1 / h - m1 * h / 6) * b
        )

    def minimum(self, t_final):
        """``(value, time [s])``: the smallest value on a grid of 17 points per
        knot interval and 2001 over [0, t_final]."""
        ts = np.asarray(self.times)
        fine = np.linspace(ts[:-1], ts[1:], 17, axis=1).reshape(-1)
        fine = np.concatenate([fine, np.linspace(0.0, float(t_final), 2001)])
        return _grid_minimum(self, np.sort(fine))

    def fastest_period(self):
        """Twice the smallest knot spacing [s]."""
        return float(2 * np.min(np.diff(np.asarray(self.times))))


@pytree_dataclass
class FromFunction(Schedule):
    """A schedule given by a JAX-traceable function ``fn(t) -> value``, of
    the time t [s] (a scalar) to a scalar, ``(m,)`` or ``(m, m)`` value.

    The function is static structure: its internals cannot be vmapped over.
    ``period`` [s] tells checks how finely to sample it (default: 0.1 s).
    """

    fn: Callable = static_field()
    period: float = static_field(default=0.1)

    def __call__(self, t):
        return as_float(self.fn(t))

    def minimum(self, t_final):
        """``(value, time [s])``: the smallest value on a uniform grid over
        [0, t_final], of at least 4001 points and 20 per ``period``."""
        n = max(4001, int(np.ceil(20 * float(t_final) / self.period)) + 1)
        return _grid_minimum(self, np.linspace(0.0, float(t_final), n))

    def fastest_period(self):
        """``period`` [s], as declared."""
        return float(self.period)


def smoothstep(tau):
    """The quintic 10τ³ - 15τ⁴ + 6τ⁵ on τ clipped to [0, 1]: 0 before, 1
    after, and its first and second derivatives 0 at both ends, so a blend
    through it is C²."""
    tau = jnp.where(tau < 0, 0.0, jnp.where(tau > 1, 1.0, tau))
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


@pytree_dataclass
class Blend(Schedule):
    """A C² switch from one schedule to another:
    ``s(t) = before(t) + b((t - start) / duration) · (after(t) - before(t))``
    with ``b`` the quintic ``smoothstep``.

    ``before``, ``after``: schedules of one value shape. ``start`` [s]: when
    the switch begins; ``duration`` [s]: the blend time T_b, > 0. Before
    ``start`` it is ``before``, after ``start + duration`` it is ``after``,
    and Ṁ_d, M̈_d stay continuous through the switch, as Theorem 1 needs.
    """

    before: Schedule
    after: Schedule
    start: jax.Array
    duration: jax.Array

    def __call__(self, t):
        b = smoothstep((t - self.start) / self.duration)
        lo, hi = self.before(t), self.after(t)
        return lo + b * (hi - lo)

    def fastest_period(self):
        """The shortest of ``before``'s, ``after``'s and 2 ``duration`` [s]."""
        # The switch is a half-wave of 2 T_b: a check's grid takes its
        # points per period across it, and the step must resolve it.
        return min(self.before.fastest_period(), self.after.fastest_period(), 2.0 * float(self.duration))


def blend(before, after, start, duration) -> Blend:
    """The C² switch ``Blend`` from ``before`` to ``after``, beginning at
    ``start`` [s] and lasting ``duration`` [s] (> 0)."""
    start, duration = as_float(start), as_float(duration)
    _finite("blend", start=start, duration=duration)
    if not isinstance(duration, jax.core.Tracer) and not float(duration) > 0:
        raise ValueError(f"blend: duration must be > 0 [s], got {float(duration)}")
    if not (isinstance(before, Schedule) and isinstance(after, Schedule)):
        raise ValueError(f"blend: before and after must be schedules, got {type(before).__name__} and "
                         f"{type(after).__name__}")
    return Blend(before, after, start, duration)


def _finite(where: str, **arrays) -> None:
    """Refuse a concrete argument with a non-finite entry, naming it."""
    for name, value in arrays.items():
        if not isinstance(value, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(value))):
            raise ValueError(f"{where}: {name} must be finite, got {np.asarray(value).tolist()}")


def constant(value) -> Constant:
    """A constant schedule: scalar, per task axis ``(m,)`` or matrix ``(m, m)``,
    in the unit of the quantity (kg, N s/m or N/m)."""
    value = as_float(value)
    _finite("constant", value=value)
    return Constant(value)


def sinusoid(amplitude, frequency, offset, phase=0.0) -> Sinusoid:
    """``amplitude · sin(frequency · t + phase) + offset``, frequency in rad/s.

    Every argument is a scalar or per task axis ``(m,)``; they broadcast
    together. ``amplitude`` and ``offset`` are in the unit of the quantity,
    ``phase`` in [rad].
    """
    a, w, b, p = (as_float(v) for v in (amplitude, frequency, offset, phase))
    _finite("sinusoid", amplitude=a, frequency=w, offset=b, phase=p)
    shape = jnp.broadcast_shapes(a.shape, w.shape, b.shape, p.shape)
    if len(shape) > 1:
        raise ValueError(
            f"sinusoid: arguments must be scalars or per-axis vectors, got shape {shape}"
        )
    return Sinusoid(a, w, b, p)


def sampled(times, values) -> Sampled:
    """A C² natural cubic spline through samples.

    ``times: (K,)`` strictly increasing [s], K ≥ 2; ``values: (K,)`` or
    ``(K, m)``, in the unit of the quantity.
    """
    ts = as_float(times)
    ys = as_float(values)
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"sampled: times must have shape (K,) with K >= 2, got {ts.shape}")
    if ys.ndim not in (1, 2) or ys.shape[0] != ts.shape[0]:
        raise ValueError(
            f"sampled: values must have shape (K,) or (K, n) with K = {ts.shape[0]}, "
            f"got {ys.shape}"
        )
    _finite("sampled", times=ts, values=ys)
    if not isinstance(ts, jax.core.Tracer) and not bool(np.all(np.diff(np.asarray(ts)) > 0)):
        raise ValueError("sampled: times must be strictly increasing")
    return Sampled(ts, ys, _natural_spline_curvature(ts, ys))


def _natural_spline_curvature(ts, ys):
    """Second derivatives at the knots of the natural cubic spline."""
    k = ts.shape[0]
    if k == 2:
        return jnp.zeros_like(ys)
    h = jnp.diff(ts)
    slope = jnp.diff(ys, axis=0) / (h[:, None] if ys.ndim == 2 else h)
    rhs = 6.0 * (slope[1:] - slope[:-1])
    n = k - 2
    diag = 2.0 * (h[:-1] + h[1:])
    mat = jnp.diag(diag) + jnp.diag(h[1:-1], 1) + jnp.diag(h[1:-1], -1)
    inner = jnp.linalg.solve(mat, rhs) if n > 0 else rhs
    pad = [(1, 1)] + [(0, 0)] * (ys.ndim - 1)
    return jnp.pad(inner, pad)


def from_function(fn: Callable, period: float = 0.1) -> FromFunction:
    """A schedule from a JAX-traceable ``fn(t) -> value``: t [s] a scalar,
    the value a scalar, ``(m,)`` or ``(m, m)`` in the unit of the quantity.

    ``period`` [s] is the shortest time scale on which ``fn`` varies; checks
    sample at least 20 points per period.
    """
    if not callable(fn):
        raise ValueError("from_function: fn must be callable")
    if not period > 0:
        raise ValueError(f"from_function: period must be > 0, got {period}")
    return FromFunction(fn, float(period))
