"""Metrics of a rollout, defined once for the reproduction, tuning and tests.

Every function takes a ``Trajectory`` (and the wall where it needs one), is
pure JAX, and works under ``jit``, ``vmap`` and ``grad``. Per-axis metrics
return ``(m,)``, one value per task axis (2 for the paper's plane). A
diverged trajectory holds NaN samples, so its metrics come out NaN: check
``diverged`` first (``summary`` does). The contact metrics that read the
force along x1 alone (chatter, force variation) assume the paper's wall,
whose normal that is; ``peak_contact_force`` and ``max_wall_deformation``
take a ``HalfSpace`` of any normal.

Batches: a Trajectory with leading batch axes ``B...`` (``f`` of shape
``(B..., N, m)``, as ``simulate_batch`` or ``jax.vmap(simulate)`` return)
gives one value per member, of shape ``(B..., *shape)``, the same as mapping
the metric over the members. Without this, reductions such as ``max`` or
``argmax`` would run over the whole batch and return one number for all of
it. A wall (or any other argument) whose leaves carry the same leading axes
is taken member by member; one without them is shared.

Phases: a sample is *in contact* when the wall's force on the arm is
non-zero, and in the *noncontact phase* otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from types import SimpleNamespace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .plant import HalfSpace, surface

__all__ = [
    "noncontact_rms_error",
    "free_rms_error",
    "peak_contact_force",
    "max_wall_deformation",
    "force_variation",
    "in_contact",
    "first_contact_time",
    "contact_phase",
    "contact_events",
    "contact_impacts",
    "impacts_per_contact",
    "strikes",
    "contact_chatter",
    "ContactChatter",
    "control_peak",
    "control_rms",
    "error_rate",
    "velocity_overshoot",
    "velocity_target",
    "summary",
    "SUMMARY_KEYS",
    "MIN_STEADY_TIME",
]


def _fields(traj) -> dict:
    if dataclasses.is_dataclass(traj):
        return {f.name: getattr(traj, f.name) for f in dataclasses.fields(traj)}
    return dict(vars(traj))  # a hand-built record (SimpleNamespace), as in the tests


def _per_member(metric):
    """Let ``metric(traj, *args, **kwargs)``, written for one rollout, take a
    Trajectory with leading batch axes and return one value per member.

    The batch axes are those of ``traj.f`` before its ``(N, m)``. They are
    flattened into one axis and the metric is ``jax.vmap``-ed over it, then
    every output gets the batch axes back. A field or argument leaf whose
    leading shape is not the batch's (a shared time grid ``t (N,)``, a
    scalar ``diverged``, a shared wall, ``dwell``) is shared by all members.
    """

    @functools.wraps(metric)
    def wrapper(traj, *args, **kwargs):
        f_shape = jnp.shape(traj.f)
        if len(f_shape) < 2 or f_shape[-1] not in (2, 3):
            raise ValueError(f"{metric.__name__}: traj.f must have shape (..., N, m), m = 2 or 3, got {f_shape}")
        batch = f_shape[:-2]
        if not batch:
            return metric(traj, *args, **kwargs)
        size = math.prod(batch)

        def split(tree):
            # (mapped leaves, reshaped to (size, ...)) and (shared leaves), by position.
            leaves, treedef = jax.tree_util.tree_flatten(tree)
            lead = [jnp.shape(x)[:len(batch)] == batch for x in leaves]
            mapped = [jnp.reshape(x, (size,) + jnp.shape(x)[len(batch):]) if m else None
                      for x, m in zip(leaves, lead)]
            return mapped, leaves, lead, treedef

        fields = _fields(traj)
        mapped, leaves, lead, treedef = split((fields, args, kwargs))

        def one(members):
            it = iter(members)
            merged = [next(it) if m else x for x, m in zip(leaves, lead)]
            member_fields, member_args, member_kwargs = jax.tree_util.tree_unflatten(treedef, merged)
            if dataclasses.is_dataclass(traj):
                member = dataclasses.replace(traj, **member_fields)
            else:
                member = SimpleNamespace(**member_fields)
            return metric(member, *member_args, **member_kwargs)

        out = jax.vmap(one)([x for x in mapped if x is not None])
        return jax.tree_util.tree_map(lambda y: jnp.reshape(y, batch + jnp.shape(y)[1:]), out)

    return wrapper


@_per_member
def in_contact(traj) -> jax.Array:
    """``(N,)`` bool: samples at which the wall pushes on the arm (f ≠ 0)."""
    return jnp.any(traj.f != 0, axis=-1)


@_per_member
def first_contact_time(traj) -> jax.Array:
    """Time [s] of the first sample in contact; inf if the arm never touches."""
    touching = in_contact(traj)
    return jnp.where(jnp.any(touching), traj.t[jnp.argmax(touching)], jnp.inf)


@_per_member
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


@_per_member
def strikes(traj) -> jax.Array:
    """``(N,)`` bool: the samples at which the arm strikes the wall, each
    free-to-contact transition (the bounces of an impact included)."""
    c = in_contact(traj)
    before = jnp.concatenate([jnp.zeros((1,), bool), c[:-1]])
    return c & ~before


@_per_member
def contact_impacts(traj) -> jax.Array:
    """Number of times the arm strikes the wall: every free-to-contact sample,
    the bounces of an impact included (an int array)."""
    return jnp.sum(strikes(traj))


@_per_member
def impacts_per_contact(traj, dwell: float = 0.1) -> jax.Array:
    """Impacts per contact phase (phases as in ``contact_events``).

    About 1 to 3 for a contact that settles after a bounce or two; tens when
    the arm chatters against the wall. 0 if the arm never touches it.
    """
    entry, _ = contact_events(traj, dwell)
    return contact_impacts(traj) / jnp.maximum(jnp.sum(entry), 1)


@_per_member
def contact_phase(traj, dwell: float = 0.1) -> tuple[jax.Array, jax.Array]:
    """``(inside, since_entry)``, each ``(N,)``: whether a sample lies within a
    contact phase (from its entry up to, not including, its exit, as in
    ``contact_events``; the short flights of a bounce included), and the time
    [s] since the latest entry (inf before the first)."""
    entry, leave = contact_events(traj, dwell)
    last_entry = jax.lax.cummax(jnp.where(entry, traj.t, -jnp.inf))
    last_exit = jax.lax.cummax(jnp.where(leave, traj.t, -jnp.inf))
    return last_entry > last_exit, traj.t - last_entry


MIN_STEADY_TIME = 0.1
"""A float [s]: a contact counts as held once the arm stays on the wall this
long past its impact transients (``ContactChatter.steady_time``, ``holds``);
a flailing arm that crosses the wall for a few milliseconds does not hold it."""


class ContactChatter(NamedTuple):
    """How a rollout's contact phases end up: settled or chattering.

    Each field is ``()``, or has the leading axes of a vmapped call. The
    *steady part* of a contact phase is what follows its first ``settle``
    seconds (the impact transient), up to its exit.

    rebounds: re-strikes of the wall in the steady part, per contact phase.
      0 when every contact settles (a bounce or two at impact is the
      transient), tens when the arm chatters; inf if the run diverged.
    ripple: [-] peak-to-peak of the normal force's fast part over the steady
      part (less its last ``trend_window``/2 before the exit), relative to
      the mean normal force there. The fast part is the force minus its
      moving average over ``trend_window`` seconds, so the slow rise and
      fall of the force as the reference moves does not count: about 0.01
      for a settled contact, of order 1 for a lightly damped one that rings
      without leaving the wall, several when the arm leaves the wall each
      cycle. 0 without contact; inf if the run diverged.
    frequency: [Hz] the dominant frequency of that fast part (the peak of
      its spectrum): the chatter's frequency when the contact chatters, not
      meaningful when it settles (ripple near 0). NaN if the run diverged.
    steady_time: [s] the total duration of the steady parts. Under
      ``MIN_STEADY_TIME`` (0.1 s) the arm does not hold the wall: it does
      not touch it, or only glances off it, and rebounds 0 then does not
      mean a settled contact. NaN if the run diverged.
    diverged: bool, the rollout blew up (``Trajectory.diverged``).
    """

    rebounds: jax.Array
    ripple: jax.Array
    frequency: jax.Array
    steady_time: jax.Array
    diverged: jax.Array

    @property
    def chatters(self) -> jax.Array:
        """bool: the arm re-strikes the wall after the impact transient, or diverged."""
        return self.rebounds > 0

    @property
    def holds(self) -> jax.Array:
        """bool: the arm stays on the wall for at least ``MIN_STEADY_TIME``
        past its impact transients (not diverged)."""
        return self.steady_time >= MIN_STEADY_TIME

    @property
    def settles(self) -> jax.Array:
        """bool: the arm holds the wall and never re-strikes it after the transient."""
        return (self.rebounds == 0) & self.holds


@_per_member
def contact_chatter(traj, settle: float = 0.1, trend_window: float = 0.1,
                    dwell: float = 0.1) -> ContactChatter:
    """Does the contact settle or chatter, and how badly (``ContactChatter``).

    ``settle`` [s]: the impact transient at the start of each contact phase,
    left out. ``trend_window`` [s]: the moving average that the ripple and
    the frequency are taken against. ``dwell`` [s]: as in
    ``contact_events`` (what separates contact phases). Needs uniformly
    spaced samples (every Trajectory has them) for the frequency.
    """
    inside, since = contact_phase(traj, dwell)
    steady = inside & (since >= settle)
    entry, leave = contact_events(traj, dwell)
    rebounds = jnp.sum(strikes(traj) & steady) / jnp.maximum(jnp.sum(entry), 1)

    t = traj.t
    # The ripple leaves out the last half window before each exit: there the
    # moving average already sees the free flight after it, and the force's
    # smooth fall to zero would count as ripple.
    until_exit = jax.lax.cummin(jnp.where(leave, t, jnp.inf), reverse=True) - t
    core = steady & (until_exit >= 0.5 * trend_window)
    fn = jnp.where(jnp.isfinite(traj.f[:, 0]), -traj.f[:, 0], 0.0)
    # Moving average from the running integral, so that the window is in
    # seconds whatever the sampling; clipped at the ends of the record.
    integral = jnp.concatenate([jnp.zeros((1,), fn.dtype),
                                jnp.cumsum(0.5 * (fn[1:] + fn[:-1]) * jnp.diff(t))])
    lo = jnp.maximum(t - 0.5 * trend_window, t[0])
    hi = jnp.minimum(t + 0.5 * trend_window, t[-1])
    trend = (jnp.interp(hi, t, integral) - jnp.interp(lo, t, integral)) / (hi - lo)
    fast = jnp.where(core, fn - trend, 0.0)
    n_core = jnp.sum(core)
    mean = jnp.sum(jnp.where(core, fn, 0.0)) / jnp.maximum(n_core, 1)
    spread = jnp.max(jnp.where(core, fast, -jnp.inf)) - jnp.min(jnp.where(core, fast, jnp.inf))
    ripple = jnp.where(n_core > 0, spread / jnp.where(mean > 0, mean, 1.0), 0.0)

    # Zero-padded to 4x the record, for a finer grid of frequencies.
    n_fft = 1 << int(np.ceil(np.log2(4 * t.shape[0])))
    power = jnp.abs(jnp.fft.rfft(fast, n_fft))
    step = (t[-1] - t[0]) / (t.shape[0] - 1)
    k = jnp.argmax(power.at[0].set(-1.0))  # not the mean
    frequency = jnp.where(n_core > 0, k / (n_fft * step), 0.0)

    bad = jnp.asarray(traj.diverged)
    return ContactChatter(
        rebounds=jnp.where(bad, jnp.inf, rebounds),
        ripple=jnp.where(bad, jnp.inf, ripple),
        frequency=jnp.where(bad, jnp.nan, frequency),
        steady_time=jnp.where(bad, jnp.nan, jnp.sum(steady) * step),
        diverged=bad,
    )


@_per_member
def noncontact_rms_error(traj) -> jax.Array:
    """``(m,)`` [m]: RMS of the tracking error e = x - x_d over the noncontact
    phase, per task axis. NaN if the arm is never free."""
    free = ~in_contact(traj)[:, None]
    n = jnp.sum(free)
    return jnp.sqrt(jnp.sum(jnp.where(free, traj.e**2, 0.0), axis=0) / n)


@_per_member
def free_rms_error(traj, dwell: float = 0.1) -> jax.Array:
    """``(m,)`` [m]: RMS of the tracking error over the samples outside every
    contact phase (``contact_phase``), per task axis. NaN if there are none.

    Unlike ``noncontact_rms_error``, which takes every sample with f = 0,
    this leaves out the flights of a bounce or of chatter, where the arm is
    off the wall but x_d is still beyond it: it measures free motion only.
    NaN if the run diverged (its NaN samples would otherwise count as
    contact, and the error before the divergence would pass for the run's).
    """
    inside, _ = contact_phase(traj, dwell)
    free = (~inside & ~in_contact(traj))[:, None]
    rms = jnp.sqrt(jnp.sum(jnp.where(free, traj.e**2, 0.0), axis=0) / jnp.sum(free))
    return jnp.where(jnp.asarray(traj.diverged), jnp.nan, rms)


@_per_member
def max_wall_deformation(traj, wall) -> jax.Array:
    """[m]: the deepest penetration of the wall, max(0, max δ): δ = x1 - x_w
    for the paper's ``Wall``, n·x - offset for a ``HalfSpace``."""
    depth = jax.vmap(lambda x: surface(wall, x, x)[0])(traj.x)
    return jnp.maximum(0.0, jnp.max(depth))


@_per_member
def peak_contact_force(traj, wall=None) -> jax.Array:
    """[N]: the largest normal force: max |f1| against the paper's wall (or
    with ``wall`` None), max |f·n| against a ``HalfSpace`` of normal n."""
    if isinstance(wall, HalfSpace):
        return _tied_max(jnp.abs(traj.f @ wall.normal))
    return _tied_max(jnp.abs(traj.f[:, 0]))


# Samples within _TIE_RTOL of the largest count as tied with it.
_TIE_RTOL = 1e-10


@jax.custom_jvp
def _tied_max(v):
    """``max(v)`` over a 1-D ``v``, whose derivative is the mean of those of
    the samples tied with the max to _TIE_RTOL (relative).

    A periodic contact repeats its impact spike, the same to 1e-13 N from
    one period to the next, so which sample is the largest is decided by
    rounding; ``jnp.max``'s derivative (the largest sample's alone) would
    then change with the last digits of the rollout, and a gradient-based
    tuning with it. The mean over the tie is the same for any such rounding.
    """
    return jnp.max(v)


@_tied_max.defjvp
def _tied_max_jvp(primals, tangents):
    (v,), (dv,) = primals, tangents
    top = jnp.max(v)
    tied = v >= top - _TIE_RTOL * jnp.abs(top)
    return top, jnp.sum(jnp.where(tied, dv, 0.0)) / jnp.sum(tied)


@_per_member
def velocity_target(traj) -> jax.Array:
    """``(N, m)`` [m/s]: the velocity the target impedance settles to, ẋ_d out
    of contact, and ẋ_d with its x1 entry set to 0 in contact ((0, ẋ_d2) in
    the plane): x1 is held by the paper's wall, whose normal it is. Against
    a ``HalfSpace`` of another normal it still zeroes x1."""
    touching = in_contact(traj)[:, None]
    pinned = traj.xd_dot.at[:, 0].set(0.0)
    return jnp.where(touching, pinned, traj.xd_dot)


@_per_member
def velocity_overshoot(traj, window: float = 0.4) -> jax.Array:
    """``(2, m)`` [m/s]: peak |ẋ - velocity_target| within ``window`` [s] after
    contact entries (row 0) and exits (row 1), per task axis (columns); for
    the paper's wall, as ``velocity_target`` is.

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


@_per_member
def error_rate(traj) -> jax.Array:
    """``(m,)`` [m/s]: mean |ė| = |ẋ - ẋ_d| over the noncontact phase, per task axis.

    It grows when the tracking error oscillates (Figs. 6 and 8 (d)-(e)).
    NaN if the arm is never free.
    """
    free = ~in_contact(traj)[:, None]
    edot = jnp.abs(traj.xdot - traj.xd_dot)
    return jnp.sum(jnp.where(free, edot, 0.0), axis=0) / jnp.sum(free)


@_per_member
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


@_per_member
def control_rms(traj) -> jax.Array:
    """``(m,)`` [N]: RMS of the Cartesian control F over the whole run, per task axis."""
    return jnp.sqrt(jnp.mean(traj.F**2, axis=0))


@_per_member
def control_peak(traj) -> jax.Array:
    """``(m,)`` [N]: the largest |F| over the whole run, per task axis."""
    return jnp.max(jnp.abs(traj.F), axis=0)


SUMMARY_KEYS = (
    "rms_error", "max_deformation", "peak_force", "overshoot_entry", "overshoot_exit",
    "error_rate", "force_variation", "impacts_per_contact", "rebounds", "control_rms", "control_peak",
    "first_contact", "diverged",
)
"""The keys of ``summary``'s dict, in its order: a tuple of str."""


def summary(traj, wall) -> dict:
    """Every metric above by name, NaN where the run diverged.

    ``traj``: a Trajectory (batch axes allowed, as for every metric);
    ``wall``: the ``Wall`` or ``HalfSpace`` it ran against. Keys, in the
    order of ``SUMMARY_KEYS`` (a dict that passes through jit comes back
    with sorted keys), each ``()`` unless shown, m the task axes:

    - ``rms_error`` (m,) [m]: ``noncontact_rms_error``;
    - ``max_deformation`` [m]: ``max_wall_deformation``;
    - ``peak_force`` [N]: ``peak_contact_force``;
    - ``overshoot_entry``, ``overshoot_exit`` (m,) [m/s]: the rows of
      ``velocity_overshoot``;
    - ``error_rate`` (m,) [m/s]: ``error_rate``;
    - ``force_variation`` [N/s]: ``force_variation``;
    - ``impacts_per_contact`` [-]: ``impacts_per_contact``;
    - ``rebounds`` [-]: re-strikes per contact phase, of ``contact_chatter``;
    - ``control_rms``, ``control_peak`` (m,) [N]: ``control_rms``,
      ``control_peak``;
    - ``first_contact`` [s]: ``first_contact_time``;
    - ``diverged``: bool, ``Trajectory.diverged``.

    Compiled once per shape of ``traj`` (one program, where the metrics
    called one by one would compile each of their operations).
    """
    # A hand-built record (a SimpleNamespace) is not a pytree, so it cannot
    # pass through jit; it gets the same metrics uncompiled.
    run = _summary_compiled if dataclasses.is_dataclass(traj) else _summary_members
    out = run(traj, wall)
    return {k: out[k] for k in SUMMARY_KEYS}


@_per_member
def _summary_members(traj, wall) -> dict:
    over = velocity_overshoot(traj)
    out = dict(
        rms_error=noncontact_rms_error(traj),
        max_deformation=max_wall_deformation(traj, wall),
        peak_force=peak_contact_force(traj, wall),
        overshoot_entry=over[0],
        overshoot_exit=over[1],
        error_rate=error_rate(traj),
        force_variation=force_variation(traj),
        impacts_per_contact=impacts_per_contact(traj),
        rebounds=contact_chatter(traj).rebounds,
        control_rms=control_rms(traj),
        control_peak=control_peak(traj),
        first_contact=first_contact_time(traj),
    )
    out = {k: jnp.where(traj.diverged, jnp.nan, v) for k, v in out.items()}
    out["diverged"] = traj.diverged
    return out


_summary_compiled = jax.jit(_summary_members)
