"""The settings of sampled-data control, and their checks.

``Scenario.sampling`` holds a ``Sampling`` (``sampled_control(...)``), or
None for the paper's continuous controller; what the settings mean is
described with the sampled-data rollout (``_engine.sampled``). They live apart from it so
that the scenario can hold and check them without importing a rollout.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import as_float, pytree_dataclass, static_field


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
    measurements ``delay`` [s] late, noise standard deviations, torque limit
    (scalar, or per joint (n,)) [N m], and ``key``: an int seed or a PRNG key."""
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


def _whole(ratio: float) -> bool:
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, abs(ratio))


def samples_per(interval: float, period: float) -> int:
    """``interval / period`` as an int (callers have checked it is whole)."""
    return int(round(interval / period))


def check_sampling_structure(s) -> None:
    """Static checks of ``s.sampling`` (shapes, rates as whole numbers of
    steps); ValueError naming the field."""
    smp = s.sampling
    if not isinstance(smp, Sampling):
        raise ValueError("Scenario.sampling: expected None or a Sampling "
                         "(udejax.controller.sampled_control(...)), "
                         f"got {type(smp).__name__}")
    for name in ("noise_x", "noise_xdot", "noise_f"):
        if jnp.shape(getattr(smp, name)) != ():
            raise ValueError(f"Scenario.sampling.{name}: expected a scalar, got shape "
                             f"{jnp.shape(getattr(smp, name))}")
    n = s.arm.n_joints
    if jnp.shape(smp.torque_limit) not in ((), (n,)):
        raise ValueError(f"Scenario.sampling.torque_limit: expected a scalar or shape ({n},), one per "
                         f"joint, got {jnp.shape(smp.torque_limit)}")
    if jnp.shape(smp.key) != (2,) or jnp.asarray(smp.key).dtype != jnp.uint32:
        raise ValueError("Scenario.sampling.key: expected a jax.random.PRNGKey, shape (2,) uint32")
    if not (isinstance(smp.period, float) and math.isfinite(smp.period) and smp.period > 0):
        raise ValueError(f"Scenario.sampling.period: must be a finite number > 0 [s], got {smp.period!r}")
    if not (isinstance(smp.delay, float) and math.isfinite(smp.delay)):
        raise ValueError(f"Scenario.sampling.delay: must be a finite number >= 0 [s], got {smp.delay!r}")
    if not _whole(smp.period / s.dt) or round(smp.period / s.dt) < 1:
        raise ValueError(f"Scenario.sampling.period: {smp.period:g} s is not a whole number of "
                         f"plant steps dt = {s.dt:g} s")
    if not (smp.delay >= 0 and _whole(smp.delay / smp.period)):
        raise ValueError(f"Scenario.sampling.delay: {smp.delay:g} s is not a whole number (>= 0) "
                         f"of controller samples of {smp.period:g} s")
    if not _whole(s.record_every * s.dt / smp.period):
        raise ValueError(f"Scenario.record_every: the record interval {s.record_every * s.dt:g} s "
                         f"must be a whole number of controller periods {smp.period:g} s")


def filter_bandwidth(filt) -> float:
    """[rad/s]: the magnitude of G_f's fastest pole, the bandwidth that the
    controller's sample rate must exceed (for 1/(Ts+1) and the Butterworth
    (32), 1/T)."""
    den = np.asarray(filt.den, dtype=float)
    roots = np.roots(den)
    return float(np.abs(roots).max()) if roots.size else 0.0


def check_sampling_values(s) -> None:
    """Value checks of ``s.sampling`` (concrete inputs only)."""
    smp = s.sampling
    for name in ("noise_x", "noise_xdot", "noise_f"):
        v = float(getattr(smp, name))
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"Scenario.sampling.{name}: must be finite and >= 0, got {v}")
    lim = np.asarray(smp.torque_limit, dtype=float)
    if not np.all(lim > 0):
        raise ValueError(f"Scenario.sampling.torque_limit: must be > 0 (inf: none), got {lim.tolist()}")
    if s.controller == "ude":
        rate = 2 * math.pi / smp.period
        band = filter_bandwidth(s.filter)
        if rate <= band:
            raise ValueError(
                f"Scenario.sampling.period: the controller rate 2π/period = {rate:.4g} rad/s is below "
                f"the filter bandwidth {band:.4g} rad/s (G_f's fastest pole); sample faster"
            )
