"""Task spaces beyond the paper's plane: a compliant half-space of any
normal, a reference circle in any plane, a redundant arm's null-space
posture, and the scenario checks that keep them consistent."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u

RNG = np.random.default_rng(8)


def _rotation(axis, angle):
    """A 3-D rotation matrix about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_the_half_space_with_normal_e1_is_the_paper_wall():
    wall = u.paper_wall(friction=0.2)
    plane = u.plant.half_space((1.0, 0.0), 1.16, friction=0.2)
    forces = jax.jit(lambda w, x, v: (u.plant.contact_force(w, x, v), u.plant.normal_force(w, x, v)))
    for _ in range(20):
        x = jnp.asarray([1.16 + RNG.uniform(-0.01, 0.01), RNG.uniform(0.5, 1.5)])
        v = jnp.asarray(RNG.normal(0.0, 0.05, 2))
        for got, want in zip(forces(plane, x, v), forces(wall, x, v)):
            np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)


def test_a_tilted_half_space_pushes_along_its_normal_and_rubs_against_the_slip():
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    plane = u.plant.half_space(2.0 * n, 0.3, stiffness=800.0, damping=3.0, friction=0.4, slip_velocity=0.01)
    np.testing.assert_allclose(plane.normal, n, rtol=0, atol=1e-15)  # scaled to unit length
    # A traced normal (a sweep over surfaces) is scaled the same way.
    swept = jax.vmap(lambda m: u.plant.half_space(m, 0.3).normal)(jnp.stack([2.0 * n, -5.0 * n]))
    np.testing.assert_allclose(swept, np.stack([n, -n]), rtol=0, atol=1e-15)
    x = 0.3 * n + 0.004 * n + np.array([0.2, -0.1, 0.0])  # 4 mm deep
    x = x - (x @ n - 0.304) * n
    v = np.array([0.05, -0.02, 0.03])
    f = np.asarray(u.plant.contact_force(plane, jnp.asarray(x), jnp.asarray(v)))
    fn = 800.0 * 0.004 + 3.0 * (v @ n)
    v_t = v - (v @ n) * n
    np.testing.assert_allclose(f @ n, -fn, rtol=1e-12)
    np.testing.assert_allclose(f - (f @ n) * n, -0.4 * fn * np.tanh(np.linalg.norm(v_t) / 0.01) * v_t
                               / np.linalg.norm(v_t), rtol=1e-12)
    # The law is the same in any frame: rotate the surface and the motion together.
    R = _rotation([0.3, -1.0, 0.2], 0.7)
    turned = u.plant.half_space(R @ n, 0.3, stiffness=800.0, damping=3.0, friction=0.4, slip_velocity=0.01)
    np.testing.assert_allclose(u.plant.contact_force(turned, jnp.asarray(R @ x), jnp.asarray(R @ v)), R @ f,
                               rtol=1e-12, atol=1e-14)
    # Out of the solid, no force; sliding at zero tangential speed, a finite gradient.
    assert np.all(np.asarray(u.plant.contact_force(plane, jnp.asarray(x - 0.01 * n), jnp.asarray(v))) == 0)
    grad = jax.jacfwd(lambda vv: u.plant.contact_force(plane, jnp.asarray(x), vv))(jnp.asarray(0.01 * n))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_circle_in_plane_is_the_paper_circle_in_the_plane_and_a_circle_in_3d():
    t = jnp.linspace(0.0, 4.0, 9)
    flat = u.schedules.circle_in_plane((1.0, 1.0), 0.2, jnp.pi / 2, plane=((1.0, 0.0), (0.0, 1.0)))
    np.testing.assert_allclose(jax.vmap(flat)(t), jax.vmap(u.circle())(t), rtol=0, atol=1e-15)
    c = jnp.array([0.4, 0.1, 0.6])
    ring = u.schedules.circle_in_plane(c, 0.15, 2.0, plane=((1.0, 1.0, 0.0), (0.0, 1.0, 1.0)))
    p = np.asarray(jax.vmap(ring)(t)) - np.asarray(c)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 0.15, rtol=1e-14)
    normal = np.cross([1.0, 1.0, 0.0], [0.0, 1.0, 1.0])
    np.testing.assert_allclose(p @ normal, 0.0, atol=1e-15)
    speed = np.linalg.norm(np.asarray(jax.vmap(jax.jacfwd(ring))(t)), axis=1)
    np.testing.assert_allclose(speed, 0.15 * 2.0, rtol=1e-14)
    with pytest.raises(ValueError, match="parallel"):
        u.schedules.circle_in_plane(c, 0.1, plane=((1.0, 0.0, 0.0), (2.0, 0.0, 0.0)))


def test_the_paper_scenario_against_a_half_space_rolls_out_as_against_the_wall():
    """The same wall as a HalfSpace takes the matrix-form path; the Wall, the fast path."""
    s = u.paper_scenario(t_final=2.0)
    want = u.simulate(s)
    got = u.simulate(s.replace(wall=u.plant.half_space((1.0, 0.0), 1.16)))
    assert float(jnp.abs(want.f).max()) > 0.5  # the first contact is at 1.59 s
    np.testing.assert_allclose(got.x, want.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.f, want.f, rtol=0, atol=1e-8)


def test_the_null_space_projector_leaves_the_task_alone():
    arm = u.mjcf_arm(u.plant.models.path("panda"))
    q = jnp.asarray(RNG.uniform(-2.0, 2.0, 7))
    qdot = jnp.asarray(RNG.normal(0.0, 1.0, 7))
    p = u.controller.posture(jnp.zeros(7), stiffness=10.0, damping=2.0)
    J = jax.jit(arm.jacobian)(q)
    tau = np.asarray(u.controller.null_space_torque(p, J, q, qdot))
    np.testing.assert_allclose(np.asarray(J) @ tau, 0.0, atol=1e-12)  # no work against any task force
    # It is the orthogonal projection of the posture torque onto J's null space.
    raw = -10.0 * np.asarray(q) - 2.0 * np.asarray(qdot)
    basis = np.linalg.svd(np.asarray(J))[2][3:].T  # (7, 4) orthonormal null-space basis
    np.testing.assert_allclose(tau, basis @ basis.T @ raw, rtol=1e-10, atol=1e-12)


def test_the_scenario_checks_keep_arm_surface_reference_and_posture_consistent():
    panda = u.mjcf_arm(u.plant.models.path("panda"))
    q0 = jnp.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
    x0 = panda.forward_kinematics(q0)
    base = dict(arm=panda, q0=q0, qdot0=jnp.zeros(7), reference=u.schedules.circle_in_plane(x0 + 0.1, 0.1),
                wall=u.plant.half_space((1.0, 0.0, 0.0), 0.6), Mx0=0.15)
    with pytest.raises(ValueError, match=r"Scenario\.posture: the arm has 7 joints for 3 task axes"):
        u.paper_scenario(**base)
    s = u.paper_scenario(**base, posture=u.controller.posture(q0))
    assert s.arm.task_dim == 3
    with pytest.raises(ValueError, match=r"Scenario\.wall: the paper's Wall is a line of the plane"):
        u.check_scenario(s.replace(wall=u.paper_wall()))
    with pytest.raises(ValueError, match=r"Scenario\.wall\.normal: expected shape \(3,\)"):
        u.paper_scenario(**dict(base, wall=u.plant.half_space((1.0, 0.0), 0.6)), posture=u.controller.posture(q0))
    with pytest.raises(ValueError, match=r"Scenario\.reference: must return shape \(3,\)"):
        u.paper_scenario(**dict(base, reference=u.circle()), posture=u.controller.posture(q0))
    with pytest.raises(ValueError, match=r"Scenario\.posture\.rest: expected shape \(7,\)"):
        u.paper_scenario(**base, posture=u.controller.posture(jnp.zeros(2)))
    with pytest.raises(ValueError, match=r"Scenario\.posture: the arm has 2 joints for 2 task axes"):
        u.paper_scenario(posture=u.controller.posture(jnp.zeros(2)))
    bad = s.replace(wall=s.wall.replace(normal=jnp.array([2.0, 0.0, 0.0])))
    with pytest.raises(ValueError, match=r"Scenario\.wall\.normal: must be a unit vector"):
        u.check_scenario(bad)
    # Sampled-data control takes any surface (the plant then steps in matrix form).
    u.paper_scenario(wall=u.plant.half_space((1.0, 0.0), 1.16), sampling=u.controller.sampled_control(1e-3))
