"""Metrics of a rollout, defined once for the reproduction, tuning and tests.

Every function takes a ``Trajectory`` (and the wall where it needs one), is
pure JAX, and works under ``jit``, ``vmap`` and ``grad``. Per-axis metrics
return ``(2,)``. A diverged trajectory holds NaN samples, so its metrics come
out NaN: check ``diverged`` first (``summary`` does).

Phases: a sample is *in contact* when the wall's force on the arm is
non-zero, and in the *noncontact phase* otherwise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def in_contact(traj) -> jax.Array:
    """``(N,)`` bool: samples at which the wall pushes on the arm (f ≠ 0)."""
    return jnp.any(traj.f != 0, axis=-1)


def first_contact_time(traj) -> jax.Array:
    """Time [s] of the first sample in contact; inf if the arm never touches."""
    touching = in_contact(traj)
    return jnp.where(jnp.any(touching), traj.t[jnp.argmax(touching)], jnp.inf)


def contact_events(traj, dwell: float = 0.1) -> tuple[jax.Array, jax.Array]:
    """``(entry, exit)``, each ``(N,)`` bool: where contact phases begin and end.

    An entry is a first sample in contact after at least ``dwell`` [s] free;
    an exit is a first free sample followed by at least ``dwell`` free. The
    brief bounces of an impact, where the arm leaves the wall for a few
    milliseconds, are part of the contact phase, not events of their own.
    """
    c = in_contact(traj)
    t = traj.t
    last_contact = jax.lax.cummax(jnp.where(c, t, -jnp.inf))
    prev_contact = jnp.concatenate([jnp.full((1,), -jnp.inf, t.dtype), last_contact[:-1]])
    next_contact = jax.lax.cummin(jnp.where(c, t, jnp.inf), reverse=True)
    before = jnp.concatenate([jnp.zeros((1,), bool), c[:-1]])
    entry = c & ~before & (t - prev_contact >= dwell)
    leave = ~c & before & (next_contact - t >= dwell)
    return entry, leave


def contact_impacts(traj) -> jax.Array:
    """Number of times the arm strikes the wall: every free-to-contact sample,
    the bounces of an impact included (an int array)."""
    c = in_contact(traj)
    before = jnp.concatenate([jnp.zeros((1,), bool), c[:-1]])
    return jnp.sum(c & ~before)


def impacts_per_contact(traj, dwell: float = 0.1) -> jax.Array:
    """Impacts per contact phase (phases as in ``contact_events``).

    About 1 to 3 for a contact that settles after a bounce or two; tens when
    the arm chatters against the wall. 0 if the arm never touches it.
    """
    entry, _ = contact_events(traj, dwell)
    return contact_impacts(traj) / jnp.maximum(jnp.sum(entry), 1)


def noncontact_rms_error(traj) -> jax.Array:
    """``(2,)`` [m]: RMS of the tracking error e = x - x_d over the noncontact
    phase, per axis. NaN if the arm is never free."""
    free = ~in_contact(traj)[:, None]
    n = jnp.sum(free)
    return jnp.sqrt(jnp.sum(jnp.where(free, traj.e**2, 0.0), axis=0) / n)


def max_wall_deformation(traj, wall) -> jax.Array:
    """[m]: the deepest penetration of the wall, max(0, max x1 - x_w)."""
    return jnp.maximum(0.0, jnp.max(traj.x[:, 0] - wall.position))


def peak_contact_force(traj) -> jax.Array:
    """[N]: the largest normal force, max |f1|."""
    return jnp.max(jnp.abs(traj.f[:, 0]))


def velocity_target(traj) -> jax.Array:
    """``(N, 2)`` [m/s]: the velocity the target impedance settles to, ẋ_d out
    of contact, and (0, ẋ_d2) against the wall (x1 is held by it)."""
    touching = in_contact(traj)[:, None]
    pinned = traj.xd_dot.at[:, 0].set(0.0)
    return jnp.where(touching, pinned, traj.xd_dot)


def velocity_overshoot(traj, window: float = 0.4) -> jax.Array:
    """``(2, 2)`` [m/s]: peak |ẋ - velocity_target| within ``window`` [s] after
    contact entries (row 0) and exits (row 1), per axis (columns).

    This is the velocity transient of Figs. 4 and 7 (d)-(e): how far the
    arm's velocity strays from what the target impedance settles to when the
    environment changes. 0 if there is no such event.
    """
    dev = jnp.abs(traj.xdot - velocity_target(traj))

    def after(event):
        last = jax.lax.cummax(jnp.where(event, traj.t, -jnp.inf))
        near = (traj.t - last <= window)[:, None]
        return jnp.max(jnp.where(near, dev, 0.0), axis=0)

    entry, leave = contact_events(traj)
    return jnp.stack([after(entry), after(leave)])


def error_rate(traj) -> jax.Array:
    """``(2,)`` [m/s]: mean |ė| = |ẋ - ẋ_d| over the noncontact phase, per axis.

    It grows when the tracking error oscillates (Figs. 6 and 8 (d)-(e)).
    """
    free = ~in_contact(traj)[:, None]
    edot = jnp.abs(traj.xdot - traj.xd_dot)
    return jnp.sum(jnp.where(free, edot, 0.0), axis=0) / jnp.sum(free)


def force_variation(traj) -> jax.Array:
    """[N/s]: total variation of the normal force per second of contact,
    Σ |Δf1| / (contact time), over consecutive samples both in contact.

    It grows when the contact force oscillates (Fig. 6(c)). 0 without contact.
    """
    c = in_contact(traj)
    both = c[1:] & c[:-1]
    dt = jnp.diff(traj.t)
    total = jnp.sum(jnp.where(both, jnp.abs(jnp.diff(traj.f[:, 0])), 0.0))
    return total / jnp.maximum(jnp.sum(jnp.where(both, dt, 0.0)), dt[0])


def control_rms(traj) -> jax.Array:
    """``(2,)`` [N]: RMS of the Cartesian control F over the whole run."""
    return jnp.sqrt(jnp.mean(traj.F**2, axis=0))


def control_peak(traj) -> jax.Array:
    """``(2,)`` [N]: the largest |F| over the whole run."""
    return jnp.max(jnp.abs(traj.F), axis=0)


SUMMARY_KEYS = (
    "rms_error", "max_deformation", "peak_force", "overshoot_entry", "overshoot_exit",
    "error_rate", "force_variation", "impacts_per_contact", "control_rms", "control_peak", "first_contact", "diverged",
)


def summary(traj, wall) -> dict:
    """Every metric above by name, NaN where the run diverged.

    Keys, in the order of ``SUMMARY_KEYS`` (a dict that passes through jit
    comes back with sorted keys): ``rms_error`` (2,), ``max_deformation``, ``peak_force``,
    ``overshoot_entry`` (2,), ``overshoot_exit`` (2,), ``error_rate`` (2,),
    ``force_variation``, ``impacts_per_contact``, ``control_rms`` (2,),
    ``control_peak`` (2,), ``first_contact``, ``diverged``.
    """
    over = velocity_overshoot(traj)
    out = dict(
        rms_error=noncontact_rms_error(traj),
        max_deformation=max_wall_deformation(traj, wall),
        peak_force=peak_contact_force(traj),
        overshoot_entry=over[0],
        overshoot_exit=over[1],
        error_rate=error_rate(traj),
        force_variation=force_variation(traj),
        impacts_per_contact=impacts_per_contact(traj),
        control_rms=control_rms(traj),
        control_peak=control_peak(traj),
        first_contact=first_contact_time(traj),
    )
    out = {k: jnp.where(traj.diverged, jnp.nan, v) for k, v in out.items()}
    out["diverged"] = traj.diverged
    return out
