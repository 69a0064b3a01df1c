"""Theorem 1 as a program: an offline stability certificate and a penalty.

With ``C_o = Ṁ_d/2`` (its skew part adds nothing to a quadratic form), the
proof of Theorem 1 needs a constant ``α > 0`` such that at every time t of
the horizon (docs/stability.md)

- P1(t) = C_d − α M_d − Ṁ_d/2                    ⪰ 0   (condition 1)
- P2(t) = α K_d − K̇_d/2 − α Ċ_d/2 + α M̈_d/2      ⪰ 0   (condition 2, Ċ_o = M̈_d/2)
- β(t)  = K_d + α C_d − α² M_d − α Ṁ_d            ≻ 0   ((19), so that V in (18) is
  positive definite)

P1 and P2 are affine in α, and β is concave in α since M_d ≻ 0. The smallest
eigenvalue is concave and monotone in the Loewner order, so each
``λ_min(P(α, t))`` is a concave function of α, also for full matrices. Every
per-time feasible set is therefore an interval, so is their intersection, and
the worst-case margin over the horizon is concave in α: it has one maximum,
which a golden-section search finds.

Margins are made dimensionless by per-time scales that do not depend on α,
which keeps them concave: P1 in units of C_d, β in units of K_d, and P2 in
units of K_d C_d / M_d, i.e. α K_d at the α = C_d/M_d where P1 closes for a
constant schedule. (Per axis for diagonal schedules; for full matrices each
scale is the mean eigenvalue, trace/n.) For constant schedules the best α is
then C_d/(2 M_d), the middle of the P1 interval, with margin 1/2.

``check_stability`` needs concrete schedules and uses numpy.
``stability_penalty`` and ``alpha_interval`` are pure JAX: they work under
``jit``, ``vmap`` and ``grad``. Time is on axis 0 throughout.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float, check_finite_leaves, is_concrete
from ..schedules import Schedule, derivatives

CONDITIONS = ("P1", "P2", "beta")
_FORMULAS = {
    "P1": "C_d - a M_d - dM_d/2",
    "P2": "a K_d - dK_d/2 - a dC_d/2 + a ddM_d/2",
    "beta": "K_d + a C_d - a^2 M_d - a dM_d",
}
_UNITS = {"P1": "N s/m", "P2": "N/(m s)", "beta": "N/m"}
_NO_BOUND = "alpha > 0"  # the lower end is the theorem's own α > 0


class _Coef(NamedTuple):
    """Schedules and their time derivatives on a time grid, time on axis 0.

    Each field is ``(N, n)`` (diagonal) or ``(N, n, n)`` (full matrices).
    """

    M: jax.Array  # M_d [kg]
    dM: jax.Array  # Ṁ_d [kg/s]
    ddM: jax.Array  # M̈_d [kg/s²]
    C: jax.Array  # C_d [N s/m]
    dC: jax.Array  # Ċ_d [N/m]
    K: jax.Array  # K_d [N/m]
    dK: jax.Array  # K̇_d [N/(m s)]


# ---------------------------------------------------------------------------
# Layout, coefficients and the three conditions (shared by every entry point)
# ---------------------------------------------------------------------------


def layout(Md, Cd, Kd) -> tuple[int, bool]:
    """``(n, matrix)``: the number of axes and whether any schedule is a full matrix."""
    n, matrix = None, False
    for name, schedule in (("Md", Md), ("Cd", Cd), ("Kd", Kd)):
        if not isinstance(schedule, Schedule):
            raise ValueError(f"{name} must be a Schedule (constant, sinusoid, sampled, "
                             f"from_function), got {type(schedule).__name__}")
        try:
            shape = jax.eval_shape(schedule, jnp.zeros(())).shape
        except Exception as err:  # a schedule that cannot be traced at a scalar t
            raise ValueError(f"{name}: cannot evaluate {name}(t) at a scalar t: {err}") from err
        if len(shape) > 2 or (len(shape) == 2 and shape[0] != shape[1]):
            raise ValueError(
                f"{name}(t) must be a scalar, a per-axis vector (n,) or a square matrix "
                f"(n, n), got shape {shape}"
            )
        if shape:
            if n is not None and shape[0] != n:
                raise ValueError(f"{name}(t) has {shape[0]} axes but an earlier schedule has {n}")
            n, matrix = shape[0], matrix or len(shape) == 2
    return (1 if n is None else n), matrix


def canonical(value, n: int, matrix: bool):
    """A schedule value as ``(n,)`` (diagonal) or ``(n, n)`` (full matrix)."""
    if not matrix:
        return jnp.broadcast_to(value, (n,))
    if value.ndim == 0:
        return value * jnp.eye(n, dtype=value.dtype)
    if value.ndim == 1:
        return jnp.diag(value)
    return value


def _coefficients(Md, Cd, Kd, ts) -> _Coef:
    """M_d, Ṁ_d, M̈_d, C_d, Ċ_d, K_d, K̇_d at ``ts: (N,)`` [s], by forward-mode AD."""
    n, matrix = layout(Md, Cd, Kd)

    def at(t):
        m = derivatives(Md, t, 2)
        c = derivatives(Cd, t, 1)
        k = derivatives(Kd, t, 1)
        return _Coef(*(canonical(v, n, matrix) for v in (*m, *c, *k)))

    return jax.vmap(at)(as_float(ts))


_coefficients_jit = jax.jit(_coefficients)
_CHUNK = 1024  # times per call of _coefficients_jit in coefficients_at


def coefficients_at(Md, Cd, Kd, ts: np.ndarray) -> _Coef:
    """``_coefficients`` at concrete ``ts: (N,)`` [s], as float64 numpy arrays.

    Fixed-size chunks: one compilation per set of schedules, whatever N.
    """
    n_ts = len(ts)
    padded = np.pad(ts, (0, -n_ts % _CHUNK), mode="edge").reshape(-1, _CHUNK)
    parts = [_coefficients_jit(Md, Cd, Kd, jnp.asarray(chunk)) for chunk in padded]
    return _Coef(*(np.concatenate([np.asarray(p[i], dtype=np.float64) for p in parts])[:n_ts]
                   for i in range(len(_Coef._fields))))


def _polynomials(c: _Coef):
    """Each condition as a polynomial in α: ``P(α) = q0 + α q1 + α² q2``.

    Returns ``((q0, q1, q2) of P1, of P2, of β)``; each ``q`` has the shape
    of ``c.M`` (or is the scalar 0).
    """
    p1 = (c.C - 0.5 * c.dM, -c.M, 0.0)  # condition 1: C_d − α M_d − C_o, C_o = Ṁ_d/2
    p2 = (-0.5 * c.dK, c.K - 0.5 * c.dC + 0.5 * c.ddM, 0.0)  # condition 2, Ċ_o = M̈_d/2
    beta = (c.K, c.C - c.dM, -c.M)  # (19): K_d + α C_d − α² M_d − 2α C_o
    return p1, p2, beta


def _conditions(c: _Coef, alpha):
    """P1, P2 and β of Theorem 1 at ``alpha`` [1/s], each of the shape of ``c.M``."""
    return tuple(q0 + alpha * q1 + alpha**2 * q2 for q0, q1, q2 in _polynomials(c))


def _magnitudes(c: _Coef, matrix: bool, xp):
    """Per-time sizes of M_d, C_d, K_d: the values themselves ``(N, n)`` for
    diagonal schedules, the mean eigenvalue (trace/n) ``(N, 1)`` for matrices."""
    if not matrix:
        return c.M, c.C, c.K
    n = c.M.shape[-1]
    return tuple(xp.trace(x, axis1=-2, axis2=-1)[..., None] / n for x in (c.M, c.C, c.K))


def _scales(c: _Coef, matrix: bool, xp):
    """Scales of P1, P2, β (module docstring): C_d, K_d C_d/M_d, K_d."""
    m, cd, k = _magnitudes(c, matrix, xp)
    return cd, k * cd / m, k


def _diag_bounds(c: _Coef, xp):
    """Per (t, axis) bounds on α from the scalar inequalities of diagonal schedules.

    Returns ``lower: (N, n)`` (from P2) and ``upper: (3, N, n)`` (from P1, P2,
    β); α is feasible at (t, axis) iff lower ≤ α ≤ upper (β's bound strict).
    ±inf stands for "no bound" and "no α at all".
    """
    inf = xp.inf
    (a1, minus_m, _), (minus_h, g, _), (k, b, _) = _polynomials(c)
    m = -minus_m
    upper1 = a1 / m  # P1: α M_d ≤ C_d − Ṁ_d/2, M_d > 0
    h = -minus_h  # P2 = α g − h
    g_safe = xp.where(g == 0, 1.0, g)
    lower2 = xp.where(g > 0, h / g_safe, -inf)
    upper2 = xp.where(g < 0, h / g_safe, xp.where((g == 0) & (h > 0), -inf, inf))
    # β = K + b α − M α² > 0 between its roots; K > 0 puts the smaller root
    # below 0, so only the larger one bounds α. Written without cancellation.
    root = xp.sqrt(b * b + 4.0 * m * k)
    upper3 = xp.where(b >= 0, (b + root) / (2.0 * m), 2.0 * k / (root - xp.minimum(b, 0.0)))
    return lower2, xp.stack([upper1, upper2, upper3])


# ---------------------------------------------------------------------------
# Traceable entry points
# ---------------------------------------------------------------------------


def alpha_interval(Md, Cd, Kd, ts):
    """The feasible α interval of Theorem 1 on the sample times ``ts``.

    ``Md, Cd, Kd``: scalar or per-axis (diagonal) schedules; ``ts: (N,)`` [s].
    Returns ``(alpha_min, alpha_max)`` [1/s], scalars: Theorem 1's conditions
    hold at every sample for ``alpha_min ≤ α ≤ alpha_max`` (empty when
    ``alpha_min ≥ alpha_max``). Pure JAX: works under ``jit`` and ``vmap``.
    It only samples ``ts``; ``check_stability`` also refines between samples.
    """
    _, matrix = layout(Md, Cd, Kd)
    if matrix:
        raise ValueError("alpha_interval: Md, Cd, Kd must be scalar or diagonal; "
                         "use check_stability for full matrices")
    _check_times(ts)
    return _alpha_interval(Md, Cd, Kd, as_float(ts))


@jax.jit
def _alpha_interval(Md, Cd, Kd, ts):
    lower, upper = _diag_bounds(_coefficients(Md, Cd, Kd, ts), jnp)
    return jnp.maximum(0.0, jnp.max(lower)), jnp.min(upper)


def stability_penalty(Md, Cd, Kd, alpha, ts, *, margin: float = 0.01):
    """A smooth penalty that is 0 where Theorem 1 holds with a relative ``margin``.

    ``Md, Cd, Kd``: schedules (scalar, per-axis or full symmetric matrices);
    ``alpha``: scalar [1/s]; ``ts: (N,)`` sample times [s]; ``margin``:
    dimensionless, in the units of the module docstring (P1 / C_d, β / K_d,
    P2 M_d / (K_d C_d)).

    Returns a scalar, dimensionless::

        sum over P1, P2, β of  mean over ts of  sum over eigenvalues λ of
            relu(margin − λ / scale)²

    It is exactly 0 when every condition clears ``margin`` at every sample,
    and grows quadratically with the depth of a violation and linearly with
    its duration. C¹ in the schedules' parameters and ``alpha``; works under
    ``jit``, ``vmap`` and ``grad``. For matrices it sums over all
    eigenvalues, a spectral function that stays smooth where eigenvalues cross.
    """
    _, matrix = layout(Md, Cd, Kd)
    _check_times(ts)
    if jnp.shape(alpha) != ():
        raise ValueError(f"alpha must be a scalar, got shape {jnp.shape(alpha)}")
    if is_concrete(alpha) and not float(alpha) > 0:
        raise ValueError(f"alpha must be > 0, got {float(alpha)}")
    return _penalty(Md, Cd, Kd, as_float(alpha), as_float(ts), as_float(margin), matrix)


@functools.partial(jax.jit, static_argnums=6)
def _penalty(Md, Cd, Kd, alpha, ts, margin, matrix):
    c = _coefficients(Md, Cd, Kd, ts)
    total = 0.0
    for p, scale in zip(_conditions(c, alpha), _scales(c, matrix, jnp)):
        lam = jnp.linalg.eigvalsh(p) if matrix else p
        total = total + jnp.mean(jnp.sum(jax.nn.relu(margin - lam / scale) ** 2, axis=-1))
    return total


def _check_times(ts):
    shape = jnp.shape(ts)
    if len(shape) != 1 or shape[0] < 1:
        raise ValueError(f"ts must have shape (N,) with N >= 1, got {shape}")


# ---------------------------------------------------------------------------
# The offline certificate
# ---------------------------------------------------------------------------


def stability_times(Md, Cd, Kd, t_final: float, *, points_per_period: int = 32,
                    min_points: int = 2001, max_points: int = 2_000_000) -> np.ndarray:
    """The uniform time grid on which ``check_stability`` samples the conditions.

    Rule: spacing at most ``fastest_period / points_per_period``, where
    ``fastest_period`` [s] is the shortest ``Schedule.fastest_period()`` of
    the three (a sinusoid's period, twice a spline's smallest knot spacing, a
    ``from_function`` schedule's declared period), and at least
    ``min_points`` points on [0, t_final]. Returns ``(N,)`` [s], both ends
    included. Raises ValueError if that would exceed ``max_points``.
    """
    t_final = check_t_final(t_final)
    if not points_per_period >= 4:
        raise ValueError(f"points_per_period must be >= 4, got {points_per_period}")
    layout(Md, Cd, Kd)  # each a Schedule, named if not
    fastest = min(float(s.fastest_period()) for s in (Md, Cd, Kd))
    intervals = max(min_points - 1, 1)
    if math.isfinite(fastest):
        intervals = max(intervals, math.ceil(points_per_period * t_final / fastest))
    if intervals + 1 > max_points:
        raise ValueError(
            f"points_per_period: resolving a period of {fastest:.3g} s on [0, {t_final:g}] s "
            f"needs {intervals + 1} times, more than max_points = {max_points}"
        )
    return np.linspace(0.0, t_final, intervals + 1)


def check_finite_schedules(Md, Cd, Kd) -> None:
    """Raise ValueError, naming the schedule and its leaf, for a non-finite
    parameter of concrete ``Md``, ``Cd`` or ``Kd``: an inf frequency would
    otherwise size a grid of no points, or a NaN one report NaN bounds."""
    for name, schedule in (("Md", Md), ("Cd", Cd), ("Kd", Kd)):
        check_finite_leaves(schedule, name)


def check_t_final(t_final) -> float:
    try:
        t_final = float(t_final)
    except (TypeError, ValueError) as err:
        raise ValueError(f"t_final must be a number, got {t_final!r}") from err
    if not (t_final > 0 and math.isfinite(t_final)):
        raise ValueError(f"t_final must be finite and > 0, got {t_final}")
    return t_final


@dataclasses.dataclass(frozen=True)
class WorstPoint:
    """Where one condition is closest to failing (or fails most), at ``alpha_best``.

    ``time`` [s]; ``value``: its smallest eigenvalue there, in the condition's
    unit (P1 N s/m, P2 N/(m s), β N/m); ``relative``: ``value`` over its scale
    (dimensionless); ``axis``: the Cartesian axis for diagonal schedules,
    None for scalar or full-matrix ones.
    """

    condition: str
    time: float
    value: float
    relative: float
    axis: int | None


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """The result of ``check_stability``: Theorem 1 checked on [0, t_final].

    - ``feasible``: some α > 0 satisfies P1, P2 and β at every checked time.
    - ``alpha_min``, ``alpha_max`` [1/s]: the conditions need
      ``alpha_min ≤ α ≤ alpha_max`` (``alpha_min = 0`` means only α > 0).
      For diagonal schedules these are the bounds that the scalar
      inequalities give even when they cross (``alpha_min ≥ alpha_max``: no
      α works); for full matrices they are NaN when no α works.
    - ``alpha_min_by``, ``alpha_max_by``: the condition that sets each end
      (``"alpha > 0"`` for the lower end when nothing else bounds it), at
      time ``alpha_min_time``, ``alpha_max_time`` [s] (NaN when none).
    - ``alpha_best`` [1/s]: the α with the largest worst-case relative margin
      (the least violating α when infeasible); ``margin``: that margin.
    - ``p1``, ``p2``, ``beta``: each condition's ``WorstPoint`` at ``alpha_best``.
    - ``t_final`` [s], ``num_times`` (grid size), ``dt`` [s] (grid spacing),
      ``num_refined`` (extra times found between grid points).
    """

    feasible: bool
    alpha_min: float
    alpha_max: float
    alpha_min_by: str
    alpha_min_time: float
    alpha_max_by: str
    alpha_max_time: float
    alpha_best: float
    margin: float
    p1: WorstPoint
    p2: WorstPoint
    beta: WorstPoint
    t_final: float
    num_times: int
    dt: float
    num_refined: int

    @property
    def worst(self) -> WorstPoint:
        """The condition with the smallest relative margin at ``alpha_best``."""
        return min((self.p1, self.p2, self.beta), key=lambda w: w.relative)

    def __str__(self) -> str:
        head = (f"Theorem 1 on [0, {self.t_final:g}] s ({self.num_times} times, "
                f"dt = {self.dt:.3g} s, {self.num_refined} refined): ")
        lines = []
        if self.feasible:
            bracket = "(" if self.alpha_min_by == _NO_BOUND else "["
            lo = f"{bracket}{self.alpha_min:.4g}"
            lines.append(head + f"STABLE for alpha in {lo}, {self.alpha_max:.4g}] 1/s")
            lines.append(f"  lower end set by {_where(self.alpha_min_by, self.alpha_min_time)}, "
                         f"upper end by {_where(self.alpha_max_by, self.alpha_max_time)}")
            lines.append(f"  best alpha = {self.alpha_best:.4g} 1/s, worst relative margin "
                         f"{self.margin:.3g} ({self.worst.condition})")
        else:
            lines.append(head + "NOT COVERED: no alpha > 0 satisfies Theorem 1")
            lines.append("  " + self._why())
            w = self.worst
            lines.append(
                f"  at the least violating alpha = {self.alpha_best:.4g} 1/s, {w.condition} "
                f"fails at t = {w.time:.4g} s{_axis(w.axis)} by {-w.value:.4g} "
                f"{_UNITS[w.condition]} (relative margin {w.relative:.3g})"
            )
        for w in (self.p1, self.p2, self.beta):
            lines.append(
                f"    {w.condition:<4} = {_FORMULAS[w.condition]:<38} min {w.value:>11.4g} "
                f"{_UNITS[w.condition]:<7} (rel {w.relative:>8.3g}) at t = {w.time:.4g} s"
                f"{_axis(w.axis)}"
            )
        return "\n".join(lines)

    def _why(self) -> str:
        if math.isnan(self.alpha_max):
            return "(full matrices: the worst condition at the best alpha is shown below)"
        if self.alpha_max <= 0:
            return (f"{self.alpha_max_by} fails for every alpha > 0: it needs alpha <= "
                    f"{self.alpha_max:.4g} 1/s at t = {self.alpha_max_time:.4g} s")
        return (f"{self.alpha_min_by} needs alpha >= {self.alpha_min:.4g} 1/s "
                f"(t = {self.alpha_min_time:.4g} s) but {self.alpha_max_by} needs alpha <= "
                f"{self.alpha_max:.4g} 1/s (t = {self.alpha_max_time:.4g} s)")


def _where(condition: str, time: float) -> str:
    return condition if math.isnan(time) else f"{condition} at t = {time:.4g} s"


def _axis(axis) -> str:
    return "" if axis is None else f", axis {axis}"


def check_stability(Md, Cd, Kd, t_final: float, *, points_per_period: int = 32,
                    min_points: int = 2001) -> StabilityReport:
    """Check Theorem 1 offline for impedance schedules on [0, t_final].

    ``Md, Cd, Kd``: concrete schedules of the package (scalar, per task axis
    ``(m,)`` or full symmetric ``(m, m)``), in kg, N s/m, N/m; ``t_final``
    [s]. Time derivatives, M̈_d included, come from autodiff.

    Method: the conditions are sampled on ``stability_times`` (see its rule:
    at least ``points_per_period`` per period of the fastest schedule). Then,
    around the 4 worst grid points of each quantity (the α bounds, each
    condition at the best α), a zooming search over the two adjacent grid
    intervals finds the worst time between samples, and those times join
    the grid. For diagonal schedules the α interval comes from the
    scalar inequalities per axis and time; for full matrices, from bisection
    on the worst smallest eigenvalue, which is concave in α. ``alpha_best``
    maximizes the worst relative margin (concave) by golden section.

    Raises ValueError for bad input: ``t_final <= 0``, wrong shapes, a
    non-finite schedule parameter, a schedule that is not symmetric
    positive definite on the grid, or non-concrete (traced) schedules.
    """
    t_final = check_t_final(t_final)
    n, matrix = layout(Md, Cd, Kd)
    if not is_concrete(Md, Cd, Kd):
        raise ValueError("check_stability needs concrete schedules; under jit, vmap or grad "
                         "use stability_penalty or alpha_interval")
    check_finite_schedules(Md, Cd, Kd)  # before their periods size the grid
    grid = stability_times(Md, Cd, Kd, t_final, points_per_period=points_per_period,
                           min_points=min_points)

    coef_at = functools.partial(coefficients_at, Md, Cd, Kd)
    c = coef_at(grid)
    _validate(c, grid, matrix)
    study = _Study(matrix, coef_at)

    # Pass 1 on the grid, then refine every quantity between grid points.
    best = study.best_alpha(c)
    # A schedule that reaches 0 between grid samples (C_d = 1 - sin t at
    # π/2) divides by zero where the refinement finds it; _validate below
    # refuses it at those times.
    with np.errstate(divide="ignore", invalid="ignore"):
        extra = [refine_minimum(grid, f) for f in study.margin_functions(c, best)]
        if matrix:
            for end in study.matrix_interval(c, best)[:2]:
                if math.isfinite(end) and end > 0:
                    extra += [refine_minimum(grid, f) for f in study.margin_functions(c, end)]
        else:
            extra += [refine_minimum(grid, f) for f in study.bound_functions(c)]
    t_extra = np.unique(np.concatenate(extra))
    if t_extra.size:
        c = _Coef(*(np.concatenate([a, b]) for a, b in zip(c, coef_at(t_extra))))
    ts = np.concatenate([grid, t_extra])
    _validate(c, ts, matrix)

    # Pass 2 on grid + refined times.
    best = study.best_alpha(c)
    if matrix:
        lo, hi, lo_by, lo_t, hi_by, hi_t = study.matrix_interval(c, best, ts)
        feasible = bool(math.isfinite(lo) and lo < hi)
    else:
        lo, hi, lo_by, lo_t, hi_by, hi_t = study.diag_interval(c, ts)
        feasible = bool(lo < hi)
    worst = study.worst_points(c, best, ts, n)
    return StabilityReport(
        feasible=feasible, alpha_min=lo, alpha_max=hi, alpha_min_by=lo_by,
        alpha_min_time=lo_t, alpha_max_by=hi_by, alpha_max_time=hi_t, alpha_best=best,
        margin=min(w.relative for w in worst), p1=worst[0], p2=worst[1], beta=worst[2],
        t_final=t_final, num_times=int(grid.size), dt=float(grid[1] - grid[0]),
        num_refined=int(t_extra.size),
    )


def _validate(c: _Coef, ts: np.ndarray, matrix: bool) -> None:
    """Theorem 1 asks for symmetric positive definite M_d, C_d, K_d."""
    for name, value, deriv in (("Md", c.M, c.dM), ("Cd", c.C, c.dC), ("Kd", c.K, c.dK)):
        if not (np.all(np.isfinite(value)) and np.all(np.isfinite(deriv))):
            raise ValueError(f"{name}: the schedule or its time derivative is not finite on "
                             "the grid")
        if matrix:
            asym = np.max(np.abs(value - np.swapaxes(value, 1, 2)))
            if asym > 1e-9 * max(np.max(np.abs(value)), 1e-300):
                raise ValueError(f"{name}(t) must be symmetric; largest asymmetry {asym:.3g}")
            smallest = _smallest_eigenvalue(value)
        else:
            smallest = np.min(value, axis=1)
        i = int(np.argmin(smallest))
        if not smallest[i] > 0:
            raise ValueError(f"{name} must be positive definite on [0, t_final]: its smallest "
                             f"value is {smallest[i]:.4g} at t = {ts[i]:.4g} s")


class _Study:
    """Numpy helpers of ``check_stability`` on coefficient arrays ``_Coef`` (time on axis 0)."""

    def __init__(self, matrix: bool, coef_at):
        self.matrix = matrix
        self.coef_at = coef_at

    def normalized(self, c: _Coef):
        """Each condition's polynomial in α divided by its scale (module docstring)."""
        out = []
        for q, scale in zip(_polynomials(c), _scales(c, self.matrix, np)):
            if self.matrix:
                scale = scale[..., None]
            out.append(tuple(np.broadcast_to(qi / scale, c.M.shape) for qi in q))
        return out

    def relative(self, c: _Coef, alpha: float, q=None):
        """Relative margins ``(3, N, k)``: k = n (diagonal) or 1 (smallest eigenvalue)."""
        q = self.normalized(c) if q is None else q
        return np.stack([self._lam(q0 + alpha * q1 + alpha**2 * q2) for q0, q1, q2 in q])

    def _lam(self, p):
        return _smallest_eigenvalue(p)[:, None] if self.matrix else p

    def margin(self, q, alpha: float) -> float:
        """Worst relative margin at ``alpha`` over all times, axes and conditions."""
        return min(float(np.min(self._lam(q0 + alpha * q1 + alpha**2 * q2))) for q0, q1, q2 in q)

    def best_alpha(self, c: _Coef) -> float:
        """Golden-section search for the α maximizing the (concave) worst margin."""
        q = self.normalized(c)
        f = lambda a: self.margin(q, a)  # noqa: E731
        # Bracket from C_d/M_d, the α where P1 closes for a constant schedule.
        m, cd, _ = _magnitudes(c, self.matrix, np)
        hi = max(float(np.max(cd / m)), 1e-12)
        for _ in range(200):  # concave: once f stops rising, the maximum is below 2 hi
            if f(2 * hi) <= f(hi):
                break
            hi *= 2
        a, b = 0.0, 2 * hi
        g = (math.sqrt(5) - 1) / 2
        x1, x2 = b - g * (b - a), a + g * (b - a)
        f1, f2 = f(x1), f(x2)
        while b - a > 1e-13 * hi:
            if f1 < f2:
                a, x1, f1 = x1, x2, f2
                x2 = a + g * (b - a)
                f2 = f(x2)
            else:
                b, x2, f2 = x2, x1, f1
                x1 = b - g * (b - a)
                f1 = f(x1)
        return 0.5 * (a + b)

    def margin_functions(self, c: _Coef, alpha: float):
        """For each condition: (grid values (N,), function of ts) of its worst relative margin."""
        rel = self.relative(c, alpha)
        out = []
        for i in range(3):
            def fun(ts, i=i):
                return np.min(self.relative(self.coef_at(ts), alpha)[i], axis=-1)

            out.append((np.min(rel[i], axis=-1), fun))
        return out

    def bound_functions(self, c: _Coef):
        """Diagonal: (grid values, function) of −(lower bound on α) and of the upper bound."""
        def neg_lower(cc):
            return -np.max(_diag_bounds(cc, np)[0], axis=-1)

        def upper(cc):
            return np.min(_diag_bounds(cc, np)[1], axis=(0, 2))

        return [(h(c), lambda ts, h=h: h(self.coef_at(ts))) for h in (neg_lower, upper)]

    def diag_interval(self, c: _Coef, ts: np.ndarray):
        """Closed-form α interval from the per (t, axis) scalar inequalities."""
        lower, upper = _diag_bounds(c, np)
        i_lo = np.unravel_index(np.argmax(lower), lower.shape)
        j_hi = np.unravel_index(np.argmin(upper), upper.shape)
        lo, hi = float(lower[i_lo]), float(upper[j_hi])
        if lo > 0:
            lo_by, lo_t = "P2", float(ts[i_lo[0]])
        else:
            lo, lo_by, lo_t = 0.0, _NO_BOUND, math.nan
        return lo, hi, lo_by, lo_t, CONDITIONS[j_hi[0]], float(ts[j_hi[1]])

    def matrix_interval(self, c: _Coef, best: float, ts: np.ndarray | None = None):
        """α interval for full matrices: bisection on the worst margin, concave in α."""
        q = self.normalized(c)
        f = lambda a: self.margin(q, a)  # noqa: E731
        nan = math.nan
        if f(best) < 0:
            return nan, nan, "", nan, "", nan
        if f(0.0) >= 0:
            lo = 0.0
        else:
            lo = _bisect(f, 0.0, best)
        b = 2 * best + 1.0
        while f(b) >= 0:
            b *= 2
        hi = _bisect(f, best, b)
        if ts is None:
            return lo, hi, "", nan, "", nan

        def binding(alpha):
            rel = self.relative(c, alpha, q)[..., 0]
            i, j = np.unravel_index(np.argmin(rel), rel.shape)
            return CONDITIONS[i], float(ts[j])

        lo_by, lo_t = binding(lo) if lo > 0 else (_NO_BOUND, nan)
        return (lo, hi, lo_by, lo_t, *binding(hi))

    def worst_points(self, c: _Coef, alpha: float, ts: np.ndarray, n: int):
        rel = self.relative(c, alpha)
        conds = _conditions(c, alpha)
        out = []
        for i, name in enumerate(CONDITIONS):
            j, k = np.unravel_index(np.argmin(rel[i]), rel[i].shape)
            p = conds[i][j]
            value = float(_smallest_eigenvalue(p[None])[0]) if self.matrix else float(p[k])
            axis = None if (self.matrix or n == 1) else int(k)
            out.append(WorstPoint(name, float(ts[j]), value, float(rel[i][j, k]), axis))
        return out


def refine_minimum(grid: np.ndarray, item, k: int = 4, levels: int = 8, m: int = 33) -> np.ndarray:
    """Times between grid points where a function dips below its grid minima.

    Around the ``k`` lowest grid local minima of ``item = (values, fun)``,
    samples the two adjacent grid intervals at ``m`` points, then zooms on
    the best one, ``levels`` times: each level shrinks the bracket by
    (m − 1)/2 = 16, so 8 levels locate a minimum to 1e-9 of the spacing.
    """
    values, fun = item
    v = np.where(np.isfinite(values), values, np.inf)
    pad = np.concatenate([[np.inf], v, [np.inf]])
    local = np.flatnonzero((v <= pad[:-2]) & (v <= pad[2:]) & np.isfinite(v))
    idx = local[np.argsort(v[local], kind="stable")][:k]
    if idx.size == 0:
        return np.zeros(0)
    a, b = grid[np.maximum(idx - 1, 0)], grid[np.minimum(idx + 1, grid.size - 1)]
    best_t, best_v = grid[idx], v[idx]
    rows = np.arange(idx.size)
    for _ in range(levels):
        ts = np.linspace(a, b, m, axis=1)
        vals = np.nan_to_num(fun(ts.reshape(-1)).reshape(ts.shape), nan=np.inf)
        j = np.argmin(vals, axis=1)
        better = vals[rows, j] < best_v
        best_t = np.where(better, ts[rows, j], best_t)
        best_v = np.where(better, vals[rows, j], best_v)
        step = (b - a) / (m - 1)
        a, b = np.maximum(best_t - step, a), np.minimum(best_t + step, b)
    return best_t[best_v < v[idx]]


def _smallest_eigenvalue(p: np.ndarray) -> np.ndarray:
    """λ_min of symmetric ``p: (N, n, n)``; closed form for n = 2 (the planar arm)."""
    if p.shape[-1] == 2:
        a, b, d = p[:, 0, 0], 0.5 * (p[:, 0, 1] + p[:, 1, 0]), p[:, 1, 1]
        return 0.5 * (a + d) - np.hypot(0.5 * (a - d), b)
    return np.linalg.eigvalsh(p)[:, 0]


def _bisect(f, a: float, b: float) -> float:
    """Where f changes sign in [a, b] (f(a), f(b) of opposite signs), on the f ≥ 0 side."""
    fa = f(a) >= 0
    for _ in range(200):
        m = 0.5 * (a + b)
        if m in (a, b):
            break
        if (f(m) >= 0) == fa:
            a = m
        else:
            b = m
    return a if fa else b
