"""Sampled-data control: the controller runs at its own rate.

By default (``Scenario.sampling = None``) the controller is continuous, as in
the paper. With ``Scenario.sampling = sampled_control(period=1e-3, ...)``:

- The controller samples the plant every ``period`` [s] (a whole number of
  plant steps dt) and holds its joint torque until the next sample
  (zero-order hold, ZOH). The plant and the wall are still integrated by RK4
  at dt (``_kernel.plant_rk4_step``), so the wall's force stays continuous.
- The UDE filter states are discretised by exact ZOH: with the block
  ż = A z + B u, y = C z + D u of ``ude_blocks``,

      z[k+1] = Φ z[k] + Γ u[k],   y[k] = C z[k] + D u[k],
      [[Φ, Γ], [0, I]] = exp([[A, B], [0, 0]] · period),

  which is exact for inputs u held constant over a period (they are: u is
  computed from the sampled measurements). F[k] = M_x0 M_d(t_k)⁻¹ y[k] as in
  (16)/(17). The computed-torque baseline has no state and is evaluated at
  each sample.
- Measurements x, ẋ, f may carry Gaussian noise (standard deviations
  ``noise_x`` [m], ``noise_xdot`` [m/s], ``noise_f`` [N], per axis), drawn
  from ``key`` folded with the sample index, so the same key gives the same
  run, and keys vmap.
- The controller may see its measurements ``delay`` [s] late, a whole
  number of samples; before the first delayed sample arrives it sees the
  true initial measurement. (The baseline's joint measurements q, q̇ are
  delayed with the rest, noise-free.)
- The commanded joint torque τ = Jᵀ(q_meas) F is clipped to
  ±``torque_limit`` [N m] per joint (inf: no saturation).

The recorded Trajectory keeps the continuous rollout's time grid (one sample
every ``record_every`` plant steps, which must be a whole number of
controller periods); F and τ are the values held from that sample on.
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
    of the measurement noise on each axis. torque_limit: (2,) joint torque
    saturation [N m]. key: (2,) uint32 PRNG key (``jax.random.PRNGKey``).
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
    (scalar or per joint (2,)) [N m], and ``key``: an int seed or a PRNG key."""
    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    limit = as_float(torque_limit)
    return Sampling(
        noise_x=as_float(noise_x), noise_xdot=as_float(noise_xdot), noise_f=as_float(noise_f),
        torque_limit=jnp.broadcast_to(limit, (2,)) if jnp.ndim(limit) == 0 else limit,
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
    if jnp.shape(smp.torque_limit) != (2,):
        raise ValueError(f"Scenario.sampling.torque_limit: expected shape (2,), got "
                         f"{jnp.shape(smp.torque_limit)}")
    if jnp.shape(smp.key) != (2,) or jnp.asarray(smp.key).dtype != jnp.uint32:
        raise ValueError("Scenario.sampling.key: expected a jax.random.PRNGKey, shape (2,) uint32")
    if not (isinstance(smp.period, float) and smp.period > 0):
        raise ValueError(f"Scenario.sampling.period: must be a number > 0 [s], got {smp.period!r}")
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


def zoh(blocks, period):
    """Exact ZOH discretisation ``(Φ: (n, n), Γ: (n, m))`` of ż = A z + B u."""
    n, m = blocks.B.shape
    aug = jnp.zeros((n + m, n + m), blocks.A.dtype)
    aug = aug.at[:n, :n].set(blocks.A * period).at[:n, n:].set(blocks.B * period)
    e = jax.scipy.linalg.expm(aug)
    return e[:n, :n], e[:n, n:]


def rollout(s):
    """One sampled-data rollout of ``s`` (``s.sampling`` set); traceable, vmappable.

    Returns a Trajectory on the continuous rollout's time grid.
    """
    # Imported here: _simulate dispatches to this module.
    from . import _kernel
    from ._baseline import computed_torque
    from ._controller import control_inputs
    from ._plant import forward_kinematics, jacobian
    from ._reference import reference_derivatives
    from ._simulate import _healthy, _model, _pair, _trajectory, controller_blocks, initial_state
    from ._wall import contact_force

    check_sampling_structure(s)  # static: runs at trace time, even unchecked
    smp = s.sampling
    blocks = controller_blocks(s)
    n = blocks.A.shape[0]
    hold = samples_per(smp.period, s.dt)
    delay = samples_per(smp.delay, smp.period)
    per_record = samples_per(s.record_every * s.dt, smp.period)
    n_records = samples_per(s.t_final, smp.period) // per_record
    k = _kernel.constants(s.arm, s.wall, _pair(s.Mx0, False), blocks, _model(s, s.model))
    phi, gamma = zoh(blocks, smp.period) if n else (blocks.A, blocks.B)
    dtype = jnp.result_type(s.q0)
    dt = jnp.asarray(s.dt, dtype)
    period = jnp.asarray(smp.period, dtype)
    sigma = jnp.stack([smp.noise_x] * 2 + [smp.noise_xdot] * 2 + [smp.noise_f] * 2).astype(dtype)
    mx0 = jnp.broadcast_to(s.Mx0, (2,))

    def measure(y):
        """True (q, q̇, x, ẋ, f): (10,)."""
        x = forward_kinematics(s.arm, y[0:2])
        xdot = jacobian(s.arm, y[0:2]) @ y[2:4]
        return jnp.concatenate([y[0:4], x, xdot, contact_force(s.wall, x, xdot)])

    def controller(i, y, z, buf):
        """The control at sample i: ``(F, τ, z_next, buf_next, true measurement)``."""
        t = i * period
        true = measure(y)
        noise = sigma * jax.random.normal(jax.random.fold_in(smp.key, i), (6,), dtype)
        buf = jnp.concatenate([buf[1:], (true.at[4:].add(noise))[None]])
        m = buf[0]  # the measurement `delay` samples old
        q, qdot, x, xdot, f = m[0:2], m[2:4], m[4:6], m[6:8], m[8:10]
        if s.controller == "ude":
            u = control_inputs(s, t, x, xdot, f)
            F = mx0 / jnp.broadcast_to(s.Md(t), (2,)) * (z @ blocks.C + u @ blocks.D)  # (16)/(17)
            z = z @ phi.T + u @ gamma.T  # exact ZOH
        else:
            F = computed_torque(s, t, q, qdot, x, xdot, f)
        tau = jnp.clip(jacobian(s.arm, q).T @ F, -smp.torque_limit, smp.torque_limit)
        return F, tau, z, buf, true

    def pack(y, z):
        return jnp.concatenate([y, z.reshape(-1)])

    def plant_step(carry, _):
        y, bad, tau, z = carry
        y_new = _kernel.plant_rk4_step(k, y, dt, (tau[0], tau[1]))
        bad = bad | ~_healthy(pack(y_new, z), s.dt)
        return (jnp.where(bad, y, y_new), bad, tau, z), None

    def sample_step(carry, i):
        y, z, buf, bad = carry
        F, tau, z_new, buf, _ = controller(i, y, z, buf)
        (y, bad, _, _), _ = jax.lax.scan(plant_step, (y, bad, tau, z_new), None, length=hold)
        z = jnp.where(bad, z, z_new)
        return (y, z, buf, bad), None

    def record(i, y, z, buf, bad):
        F, tau, _, _, true = controller(i, y, z, buf)
        t = i * period
        xd, vd, _ = reference_derivatives(s.reference, t)
        rec = dict(q=y[0:2], qdot=y[2:4], x=true[4:6], xdot=true[6:8], xd=xd, xd_dot=vd,
                   e=true[4:6] - xd, f=true[8:10], F=F, tau=tau, z=z)
        rec = {name: jnp.where(bad, jnp.nan, v) for name, v in rec.items()}
        rec["t"] = t
        return rec

    def block(carry, j):
        y, z, buf, bad = carry
        i0 = j * per_record
        rec = record(i0, y, z, buf, bad)
        carry, _ = jax.lax.scan(sample_step, carry, i0 + jnp.arange(per_record))
        return carry, rec

    y0 = initial_state(s, blocks)
    y = jnp.concatenate([y0.q, y0.qdot])
    buf0 = jnp.broadcast_to(measure(y), (delay + 1, 10))
    start = (y, y0.z, buf0, ~_healthy(pack(y, y0.z), s.dt))
    (y, z, buf, bad), recs = jax.lax.scan(jax.checkpoint(block), start, jnp.arange(n_records))
    last = record(n_records * per_record, y, z, buf, bad)
    recs = {name: jnp.concatenate([v, last[name][None]]) for name, v in recs.items()}
    return _trajectory(recs, bad)
