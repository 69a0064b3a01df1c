"""Scenario construction, overrides, and every bad input's error."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u


def test_paper_scenario_defaults():
    s = u.paper_scenario()
    np.testing.assert_allclose(s.x0, [0.8, 1.0], atol=1e-15)
    np.testing.assert_allclose(s.q0, [np.pi / 2, -np.pi / 2])
    np.testing.assert_allclose(s.reference(0.0), s.x0, atol=1e-15)  # x(0) = x_d(0)
    assert (s.feedback, s.start, s.t_final, s.dt, s.record_every) == ("full", "zero", 16.0, 1e-4, 10)
    np.testing.assert_allclose(s.Mx0, [0.15, 0.15])
    # (29)-(31) at t = 1 s, where sin(π/2) = 1.
    for sched, peak in ((s.Md, 0.0015), (s.Cd, 1.5), (s.Kd, 30.0)):
        np.testing.assert_allclose(sched(1.0), peak, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(s.filter.den), [0.01, 1.0])
    assert float(s.wall.position) == 1.16 and float(s.wall.stiffness) == 1000.0


def test_overrides_and_inverse_kinematics_keep_the_elbow_branch():
    s = u.paper_scenario(
        Kd=u.constant(10.0), filter=u.butterworth(0.001), feedback="output", x0=(0.9, 0.6)
    )
    np.testing.assert_allclose(s.x0, [0.9, 0.6], atol=1e-12)
    assert float(s.q0[1]) < 0  # same branch as the default pose, q2 <= 0
    assert s.feedback == "output" and float(s.Kd(3.0)) == 10.0
    moving = u.paper_scenario(xdot0=(0.1, -0.2))
    np.testing.assert_allclose(u.plant.jacobian(moving.arm, moving.q0) @ moving.qdot0, [0.1, -0.2], atol=1e-14)


def test_scenario_is_a_pytree_with_static_structure():
    s = u.paper_scenario()
    leaves, treedef = jax.tree_util.tree_flatten(s)
    assert all(isinstance(leaf, jax.Array) for leaf in leaves)
    s2 = jax.tree_util.tree_unflatten(treedef, leaves)
    assert s2.dt == s.dt and s2.feedback == s.feedback
    # Static fields are part of the structure: a new step is a new treedef.
    assert jax.tree_util.tree_structure(s.replace(dt=5e-5)) != treedef


def test_astype_casts_every_float_leaf():
    s32 = u.paper_scenario().astype(jnp.float32)
    assert {leaf.dtype for leaf in jax.tree_util.tree_leaves(s32)} == {jnp.dtype("float32")}


BAD = [
    (dict(Kd=u.sinusoid(15.0, 1.0, 10.0)), r"Scenario\.Kd.*stay > 0"),
    (dict(Md=u.constant(-0.001)), r"Scenario\.Md.*stay > 0"),
    (dict(Cd=u.constant(0.0)), r"Scenario\.Cd.*stay > 0"),
    (dict(Cd=u.sampled([0.0, 8.0, 16.0], [1.0, -0.5, 1.0])), r"Scenario\.Cd.*stay > 0"),
    (dict(Kd=u.from_function(lambda t: 5.0 - t)), r"Scenario\.Kd.*stay > 0"),
    (dict(Kd=u.constant([1.0, 2.0, 3.0])), r"Scenario\.Kd.*shape \(3,\)"),
    (dict(Md=u.constant(np.eye(2))), r"Scenario\.Md.*shape \(2, 2\)"),
    (dict(Kd=10.0), r"Scenario\.Kd.*expected a schedule"),
    (dict(feedback="output"), r"Scenario\.filter.*relative degree >= 2"),
    (dict(feedback="outputs"), r"Scenario\.feedback"),
    (dict(start="warm"), r"Scenario\.start"),
    (dict(x0=(2.0, 0.5)), r"Scenario\.x0.*outside the arm's reach"),
    (dict(x0=(0.9, 0.6, 0.1)), r"Scenario\.x0.*shape"),
    (dict(reference=u.circle(center=(1.5, 1.0))), r"Scenario\.reference.*outside the arm's reach"),
    (dict(q0=jnp.zeros(3)), r"Scenario\.q0.*shape"),
    (dict(Mx0=jnp.zeros((2, 2))), r"Scenario\.Mx0.*shape"),
    (dict(Mx0=jnp.array([0.15, -0.1])), r"Scenario\.Mx0.*> 0"),
    (dict(wall=u.paper_wall(stiffness=-5.0)), r"Scenario\.wall\.stiffness"),
    (dict(wall=u.paper_wall(slip_velocity=0.0)), r"Scenario\.wall\.slip_velocity"),
    # A damper or friction of the wrong sign feeds energy in at contact; an
    # infinite friction coefficient passes ">= 0" but not "finite".
    (dict(wall=u.paper_wall(damping=-1.0)), r"Scenario\.wall\.damping"),
    (dict(wall=u.paper_wall(friction=-0.1)), r"Scenario\.wall\.friction"),
    (dict(wall=u.paper_wall(friction=np.inf)), r"Scenario\.wall\.friction"),
    (dict(arm=u.table1_arm(m1=0.0)), r"Scenario\.arm\.m1"),
    (dict(arm=u.table1_arm(I2=-1.0)), r"Scenario\.arm\.I2"),
    (dict(arm=u.table1_arm(payload=-0.1)), r"Scenario\.arm\.payload"),
    (dict(arm=u.table1_arm(friction=(0.1, -0.2))), r"Scenario\.arm\.friction.*>= 0"),
    (dict(arm=u.table1_arm(friction=(0.1, 0.2, 0.3))), r"Scenario\.arm\.friction.*shape \(2,\)"),
    (dict(controller="pid"), r"Scenario\.controller"),
    (dict(controller="computed_torque", feedback="output", filter=u.butterworth(0.01)),
     r"Scenario\.feedback.*full state"),
    (dict(controller="computed_torque", model=u.table1_arm(m2=-0.5)), r"Scenario\.model\.m2"),
    (dict(model=u.table1_arm(friction=(-1.0, 0.0))), r"Scenario\.model\.friction"),
    (dict(model=u.paper_wall()), r"Scenario\.model.*expected a Plant"),
    (dict(t_final=-1.0), r"Scenario\.t_final"),
    (dict(dt=0.0), r"Scenario\.dt"),
    (dict(dt=3e-4), r"Scenario\.dt.*whole number"),
    (dict(record_every=7), r"Scenario\.record_every.*divide"),
    (dict(record_every=0), r"Scenario\.record_every"),
    (dict(feedback="output", filter=u.butterworth(0.01), tau_d=0.0), r"Scenario\.tau_d"),
    (dict(gain=3.0), r"unknown field.*gain"),
]


@pytest.mark.parametrize("overrides, message", BAD, ids=[m.split(".")[-1][:24] for _, m in BAD])
def test_bad_input_raises_an_error_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        u.simulate(u.paper_scenario(**overrides))


def test_a_step_too_large_for_the_fastest_mode_is_rejected_with_its_bound():
    with pytest.raises(ValueError, match=r"Scenario\.dt.*needs dt < [0-9.e-]+ s") as err:
        u.simulate(u.paper_scenario(dt=0.01, t_final=2.0))
    bound = float(str(err.value).split("needs dt < ")[1].split(" s")[0])
    assert 1e-3 < bound < 0.01
    # The bound is honest: a step just under it is accepted.
    u.check_step_size(u.paper_scenario(dt=bound * 0.9, t_final=bound * 0.9 * 10, record_every=1))


def test_filter_checks_run_in_the_scenario_too():
    bad = u.Filter(jnp.array([1.0]), jnp.array([1.0, -2.0]), 0)  # built around `rational`
    with pytest.raises(ValueError, match=r"Scenario\.filter.*stable"):
        u.simulate(u.paper_scenario(filter=bad))


def test_value_checks_do_not_break_tracing():
    """Under vmap the value checks are skipped; a bad member shows as diverged."""
    ks = jnp.array([20.0, -1e6])  # a negative stiffness, refused outside a trace
    with pytest.raises(ValueError, match=r"Scenario\.Kd"):
        u.simulate(u.paper_scenario(Kd=u.constant(-1e6), t_final=0.1))
    tr = jax.vmap(lambda k: u.simulate(u.paper_scenario(Kd=u.constant(k), t_final=0.1)))(ks)
    assert tr.x.shape == (2, 101, 2)
    assert np.asarray(tr.diverged).tolist() == [False, True]
    assert np.isfinite(np.asarray(tr.x[0])).all()


# About 4 s, compiling a batch and a single rollout (tests/test_batch_checks.py
# names bad members in the quick tier).
@pytest.mark.slow
def test_batches_need_one_structure_and_name_a_bad_member():
    a = u.paper_scenario(t_final=0.5)
    with pytest.raises(ValueError, match="scenario 1 differs in structure"):
        u.stack_scenarios([a, a.replace(Kd=u.constant(10.0))])
    with pytest.raises(ValueError, match=r"scenario 1: Scenario\.Kd"):
        u.simulate_batch([a, a.replace(Kd=u.sinusoid(30.0, 1.0, 20.0))])
    batch = u.simulate_batch([a, a.replace(Kd=u.sinusoid(5.0, 1.0, 20.0))])
    assert batch.x.shape == (2, a.n_records, 2)
    np.testing.assert_allclose(batch.x[0], u.simulate(a).x, atol=1e-12)


# ------------------------------------------------------------ controller start


def test_zero_start_is_the_default():
    """(16)/(17) read in the Laplace domain: every controller state is zero at t = 0."""
    default = {f.name: f.default for f in dataclasses.fields(u.Scenario)}["start"]
    assert default == "zero" and u.paper_scenario().start == "zero"
    s = u.paper_scenario(filter=u.butterworth(0.01), x0=(0.9, 0.6))
    z0 = np.asarray(u.controller.initial_state(s, u.controller.ude_blocks(s.filter)).z)
    rest = np.asarray(u.controller.initial_state(s.replace(start="rest"), u.controller.ude_blocks(s.filter)).z)
    assert np.all(z0 == 0.0) and np.abs(rest).max() > 0  # the two starts differ here


def test_rest_start_of_an_unstable_controller_mode_is_refused():
    """Literal (33): D - N = s² - 0.033 puts a controller mode at +0.18 1/s."""
    s = u.paper_scenario(filter=u.internal_model(10.0), x0=(0.9, 0.6), t_final=0.1, start="rest")
    with pytest.raises(ValueError, match=r"Scenario\.start") as err:
        u.simulate(s)
    msg = str(err.value)
    assert "s = 0.180552" in msg and "1/s" in msg
    assert 'start="zero"' in msg and "internal_model(10, exact=True)" in msg
    # A rational filter with a marginal mode (D - N = s² + 0.5, roots ±0.71j):
    # refused too, and without the internal-model advice.
    marginal = u.rational([1.0, 0.5], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"Scenario\.start.*s = 0\+0\.707107j 1/s") as err:
        u.check_scenario(u.paper_scenario(filter=marginal, start="rest"))
    assert "exact=True" not in str(err.value)
    # The refusal is the rest start's alone; the stable Butterworth passes.
    u.check_scenario(s.replace(start="zero"))
    u.check_scenario(u.paper_scenario(filter=u.butterworth(0.01), start="rest"))


@pytest.mark.slow
def test_traced_rest_start_flags_the_unstable_member_and_spares_the_others():
    """Under vmap the value checks are skipped: the member whose controller
    has a mode at Re >= 0 starts from a NaN state and is flagged diverged;
    the other member, (33)'s denominator with N = 5s + 2 (D - N = s² + 5s +
    0.467, stable), runs normally from rest."""
    base = u.paper_scenario(filter=u.internal_model(10.0), x0=(0.9, 0.6), t_final=0.1, start="rest")
    nums = jnp.array([[10.0, 2.5], [5.0, 2.0]])

    def run(num):
        return u.simulate(base.replace(filter=u.Filter(num, base.filter.den, 0)))

    tr = jax.vmap(run)(nums)
    np.testing.assert_array_equal(np.asarray(tr.diverged), [True, False])
    assert np.isnan(np.asarray(tr.x[0])).all()
    good = u.simulate(base.replace(filter=u.rational([5.0, 2.0], np.asarray(base.filter.den))))
    np.testing.assert_allclose(tr.x[1], good.x, rtol=0, atol=1e-12)
    assert np.abs(np.asarray(good.z[0])).max() > 0  # it did start from rest, not zero


@pytest.mark.slow
def test_rest_and_zero_starts_coincide_for_the_first_order_filter():
    """Its controller, H1 = 1 + 1/(Ts) and H2 = 1/T, is one integrator and no
    other mode, which both starts set to zero. From x(0) = (0.9, 0.6), off
    the reference, so the inputs at t = 0 are not zero."""
    s = u.paper_scenario(x0=(0.9, 0.6), t_final=0.5)
    zero, rest = u.simulate(s), u.simulate(s.replace(start="rest"))
    for field in ("x", "F", "z"):
        np.testing.assert_array_equal(np.asarray(getattr(zero, field)), np.asarray(getattr(rest, field)))
    assert np.abs(np.asarray(zero.F[0])).max() > 100.0  # e(0) = (0.1, -0.4) drives it


@pytest.mark.slow
def test_rest_start_holds_a_loop_at_rest_where_the_zero_start_kicks_it():
    """Butterworth (32), T1 = 0.001, output feedback (17), on a loop that is at
    rest: no gravity, the arm still at a constant reference x_d = x(0), constant
    M_d, C_d, K_d, away from the wall. Every measured signal is then constant:
    e = 0, so u1' = C_d e = 0, and M_d x = M_d x(0). A controller that had run
    like that before t = 0 would hold H4 = s²N/(D - N)'s fast mode (at
    -√2/T1) at its equilibrium, where H4's s² gives zero output for the
    constant M_d x: F = 0 and the arm stays put. That is the rest start. The
    zero start instead treats M_d x as a step from 0 at t = 0, and H4's direct
    term 1/T1² turns it into F(0) = -M_x0 x(0)/T1², over 10⁵ N."""
    x0 = np.array([0.8, 1.0])
    s = u.paper_scenario(
        arm=u.table1_arm(g=0.0), reference=u.schedules.FunctionReference(lambda t: jnp.asarray(x0) + 0.0 * t),
        Md=u.constant(0.001), Cd=u.constant(1.0), Kd=u.constant(20.0), filter=u.butterworth(0.001),
        feedback="output", t_final=0.02, record_every=1, start="rest",
    )
    rest, zero = u.simulate(s), u.simulate(s.replace(start="zero"))
    # Rest: F stays at its quasi-static value 0 and the controller state at its
    # equilibrium (round-off on y = C z + D u, two terms of ~800 that cancel).
    assert np.abs(np.asarray(rest.F)).max() < 1e-8
    assert np.abs(np.asarray(rest.x) - x0).max() < 1e-12
    z = np.asarray(rest.z)
    assert np.abs(z - z[0]).max() < 1e-12 * np.abs(z).max()
    # Zero: the kick of H4's direct term, and the arm is thrown off x(0).
    np.testing.assert_allclose(zero.F[0], -0.15 * x0 / 0.001**2, rtol=1e-9)
    assert np.abs(np.asarray(zero.x) - x0).max() > 0.05


def test_members_built_apart_share_unchanged_leaves_and_no_tracer_is_kept():
    # Built apart, two scenarios share the arrays of the numbers they agree
    # on (a batch then sees them shared by identity), astype to the dtype
    # they have keeps them, and different values stay apart.
    a, b = u.paper_scenario(), u.paper_scenario(Kd=u.sinusoid(10.0, np.pi / 2, 21.0))
    assert a.arm.m1 is b.arm.m1 and a.wall.stiffness is b.wall.stiffness
    assert a.astype(jnp.float64).arm.m1 is a.arm.m1
    assert a.Kd.offset is not b.Kd.offset and float(b.Kd.offset) == 21.0
    # A number first met inside jit is a tracer there; it must not be kept
    # for later calls, which would then fail with a leaked tracer.
    w = 1.2345678901234

    @jax.jit
    def frequency_times(k):
        return u.sinusoid(k, w, 20.0).frequency * k

    assert float(frequency_times(2.0)) == pytest.approx(2 * w)
    later = u.sinusoid(1.0, w, 20.0).frequency
    assert isinstance(later, jax.Array) and not isinstance(later, jax.core.Tracer)
    assert float(later * 2.0) == pytest.approx(2 * w)
