"""The metric definitions, on hand-built trajectories with known answers."""

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np

import udejax as u


def _traj():
    t = jnp.arange(0.0, 1.0001, 0.01)  # 101 samples
    n = t.shape[0]
    # Contact on [0.30, 0.60), with a 20 ms bounce at 0.32-0.33, then free.
    touch = ((t >= 0.30) & (t < 0.60)) & ~((t >= 0.32) & (t < 0.34))
    f = jnp.stack([jnp.where(touch, -2.0 - t, 0.0), jnp.zeros(n)], axis=1)
    e = jnp.stack([0.01 * jnp.ones(n), -0.02 * jnp.ones(n)], axis=1)
    x = jnp.stack([1.16 + jnp.where(touch, 0.001, -0.01), jnp.ones(n)], axis=1)
    xd_dot = jnp.stack([0.1 * jnp.ones(n), 0.2 * jnp.ones(n)], axis=1)
    xdot = xd_dot + jnp.where((t >= 0.6) & (t < 0.7), 0.05, 0.0)[:, None]
    F = jnp.stack([3.0 * jnp.ones(n), -4.0 * jnp.ones(n)], axis=1).at[50].set(jnp.array([10.0, -1.0]))
    return SimpleNamespace(t=t, f=f, e=e, x=x, xdot=xdot, xd_dot=xd_dot, F=F, diverged=jnp.array(False))


def test_contact_phase_and_events_ignore_a_bounce():
    tr = _traj()
    entry, leave = u.contact_events(tr)
    np.testing.assert_allclose(np.asarray(tr.t)[np.asarray(entry)], [0.30], atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.t)[np.asarray(leave)], [0.60], atol=1e-12)
    assert float(u.first_contact_time(tr)) == np.float64(np.asarray(tr.t)[30])


def test_impacts_count_bounces_within_one_contact_phase():
    tr = _traj()
    assert int(u.contact_impacts(tr)) == 2  # the strike at 0.30 s and the bounce back at 0.34 s
    np.testing.assert_allclose(u.impacts_per_contact(tr), 2.0)


def test_tracking_force_deformation_and_control():
    tr = _traj()
    np.testing.assert_allclose(u.noncontact_rms_error(tr), [0.01, 0.02], rtol=1e-12)
    np.testing.assert_allclose(u.max_wall_deformation(tr, u.paper_wall()), 0.001, rtol=1e-9)
    np.testing.assert_allclose(u.peak_contact_force(tr), 2.59, rtol=1e-12)
    np.testing.assert_allclose(u.control_peak(tr), [10.0, 4.0])
    rms = np.sqrt(((100 * 9 + 100) / 101, (100 * 16 + 1) / 101))
    np.testing.assert_allclose(u.control_rms(tr), rms, rtol=1e-12)


def test_velocity_overshoot_and_error_rate():
    tr = _traj()
    over = np.asarray(u.velocity_overshoot(tr, window=0.2))
    # After entry the target is (0, ẋ_d2): |ẋ1 - 0| = 0.1 while in contact.
    np.testing.assert_allclose(over[0], [0.1, 0.0], atol=1e-12)
    # After exit ẋ strays by 0.05 from ẋ_d for 0.1 s.
    np.testing.assert_allclose(over[1], [0.05, 0.05], atol=1e-12)
    free = ~np.asarray(u.in_contact(tr))
    expect = 0.05 * np.sum(free & (np.asarray(tr.t) >= 0.6) & (np.asarray(tr.t) < 0.7)) / free.sum()
    np.testing.assert_allclose(u.error_rate(tr), [expect, expect], rtol=1e-12)


def test_force_variation_is_total_variation_per_contact_second():
    tr = _traj()
    c = np.asarray(u.in_contact(tr))
    f1 = np.asarray(tr.f[:, 0])
    both = c[1:] & c[:-1]
    expect = np.abs(np.diff(f1))[both].sum() / (0.01 * both.sum())
    np.testing.assert_allclose(u.force_variation(tr), expect, rtol=1e-12)
    np.testing.assert_allclose(expect, 1.0, rtol=1e-9)  # f1 = -2 - t changes at 1 N/s


def test_summary_marks_a_diverged_run_nan():
    tr = _traj()
    tr.diverged = jnp.array(True)
    m = u.summary(tr, u.paper_wall())
    assert bool(m["diverged"])
    assert all(np.isnan(np.asarray(v)).all() for k, v in m.items() if k != "diverged")


def test_summary_keys_are_listed_in_order():
    assert tuple(u.summary(_traj(), u.paper_wall())) == u.SUMMARY_KEYS
