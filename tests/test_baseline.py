"""The computed-torque impedance baseline against the target impedance (4).

Mirrors ``tests/test_simulate.py::test_impedance_model_holds_with_true_inertia_and_wide_filter``:
there the UDE approaches (4) as its filter widens; here an exact model gives
(4) at every instant, contact included, and a wrong model does not.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from impedance import impedance_residual

import udejax as u
from udejax import _testing as H

# An arm that Table I does not describe: a payload and joint friction.
TRUE_ARM = u.table1_arm(payload=0.8, friction=(0.3, 0.15))


@pytest.fixture(scope="module")
def runs():
    base = u.paper_scenario(controller="computed_torque", arm=TRUE_ARM,
                            wall=u.paper_wall(position=0.85), t_final=1.5)
    exact = base.replace(model=TRUE_ARM)
    wrong = base  # model: Table I, no payload, no friction
    return {name: (s, u.simulate(s)) for name, s in (("exact", exact), ("wrong", wrong))}


@pytest.mark.slow
def test_exact_model_realizes_the_impedance_model_at_every_instant(runs):
    s, tr = runs["exact"]
    assert not bool(tr.diverged)
    touching = np.asarray(tr.f[:, 0]) != 0
    assert touching.any() and not touching.all()  # free motion and contact both
    r = impedance_residual(s, tr)
    # The terms of (4) reach hundreds of N here (M_d ẍ at the start); no
    # window is excluded, not even the contact events.
    scale = np.abs(np.asarray(tr.F)).max()
    assert scale > 10
    assert r.max() < 1e-9 * scale


def test_wrong_model_breaks_the_impedance_model_and_tracking(runs):
    s_ok, tr_ok = runs["exact"]
    s_bad, tr_bad = runs["wrong"]
    assert not bool(tr_bad.diverged)
    t = np.asarray(tr_bad.t)
    r = impedance_residual(s_bad, tr_bad)[t > 0.02]
    # The residual of (4) is M_d (ẍ - a) = M_d M_x⁻¹ (what the model
    # misses): the unmodelled payload's weight, 0.8 kg · 9.81 m/s² ≈ 7.8 N,
    # times M_d / M_x ≈ 0.001 / 0.4 gives about 0.02 N on the vertical axis
    # throughout, against rounding for the exact model.
    assert r[:, 1].min() > 5e-3
    assert r.max() > 1e6 * impedance_residual(s_ok, tr_ok).max()
    err_ok = np.asarray(u.noncontact_rms_error(tr_ok))
    err_bad = np.asarray(u.noncontact_rms_error(tr_bad))
    assert np.all(err_bad > 3 * err_ok), (err_ok, err_bad)


@pytest.mark.slow
def test_with_an_exact_model_the_error_follows_the_impedance_model_alone():
    """(4) with f = 0 is linear in e and does not involve the arm, so with an
    exact model two very different arms give the same noncontact error."""
    base = u.paper_scenario(controller="computed_torque", t_final=0.2)
    heavy = u.table1_arm(payload=2.0, friction=(0.5, 0.5))
    a = u.simulate(base)  # exact: arm = model = Table I
    b = u.simulate(base.replace(arm=heavy, model=heavy))
    np.testing.assert_allclose(a.e, b.e, atol=1e-10)
    assert np.abs(np.asarray(a.F - b.F)).max() > 1.0  # with very different forces


@pytest.mark.slow
def test_the_ude_needs_no_model_the_baseline_does():
    """The UDE rollout ignores ``model``; the baseline's depends on it."""
    base = u.paper_scenario(t_final=0.1, arm=TRUE_ARM)
    other = u.table1_arm(m2=1.5)
    ude = [u.simulate(base.replace(model=m)) for m in (TRUE_ARM, other)]
    np.testing.assert_array_equal(ude[0].x, ude[1].x)
    ct = [u.simulate(base.replace(controller="computed_torque", model=m)) for m in (TRUE_ARM, other)]
    assert np.abs(np.asarray(ct[0].x - ct[1].x)).max() > 1e-6


def test_an_exact_model_gives_the_target_impedance_at_states_pressed_into_the_wall():
    """Pointwise (4) in contact, in both paths: with model = the arm, the
    baseline's F and the true plant (1) give M_d(ẍ - ẍ_d) + C_d ė + K_d e = f.

    The states are pressed 5-20 mm into the wall, so the wall's force (5-20 N,
    written out here by hand: frictionless Kelvin-Voigt) is what the law must
    both feed into (4) and cancel. Leaving f out of F leaves M_d M_x⁻¹ f,
    about 5e-3 N, in the residual; a wrong J̇ q̇ or sign, more.
    """
    wall = u.paper_wall(position=0.85)
    s = u.paper_scenario(controller="computed_torque", arm=TRUE_ARM, model=TRUE_ARM, wall=wall)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(8):
        t = rng.uniform(0, 16)
        q = u.plant.inverse_kinematics(TRUE_ARM, jnp.asarray([0.85 + rng.uniform(5e-3, 2e-2),
                                                              rng.uniform(0.3, 1.2)]))
        x = u.plant.forward_kinematics(TRUE_ARM, q)
        qdot = jnp.asarray(rng.uniform(-0.3, 0.3, 2))
        J = u.plant.jacobian(TRUE_ARM, q)
        xdot = J @ qdot
        push = 1000.0 * (x[0] - 0.85) + 1.0 * xdot[0]
        assert push > 1.0
        f = jnp.stack([-push, 0.0])
        xd, vd, ad = u.schedules.reference_derivatives(s.reference, t)
        md, cd, kd = u.controller.impedance(s, t)
        F_matrix = u.controller.computed_torque(s, t, q, qdot, x, xdot, f)
        qdd_matrix = u.plant.forward_dynamics(TRUE_ARM, q, qdot, J.T @ (F_matrix + f))
        ydot, (x_k, xdot_k, f_k, F_k, _) = H.kernel_rhs(s, t, u.controller.State(q, qdot, jnp.zeros((2, 0))))
        np.testing.assert_allclose(jnp.stack(f_k), f, rtol=1e-12)  # the kernel's wall agrees
        for F, qdd in ((F_matrix, qdd_matrix), (jnp.stack(F_k), jnp.stack(ydot[2:4]))):
            xdd = J @ qdd + u.plant.jacobian_dot(TRUE_ARM, q, qdot) @ qdot
            residual = md * (xdd - ad) + cd * (xdot - vd) + kd * (x - xd) - f
            scale = max(float(jnp.abs(F).max()), float(jnp.abs(f).max()))
            worst = max(worst, float(jnp.abs(residual).max()) / scale)
    # measured: worst |residual| / max(|F|, |f|) = 8.3e-18 over both paths
    assert worst < 1e-16
