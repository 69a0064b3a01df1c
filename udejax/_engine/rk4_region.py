"""Classic RK4's region of absolute stability, and the largest stable step.

An RK4 step of ẏ = λ y multiplies y by R(h λ), with the amplification

    R(z) = 1 + z + z²/2 + z³/6 + z⁴/24,

and is stable for |R(h λ)| ≤ 1. For a decaying mode (Re λ < 0) the largest
such h along the ray of λ is found by bisection on [0, 3/|λ|]: the region
reaches |z| ≈ 2.83 at most, so 3/|λ| brackets every limit.

Written once for both array modules (``xp``): NumPy for the step-size
check (``_engine/step_size.py``), whose limits are kept to the bit those of
a loop over NumPy scalars, and ``jax.numpy`` for ``contact_stability``
(``analysis/_contact_model.py``), which is jit-compiled and vmapped.
"""

from __future__ import annotations

import jax
import numpy as np

# Bisection steps from [0, 3/|λ|]: after them the bracket is below the
# rounding of h.
RAY_STEPS = 60


def amplification(z, xp=np):
    """|R(z)| of classic RK4 for complex ``z`` (any shape), in module ``xp``."""
    # NumPy: np.power(z, 2.0), not z**2: on arrays numpy squares through a
    # fast path that rounds differently from the general power of its
    # scalars. JAX: z**2, which squares by multiplication; jnp.power with a
    # float exponent would go through exp(2 log z).
    square = np.power(z, 2.0) if xp is np else z**2
    return xp.abs(1 + z + square / 2 + z**3 / 6 + z**4 / 24)


def ray_start(lam, xp=np):
    """The bisection's first bracket ``(lo, hi)`` [s] for each λ of ``lam``:
    [0, 3/|λ|], or [3/|λ|, 3/|λ|] (which halving keeps) where R is stable
    out there."""
    # hypot, as abs() of a numpy complex scalar rounds (np.abs differs).
    top = 3.0 / xp.hypot(lam.real, lam.imag)
    return xp.where(amplification(top * lam, xp) <= 1, top, 0.0), top


def halve(lam, lo, hi, n: int, xp=np):
    """``n`` bisection steps on each bracket ``[lo, hi]`` of ``lam``'s ray:
    lo stays stable, hi not. Returns the new ``(lo, hi)``."""
    def step(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = amplification(mid * lam, xp) <= 1
        return xp.where(ok, mid, lo), xp.where(ok, hi, mid)

    if xp is np:
        bounds = (lo, hi)
        for i in range(n):
            bounds = step(i, bounds)
        return bounds
    # One loop in the compiled code rather than n copies of the step.
    return jax.lax.fori_loop(0, n, step, (lo, hi))


def ray_limits(lam, xp=np):
    """Largest h [s] with |R(h λ)| ≤ 1 along the ray of each λ: ``RAY_STEPS``
    bisection steps on [0, 3/|λ|].

    lam: complex [1/s], any shape, each with Re λ < 0. Returns its shape [s].
    """
    return halve(lam, *ray_start(lam, xp), RAY_STEPS, xp)[0]
