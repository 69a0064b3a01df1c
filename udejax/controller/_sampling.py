"""The settings of sampled-data control.

``Scenario.sampling`` holds a ``Sampling`` (``sampled_control(...)``), or
None for the paper's continuous controller; what the settings mean is
described with the sampled-data rollout (``_engine.sampled``). They live apart from it so
that the scenario can hold them without importing a rollout; ``check_scenario``
checks them with the rest of the scenario.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float, pytree_dataclass, static_field


@pytree_dataclass
class Sampling:
    """Sampled-data controller settings. Leaves vmap; ``period`` and
    ``delay`` are static (they set the loop's structure).

    noise_x [m], noise_xdot [m/s], noise_f [N]: scalar standard deviations
    of the measurement noise on each axis. torque_limit: joint torque
    saturation [N m], scalar (every joint) or (n,) per joint. key: (2,) uint32 PRNG key (``jax.random.PRNGKey``).
    period [s]: controller sample period. delay [s]: measurement delay.
    """

    noise_x: jax.Array
    noise_xdot: jax.Array
    noise_f: jax.Array
    torque_limit: jax.Array
    key: jax.Array
    period: float = static_field(default=1e-3)
    delay: float = static_field(default=0.0)


def sampled_control(period: float = 1e-3, delay: float = 0.0, noise_x=0.0, noise_xdot=0.0, noise_f=0.0,
            torque_limit=math.inf, key=0) -> Sampling:
    """A ``Sampling``: controller every ``period`` [s] (1 kHz by default),
    measurements ``delay`` [s] late, the noise's standard deviations
    ``noise_x`` [m], ``noise_xdot`` [m/s] and ``noise_f`` [N] (scalars, on
    each axis), ``torque_limit`` (scalar, or per joint (n,)) [N m], and
    ``key``: an int seed or a PRNG key."""
    for name, value, low in (("period", period, "> 0"), ("delay", delay, ">= 0")):
        ok = isinstance(value, (int, float, np.number)) and math.isfinite(value) and (
            value > 0 if low == "> 0" else value >= 0)
        if not ok:
            raise ValueError(f"sampled_control: {name} must be a finite number {low} [s], got {value!r}")
    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    limit = as_float(torque_limit)
    return Sampling(
        noise_x=as_float(noise_x), noise_xdot=as_float(noise_xdot), noise_f=as_float(noise_f),
        torque_limit=limit,
        key=jnp.asarray(key), period=float(period), delay=float(delay),
    )


def filter_bandwidth(filt) -> float:
    """[rad/s]: the magnitude of G_f's fastest pole, the bandwidth that the
    controller's sample rate must exceed (for 1/(Ts+1) and the Butterworth
    (32), 1/T)."""
    den = np.asarray(filt.den, dtype=float)
    roots = np.roots(den)
    return float(np.abs(roots).max()) if roots.size else 0.0
