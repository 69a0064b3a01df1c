"""The 7-DOF panda MJCF arm in a 3-D task space: its closed loop's
derivatives, a circle traced in a vertical plane against a half-space, and
the computed-torque baseline with an exact model. All slow (each compiles
the arm's passes into a closed loop or a rollout); a file of their own, so
that the test workers run them beside the oracle tests of test_mjcf.py."""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u

PANDA = u.plant.mjcf_arm(u.plant.models.path("panda"))
PANDA_HOME = jnp.asarray(u.plant.models.PANDA_HOME)


def panda_scenario(t_final, **overrides):
    """``udejax.plant.models.scenario("panda")`` with the half-space nearer, at
    x > x0 + 5 cm, which the circle cuts at 0.54 s (so that short rollouts
    reach it)."""
    x0 = PANDA.forward_kinematics(PANDA_HOME)
    values = dict(t_final=t_final, wall=u.plant.half_space((1.0, 0.0, 0.0), float(x0[0]) + 0.05))
    values.update(overrides)
    return u.plant.models.scenario("panda", **values)


# About 22 s, compiling the closed loop forward-mode and plain.
@pytest.mark.slow
def test_the_7dof_closed_loop_differentiates_as_central_differences():
    """d(ẏ)/dθ of the whole closed loop (MJCF arm, half-space, UDE law,
    posture) for the stiffness offset and the payload, at a state pressed
    into the surface, against central differences."""
    s = panda_scenario(0.1)
    blocks = u.controller.controller_blocks(s)
    rng = np.random.default_rng(4)
    y = u.controller.State(PANDA_HOME + 0.1 * jnp.asarray(rng.normal(size=7)), jnp.asarray(rng.normal(size=7)),
                           jnp.asarray(rng.normal(size=(3, 1))))

    def rate(k, m):
        scn = s.replace(Kd=u.sinusoid(10.0, np.pi / 2, k), arm=s.arm.replace(payload=m),
                        wall=s.wall.replace(offset=s.wall.offset - 0.2))  # in contact at y
        return jax.flatten_util.ravel_pytree(u.controller.closed_loop(scn, blocks, 0.3, y)[0])[0]

    (k, m), h = (20.0, 0.4), 1e-5
    dk, dm = jax.jit(jax.jacfwd(rate, argnums=(0, 1)))(k, m)
    at = jax.jit(rate)
    for got, diff in ((dk, at(k + h, m) - at(k - h, m)), (dm, at(k, m + h) - at(k, m - h))):
        assert np.abs(np.asarray(got)).max() > 1e-3
        np.testing.assert_allclose(got, np.asarray(diff) / (2 * h), rtol=1e-6, atol=1e-8)


# About 50 s: compiling the matrix-form step and the step-size check, and 10 000 steps.
@pytest.mark.slow
def test_the_7dof_arm_traces_a_circle_in_a_vertical_plane_and_presses_the_surface():
    s = panda_scenario(1.0)
    tr = u.simulate(s)
    assert not bool(tr.diverged)
    assert tr.x.shape == (s.n_records, 3) and tr.q.shape == (s.n_records, 7)
    # measured: first contact 0.535 s, peak 4.41 N along the normal and none
    # along the surface (frictionless); noncontact RMS error (5.7, 0.14,
    # 0.88) mm; joints within 0.58 rad of the ready pose.
    assert float(u.metrics.first_contact_time(tr)) == pytest.approx(0.535, abs=0.01)
    assert 3.0 < float(u.peak_contact_force(tr, s.wall)) < 6.0
    assert float(jnp.abs(tr.f[:, 1:]).max()) == 0.0
    assert np.all(np.asarray(u.noncontact_rms_error(tr)) < 0.01)
    assert float(jnp.abs(tr.q - PANDA_HOME).max()) < 1.0
    # The surface holds the arm: its depth stays under the few millimetres
    # that 4.4 N deflects a 1000 N/m spring.
    assert float(u.metrics.max_wall_deformation(tr, s.wall)) < 0.006


# About 25 s, compiling the 7-DOF closed loop with the baseline's model in it.
@pytest.mark.slow
def test_the_computed_torque_baseline_with_an_exact_mjcf_model_gives_the_target_impedance():
    """The operational-space baseline on the redundant panda, posture torque
    and all: with the arm itself as the model, the end effector accelerates
    exactly as (4) asks, ẍ = a; with a payload the model does not know, not."""
    s = panda_scenario(0.1, controller="computed_torque", model=PANDA)
    rng = np.random.default_rng(6)
    y = u.controller.State(PANDA_HOME + 0.1 * jnp.asarray(rng.normal(size=7)), jnp.asarray(rng.normal(size=7)),
                           jnp.zeros((3, 0)))

    @jax.jit
    def mismatch(scn):
        dy, out = u.controller.closed_loop(scn, u.controller.controller_blocks(scn), 0.3, y)
        xddot = scn.arm.jacobian(y.q) @ dy.qdot + u.plant.jacobian_dot(scn.arm, y.q, y.qdot) @ y.qdot
        return xddot - u.controller.impedance_acceleration(scn, 0.3, out["x"], out["xdot"], out["f"])

    pressed = s.replace(wall=s.wall.replace(offset=s.wall.offset - 0.2))  # in contact at y
    for scn in (s, pressed):
        np.testing.assert_allclose(mismatch(scn), 0.0, atol=1e-9)
    heavy = pressed.replace(arm=PANDA.replace(payload=1.0))
    assert float(jnp.abs(mismatch(heavy)).max()) > 0.1


# About 25 s, compiling the sampled-data loop on the 7-DOF arm.
@pytest.mark.slow
def test_the_7dof_arm_under_sampled_control_with_delay_noise_and_saturation():
    """1 kHz control, 1 ms late, noisy, with the real arm's joint torque
    limits (87 N m on joints 1-4, 12 N m on 5-7), through the first contact:
    no joint torque passes its limit, two of them bind, and the arm still
    follows the circle and presses the surface."""
    limit = np.array([87.0] * 4 + [12.0] * 3)
    smp = u.controller.sampled_control(period=1e-3, delay=1e-3, noise_x=1e-5, noise_f=0.05,
                                       torque_limit=limit, key=1)
    s = panda_scenario(0.8, sampling=smp)
    tr = u.simulate(s)
    assert not bool(tr.diverged)
    assert tr.tau.shape == (s.n_records, 7) and tr.f.shape == (s.n_records, 3)
    tau = np.abs(np.asarray(tr.tau))
    assert np.all(tau <= limit) and np.sum(tau.max(axis=0) == limit) >= 2
    assert float(u.metrics.first_contact_time(tr)) == pytest.approx(0.535, abs=0.02)
    assert float(u.peak_contact_force(tr, s.wall)) > 1.0
    # Measured: noncontact RMS error (25.2, 1.3, 6.8) mm, joints within
    # 0.57 rad of the ready pose; continuous control gives (5.7, 0.1, 0.9)
    # mm over the same 0.8 s. The 1 kHz loop is harsh on this arm (M_x0 /
    # M_d = 150 is the paper's gain for Table I), and that is what it shows.
    assert np.all(np.asarray(u.noncontact_rms_error(tr)) < 0.05)
    assert float(jnp.abs(tr.q - PANDA_HOME).max()) < 1.0
    # The same key gives the same run.
    again = u.simulate(s)
    np.testing.assert_array_equal(np.asarray(again.x), np.asarray(tr.x))
