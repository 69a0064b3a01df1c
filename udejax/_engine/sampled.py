"""Sampled-data control: the controller runs at its own rate.

By default (``Scenario.sampling = None``) the controller is continuous, as in
the paper. With ``Scenario.sampling = sampled_control(period=1e-3, ...)`` (controller/_sampling.py):

- The controller samples the plant every ``period`` [s] (a whole number of
  plant steps dt) and holds its joint torque until the next sample
  (zero-order hold, ZOH). The plant and the wall are still integrated by RK4
  at dt, so the wall's force stays continuous: in the fast path's kernel
  (``kernel.plant_rk4_step``) for Table I's arm against the paper's wall,
  and in matrix form (``loop.plant_rate``) for any other plant or surface.
- The UDE filter states are discretised by exact ZOH: with the block
  ż = A z + B u, y = C z + D u of ``ude_blocks``,

      z[k+1] = Φ z[k] + Γ u[k],   y[k] = C z[k] + D u[k],
      [[Φ, Γ], [0, I]] = exp([[A, B], [0, 0]] · period),

  which is exact for inputs u held constant over a period (they are: u is
  computed from the sampled measurements). F[k] = M_x0 M_d(t_k)⁻¹ y[k] as in
  (16)/(17): ``controller.control`` with (Φ, Γ) in place of (A, B), on
  the measurements of ``loop.measure``, as in the matrix form. The
  computed-torque baseline has no state and is evaluated at each sample.
- Measurements x, ẋ, f may carry Gaussian noise (standard deviations
  ``noise_x`` [m], ``noise_xdot`` [m/s], ``noise_f`` [N], per axis), drawn
  from ``key`` folded with the sample index, so the same key gives the same
  run, and keys vmap.
- The controller may see its measurements ``delay`` [s] late, a whole
  number of samples; before the first delayed sample arrives it sees the
  true initial measurement. (The baseline's joint measurements q, q̇ are
  delayed with the rest, noise-free.)
- The commanded joint torque τ = Jᵀ(q_meas) F (plus a redundant arm's
  posture torque, from the same measurements) is clipped to
  ±``torque_limit`` [N m] per joint (inf: no saturation).

The recorded Trajectory keeps the continuous rollout's time grid (one sample
every ``record_every`` plant steps, which must be a whole number of
controller periods); F and τ are the values held from that sample on.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._pytree import vary_with
from .._scenario import check_scenario
from ..controller import computed_torque, control, null_space_torque
from ..plant import jacobian
from ..schedules import reference_derivatives
from . import kernel
from .loop import (
    axis_pair,
    controller_blocks,
    healthy,
    initial_state,
    measure,
    nominal_model,
    plant_rate,
    rk4_step,
    trajectory,
)


def zoh(blocks, period):
    """Exact ZOH discretisation ``(Φ: (n, n), Γ: (n, m))`` of ż = A z + B u."""
    n, m = blocks.B.shape
    aug = jnp.zeros((n + m, n + m), blocks.A.dtype)
    aug = aug.at[:n, :n].set(blocks.A * period).at[:n, n:].set(blocks.B * period)
    # More squarings than JAX's default 16: output feedback's extended block
    # (17) with a small τ_d reaches entries of 1e6 at a 0.1 ms period, and
    # expm gave NaN there with 16 (finite with 32; SciPy's agrees to 3e-11).
    e = jax.scipy.linalg.expm(aug, max_squarings=64)
    return e[:n, :n], e[:n, n:]


def samples_per(interval: float, period: float) -> int:
    """``interval / period`` as an int (``check_scenario`` has checked that it is whole)."""
    return int(round(interval / period))


def rollout(s):
    """One sampled-data rollout of ``s`` (``s.sampling`` set); traceable, vmappable.

    Returns a Trajectory on the continuous rollout's time grid.
    """
    check_scenario(s, numeric=False)  # static: runs at trace time, even unchecked
    smp = s.sampling
    n, m = s.arm.n_joints, s.arm.task_dim
    blocks = controller_blocks(s)
    hold = samples_per(smp.period, s.dt)
    delay = samples_per(smp.delay, smp.period)
    per_record = samples_per(s.record_every * s.dt, smp.period)
    n_records = samples_per(s.t_final, smp.period) // per_record
    discrete = blocks
    if blocks.A.shape[0]:  # the filter as the map z[k] -> z[k+1], which control() steps in place of ż
        phi, gamma = zoh(blocks, smp.period)
        discrete = blocks.replace(A=phi, B=gamma)
    dtype = jnp.result_type(s.q0)
    dt = jnp.asarray(s.dt, dtype)
    period = jnp.asarray(smp.period, dtype)
    # The measurement vector (q, q̇, x, ẋ, f): 2n + 3m entries; noise on x, ẋ, f.
    sigma = jnp.concatenate([jnp.broadcast_to(v, (m,)) for v in (smp.noise_x, smp.noise_xdot, smp.noise_f)])
    sigma = sigma.astype(dtype)
    limit = jnp.broadcast_to(smp.torque_limit, (n,))
    if kernel.in_kernel(s):
        k = kernel.constants(s.arm, s.wall, axis_pair(s.Mx0, False), blocks, nominal_model(s, s.model))

        def plant_rk4_step(y, tau):
            return kernel.plant_rk4_step(k, y, dt, (tau[0], tau[1]))
    else:
        def plant_rk4_step(y, tau):
            return rk4_step(lambda v: plant_rate(s, v, tau), y, dt)

    def measured(y):
        """True (q, q̇, x, ẋ, f): (2n + 3m,)."""
        x, xdot, _, f = measure(s, y[:n], y[n:])
        return jnp.concatenate([y, x, xdot, f])

    def controller(i, y, z, buf):
        """The control at sample i: ``(F, τ, z_next, buf_next, true measurement)``."""
        t = i * period
        true = measured(y)
        noise = sigma * jax.random.normal(jax.random.fold_in(smp.key, i), (3 * m,), dtype)
        buf = jnp.concatenate([buf[1:], (true.at[2 * n:].add(noise))[None]])
        meas = buf[0]  # the measurement `delay` samples old
        q, qdot = meas[:n], meas[n:2 * n]
        x, xdot, f = (meas[2 * n + i * m:2 * n + (i + 1) * m] for i in range(3))
        J = jacobian(s.arm, q)
        tau_n = None if s.posture is None else null_space_torque(s.posture, J, q, qdot)
        if s.controller == "ude":
            F, z = control(s, discrete, t, z, x, xdot, f)  # (16)/(17); z by exact ZOH
        else:
            F = computed_torque(s, t, q, qdot, x, xdot, f, tau_n)
        tau = J.T @ F if tau_n is None else J.T @ F + tau_n
        return F, jnp.clip(tau, -limit, limit), z, buf, true

    def pack(y, z):
        return jnp.concatenate([y, z.reshape(-1)])

    def plant_step(carry, _):
        y, bad, tau, z = carry
        y_new = plant_rk4_step(y, tau)
        bad = bad | ~healthy(pack(y_new, z), s.dt, n)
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
        x, xdot, f = (true[2 * n + j * m:2 * n + (j + 1) * m] for j in range(3))
        rec = dict(q=y[:n], qdot=y[n:], x=x, xdot=xdot, xd=xd, xd_dot=vd, e=x - xd, f=f, F=F, tau=tau, z=z)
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
    buf0 = jnp.broadcast_to(measured(y), (delay + 1, 2 * n + 3 * m))
    # The carry starts as batched (and as perturbed) as the samples make it.
    start = vary_with((y, y0.z, buf0, ~healthy(pack(y, y0.z), s.dt, n)), s)
    (y, z, buf, bad), recs = jax.lax.scan(jax.checkpoint(block), start, jnp.arange(n_records))
    last = record(n_records * per_record, y, z, buf, bad)
    recs = {name: jnp.concatenate([v, last[name][None]]) for name, v in recs.items()}
    return trajectory(recs, bad)
