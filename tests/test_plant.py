"""The arm model (1)-(2): kinematics, Property 1 and 2, energy, Cartesian form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u

ARM = u.table1_arm()
RNG = np.random.default_rng(0)
# Poses away from the singular q2 = 0, π, with rates of a few rad/s.
POSES = [(RNG.uniform(-np.pi, np.pi), RNG.uniform(0.3, 2.8) * RNG.choice([-1, 1])) for _ in range(8)]
RATES = [tuple(RNG.normal(0, 2, 2)) for _ in POSES]


def test_forward_kinematics_of_paper_pose():
    x = u.plant.forward_kinematics(ARM, jnp.array([np.pi / 2, -np.pi / 2]))
    np.testing.assert_allclose(x, [0.8, 1.0], atol=1e-15)


@pytest.mark.parametrize("q", POSES)
def test_jacobian_is_derivative_of_kinematics(q):
    q = jnp.array(q)
    np.testing.assert_allclose(
        u.plant.jacobian(ARM, q), jax.jacfwd(lambda qq: u.plant.forward_kinematics(ARM, qq))(q), atol=1e-14
    )


@pytest.mark.parametrize("q", POSES)
def test_inverse_kinematics_round_trip_on_its_branch(q):
    q = jnp.array(q)
    x = u.plant.forward_kinematics(ARM, q)
    elbow = float(np.sign(q[1]))
    q_back = u.plant.inverse_kinematics(ARM, x, elbow)
    np.testing.assert_allclose(u.plant.forward_kinematics(ARM, q_back), x, atol=1e-12)
    np.testing.assert_allclose(np.sin(q_back - q), 0.0, atol=1e-10)


def _kinetic_energy(arm, q, qdot):
    """Σ ½ m v_c² + ½ I ω² over the links, each centre of mass at mid-link
    (Table I), from the links' own velocities: independent of M(q)."""
    def centres(q):
        a1, a12 = q[0], q[0] + q[1]
        elbow = arm.l1 * jnp.stack([jnp.cos(a1), jnp.sin(a1)])
        c1 = 0.5 * elbow
        c2 = elbow + 0.5 * arm.l2 * jnp.stack([jnp.cos(a12), jnp.sin(a12)])
        return c1, c2

    _, (v1, v2) = jax.jvp(centres, (q,), (qdot,))
    w1, w12 = qdot[0], qdot[0] + qdot[1]
    return 0.5 * (arm.m1 * v1 @ v1 + arm.m2 * v2 @ v2 + arm.I1 * w1**2 + arm.I2 * w12**2)


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_mass_matrix_is_the_kinetic_energy_and_positive_definite(q, qdot):
    """½ q̇ᵀ M(q) q̇ is the links' kinetic energy; M is positive definite
    (Property 1)."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    M = u.plant.mass_matrix(ARM, q)
    want = _kinetic_energy(ARM, q, qdot)
    # measured: within 2.2e-16 relative over the eight poses
    assert float(0.5 * qdot @ M @ qdot) == pytest.approx(float(want), rel=2e-15)
    assert np.linalg.eigvalsh(np.asarray(M)).min() > 0


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_property2_joint_space(q, qdot):
    """Ṁ - 2C is skew-symmetric, with Ṁ = dM/dq · q̇ by autodiff."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    Mdot = jax.jvp(lambda qq: u.plant.mass_matrix(ARM, qq), (q,), (qdot,))[1]
    S = np.asarray(Mdot - 2 * u.plant.coriolis_matrix(ARM, q, qdot))
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-13)
    assert np.abs(S).max() > 1e-3  # the check is not vacuous: S itself is non-zero


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_property1_and_2_cartesian(q, qdot):
    """M_x is SPD, and Ṁ_x - 2C_x is skew-symmetric (Property 2 of (2))."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    Mx, Cx, _ = u.plant.cartesian_dynamics(ARM, q, qdot)
    Mx = np.asarray(Mx)
    np.testing.assert_allclose(Mx, Mx.T, atol=1e-12)
    assert np.linalg.eigvalsh(Mx).min() > 0
    Mx_dot = jax.jvp(lambda qq: u.plant.cartesian_dynamics(ARM, qq, qdot)[0], (q,), (qdot,))[1]
    S = np.asarray(Mx_dot - 2 * Cx)
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-9 * max(1.0, np.abs(S).max()))


def _integrate_free(arm, q0, qdot0, dt, n):
    def rhs(y):
        q, qd = y
        return qd, u.plant.forward_dynamics(arm, q, qd, jnp.zeros(2))

    def step(y, _):
        k1 = rhs(y)
        k2 = rhs(jax.tree.map(lambda a, b: a + dt / 2 * b, y, k1))
        k3 = rhs(jax.tree.map(lambda a, b: a + dt / 2 * b, y, k2))
        k4 = rhs(jax.tree.map(lambda a, b: a + dt * b, y, k3))
        y = jax.tree.map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), y, k1, k2, k3, k4)
        return y, y

    _, (qs, qds) = jax.lax.scan(step, (q0, qdot0), None, length=n)
    return qs, qds


@pytest.mark.parametrize("g", [0.0, 9.81])
def test_energy_is_conserved_without_torque(g):
    """τ = 0, no wall: kinetic (+ potential) energy is constant to 1e-8."""
    arm = u.table1_arm(g=g)
    q0, qd0 = jnp.array([0.3, -1.1]), jnp.array([2.0, -3.0])
    qs, qds = _integrate_free(arm, q0, qd0, 1e-4, 20000)
    energy = jax.vmap(lambda q, qd: u.plant.kinetic_energy(arm, q, qd) + u.plant.potential_energy(arm, q))(qs, qds)
    e0 = u.plant.kinetic_energy(arm, q0, qd0) + u.plant.potential_energy(arm, q0)
    drift = np.abs(np.asarray(energy) - float(e0)).max() / abs(float(e0))
    assert drift < 1e-8
    # The motion is far from trivial: the elbow swings through a wide arc.
    assert np.ptp(np.asarray(qs[:, 1])) > 1.0


def test_energy_check_catches_a_wrong_coriolis_term():
    """The energy test fails for a model whose C breaks Property 2."""
    arm = u.table1_arm(g=0.0)
    q0, qd0 = jnp.array([0.3, -1.1]), jnp.array([2.0, -3.0])

    def wrong_dynamics(q, qd):
        C = u.plant.coriolis_matrix(arm, q, qd).at[1, 0].set(0.0)
        return jnp.linalg.solve(u.plant.mass_matrix(arm, q), -C @ qd)

    def step(y, _):
        q, qd = y
        return (q + 1e-4 * qd, qd + 1e-4 * wrong_dynamics(q, qd)), u.plant.kinetic_energy(arm, q, qd)

    _, energy = jax.lax.scan(step, (q0, qd0), None, length=20000)
    assert np.ptp(np.asarray(energy)) / float(energy[0]) > 1e-3


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_cartesian_model_matches_joint_model(q, qdot):
    """ẍ from (1) equals M_x⁻¹ (F + f - C_x ẋ - G_x) from (2), with τ = Jᵀ F."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    F, f = jnp.array([3.0, -2.0]), jnp.array([-1.5, 0.25])
    J = u.plant.jacobian(ARM, q)
    qdd = u.plant.forward_dynamics(ARM, q, qdot, J.T @ (F + f))
    xdd_joint = J @ qdd + u.plant.jacobian_dot(ARM, q, qdot) @ qdot
    Mx, Cx, Gx = u.plant.cartesian_dynamics(ARM, q, qdot)
    xdd_cart = jnp.linalg.solve(Mx, F + f - Cx @ (J @ qdot) - Gx)
    np.testing.assert_allclose(xdd_cart, xdd_joint, rtol=1e-9, atol=1e-9)


# ------------------------------------------------ payload and joint friction

LOADED = u.table1_arm(payload=0.7)


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES))[:4])
def test_payload_is_a_point_mass_at_the_end_effector(q, qdot):
    """Derived independently: a point mass m_p at x(q) adds ½ m_p |J q̇|² to
    the kinetic energy and m_p g x2 to the potential, so M gains m_p JᵀJ
    and G gains m_p g ∂x2/∂q."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    J = u.plant.jacobian(ARM, q)
    np.testing.assert_allclose(u.plant.mass_matrix(LOADED, q), u.plant.mass_matrix(ARM, q) + 0.7 * J.T @ J,
                               rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(u.plant.gravity(LOADED, q), u.plant.gravity(ARM, q) + 0.7 * 9.81 * J[1],
                               rtol=1e-13, atol=1e-13)
    x2 = u.plant.forward_kinematics(ARM, q)[1]
    np.testing.assert_allclose(u.plant.potential_energy(LOADED, q),
                               u.plant.potential_energy(ARM, q) + 0.7 * 9.81 * x2, rtol=1e-13, atol=1e-13)
    # and C follows from the Christoffel symbols of the loaded M
    Mdot = jax.jvp(lambda qq: u.plant.mass_matrix(LOADED, qq), (q,), (qdot,))[1]
    S = np.asarray(Mdot - 2 * u.plant.coriolis_matrix(LOADED, q, qdot))
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-13)
    assert not np.allclose(u.plant.coriolis_matrix(LOADED, q, qdot), u.plant.coriolis_matrix(ARM, q, qdot))


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES))[:4])
def test_property1_and_2_cartesian_with_payload_and_friction(q, qdot):
    arm = u.table1_arm(payload=1.5, friction=(0.4, 0.2))
    q, qdot = jnp.array(q), jnp.array(qdot)
    Mx, Cx, _ = u.plant.cartesian_dynamics(arm, q, qdot)
    assert np.linalg.eigvalsh(np.asarray(Mx)).min() > 0
    Mx_dot = jax.jvp(lambda qq: u.plant.cartesian_dynamics(arm, qq, qdot)[0], (q,), (qdot,))[1]
    S = np.asarray(Mx_dot - 2 * Cx)
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-9 * max(1.0, np.abs(S).max()))


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES))[:4])
def test_cartesian_model_matches_joint_model_with_payload_and_friction(q, qdot):
    """(2) with G_x = J⁻ᵀ(G + B q̇) gives the joint model's ẍ."""
    arm = u.table1_arm(payload=1.5, friction=(0.4, 0.2))
    q, qdot = jnp.array(q), jnp.array(qdot)
    F, f = jnp.array([3.0, -2.0]), jnp.array([-1.5, 0.25])
    J = u.plant.jacobian(arm, q)
    qdd = u.plant.forward_dynamics(arm, q, qdot, J.T @ (F + f))
    xdd_joint = J @ qdd + u.plant.jacobian_dot(arm, q, qdot) @ qdot
    Mx, Cx, Gx = u.plant.cartesian_dynamics(arm, q, qdot)
    xdd_cart = jnp.linalg.solve(Mx, F + f - Cx @ (J @ qdot) - Gx)
    np.testing.assert_allclose(xdd_cart, xdd_joint, rtol=1e-9, atol=1e-9)
    # friction matters here: without it the answer differs
    Mx0, Cx0, Gx0 = u.plant.cartesian_dynamics(u.table1_arm(payload=1.5), q, qdot)
    assert np.abs(np.asarray(jnp.linalg.solve(Mx0, F + f - Cx0 @ (J @ qdot) - Gx0) - xdd_joint)).max() > 1e-3


def test_energy_is_conserved_with_payload_without_torque_or_friction():
    q0, qd0 = jnp.array([0.3, -1.1]), jnp.array([2.0, -3.0])
    qs, qds = _integrate_free(LOADED, q0, qd0, 1e-4, 20000)
    energy = jax.vmap(lambda q, qd: u.plant.kinetic_energy(LOADED, q, qd)
                      + u.plant.potential_energy(LOADED, q))(qs, qds)
    e0 = float(energy[0])
    assert np.abs(np.asarray(energy) - e0).max() / abs(e0) < 1e-8
    # The payload changes the motion (the check is not of the unloaded arm).
    qs0, _ = _integrate_free(ARM, q0, qd0, 1e-4, 20000)
    assert np.abs(np.asarray(qs - qs0)).max() > 0.1


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES))[:4])
def test_friction_dissipates_energy_at_the_rate_qdot_B_qdot(q, qdot):
    """With τ = 0: dE/dt = -q̇ᵀ B q̇ (E by autodiff along q̈ of (1))."""
    arm = u.table1_arm(payload=0.3, friction=(0.4, 0.25))
    q, qdot = jnp.array(q), jnp.array(qdot)
    qdd = u.plant.forward_dynamics(arm, q, qdot, jnp.zeros(2))
    energy = lambda qq, vv: u.plant.kinetic_energy(arm, qq, vv) + u.plant.potential_energy(arm, qq)  # noqa: E731
    dE = jax.jvp(energy, (q, qdot), (qdot, qdd))[1]
    want = -(0.4 * qdot[0] ** 2 + 0.25 * qdot[1] ** 2)
    np.testing.assert_allclose(dE, want, rtol=1e-10, atol=1e-12)
    assert float(want) < -1e-3


def test_friction_makes_energy_decrease_along_a_free_motion():
    arm = u.table1_arm(friction=(0.2, 0.1))
    q0, qd0 = jnp.array([0.3, -1.1]), jnp.array([2.0, -3.0])
    qs, qds = _integrate_free(arm, q0, qd0, 1e-4, 10000)
    energy = np.asarray(jax.vmap(lambda q, qd: u.plant.kinetic_energy(arm, q, qd)
                                 + u.plant.potential_energy(arm, q))(qs, qds))
    assert np.all(np.diff(energy) < 0)
    assert energy[0] - energy[-1] > 0.1  # J, a visible loss over 1 s


def test_table1_arm_takes_payload_and_friction():
    arm = u.table1_arm(payload=0.5, friction=0.2)
    assert float(arm.payload) == 0.5
    np.testing.assert_array_equal(arm.friction, [0.2, 0.2])
    assert u.table1_arm().friction.shape == (2,) and float(u.table1_arm().payload) == 0.0
    mass, moment, inertia = u.plant.link2_moments(arm)
    np.testing.assert_allclose([mass, moment, inertia],
                               [1.35, 0.85 * 0.4 + 0.5 * 0.8, 0.85 * 0.16 + 0.136 + 0.5 * 0.64])
