"""The step-size check: is dt small enough for RK4 to stay stable?

The closed loop is linearised at its initial state, free and in contact,
at 64 times over the horizon; the fastest decaying mode λ sets the largest
stable RK4 step along its ray, found by bisection on |R(h λ)| ≤ 1. For a
batch, every member's Jacobians come from one compiled call, and a member
whose spectral radius is small enough needs no eigenvalues at all.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.flatten_util  # the Jacobians ravel the state
import jax.numpy as jnp
import numpy as np

from .._scenario import Scenario
from ..plant import engaged_at
from .loop import closed_loop, controller_blocks, initial_state
from .rk4_region import halve, ray_limits, ray_start

# Safety factor on the RK4 stability limit of the fastest linearised mode.
STEP_SAFETY = 0.8

# The loop is linearised at this many instants over the horizon.
_MODE_TIMES = 64
# Below this Re λ [1/s] a mode counts as decaying; slower ones set no step.
_DECAYING = -1e-9
# |h λ| at the limit that ``rk4_ray_limits`` finds is at least this, in
# every direction with Re λ < 0: the smallest is 2.6156, at arg λ ≈ 1.32π
# (tests/test_batch_checks.py scans the directions). A batch member whose
# spectral radius is small enough against it needs no eigenvalues.
RK4_MIN_RADIUS = 2.6


# The RAY_STEPS (60) bisection steps in rounds, brackets that cannot hold
# their member's smallest limit dropped between rounds (``fastest_modes``).
_ROUNDS = (3, 3, 6, 12, 36)


def rk4_ray_limits(lam) -> np.ndarray:
    """Largest h [s] with |R(h λ)| ≤ 1 along the ray of each λ, R the
    amplification of classic RK4 (``rk4_region``): 60 bisection steps on
    [0, 3/|λ|].

    lam: (N,) complex [1/s], each with Re λ < 0. Returns (N,) [s].
    """
    return ray_limits(np.asarray(lam, dtype=complex))


def _mode_times(s: Scenario):
    return jnp.linspace(0.0, s.t_final, _MODE_TIMES, dtype=jnp.result_type(s.q0))


def without_horizon(s: Scenario) -> Scenario:
    """``s`` with the static settings that the linearisation never reads
    (horizon, step, stride) set to fixed values: scenarios that differ only
    in them then share one compiled linearisation. The instants come from
    the real horizon, through ``_mode_times``, before this is applied."""
    return dataclasses.replace(s, t_final=1.0, dt=1.0, record_every=1)


@jax.jit
def linearised_modes(s: Scenario, ts):
    """Closed-loop Jacobians at the initial state: (2 · len(ts), d, d).

    The first half is the loop in free space; the second half the same loop
    with the wall just engaged at the initial pose, so that its spring and
    damper enter the linearisation.
    """
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    flat, unravel = jax.flatten_util.ravel_pytree(y0)
    x0 = s.arm.forward_kinematics(s.q0)

    def jac(wall, t):
        scn = s.replace(wall=wall)

        def rhs(v):
            return jax.flatten_util.ravel_pytree(closed_loop(scn, blocks, t, unravel(v))[0])[0]

        # One column at a time (lax.map over jvps) rather than jacfwd's
        # vmap over all of them: the same numbers, and for an MJCF arm's
        # unrolled passes a program that compiles several times faster.
        basis = jnp.eye(flat.shape[0], dtype=flat.dtype)
        return jax.lax.map(lambda e: jax.jvp(rhs, (flat,), (e,))[1], basis).T

    walls = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), s.wall, engaged_at(s.wall, x0))
    return jax.vmap(lambda w: jax.vmap(lambda t: jac(w, t))(ts))(walls).reshape(
        (-1, flat.shape[0], flat.shape[0])
    )


def _batch_modes(batch: Scenario, batched, ts):
    """Every member's Jacobians ``(B, 2 · len(ts), d, d)`` and their
    elementwise largest magnitude ``(B, d, d)``, for a ``share_scenarios``
    batch."""
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)
    jacs = jax.vmap(linearised_modes, in_axes=(axes, None))(batch, ts)
    return jacs, jnp.max(jnp.abs(jacs), axis=1)


# One compile per sharing pattern, as the rollout.
_batch_modes_jit = jax.jit(_batch_modes, static_argnums=1)


def fastest_modes(jacs: np.ndarray):
    """``(limit, λ)``, each (B,): per member of ``jacs: (B, m, d, d)``, the
    smallest RK4 limit [s] over the decaying eigenvalues of its m Jacobians
    and the first eigenvalue that has it (inf and NaN where none decays).

    The limits are ``rk4_ray_limits``' to the bit. Between rounds of the
    bisection an eigenvalue whose bracket lies wholly above another's of
    its member is dropped: its limit is larger than that member's smallest,
    so neither the smallest nor the first that has it changes.
    """
    lams = np.linalg.eigvals(jacs).reshape(jacs.shape[0], -1)
    decaying = lams.real < _DECAYING
    rows, cols = np.nonzero(decaying)
    lam = lams[rows, cols]
    lo, hi = ray_start(lam)
    alive = np.arange(lam.size)
    for n in _ROUNDS:
        lo[alive], hi[alive] = halve(lam[alive], lo[alive], hi[alive], n)
        ceiling = np.full(lams.shape[0], np.inf)
        np.minimum.at(ceiling, rows[alive], hi[alive])
        alive = alive[lo[alive] <= ceiling[rows[alive]]]
    limits = np.full(lams.shape, np.inf)
    limits[rows[alive], cols[alive]] = lo[alive]
    worst = np.argmin(limits, axis=1)
    at = np.arange(lams.shape[0]), worst
    return limits[at], np.where(decaying[at], lams[at], np.nan)


def step_size_error(dt: float, bound: float, lam: complex) -> ValueError:
    """The error for a step ``dt`` [s] over its ``bound`` [s], set by the
    mode ``lam`` [1/s]."""
    return ValueError(
        f"Scenario.dt: {dt:g} s is too large; the fastest closed-loop mode "
        f"(λ ≈ {lam.real:.4g}{lam.imag:+.4g}j 1/s, |λ| = {abs(lam):.4g}) needs "
        f"dt < {bound:.3g} s for a stable RK4 step ({STEP_SAFETY} × its stability limit)"
    )


def check_step_size(s: Scenario) -> float:
    """Raise ValueError if ``s.dt`` is too large for RK4 to integrate stably.

    Linearises the closed loop at the initial state, free and in contact with
    the wall, at 64 times over the horizon, and finds the fastest decaying
    mode. Returns the largest stable step (times a 0.8 safety factor) [s].
    This is an estimate, since the loop is nonlinear and time-varying; the
    ``diverged`` flag catches what it misses.
    """
    jacs = np.asarray(linearised_modes(without_horizon(s), _mode_times(s)), dtype=float)
    limit, lam = fastest_modes(jacs[None])
    bound = STEP_SAFETY * limit[0]
    if s.dt > bound:
        raise step_size_error(s.dt, bound, lam[0])
    return float(bound)


def member_modes(batch: Scenario, batched):
    """``_batch_modes`` as numpy, or one member's when no leaf is batched
    (every member is then the same)."""
    ts = _mode_times(batch)
    if any(jax.tree_util.tree_leaves(batched)):
        jacs, peak = _batch_modes_jit(without_horizon(batch), without_horizon(batched), ts)
    else:
        jacs = linearised_modes(without_horizon(batch), ts)[None]
        peak = jnp.max(jnp.abs(jacs), axis=1)
    return np.asarray(jacs, dtype=float), np.asarray(peak, dtype=float)


def step_size_bounds(batch: Scenario, batched) -> tuple[np.ndarray, np.ndarray]:
    """``check_step_size`` for every member of a ``share_scenarios`` batch.

    Returns ``(bound, λ)``: (B,) the largest stable step of each member
    (0.8 × its RK4 limit) [s], inf where no mode decays, and (B,) complex
    the mode that sets it [1/s]. B is 1 when no leaf is batched.
    """
    limit, lam = fastest_modes(member_modes(batch, batched)[0])
    return STEP_SAFETY * limit, lam


def spectral_radius_bound(M: np.ndarray) -> np.ndarray:
    """An upper bound on the spectral radius of each nonnegative ``M:
    (B, d, d)``: the least of ||M^k||∞^(1/k) for k = 1, 2, 4, ..., 64.

    Powers of a nonnegative matrix add no cancellation, so the rounded
    values are within a few ulps of the exact bound; each power is
    rescaled to norm 1 so that nothing overflows. NaN for a non-finite M.
    """
    def norm(P):
        return P.sum(axis=-1).max(axis=-1)

    with np.errstate(all="ignore"):
        n = norm(M)
        best, log_scale = n, np.log(n)
        P = M / n[:, None, None]
        for p in range(1, 7):
            P = P @ P
            n = norm(P)
            P = P / n[:, None, None]
            log_scale = 2 * log_scale + np.log(n)
            # fmin: a zero matrix has bound 0 from its norm, and NaN after.
            best = np.fmin(best, np.exp(log_scale / 2**p))
    return np.where(np.isfinite(M).all(axis=(-2, -1)), best, np.nan)


def first_step_size_failure(batch: Scenario, batched, stop: int | None = None):
    """The lowest-index member of a ``share_scenarios`` batch whose step is
    too large, among the first ``stop`` (all by default): ``(i, error)``
    with the ValueError ``check_step_size`` raises for it, or None.

    Member i is clear without its eigenvalues when dt ρ ≤ 0.8 ·
    RK4_MIN_RADIUS, ρ a bound on the spectral radius of all its Jacobians:
    that of the elementwise max of |J| over them, which bounds ρ(J) for
    each (a nonnegative matrix's spectral radius grows with its entries).
    Every eigenvalue then has 0.8 × its RK4 limit ≥ dt, so check_step_size
    passes. The others get their eigenvalues and bounds as there. When no
    leaf is batched, member 0 stands for all.
    """
    jacs, peak = member_modes(batch, batched)
    rho = spectral_radius_bound(peak)
    with np.errstate(invalid="ignore"):
        clear = batch.dt * rho <= STEP_SAFETY * RK4_MIN_RADIUS
    doubt = np.flatnonzero(~clear[:stop])
    if doubt.size == 0:
        return None
    limit, lam = fastest_modes(jacs[doubt])
    bound = STEP_SAFETY * limit
    bad = np.flatnonzero(batch.dt > bound)
    if bad.size == 0:
        return None
    j = bad[0]
    return int(doubt[j]), step_size_error(batch.dt, bound[j], lam[j])
