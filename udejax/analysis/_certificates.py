"""Two more stability tests of the target impedance (4), beside Theorem 1.

Both are about the homogeneous target impedance

    M_d(t) ë + C_d(t) ė + K_d(t) e = 0,

the system that Theorem 1 certifies (``_stability``), here per task axis for
scalar and per-axis schedules and as one 2n-state system for full matrices.

- **Kronander–Billard** (K. Kronander and A. Billard, "Stability
  considerations for variable impedance control", IEEE T-RO 2016): for a
  constant inertia M, the origin is uniformly asymptotically stable if
  K(t) ≻ 0 and some constant α > 0 gives, at every time,

      D(t) − α M ≻ 0    and    K̇(t) + α Ḋ(t) − 2α K(t) ≺ 0

  (D is C_d here). They follow from
  V = ½ (ė + αe)ᵀ M (ė + αe) + ½ eᵀ (K + αD − α²M) e, positive definite when K ≻ 0 and D − αM ≻ 0,
  whose derivative along the system is
  −ėᵀ(D − αM)ė + ½ eᵀ(K̇ + αḊ − 2αK)e. For constant M_d they
  are Theorem 1's P1 and P2 with Ṁ_d = M̈_d = 0, and Theorem 1's β is
  then implied (β = K_d + α(C_d − αM_d) ≻ 0): Theorem 1 extends them to a
  time-varying M_d. ``check_kronander_billard`` refuses a varying M_d.
- **Floquet**: where every schedule is periodic with one common period T,
  (4) is a periodic linear system ẋ = A(t) x, x = (e, ė). It is
  asymptotically stable if and only if every Floquet multiplier (each
  eigenvalue of the monodromy matrix Φ(T), the state-transition matrix
  over one period) has modulus below 1. This is the exact answer, where
  the other two are sufficient conditions.

``check_floquet`` integrates Φ by the fourth-order Magnus method with two
Gauss points (exact for constant coefficients, and stable for the stiff,
fast-decaying mode that a small M_d gives), with Φ renormalised every step
and its scale kept as a logarithm, so that a strongly damped schedule's
multiplier (e^-80 over the paper's period) does not underflow.
"""

from __future__ import annotations

import dataclasses
import fractions
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._progress import Progress
from .._pytree import is_concrete
from ..schedules import Constant, Sinusoid
from ._stability import (
    canonical,
    check_finite_schedules,
    check_stability,
    check_t_final,
    coefficients_at,
    layout,
    refine_minimum,
    stability_times,
)

# ---------------------------------------------------------------------------
# Kronander–Billard
# ---------------------------------------------------------------------------

KB_CONDITIONS = ("D - aM", "dK + a dD - 2aK")  # the two inequalities, as reports name them
_NO_BOUND = "none"  # an end of the α interval that no condition sets


@dataclasses.dataclass(frozen=True)
class KronanderBillardReport:
    """The Kronander–Billard conditions on [0, t_final], for a constant M_d.

    ``feasible``: K_d ≻ 0 throughout and the α interval is not empty.
    ``alpha_min < α < alpha_max`` [1/s]: the α for which both conditions
    hold at every sampled time; ``*_by`` names the condition that sets each
    end (``KB_CONDITIONS``, or "none" for the bound α > 0) and ``*_time``
    [s] where. ``min_stiffness`` [N/m]: the smallest K_d (eigenvalue for a
    matrix), at ``min_stiffness_time`` [s]. ``num_times``: the samples.
    """

    feasible: bool
    alpha_min: float
    alpha_max: float
    alpha_min_by: str
    alpha_min_time: float
    alpha_max_by: str
    alpha_max_time: float
    min_stiffness: float
    min_stiffness_time: float
    t_final: float
    num_times: int

    def __str__(self) -> str:
        verdict = "holds" if self.feasible else "fails"
        return (f"Kronander-Billard {verdict} on [0, {self.t_final:g}] s: alpha in "
                f"({self.alpha_min:.6g}, {self.alpha_max:.6g}) 1/s "
                f"(low end by {self.alpha_min_by} at t = {self.alpha_min_time:.4g} s, high end by "
                f"{self.alpha_max_by} at t = {self.alpha_max_time:.4g} s); "
                f"min K_d {self.min_stiffness:.6g} N/m at t = {self.min_stiffness_time:.4g} s")


def _kb_bounds(c):
    """Per (time, axis) bounds on α from the two conditions, diagonal layout:
    ``(lower (N, n), upper (2, N, n))``, the upper from each condition.

    D − αM > 0 gives α < D/M. K̇ + αḊ − 2αK < 0 is α (2K − Ḋ) > K̇: a lower
    bound where 2K − Ḋ > 0, an upper one where it is negative, and where it
    is 0 it holds for no α unless K̇ < 0.
    """
    g = 2.0 * c.K - c.dC
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = c.dK / g
    lower = np.where(g > 0, ratio, np.where((g == 0) & (c.dK >= 0), np.inf, -np.inf))
    upper2 = np.where(g < 0, ratio, np.where((g == 0) & (c.dK >= 0), -np.inf, np.inf))
    return lower, np.stack([c.C / c.M, upper2])


def check_kronander_billard(Md, Cd, Kd, t_final: float, *, points_per_period: int = 32,
                            min_points: int = 2001) -> KronanderBillardReport:
    """The Kronander–Billard conditions for schedules on [0, t_final].

    ``Md`` must be constant in time (a ``constant`` schedule, or one whose
    Ṁ_d and M̈_d vanish on the grid); ``Md, Cd, Kd`` are scalar or per task
    axis ``(m,)`` schedules in kg, N s/m, N/m; ``t_final`` [s]. The
    conditions are sampled on the grid of ``stability_times`` and each bound
    is refined between samples, as ``check_stability`` does for Theorem 1.

    Raises ValueError if M_d varies (naming where), for full-matrix
    schedules, or for the input errors of ``check_stability``.
    """
    t_final = check_t_final(t_final)
    n, matrix = layout(Md, Cd, Kd)
    if matrix:
        raise ValueError("check_kronander_billard takes scalar or per-axis (n,) schedules, not full "
                         "matrices; use check_stability or check_floquet")
    if not is_concrete(Md, Cd, Kd):
        raise ValueError("check_kronander_billard needs concrete schedules")
    check_finite_schedules(Md, Cd, Kd)  # before their periods size the grid
    grid = stability_times(Md, Cd, Kd, t_final, points_per_period=points_per_period, min_points=min_points)
    coef_at = functools.partial(coefficients_at, Md, Cd, Kd)
    c = coef_at(grid)
    if not isinstance(Md, Constant):
        rate = np.abs(c.dM) + np.abs(c.ddM) * t_final
        i, k = np.unravel_index(np.argmax(rate), rate.shape)
        if rate[i, k] > 1e-12 * np.abs(c.M[i, k]):
            raise ValueError(
                f"Md: varies in time (dM_d/dt = {c.dM[i, k]:.3g} kg/s at t = {grid[i]:.4g} s); the "
                "Kronander-Billard conditions assume a constant inertia. Theorem 1 "
                "(check_stability) covers a varying M_d, and check_floquet is exact for periodic schedules")
    if not np.all(c.M > 0):
        raise ValueError("Md: must be positive")

    # Refine each bound and K_d itself between samples, then take the extremes.
    def neg_lower(cc):
        return -np.max(_kb_bounds(cc)[0], axis=-1)

    def upper(k):
        return lambda cc: np.min(_kb_bounds(cc)[1][k], axis=-1)

    def stiffness(cc):
        return np.min(cc.K, axis=-1)

    funs = [neg_lower, upper(0), upper(1), stiffness]
    extra = [refine_minimum(grid, (h(c), lambda ts, h=h: h(coef_at(ts)))) for h in funs]
    t_extra = np.unique(np.concatenate(extra))
    ts = np.concatenate([grid, t_extra])
    if t_extra.size:
        c = type(c)(*(np.concatenate([a, b]) for a, b in zip(c, coef_at(t_extra))))

    lower, upper_all = _kb_bounds(c)
    i_lo = np.unravel_index(np.argmax(lower), lower.shape)
    j_hi = np.unravel_index(np.argmin(upper_all), upper_all.shape)
    lo, hi = float(lower[i_lo]), float(upper_all[j_hi])
    if lo > 0:
        lo_by, lo_t = KB_CONDITIONS[1], float(ts[i_lo[0]])
    else:
        lo, lo_by, lo_t = 0.0, _NO_BOUND, math.nan
    i_k = np.unravel_index(np.argmin(c.K), c.K.shape)
    k_min = float(c.K[i_k])
    return KronanderBillardReport(
        feasible=bool(k_min > 0 and lo < hi), alpha_min=lo, alpha_max=hi, alpha_min_by=lo_by,
        alpha_min_time=lo_t, alpha_max_by=KB_CONDITIONS[j_hi[0]], alpha_max_time=float(ts[j_hi[1]]),
        min_stiffness=k_min, min_stiffness_time=float(ts[i_k[0]]), t_final=t_final, num_times=int(ts.size),
    )


# ---------------------------------------------------------------------------
# Floquet
# ---------------------------------------------------------------------------

MAX_DENOMINATOR = 64  # frequency ratios p/q with q up to this count as commensurate


@dataclasses.dataclass(frozen=True)
class FloquetReport:
    """The Floquet multipliers of the homogeneous target impedance (4).

    ``feasible``: every multiplier has modulus below 1, i.e. (4) with
    f = 0 is asymptotically stable: exactly, not by a sufficient condition.
    ``max_multiplier``: the largest modulus |μ| over one ``period`` T [s]
    (it can underflow to 0 for a strongly damped schedule;
    ``log_max_multiplier`` = ln |μ| does not). ``decay_rate`` [1/s]:
    −ln |μ| / T, the slowest mode's mean rate of decay (negative: growth).
    ``axis``: the task axis of that multiplier (per-axis schedules; None for
    scalar or full-matrix ones). ``multipliers``: (2k,) complex, k the
    schedules' number of axes (1 for scalar ones), each axis's pair in turn
    for per-axis schedules, scaled by their common
    factor exp(``log_scale``) (so that none underflows). ``steps``: Magnus
    steps over the period.
    """

    feasible: bool
    max_multiplier: float
    log_max_multiplier: float
    decay_rate: float
    period: float
    axis: int | None
    multipliers: np.ndarray
    log_scale: float
    steps: int

    def __str__(self) -> str:
        verdict = "stable" if self.feasible else "not stable"
        where = "" if self.axis is None else f" (axis {self.axis})"
        return (f"Floquet: {verdict}; largest multiplier |mu| = exp({self.log_max_multiplier:.6g}){where} over "
                f"T = {self.period:.6g} s, decay rate {self.decay_rate:.6g} 1/s ({self.steps} steps)")


def common_period(Md, Cd, Kd) -> float:
    """One common period T [s] of three schedules: the least common multiple
    of their sinusoids' periods 2π/ω (2π s if all are constant).

    Raises ValueError for a schedule that is neither constant nor a
    sinusoid, naming it, and for frequencies whose ratio is not p/q with
    q ≤ MAX_DENOMINATOR, naming both.
    """
    named = []
    for name, s in (("Md", Md), ("Cd", Cd), ("Kd", Kd)):
        if isinstance(s, Sinusoid):
            amp = np.broadcast_to(np.asarray(s.amplitude, float), np.broadcast(s.amplitude, s.frequency).shape)
            for a, w in zip(amp.reshape(-1), np.broadcast_to(np.asarray(s.frequency, float), amp.shape).reshape(-1)):
                if a != 0 and w != 0:
                    named.append((name, abs(float(w))))
        elif not isinstance(s, Constant):
            raise ValueError(f"{name}: check_floquet needs periodic schedules (constant or sinusoid), got "
                             f"{type(s).__name__}; pass period= if you know its period")
    if not named:
        return 2 * math.pi
    base_name, base = min(named, key=lambda x: x[1])
    ratios = []
    for name, w in named:
        r = fractions.Fraction(w / base).limit_denominator(MAX_DENOMINATOR)
        if abs(float(r) - w / base) > 1e-9 * (w / base):
            raise ValueError(
                f"{name}'s frequency {w:.12g} rad/s and {base_name}'s {base:.12g} rad/s are incommensurate "
                f"(ratio {w / base:.12g} is no p/q with q <= {MAX_DENOMINATOR}): the schedules share no period")
        ratios.append(r)
    lcm_den = math.lcm(*(r.denominator for r in ratios))
    g = math.gcd(*(r.numerator * (lcm_den // r.denominator) for r in ratios))
    return 2 * math.pi / (base * g / lcm_den)


def _state_matrix(Md, Cd, Kd, t, n: int, matrix: bool):
    """A(t) of (4) with x = (e, ė): ``(n, 2, 2)``, one block per axis, for
    scalar and per-axis schedules; ``(1, 2n, 2n)`` for full matrices."""
    M, C, K = (canonical(s(t), n, matrix) for s in (Md, Cd, Kd))
    if not matrix:
        zero, one = jnp.zeros_like(M), jnp.ones_like(M)
        return jnp.stack([jnp.stack([zero, one], -1), jnp.stack([-K / M, -C / M], -1)], -2)
    top = jnp.concatenate([jnp.zeros_like(M), jnp.eye(n, dtype=M.dtype)], 1)
    bottom = -jnp.linalg.solve(M, jnp.concatenate([K, C], 1))
    return jnp.concatenate([top, bottom], 0)[None]


def expm2(W):
    """exp(W) for ``W: (..., 2, 2)`` in closed form. With W = (τ/2) I + B,
    B² = δ I where δ = −det B, so exp(W) = e^{τ/2} (c I + s B), with
    c, s = cosh √δ, sinh √δ / √δ for δ ≥ 0 and cos √−δ, sin √−δ / √−δ
    for δ < 0."""
    half = 0.5 * (W[..., 0, 0] + W[..., 1, 1])
    eye = jnp.eye(2, dtype=W.dtype)
    B = W - half[..., None, None] * eye
    delta = B[..., 0, 0] ** 2 + B[..., 0, 1] * B[..., 1, 0]
    r = jnp.sqrt(jnp.abs(delta))
    small = r < 1e-4  # sinh r / r = 1 + r²/6 + O(r⁴): below 1e-16 relative here
    r_safe = jnp.where(small, 1.0, r)
    c = jnp.where(delta >= 0, jnp.cosh(r), jnp.cos(r))
    s = jnp.where(small, 1.0 + delta / 6.0, jnp.where(delta >= 0, jnp.sinh(r_safe), jnp.sin(r_safe)) / r_safe)
    return jnp.exp(half)[..., None, None] * (c[..., None, None] * eye + s[..., None, None] * B)


_GAUSS = (0.5 - math.sqrt(3) / 6, 0.5 + math.sqrt(3) / 6)  # two-point Gauss nodes on [0, 1]


@functools.partial(jax.jit, static_argnames=("steps", "n", "matrix"))
def monodromy(Md, Cd, Kd, period, *, steps: int, n: int, matrix: bool):
    """Φ(T) of (4) over ``period`` T [s] by ``steps`` fourth-order Magnus steps:
    ``(Φ / scale, ln scale)``, Φ: (n, 2, 2) or (1, 2n, 2n), ln scale per block
    ((n,) or (1,)). ``n``: the schedules' number of axes (1 for scalar
    ones); ``matrix``: whether any is a full ``(n, n)`` matrix (static both).

    Each step: Ω = h/2 (A₁ + A₂) + (√3/12) h² [A₂, A₁] at the Gauss nodes,
    Φ ← exp(Ω) Φ, then Φ is divided by its largest entry. Pure JAX: it vmaps
    over the schedules' parameters (the conservatism map).
    """
    dtype = jnp.result_type(period, float)
    h = period / steps
    A = functools.partial(_state_matrix, Md, Cd, Kd, n=n, matrix=matrix)
    expm = expm2 if not matrix else jax.vmap(jax.scipy.linalg.expm)
    size = A(jnp.zeros((), dtype)).shape

    def step(carry, k):
        Phi, log_scale = carry
        A1, A2 = A((k + _GAUSS[0]) * h), A((k + _GAUSS[1]) * h)
        Omega = 0.5 * h * (A1 + A2) + (math.sqrt(3) / 12) * h * h * (A2 @ A1 - A1 @ A2)
        Phi = expm(Omega) @ Phi
        peak = jnp.max(jnp.abs(Phi), axis=(-2, -1))
        return (Phi / peak[:, None, None], log_scale + jnp.log(peak)), None

    start = (jnp.broadcast_to(jnp.eye(size[-1], dtype=dtype), size), jnp.zeros(size[0], dtype))
    (Phi, log_scale), _ = jax.lax.scan(step, start, jnp.arange(steps, dtype=dtype))
    return Phi, log_scale


def log_max_multiplier(Phi, log_scale):
    """``(ln |μ|, block)``: the largest multiplier's log-modulus over the
    blocks of ``monodromy``'s output, and the block it is in. Closed form for
    2×2 blocks (so that it vmaps), LAPACK otherwise."""
    if Phi.shape[-1] == 2:
        half = 0.5 * (Phi[..., 0, 0] + Phi[..., 1, 1])
        det = Phi[..., 0, 0] * Phi[..., 1, 1] - Phi[..., 0, 1] * Phi[..., 1, 0]
        disc = half * half - det
        root = jnp.sqrt(jnp.abs(disc))
        modulus = jnp.where(disc >= 0, jnp.abs(half) + root, jnp.sqrt(jnp.abs(det)))
    else:
        modulus = jnp.max(jnp.abs(jnp.linalg.eigvals(Phi)), axis=-1)
    logs = jnp.log(modulus) + log_scale
    return jnp.max(logs), jnp.argmax(logs)


# Magnus steps: at most 1/_PER_RATE of the fastest rate |λ(A(t))| per step,
# _PER_PERIOD steps per period of the fastest schedule, and _MIN_STEPS.
_PER_RATE, _PER_PERIOD, _MIN_STEPS = 4.0, 64, 512


def floquet_steps(Md, Cd, Kd, period: float) -> int:
    """The Magnus steps ``check_floquet`` takes by default over ``period`` [s]:
    enough that h |λ(A(t))| ≤ 1/4 at every sampled t, 64 per period of the
    fastest schedule, and at least 512. ``Md, Cd, Kd`` as for
    ``check_floquet``, concrete."""
    n, matrix = layout(Md, Cd, Kd)
    ts = np.linspace(0.0, period, 2049)
    A = np.asarray(jax.vmap(lambda t: _state_matrix(Md, Cd, Kd, t, n, matrix))(jnp.asarray(ts)))
    rate = float(np.max(np.abs(np.linalg.eigvals(A))))
    fastest = min(s.fastest_period() for s in (Md, Cd, Kd))
    steps = max(_MIN_STEPS, math.ceil(_PER_RATE * rate * period))
    if math.isfinite(fastest):
        steps = max(steps, math.ceil(_PER_PERIOD * period / fastest))
    return int(steps)


def floquet_log_multiplier(Md, Cd, Kd, period, *, steps: int) -> jax.Array:
    """ln |μ| [-] of the largest Floquet multiplier of (4) over ``period`` [s],
    by ``steps`` Magnus steps: a scalar that is traceable, vmaps and
    differentiates in the schedules' parameters (what ``check_floquet``
    reports as ``log_max_multiplier``, which needs concrete schedules).
    Below 0, the homogeneous target impedance decays over the period."""
    n, matrix = layout(Md, Cd, Kd)
    Phi, log_scale = monodromy(Md, Cd, Kd, period, steps=steps, n=n, matrix=matrix)
    return log_max_multiplier(Phi, log_scale)[0]


def check_floquet(Md, Cd, Kd, *, period: float | None = None, steps: int | None = None,
                  max_steps: int = 5_000_000) -> FloquetReport:
    """The exact stability test of the homogeneous target impedance (4) for
    periodic schedules: its Floquet multipliers over one common period.

    ``Md, Cd, Kd``: concrete constant or sinusoid schedules (scalar,
    per task axis ``(m,)`` or full ``(m, m)``) in kg, N s/m, N/m, whose
    frequencies are commensurate (``common_period``). ``period`` [s]: give it
    to use another period (any schedule type, the caller vouching that each
    schedule repeats over it). ``steps``: Magnus steps over the period
    (default ``floquet_steps``).

    Raises ValueError for aperiodic schedules or incommensurate frequencies
    (naming them), a period that is not positive, or more than ``max_steps``.
    """
    n, matrix = layout(Md, Cd, Kd)
    if not is_concrete(Md, Cd, Kd):
        raise ValueError("check_floquet needs concrete schedules; under vmap use monodromy")
    check_finite_schedules(Md, Cd, Kd)
    period = common_period(Md, Cd, Kd) if period is None else check_t_final(period)
    # (4) is solved for ẍ through M_d⁻¹: a singular or negative inertia has
    # no Floquet test to run (Theorem 1 refuses it alike).
    low, t_low = Md.minimum(period)
    if not low > 0:
        raise ValueError(f"Md must be positive definite over the period: its smallest value is "
                         f"{low:.6g} at t = {t_low:.4g} s")
    if steps is None:
        steps = floquet_steps(Md, Cd, Kd, period)
        if steps > max_steps:
            name, fastest = min(((k, v.fastest_period())
                                 for k, v in (("Md", Md), ("Cd", Cd), ("Kd", Kd))), key=lambda kv: kv[1])
            raise ValueError(
                f"steps: the schedules need {steps:.3g} Magnus steps over the period of {period:.4g} s, "
                f"more than max_steps = {max_steps}: a step resolves both the fastest schedule ({name}, "
                f"a period of {fastest:.3g} s) and the fastest rate of (4), which a large Kd/Md or "
                "Cd/Md sets; raise max_steps or use slower schedules")
    if not 1 <= steps <= max_steps:
        raise ValueError(f"steps: {steps} Magnus steps over the period, outside [1, max_steps = {max_steps}]")
    Phi, log_scale = monodromy(Md, Cd, Kd, jnp.asarray(period, float), steps=int(steps), n=n, matrix=matrix)
    log_mu, block = (float(v) for v in log_max_multiplier(Phi, log_scale))
    mult = np.concatenate([np.linalg.eigvals(np.asarray(p)) * math.exp(float(ls) - float(np.max(log_scale)))
                           for p, ls in zip(Phi, log_scale)])
    return FloquetReport(
        # |μ| past exp(709) is no double: inf then, with log_max_multiplier exact.
        feasible=bool(log_mu < 0), max_multiplier=math.exp(log_mu) if log_mu < 709.0 else math.inf,
        log_max_multiplier=log_mu,
        decay_rate=-log_mu / period, period=float(period), axis=None if (matrix or n == 1) else int(block),
        multipliers=mult, log_scale=float(np.max(log_scale)), steps=int(steps),
    )


# ---------------------------------------------------------------------------
# How conservative Theorem 1 is: both tests over a schedule's parameters
# ---------------------------------------------------------------------------

MAP_TARGETS = ("Kd", "Cd")


@dataclasses.dataclass(frozen=True)
class CertificateMap:
    """Theorem 1 and the Floquet test over one sinusoid's amplitude and
    frequency, the other schedules held.

    ``target``: "Kd" or "Cd". ``amplitudes: (A,)`` in the target's unit;
    ``frequencies: (F,)`` [rad/s]; ``offset`` (the target's unit) and
    ``phase`` [rad] of the target, held. ``theorem1: (A, F)`` bool,
    certified over one common period (for periodic schedules that is every
    horizon); a schedule that Theorem 1 refuses (not positive definite
    somewhere) counts as not certified.
    ``log_multiplier: (A, F)``: ln of the largest Floquet multiplier's
    modulus over ``periods: (F,)`` [s]; ``floquet = log_multiplier < 0``,
    the exact verdict. ``decay_rate = -log_multiplier / period`` [1/s].
    ``save`` / ``CertificateMap.load`` keep it as one ``.npz``.
    """

    target: str
    amplitudes: np.ndarray
    frequencies: np.ndarray
    offset: float
    phase: float
    theorem1: np.ndarray
    log_multiplier: np.ndarray
    periods: np.ndarray

    @property
    def floquet(self) -> np.ndarray:
        """(A, F) bool: stable by the Floquet test, ``log_multiplier < 0``."""
        return self.log_multiplier < 0

    @property
    def decay_rate(self) -> np.ndarray:
        """(A, F) [1/s]: ``-log_multiplier / period``, the slowest mode's mean decay rate."""
        return -self.log_multiplier / self.periods[None, :]

    @property
    def gap(self) -> np.ndarray:
        """(A, F) bool: stable by Floquet but not certified by Theorem 1."""
        return self.floquet & ~self.theorem1

    def save(self, path: str) -> None:
        """Write the map to ``path`` (.npz)."""
        np.savez(path, **{f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @classmethod
    def load(cls, path: str) -> CertificateMap:
        """Read a map written by ``save``."""
        with np.load(path) as z:
            kw = {f.name: z[f.name] for f in dataclasses.fields(cls)}
        kw["target"] = str(kw["target"])
        kw["offset"], kw["phase"] = float(kw["offset"]), float(kw["phase"])
        return cls(**kw)


def certificate_map(Md, Cd, Kd, target: str, amplitudes, frequencies, *, progress: bool = False) -> CertificateMap:
    """Both tests over a grid of ``target``'s amplitude and frequency.

    ``Md, Cd, Kd``: scalar schedules; the ``target`` one ("Kd" or "Cd") is a
    sinusoid whose offset and phase are kept. ``amplitudes: (A,)``,
    ``frequencies: (F,)`` [rad/s], each commensurate with the other
    schedules' (``common_period``). Per frequency, the Floquet test runs as
    one vmapped batch over the amplitudes (the steps of the most demanding
    one), and Theorem 1 by ``check_stability`` per cell. ``progress``: a
    line on stderr per frequency.
    """
    schedules = dict(Md=Md, Cd=Cd, Kd=Kd)
    if target not in MAP_TARGETS:
        raise ValueError(f"target: must be one of {MAP_TARGETS}, got {target!r}")
    base = schedules[target]
    if not isinstance(base, Sinusoid):
        raise ValueError(f"{target}: the mapped schedule must be a sinusoid, got {type(base).__name__}")
    for name, s in schedules.items():
        if np.ndim(s(0.0)) != 0:
            raise ValueError(f"{name}: certificate_map takes scalar schedules")
    amplitudes, frequencies = np.asarray(amplitudes, float), np.asarray(frequencies, float)
    if amplitudes.ndim != 1 or frequencies.ndim != 1 or not np.all(frequencies > 0):
        raise ValueError("amplitudes and frequencies: 1-D, and every frequency > 0")
    offset, phase = float(base.offset), float(base.phase)
    t1 = np.zeros((amplitudes.size, frequencies.size), bool)
    logs = np.zeros(t1.shape)
    periods = np.zeros(frequencies.size)
    bar = Progress(frequencies.size, progress)

    def member(a, w):
        return {**schedules, target: Sinusoid(a, w, offset, phase)}

    for j, w in enumerate(frequencies):
        cells = [member(a, w) for a in amplitudes]
        # The period of a cell whose sinusoid varies (a zero amplitude is a
        # constant, which repeats over any period, so it serves them all).
        period = common_period(**cells[int(np.argmax(np.abs(amplitudes)))])
        steps = max(floquet_steps(**c, period=period) for c in cells)

        def one(a, w=w, period=period, steps=steps):
            Phi, log_scale = monodromy(**member(a, w), period=jnp.asarray(period), steps=steps, n=1, matrix=False)
            return log_max_multiplier(Phi, log_scale)[0]

        logs[:, j] = np.asarray(jax.vmap(one)(jnp.asarray(amplitudes)))
        periods[j] = period
        for i, c in enumerate(cells):
            try:
                # A schedule that touches 0 makes the relative margins divide
                # by 0 on the way to the verdict (infeasible); say nothing.
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1[i, j] = check_stability(c["Md"], c["Cd"], c["Kd"], period).feasible
            except ValueError:  # not positive definite somewhere: Theorem 1 does not apply
                t1[i, j] = False
        bar.show(j + 1, f"certificate map: frequency {j + 1}/{frequencies.size}  {bar.elapsed:.0f}s ")
    bar.close()
    return CertificateMap(target, amplitudes, frequencies, offset, phase, t1, logs, periods)
