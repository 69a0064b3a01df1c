"""The chatter metric, the linearised contact loop and the filter maps.

Short horizons: the wall is moved to x1 = 0.85 m, so that the reference
passes it from t = 0.461 s, and rollouts stop at 1.2 s, in contact.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

WALL = 0.85  # [m]
T_FINAL = 1.2  # [s]
SOFT, STIFF = 100.0, 1e4  # [N/m]
WIDE, NARROW = 1e-3, 2e-2  # first-order T [s]
TOO_WIDE = 1e-6  # [s]: a mode near -1/(μT) ~ -1e6 1/s, beyond RK4 at dt = 1e-4 s

chatter = jax.jit(u.metrics.contact_chatter)


@pytest.fixture(scope="module")
def base():
    return u.paper_scenario(wall=u.paper_wall(position=WALL), t_final=T_FINAL)


@pytest.fixture(scope="module")
def small_map(base):
    """A 3 × 2 map: T in (WIDE, NARROW, TOO_WIDE) against k_w in (SOFT, STIFF),
    at the base step forced (the map would otherwise refine it for TOO_WIDE)."""
    return u.analysis.filter_map(base, "T", [WIDE, NARROW, TOO_WIDE], "kw", [SOFT, STIFF],
                        t_final=T_FINAL, dt=base.dt)


@pytest.fixture(scope="module")
def singles(base):
    """The wide filter on the soft and the stiff wall, each its own simulate call."""
    members = u.analysis.map_scenarios(base, "T", [WIDE], "kw", [SOFT, STIFF])
    return [(s, u.simulate(s, check=False)) for s in members]


# ---------------------------------------------------------------- the metric


def _synthetic(diverged=False):
    """Contact on [0.30, 0.80) s with an impact bounce at 0.32 s (inside the
    0.1 s transient) and two flights after it (0.50 and 0.60 s), each 20 ms,
    then a second contact phase from 0.95 s to the end. Sampled like the
    rollouts here (1 ms over 1.2 s, a first-order filter's z), so that the
    jitted metric compiles once for both."""
    t = jnp.linspace(0.0, T_FINAL, 1201)
    touch = (t >= 0.30 - 1e-9) & (t < 0.80 - 1e-9) | (t >= 0.95 - 1e-9)
    for flight in (0.32, 0.50, 0.60):
        touch &= ~((t >= flight - 1e-9) & (t < flight + 0.02 - 1e-9))
    fn = jnp.where(touch, 1.0, 0.0)
    e = jnp.stack([jnp.where(touch, -0.05, 0.01), jnp.full(t.shape, 0.002)], axis=1)
    f = jnp.stack([-fn, jnp.zeros_like(fn)], axis=1)
    zero = jnp.zeros_like(f)
    return u.Trajectory(t=t, q=zero, qdot=zero, x=zero, xdot=zero, xd=zero, xd_dot=zero, e=e, f=f,
                        F=zero, tau=zero, z=jnp.zeros((t.shape[0], 2, 1)), diverged=jnp.array(diverged))


def test_rebounds_count_re_strikes_after_the_transient_per_phase():
    tr = _synthetic()
    ch = chatter(tr, settle=0.1)
    # strikes: 0.30, 0.34 (transient), 0.52, 0.62, 0.95 (a new phase): 2 late ones in 2 phases
    assert int(u.metrics.contact_impacts(tr)) == 5
    assert float(ch.rebounds) == pytest.approx(1.0)
    assert bool(ch.chatters) and not bool(ch.diverged)
    # With a transient longer than the first flight, that flight is forgiven too.
    assert float(chatter(tr, settle=0.25).rebounds) == pytest.approx(0.5)
    assert float(chatter(_synthetic(diverged=True)).rebounds) == np.inf


def test_free_rms_error_leaves_out_the_flights():
    tr = _synthetic()
    # The flights have e1 = 0.01 like free motion, so mark them: e1 = 1 in flights.
    inside, _ = u.metrics.contact_phase(tr)
    flight = np.asarray(inside & ~u.metrics.in_contact(tr))
    assert flight.sum() == 60  # three 20 ms flights
    tr = tr.replace(e=tr.e.at[:, 0].set(jnp.where(jnp.asarray(flight), 1.0, tr.e[:, 0])))
    np.testing.assert_allclose(u.metrics.free_rms_error(tr), [0.01, 0.002], rtol=1e-12)
    assert float(u.noncontact_rms_error(tr)[0]) > 0.3  # counts every f = 0 sample


@pytest.mark.slow
def test_a_diverged_rollout_is_flagged_not_nan(base):
    """RK4 at dt = 1e-4 s cannot hold the T = 1e-6 filter's fastest mode."""
    s = base.replace(filter=u.first_order(TOO_WIDE))
    with pytest.warns(RuntimeWarning, match="diverged"):
        traj = u.simulate(s, check=False)
    assert bool(traj.diverged)
    ch = chatter(traj)
    assert bool(ch.diverged) and bool(ch.chatters) and not bool(ch.settles)
    assert np.isinf(float(ch.rebounds)) and np.isinf(float(ch.ripple))
    assert np.isnan(float(ch.frequency)) and np.isnan(float(ch.steady_time))


def test_chatter_metric_from_physics_soft_wall_settles_stiff_wall_chatters(singles):
    (soft_s, soft), (stiff_s, stiff) = singles
    assert float(soft_s.wall.stiffness) == SOFT and float(stiff_s.wall.stiffness) == STIFF
    c_soft, c_stiff = chatter(soft), chatter(stiff)
    # Soft wall: the arm stays on it for the whole steady part, never re-strikes.
    assert float(c_soft.rebounds) == 0.0 and bool(c_soft.settles)
    assert float(c_soft.steady_time) > 0.6 and float(c_soft.ripple) < 0.2
    # Stiff wall, same filter: it leaves and strikes the wall again every cycle.
    assert float(c_stiff.rebounds) > 10 and bool(c_stiff.chatters)
    assert float(c_stiff.ripple) > 5
    assert 10.0 < float(c_stiff.frequency) < 200.0  # [Hz]
    assert not bool(c_soft.diverged) and not bool(c_stiff.diverged)


# --------------------------------------------------------- the linear model


@jax.jit
def _closed_loop_jacobian(s, t, depth=1e-4):
    """The whole nonlinear closed loop (joint space), linearised on the wall
    at the reference's height at time t, at rest: its state matrix."""
    blocks = u.controller.controller_blocks(s)
    q = u.analysis.contact_pose(s, t)
    q = u.plant.inverse_kinematics(s.arm, u.plant.forward_kinematics(s.arm, q) + jnp.array([depth, 0.0]), -1.0)
    y = u.controller.State(q, jnp.zeros(2), jnp.zeros((2, blocks.A.shape[0])))
    flat, unravel = jax.flatten_util.ravel_pytree(y)

    def rhs(v):
        return jax.flatten_util.ravel_pytree(u.controller.closed_loop(s, blocks, jnp.asarray(t), unravel(v))[0])[0]

    return jax.jacfwd(rhs)(flat)


@pytest.mark.parametrize("filt", [u.first_order(0.01), u.butterworth(0.001)], ids=["T=0.01", "T1=0.001"])
def test_contact_model_matches_the_linearised_simulation(filt):
    """The two-axis Cartesian model against jax.jacfwd of udejax.controller.closed_loop
    (joint space, gravity and Coriolis included) at first contact."""
    s = u.paper_scenario(filter=filt)
    t = float(u.analysis.contact_times(s)[0])
    model = np.asarray(u.analysis.contact_modes(s, t))
    full = np.linalg.eigvals(np.asarray(_closed_loop_jacobian(s, t)))
    assert model.shape == full.shape
    for lam in model:  # every mode has a partner within 2 % of its size
        assert np.min(np.abs(full - lam)) < 0.02 * abs(lam), (lam, full)
    # The critical (rightmost oscillatory) mode, to 1 %.
    osc = lambda ev: ev[np.abs(ev.imag) > 1.0]  # noqa: E731
    crit_m, crit_f = (max(osc(ev), key=lambda z: z.real) for ev in (model, full))
    assert abs(crit_m - crit_f) < 0.01 * abs(crit_f)


def test_first_order_normal_axis_is_the_cubic_of_the_docstring():
    T, Mx, Mx0, Md, Cd, Kd, kw, bw = 0.003, 2.5, 0.15, 0.0013, 1.3, 26.0, 1000.0, 1.0
    A = u.analysis.contact_matrix(u.controller.ude_blocks(u.first_order(T)), [[Mx]], [Mx0], Md, Cd, Kd, kw, bw)
    rho, mu = Md / Mx0, Mx / Mx0
    cubic = [mu * T * Md, Md + T * Cd + T * bw * (1 + rho), Cd + bw + T * (Kd + kw * (1 + rho)),
             Kd + kw]
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(np.asarray(A))),
                               np.sort_complex(np.roots(cubic)), rtol=1e-9)
    # Routh: unstable exactly when a2 a1 < a3 a0, i.e. inside first_order_band.
    assert (cubic[1] * cubic[2] < cubic[0] * cubic[3]) == (np.roots(cubic).real.max() > 0)
    low, high = (float(v) for v in u.analysis.first_order_band(Mx, Mx0, Md, Cd, Kd, kw, bw))
    assert 1e-4 < low < T < high < 1e-2
    for edge in (low, high):  # Routh's a2 a1 - a3 a0 vanishes at each end of the band
        a3, a2, a1, a0 = (mu * edge * Md, Md + edge * Cd + edge * bw * (1 + rho),
                          Cd + bw + edge * (Kd + kw * (1 + rho)), Kd + kw)
        # measured: 3.9e-16 and 0 of a2 a1
        assert abs(a2 * a1 - a3 * a0) < 4e-15 * a2 * a1, edge
    for T_try, unstable in ((0.99 * low, False), (1.01 * low, True), (0.99 * high, True),
                            (1.01 * high, False)):
        blocks = u.controller.ude_blocks(u.first_order(T_try))
        A = u.analysis.contact_matrix(blocks, [[Mx]], [Mx0], Md, Cd, Kd, kw, bw)
        assert (np.linalg.eigvals(np.asarray(A)).real.max() > 0) == unstable, T_try
    # A soft wall: no first-order T destabilises it.
    assert np.isnan(u.analysis.first_order_band(Mx, Mx0, Md, Cd, Kd, 100.0, bw)[0])


def test_rk4_step_limit():
    assert float(u.analysis.rk4_max_step(jnp.array([-1000.0 + 0j]))) == pytest.approx(2.785293563e-3, rel=1e-8)
    assert float(u.analysis.rk4_max_step(jnp.array([3.0 + 1j]))) == np.inf  # growing modes do not count


@pytest.mark.slow
def test_linear_prediction_agrees_with_simulation(small_map):
    m = small_map
    # Clearly stable: the soft wall (predicted to decay at 20 1/s); it settles.
    assert m.stable[0, 0] and m.growth[0, 0] < -10 and m.settles[0, 0]
    # Clearly unstable: the wide filter on the stiff wall (grows at > 100 1/s); it chatters.
    assert not m.stable[1, 0] and m.growth[1, 0] > 100 and m.chatters[1, 0]
    # The narrow filter on the stiff wall: lightly damped but stable, and it settles.
    assert m.stable[1, 1] and m.settles[1, 1]
    # Where the step is too large the model says so (max_step < dt), not the verdict.
    assert (m.max_step[:, 2] < m.dt).all() and (m.max_step[:, :2] > m.dt).all()
    counts = m.agreement()
    assert counts["both_stable"] == 3 and counts["both_unstable"] == 1
    assert counts["missed"] == counts["diverged"] == 2  # the TOO_WIDE column


# ----------------------------------------------------------------- the maps


def test_map_batched_result_agrees_with_single_rollouts(small_map, singles, base):
    m = small_map
    assert m.shape == (2, 3) and m.dt == base.dt
    np.testing.assert_array_equal(m.y_values, [SOFT, STIFF])  # rows are y
    for row, (s, traj) in enumerate(singles):  # column 0: T = WIDE
        ch = chatter(traj)
        assert m.rebounds[row, 0] == float(ch.rebounds) and not m.diverged[row, 0]
        np.testing.assert_allclose(m.ripple[row, 0], float(ch.ripple), rtol=1e-6)
        np.testing.assert_allclose(m.steady_time[row, 0], float(ch.steady_time), rtol=1e-12)
        np.testing.assert_allclose(m.rms_error[row, 0], u.metrics.free_rms_error(traj), rtol=1e-8)
        np.testing.assert_allclose(m.noncontact_rms[row, 0], u.noncontact_rms_error(traj), rtol=1e-8)
        growth = max(float(np.max(np.asarray(u.analysis.contact_modes(s, t)).real)) for t in m.times)
        np.testing.assert_allclose(m.growth[row, 0], growth, rtol=1e-9)


def test_a_diverged_member_shows_in_the_map_as_diverged(small_map):
    m = small_map
    assert m.diverged[:, 2].all() and not m.diverged[:, :2].any()
    assert np.isinf(m.rebounds[:, 2]).all() and m.chatters[:, 2].all()
    assert np.isnan(m.rms_error[:, 2]).all() and np.isnan(m.noncontact_rms[:, 2]).all()
    assert not m.settles[:, 2].any() and not m.no_contact[:, 2].any()


def test_map_saves_and_loads(small_map, tmp_path):
    path = tmp_path / "map.npz"
    small_map.save(path)
    back = u.analysis.FilterMap.load(path)
    assert (back.x_name, back.y_name, back.dt, back.t_final) == ("T", "kw", small_map.dt, T_FINAL)
    for name in ("rebounds", "ripple", "rms_error", "stable", "growth", "times"):
        np.testing.assert_array_equal(getattr(back, name), getattr(small_map, name))


def test_map_step_is_refined_for_the_fastest_mode():
    s = u.paper_scenario(t_final=1.2)
    assert H.step_for(s, np.array([1e-3, 2e-4])) == (1e-4, 10)
    dt, stride = H.step_for(s, np.array([5e-5]))  # 0.8 × 5e-5 = 4e-5: dt / 3
    assert dt == pytest.approx(1e-4 / 3) and stride == 30
    with pytest.raises(ValueError, match="narrow the grid"):
        H.step_for(s, np.array([1e-7]))


def test_map_rejects_bad_axes_and_values(base):
    with pytest.raises(ValueError, match="unknown axis 'Q'"):
        u.analysis.map_scenarios(base, "Q", [1.0], "kw", [1.0])
    with pytest.raises(ValueError, match="both 'kw'"):
        u.analysis.map_scenarios(base, "kw", [1.0], "kw", [1.0])
    with pytest.raises(ValueError, match=r"T = -0.01: first_order: T must be finite and > 0"):
        u.analysis.map_scenarios(base, "T", [-0.01], "kw", [1000.0])
    members = u.analysis.map_scenarios(base, "Md", [0.002], "mismatch", [0.5])
    pose = u.analysis.contact_pose(base, u.analysis.contact_times(base)[0])
    mx11 = float(u.analysis.normal_inertia(base.arm, pose))
    np.testing.assert_allclose(members[0].Mx0, [0.5 * mx11, 0.15])
    assert float(members[0].Md.offset) == 0.002 and float(members[0].Md.amplitude) == 0.001
