"""The metric definitions, on hand-built trajectories with known answers."""

import inspect
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H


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
    entry, leave = u.metrics.contact_events(tr)
    np.testing.assert_allclose(np.asarray(tr.t)[np.asarray(entry)], [0.30], atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.t)[np.asarray(leave)], [0.60], atol=1e-12)
    assert float(u.metrics.first_contact_time(tr)) == np.float64(np.asarray(tr.t)[30])


def test_impacts_count_bounces_within_one_contact_phase():
    tr = _traj()
    assert int(u.metrics.contact_impacts(tr)) == 2  # the strike at 0.30 s and the bounce back at 0.34 s
    np.testing.assert_allclose(u.metrics.impacts_per_contact(tr), 2.0)


def test_tracking_force_deformation_and_control():
    tr = _traj()
    np.testing.assert_allclose(u.noncontact_rms_error(tr), [0.01, 0.02], rtol=1e-12)
    np.testing.assert_allclose(u.metrics.max_wall_deformation(tr, u.paper_wall()), 0.001, rtol=1e-9)
    np.testing.assert_allclose(u.peak_contact_force(tr), 2.59, rtol=1e-12)
    np.testing.assert_allclose(u.metrics.control_peak(tr), [10.0, 4.0])
    rms = np.sqrt(((100 * 9 + 100) / 101, (100 * 16 + 1) / 101))
    np.testing.assert_allclose(u.metrics.control_rms(tr), rms, rtol=1e-12)


def test_velocity_overshoot_and_error_rate():
    tr = _traj()
    over = np.asarray(u.metrics.velocity_overshoot(tr, window=0.2))
    # After entry the target is (0, ẋ_d2): |ẋ1 - 0| = 0.1 while in contact.
    np.testing.assert_allclose(over[0], [0.1, 0.0], atol=1e-12)
    # After exit ẋ strays by 0.05 from ẋ_d for 0.1 s.
    np.testing.assert_allclose(over[1], [0.05, 0.05], atol=1e-12)
    free = ~np.asarray(u.metrics.in_contact(tr))
    expect = 0.05 * np.sum(free & (np.asarray(tr.t) >= 0.6) & (np.asarray(tr.t) < 0.7)) / free.sum()
    np.testing.assert_allclose(u.metrics.error_rate(tr), [expect, expect], rtol=1e-12)


def test_force_variation_is_total_variation_per_contact_second():
    tr = _traj()
    c = np.asarray(u.metrics.in_contact(tr))
    f1 = np.asarray(tr.f[:, 0])
    both = c[1:] & c[:-1]
    expect = np.abs(np.diff(f1))[both].sum() / (0.01 * both.sum())
    np.testing.assert_allclose(u.metrics.force_variation(tr), expect, rtol=1e-12)
    np.testing.assert_allclose(expect, 1.0, rtol=1e-9)  # f1 = -2 - t changes at 1 N/s


def test_summary_marks_a_diverged_run_nan():
    tr = _traj()
    tr.diverged = jnp.array(True)
    m = u.summary(tr, u.paper_wall())
    assert bool(m["diverged"])
    assert all(np.isnan(np.asarray(v)).all() for k, v in m.items() if k != "diverged")


def test_summary_keys_are_listed_in_order():
    assert tuple(u.summary(_traj(), u.paper_wall())) == u.metrics.SUMMARY_KEYS


def _member(i):
    """Member i of a batch: contact shifted by 10 ms per member, forces and
    errors scaled, a second, one-sample contact at 0.8 s in odd members, and
    member 4 diverged, so that no two agree."""
    tr = _traj()
    shift = 1 + i
    scale = 1.0 + 0.5 * i
    fields = dict(vars(tr))
    fields["f"] = jnp.roll(tr.f, shift, axis=0) * scale
    if i % 2:
        fields["f"] = fields["f"].at[80, 0].set(-1.0)
    fields["x"] = jnp.roll(tr.x, shift, axis=0) + 1e-4 * i
    fields["e"] = tr.e * scale
    fields["F"] = tr.F * scale
    fields["xdot"] = jnp.roll(tr.xdot, -shift, axis=0)
    fields["diverged"] = jnp.array(i == 4)
    return fields


def _stack(members, shape):
    return {k: jnp.stack([m[k] for m in members]).reshape(shape + jnp.shape(members[0][k]))
            for k in members[0]}


def _as_trajectory(fields):
    """A real ``Trajectory`` (a pytree dataclass) from the hand-built fields."""
    lead = fields["f"].shape[:-1]
    zeros = jnp.zeros(lead + (2,))
    return u.Trajectory(t=fields["t"], q=zeros, qdot=zeros, x=fields["x"], xdot=fields["xdot"],
                        xd=zeros, xd_dot=fields["xd_dot"], e=fields["e"], f=fields["f"], F=fields["F"],
                        tau=zeros, z=jnp.zeros(lead + (2, 1)), diverged=fields["diverged"])


WALL = u.paper_wall()
METRICS = [
    ("in_contact", ()), ("first_contact_time", ()), ("contact_events", ()), ("strikes", ()),
    ("contact_impacts", ()), ("impacts_per_contact", ()), ("contact_phase", ()),
    ("contact_chatter", ()), ("noncontact_rms_error", ()), ("free_rms_error", ()),
    ("max_wall_deformation", (WALL,)), ("peak_contact_force", ()), ("velocity_target", ()),
    ("velocity_overshoot", (0.2,)), ("error_rate", ()), ("force_variation", ()),
    ("control_rms", ()), ("control_peak", ()), ("summary", (WALL,)),
]


@pytest.mark.parametrize("wrap", [SimpleNamespace, _as_trajectory], ids=["record", "Trajectory"])
def test_every_metric_on_a_batch_equals_it_member_by_member(wrap):
    members = [_member(i) for i in range(6)]
    batch = wrap(**_stack(members, (2, 3))) if wrap is SimpleNamespace else wrap(_stack(members, (2, 3)))
    singles = [wrap(**m) if wrap is SimpleNamespace else wrap(m) for m in members]
    public = {name for name in u.metrics.__all__ if inspect.isfunction(getattr(u.metrics, name))}
    assert public == {name for name, _ in METRICS}  # a new metric gets a case here
    for name, args in METRICS:
        metric = getattr(u.metrics, name)
        got = metric(batch, *args)
        want = [metric(s, *args) for s in singles]
        got_leaves, want_leaves = jax.tree_util.tree_leaves(got), [jax.tree_util.tree_leaves(w) for w in want]
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want[0]), name
        for j, leaf in enumerate(got_leaves):
            expect = np.stack([np.asarray(w[j]) for w in want_leaves]).reshape((2, 3) + np.shape(want_leaves[0][j]))
            np.testing.assert_array_equal(np.asarray(leaf), expect, err_msg=name)
        distinct = [np.asarray(w[0]) for w in want_leaves]
        assert any(not np.array_equal(distinct[0], d, equal_nan=True) for d in distinct[1:]), name


def test_a_batch_takes_a_wall_per_member_or_a_shared_one():
    members = [_member(i) for i in range(3)]
    batch = SimpleNamespace(**_stack(members, (3,)))
    walls = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[u.paper_wall(position=1.16 - 1e-3 * i)
                                                                for i in range(3)])
    got = u.metrics.max_wall_deformation(batch, walls)
    want = [u.metrics.max_wall_deformation(SimpleNamespace(**m), u.paper_wall(position=1.16 - 1e-3 * i))
            for i, m in enumerate(members)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert got.shape == (3,)


def test_a_metric_names_the_field_of_a_bad_trajectory():
    tr = _traj()
    tr.f = tr.f[:, 0]
    with pytest.raises(ValueError, match=r"traj\.f must have shape \(\.\.\., N, m\), m = 2 or 3"):
        u.peak_contact_force(tr)


def test_noncontact_rms_error_leaves_out_the_contact_samples():
    """In contact x_d lies beyond the wall, so e is large there by design and
    must not count: with e = 1 m on every contact sample and (0.01, -0.02) m
    off it, the noncontact RMS is exactly the free samples' (0.01, 0.02) m;
    averaging the 28 contact samples in too would give about 0.53 m."""
    tr = _traj()
    touching = np.asarray(u.metrics.in_contact(tr))
    assert 0 < touching.sum() < touching.size
    tr.e = jnp.where(jnp.asarray(touching)[:, None], 1.0, tr.e)
    # measured: equal to the bit (relative error 0)
    np.testing.assert_allclose(u.noncontact_rms_error(tr), [0.01, 0.02], rtol=2e-15)


def test_a_peak_tied_to_rounding_shares_its_derivative():
    # Two samples 1e-14 apart (a periodic impact spike, once per period):
    # the derivative is the mean of theirs, not the larger one's alone.
    tied_max = H.tied_max
    v = jnp.array([1.0, 3.0, 3.0 - 1e-14, 2.0])
    assert float(tied_max(v)) == 3.0
    np.testing.assert_array_equal(np.asarray(jax.grad(tied_max)(v)), [0.0, 0.5, 0.5, 0.0])
    # A clear maximum keeps jnp.max's derivative.
    np.testing.assert_array_equal(np.asarray(jax.grad(tied_max)(jnp.array([1.0, 3.0, 2.9]))), [0.0, 1.0, 0.0])
