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
    x = u.forward_kinematics(ARM, jnp.array([np.pi / 2, -np.pi / 2]))
    np.testing.assert_allclose(x, [0.8, 1.0], atol=1e-15)


@pytest.mark.parametrize("q", POSES)
def test_jacobian_is_derivative_of_kinematics(q):
    q = jnp.array(q)
    np.testing.assert_allclose(
        u.jacobian(ARM, q), jax.jacfwd(lambda qq: u.forward_kinematics(ARM, qq))(q), atol=1e-14
    )


@pytest.mark.parametrize("q", POSES)
def test_inverse_kinematics_round_trip_on_its_branch(q):
    q = jnp.array(q)
    x = u.forward_kinematics(ARM, q)
    elbow = float(np.sign(q[1]))
    q_back = u.inverse_kinematics(ARM, x, elbow)
    np.testing.assert_allclose(u.forward_kinematics(ARM, q_back), x, atol=1e-12)
    np.testing.assert_allclose(np.sin(q_back - q), 0.0, atol=1e-10)


@pytest.mark.parametrize("q", POSES)
def test_mass_matrix_symmetric_positive_definite(q):
    M = np.asarray(u.mass_matrix(ARM, jnp.array(q)))
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_property2_joint_space(q, qdot):
    """Ṁ - 2C is skew-symmetric, with Ṁ = dM/dq · q̇ by autodiff."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    Mdot = jax.jvp(lambda qq: u.mass_matrix(ARM, qq), (q,), (qdot,))[1]
    S = np.asarray(Mdot - 2 * u.coriolis_matrix(ARM, q, qdot))
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-13)
    assert np.abs(S).max() > 1e-3  # the check is not vacuous: S itself is non-zero


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_property1_and_2_cartesian(q, qdot):
    """M_x is SPD, and Ṁ_x - 2C_x is skew-symmetric (Property 2 of (2))."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    Mx, Cx, _ = u.cartesian_dynamics(ARM, q, qdot)
    Mx = np.asarray(Mx)
    np.testing.assert_allclose(Mx, Mx.T, atol=1e-12)
    assert np.linalg.eigvalsh(Mx).min() > 0
    Mx_dot = jax.jvp(lambda qq: u.cartesian_dynamics(ARM, qq, qdot)[0], (q,), (qdot,))[1]
    S = np.asarray(Mx_dot - 2 * Cx)
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-9 * max(1.0, np.abs(S).max()))


def _integrate_free(arm, q0, qdot0, dt, n):
    def rhs(y):
        q, qd = y
        return qd, u.forward_dynamics(arm, q, qd, jnp.zeros(2))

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
    energy = jax.vmap(lambda q, qd: u.kinetic_energy(arm, q, qd) + u.potential_energy(arm, q))(qs, qds)
    e0 = u.kinetic_energy(arm, q0, qd0) + u.potential_energy(arm, q0)
    drift = np.abs(np.asarray(energy) - float(e0)).max() / abs(float(e0))
    assert drift < 1e-8
    # The motion is far from trivial: the elbow swings through a wide arc.
    assert np.ptp(np.asarray(qs[:, 1])) > 1.0


def test_energy_check_catches_a_wrong_coriolis_term():
    """The energy test fails for a model whose C breaks Property 2."""
    arm = u.table1_arm(g=0.0)
    q0, qd0 = jnp.array([0.3, -1.1]), jnp.array([2.0, -3.0])

    def wrong_dynamics(q, qd):
        C = u.coriolis_matrix(arm, q, qd).at[1, 0].set(0.0)
        return jnp.linalg.solve(u.mass_matrix(arm, q), -C @ qd)

    def step(y, _):
        q, qd = y
        return (q + 1e-4 * qd, qd + 1e-4 * wrong_dynamics(q, qd)), u.kinetic_energy(arm, q, qd)

    _, energy = jax.lax.scan(step, (q0, qd0), None, length=20000)
    assert np.ptp(np.asarray(energy)) / float(energy[0]) > 1e-3


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_cartesian_model_matches_joint_model(q, qdot):
    """ẍ from (1) equals M_x⁻¹ (F + f - C_x ẋ - G_x) from (2), with τ = Jᵀ F."""
    q, qdot = jnp.array(q), jnp.array(qdot)
    F, f = jnp.array([3.0, -2.0]), jnp.array([-1.5, 0.25])
    J = u.jacobian(ARM, q)
    qdd = u.forward_dynamics(ARM, q, qdot, J.T @ (F + f))
    xdd_joint = J @ qdd + u.jacobian_dot(ARM, q, qdot) @ qdot
    Mx, Cx, Gx = u.cartesian_dynamics(ARM, q, qdot)
    xdd_cart = jnp.linalg.solve(Mx, F + f - Cx @ (J @ qdot) - Gx)
    np.testing.assert_allclose(xdd_cart, xdd_joint, rtol=1e-9, atol=1e-9)
