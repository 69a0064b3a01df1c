"""Sampled-data control: ZOH at the controller's rate, noise, delay, saturation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import udejax as u
from udejax import _testing as H

# In contact from t ≈ 0.46 s, so the comparisons include the wall.
BASE = u.paper_scenario(wall=u.paper_wall(position=0.85), t_final=0.6)


def test_continuous_time_is_the_default():
    assert u.paper_scenario().sampling is None


def test_zoh_discretisation_is_exact_for_a_held_input():
    """Φ, Γ against a fine RK4 integration of ż = A z + B u over one period."""
    blocks = u.controller.ude_blocks(u.butterworth(0.01))
    period = 1e-3
    phi, gamma = H.zoh(blocks, period)
    A, B = np.asarray(blocks.A), np.asarray(blocks.B)
    z0, uu = np.array([0.3, -0.2, 0.1])[: A.shape[0]], np.array([1.5, -0.7])
    f = lambda z: A @ z + B @ uu  # noqa: E731
    z, h = z0, period / 1000
    for _ in range(1000):
        k1 = f(z); k2 = f(z + h / 2 * k1); k3 = f(z + h / 2 * k2); k4 = f(z + h * k3)  # noqa: E702
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(np.asarray(phi) @ z0 + np.asarray(gamma) @ uu, z, rtol=1e-10, atol=1e-12)
    assert np.abs(np.asarray(phi) - np.eye(A.shape[0])).max() > 1e-3  # not the identity


@pytest.mark.slow
def test_a_fast_rate_without_noise_or_delay_approaches_continuous_control():
    cont = u.simulate(BASE)
    err = {}
    for period in (1e-3, 1e-4):  # 1 kHz; 10 kHz, the plant's own step
        tr = u.simulate(BASE.replace(sampling=u.controller.sampled_control(period=period)))
        assert not bool(tr.diverged)
        err[period] = float(np.abs(np.asarray(tr.x - cont.x)).max())
    assert np.abs(np.asarray(cont.f)).max() > 1.0  # the runs include contact
    # The hold costs O(period): ten times the rate, about a tenth of the error
    # (measured: 4.0e-4 m at 1 kHz, 3.5e-5 m at 10 kHz on the 2 s paper run).
    assert err[1e-4] < err[1e-3] / 5
    assert err[1e-4] < 1e-4


@pytest.mark.slow
def test_output_feedback_with_a_small_tau_d_samples_without_diverging():
    # (17)'s extended block with τ_d = 1e-4 s has entries of 1e10 [1/s]: its
    # exact ZOH at a 0.1 ms period needs more squarings than expm's default.
    s = BASE.replace(filter=u.butterworth(0.01), feedback="output", tau_d=1e-4, start="rest",
                     t_final=0.3)
    assert np.isfinite(np.asarray(H.zoh(u.controller.controller_blocks(s), 1e-4)[0])).all()
    cont = u.simulate(s)
    err = {}
    for period in (2e-4, 1e-4):
        tr = u.simulate(s.replace(sampling=u.controller.sampled_control(period=period)))
        assert not bool(tr.diverged)
        err[period] = float(np.abs(np.asarray(tr.x - cont.x)).max())
    # The hold's error shrinks with the period (measured: 5.1e-4 m at 0.2 ms,
    # 3.2e-4 m at 0.1 ms, 1.8e-4 m at 0.05 ms with dt = 0.05 ms).
    assert err[1e-4] < 0.8 * err[2e-4] and err[1e-4] < 1e-3


@pytest.mark.slow
def test_noise_is_reproducible_from_its_key_and_vmaps():
    noisy = lambda key: BASE.replace(  # noqa: E731
        t_final=0.2, sampling=u.controller.sampled_control(noise_x=1e-5, noise_xdot=1e-3, noise_f=0.05, key=key))
    a, b, c = (u.simulate(noisy(key)) for key in (7, 7, 8))
    np.testing.assert_array_equal(a.x, b.x)
    assert np.abs(np.asarray(a.x - c.x)).max() > 1e-7
    batch = u.simulate_batch([noisy(7), noisy(8)])
    np.testing.assert_allclose(batch.x[0], a.x, atol=1e-12)
    np.testing.assert_allclose(batch.x[1], c.x, atol=1e-12)


def test_joint_torque_saturates_at_its_limit():
    s = BASE.replace(t_final=0.2, sampling=u.controller.sampled_control(torque_limit=(25.0, 8.0)))
    tr = u.simulate(s)
    tau = np.abs(np.asarray(tr.tau))
    assert tau[:, 0].max() <= 25.0 and tau[:, 1].max() <= 8.0
    assert tau[:, 0].max() == 25.0 and tau[:, 1].max() == 8.0  # both limits bind


BAD = [
    (dict(filter=u.first_order(1e-4)), r"Scenario\.sampling\.period.*below the filter bandwidth"),
    (dict(sampling=u.controller.sampled_control(delay=1.5e-3)), r"Scenario\.sampling\.delay.*whole number"),
    (dict(sampling=u.controller.sampled_control(period=1.5e-4)), r"Scenario\.sampling\.period.*whole number"),
    (dict(sampling=u.controller.sampled_control(period=2e-3)), r"Scenario\.record_every.*controller periods"),
    (dict(sampling=u.controller.sampled_control(noise_f=-1.0)), r"Scenario\.sampling\.noise_f"),
    (dict(sampling=u.controller.sampled_control(torque_limit=0.0)), r"Scenario\.sampling\.torque_limit"),
    (dict(arm=u.table1_arm(m2=-0.85)), r"Scenario\.arm\.m2"),
    (dict(sampling=3.0), r"Scenario\.sampling.*Sampling"),
]


@pytest.mark.parametrize("overrides, message", BAD, ids=[m.split("\\.")[-1][:20] for _, m in BAD])
def test_bad_sampling_input_names_the_field(overrides, message):
    overrides = dict(overrides)
    overrides.setdefault("sampling", u.controller.sampled_control())
    with pytest.raises(ValueError, match=message):
        u.simulate(BASE.replace(**overrides))


def test_the_sampled_ude_outputs_the_law_at_the_state_before_its_update():
    """y[k] = C z[k] + D u[k]: the recorded F of each sample (1 kHz, recorded
    at every sample) is the law's output at that sample's recorded z and
    measurements, not at the z[k+1] = Φ z[k] + Γ u[k] it hands on."""
    s = BASE.replace(t_final=0.05, sampling=u.controller.sampled_control())
    tr = u.simulate(s)
    assert not bool(tr.diverged)
    blocks = u.controller.controller_blocks(s)
    want = jax.jit(jax.vmap(lambda t, z, x, xd, f: u.controller.control(s, blocks, t, z, x, xd, f)[0]))(
        tr.t, tr.z, tr.x, tr.xdot, tr.f)
    scale = np.abs(np.asarray(want)).max()
    # measured: max |F - want| = 3.3e-13 N of max |F| = 47 N (7e-15 of it)
    assert np.abs(np.asarray(tr.F - want)).max() < 1e-13 * scale
    # the state moves between samples (by up to 0.031), so the z[k + 1] output would differ
    assert np.abs(np.diff(np.asarray(tr.z), axis=0)).max() > 1e-3


def test_the_baseline_sees_each_channel_with_its_own_noise_a_whole_number_of_samples_late():
    """F at sample k is the law at sample k - d's measurements, each channel
    with its own noise: x + σ_x n[0:2], ẋ + σ_ẋ n[2:4], f + σ_f n[4:6], with n
    the standard normals drawn from the key folded with that sample's index;
    before the first delayed sample, at the true initial measurement.

    The baseline is stateless, so each F can be recomputed from the recorded
    true state. M_d = 0.05 kg keeps the delayed loop stable: with the
    paper's M_d = 0.001, the baseline's target impedance has a pole at
    C_d / M_d = 500 rad/s, which a delay of a few milliseconds destabilises
    (at 3 ms the run diverges by t = 0.05 s)."""
    d, period = 2, 1e-3
    sigma = dict(noise_x=1e-5, noise_xdot=1e-3, noise_f=0.05)
    smp = u.controller.sampled_control(period=period, delay=d * period, key=3, **sigma)
    s = BASE.replace(controller="computed_torque", t_final=0.03, Md=u.constant(0.05), sampling=smp)
    tr = u.simulate(s)
    assert not bool(tr.diverged)
    law = jax.jit(jax.vmap(lambda t, q, qd, x, xd, f: u.controller.computed_torque(s, t, q, qd, x, xd, f)))
    ks = np.arange(d, tr.t.shape[0])
    n = jax.vmap(lambda i: jax.random.normal(jax.random.fold_in(smp.key, i), (6,), jnp.float64))(ks - d)
    n = np.asarray(n) * np.repeat([sigma["noise_x"], sigma["noise_xdot"], sigma["noise_f"]], 2)
    want = law(tr.t[ks], tr.q[ks - d], tr.qdot[ks - d], tr.x[ks - d] + n[:, 0:2],
               tr.xdot[ks - d] + n[:, 2:4], tr.f[ks - d] + n[:, 4:6])
    scale = np.abs(np.asarray(want)).max()
    # measured: max |F - want| = 8.4e-14 N of max |F| = 7.5 N (1.1e-14 of it)
    assert np.abs(np.asarray(tr.F[ks] - want)).max() < 1e-13 * scale
    first = law(tr.t[:d], *(np.broadcast_to(v[0], (d, 2)) for v in (tr.q, tr.qdot, tr.x, tr.xdot, tr.f)))
    # measured: equal to the bit
    np.testing.assert_allclose(tr.F[:d], first, rtol=0, atol=1e-13 * scale)
    # the noise moves F by up to 3.4 N, far more than that tolerance
    assert np.abs(np.asarray(tr.F[ks] - law(tr.t[ks], tr.q[ks - d], tr.qdot[ks - d], tr.x[ks - d],
                                             tr.xdot[ks - d], tr.f[ks - d]))).max() > 1e-3 * scale


def test_a_torque_free_sampled_arm_moves_as_the_plant_equations_say():
    """The sampled path's own plant integration: with the torque clipped to
    ±1e-12 N m the arm falls freely under gravity (the wall out of reach),
    integrated by RK4 at dt over whole holds of period / dt steps. Against
    SciPy's DOP853 on forward_dynamics at rtol 1e-13.

    A period of 3e-4 s, 2.9999999999999996 plant steps in floating point,
    checks that the hold is rounded to 3 steps, not cut to 2."""
    s = BASE.replace(wall=u.paper_wall(), t_final=0.06, record_every=3,
                     sampling=u.controller.sampled_control(period=3e-4, torque_limit=1e-12))
    tr = u.simulate(s)
    assert not bool(tr.diverged) and not np.asarray(tr.f).any()
    assert tr.t.shape == (201,)
    accel = jax.jit(lambda y: jnp.concatenate(
        [y[2:], u.plant.forward_dynamics(s.arm, y[:2], y[2:], jnp.zeros(2))]))
    sol = solve_ivp(lambda t, y: np.asarray(accel(jnp.asarray(y))), (0.0, 0.06),
                    np.concatenate([s.q0, s.qdot0]), method="DOP853", rtol=1e-13, atol=1e-14,
                    t_eval=np.asarray(tr.t))
    err = np.abs(np.asarray(tr.q) - sol.y[:2].T).max()
    moved = np.abs(sol.y[:2, -1] - sol.y[:2, 0]).max()
    # measured: err = 6.4e-15 rad after the arm turned by 0.022 rad
    assert moved > 1e-2 and err < 1e-13
