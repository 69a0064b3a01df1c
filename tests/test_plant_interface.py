"""The plant interface: a second Plant, written here from its energies,
models Table I's arm as the Arm does, and a rollout of it through
``simulate`` (the matrix-form path) agrees with the Arm's (the fast path)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
import udejax._testing as H

ARM = u.table1_arm()
RNG = np.random.default_rng(3)
POSES = [(RNG.uniform(-np.pi, np.pi), RNG.uniform(0.3, 2.8) * RNG.choice([-1, 1])) for _ in range(6)]
RATES = [tuple(RNG.normal(0, 2, 2)) for _ in POSES]
# A short horizon keeps the compile and the rollout of the matrix form quick.
T_FINAL = 0.4


@H.pytree_dataclass
class LagrangianArm(u.plant.Plant):
    """A serial planar arm of rigid links, from its kinetic and potential
    energies alone: M(q) is the Hessian of T in q̇ and the bias torque the
    rest of the Euler-Lagrange equations, both by autodiff. Nothing here is
    taken from the Arm's closed forms.

    masses, lengths, inertias: (n,) [kg, m, kg m²], each link's centre of
    mass at mid-link, inertia about it. g [m/s²] along -x2.
    """

    masses: jax.Array
    lengths: jax.Array
    inertias: jax.Array
    g: jax.Array

    task_dim = 2

    @property
    def n_joints(self) -> int:
        return self.masses.shape[0]

    def link_points(self, q):
        """``(ends, centres)``, each (n, 2) [m], and the links' absolute angles (n,)."""
        phi = jnp.cumsum(q)
        step = self.lengths[:, None] * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
        ends = jnp.cumsum(step, axis=0)
        return ends, ends - 0.5 * step, phi

    def forward_kinematics(self, q):
        return self.link_points(q)[0][-1]

    def jacobian(self, q):
        return jax.jacfwd(self.forward_kinematics)(q)

    def kinetic_energy(self, q, qdot):
        (_, centres, phi), (_, v, omega) = jax.jvp(self.link_points, (q,), (qdot,))
        return 0.5 * jnp.sum(self.masses * jnp.sum(v**2, axis=-1) + self.inertias * omega**2)

    def potential_energy(self, q):
        return self.g * jnp.sum(self.masses * self.link_points(q)[1][:, 1])

    def mass_matrix(self, q):
        return jax.hessian(lambda v: self.kinetic_energy(q, v))(jnp.zeros_like(q))

    def bias_torque(self, q, qdot):
        # d/dt ∂T/∂q̇ - ∂T/∂q + ∂V/∂q = M q̈ + (∂²T/∂q̇∂q) q̇ - ∂T/∂q + ∂V/∂q.
        momentum = lambda qq: jax.grad(self.kinetic_energy, argnums=1)(qq, qdot)  # noqa: E731
        return (jax.jacfwd(momentum)(q) @ qdot - jax.grad(self.kinetic_energy)(q, qdot)
                + jax.grad(self.potential_energy)(q))


def lagrangian_table1(arm=ARM) -> LagrangianArm:
    return LagrangianArm(masses=jnp.stack([arm.m1, arm.m2]), lengths=jnp.stack([arm.l1, arm.l2]),
                         inertias=jnp.stack([arm.I1, arm.I2]), g=arm.g)


GENERIC = lagrangian_table1()


@jax.jit
def _plant_quantities(plant, q, qdot):
    """What the Plant interface gives, at one state: one compiled program per
    kind of plant (eagerly, the autodiff of LagrangianArm compiles each of
    its operations)."""
    tau = jnp.array([2.0, -1.0])
    return dict(
        forward_kinematics=plant.forward_kinematics(q), jacobian=plant.jacobian(q),
        mass_matrix=plant.mass_matrix(q), bias_torque=plant.bias_torque(q, qdot),
        forward_dynamics=plant.forward_dynamics(q, qdot, tau),
        # The module-level functions take any Plant.
        jacobian_dot=u.plant.jacobian_dot(plant, q, qdot),
        kinetic_energy=u.plant.kinetic_energy(plant, q, qdot),
    )


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES)))
def test_a_plant_from_the_energies_is_the_table1_arm(q, qdot):
    q, qdot = jnp.array(q), jnp.array(qdot)
    generic, arm = _plant_quantities(GENERIC, q, qdot), _plant_quantities(ARM, q, qdot)
    for name, want in arm.items():
        atol = 1e-11 if name == "forward_dynamics" else 1e-12
        np.testing.assert_allclose(generic[name], want, rtol=0, atol=atol, err_msg=name)


@pytest.mark.parametrize("q, qdot", list(zip(POSES, RATES))[:2])
def test_the_arm_bias_torque_is_coriolis_gravity_and_friction(q, qdot):
    arm = u.table1_arm(payload=0.4, friction=(0.3, 0.1))
    q, qdot = jnp.array(q), jnp.array(qdot)
    want = (u.plant.coriolis_matrix(arm, q, qdot) @ qdot + u.plant.gravity(arm, q)
            + u.plant.friction_torque(arm, qdot))
    np.testing.assert_array_equal(arm.bias_torque(q, qdot), want)
    assert isinstance(arm, u.plant.Plant) and (arm.n_joints, arm.task_dim) == (2, 2)


# About 7 s, nearly all compiling three rollouts (the quick tier keeps this
# plant's checks, step-size check and interface).
@pytest.mark.slow
@pytest.mark.parametrize("wall", [1.16, 0.83], ids=["free", "contact"])
def test_simulate_with_another_plant_takes_the_matrix_form_and_agrees(wall):
    """The generic plant rolls out through the reference path; the Arm
    through the fast path. At 0.83 m the arm reaches the wall in the horizon."""
    s = u.paper_scenario(t_final=T_FINAL, wall=u.paper_wall(position=wall))
    fast = u.simulate(s)
    generic = u.simulate(s.replace(arm=GENERIC))
    assert not bool(generic.diverged)
    for name in ("x", "xdot", "q", "f", "F", "tau"):
        atol = 1e-9 if name in ("x", "q") else 1e-6
        np.testing.assert_allclose(getattr(generic, name), getattr(fast, name), rtol=0, atol=atol, err_msg=name)
    assert (float(np.abs(np.asarray(fast.f)).max()) > 0.1) == (wall < 1.0)
    # the same matrix form as the Arm's reference rollout, to rounding
    ref = H.compiled_reference_rollout(s)
    np.testing.assert_allclose(generic.x, ref.x, rtol=0, atol=1e-11)


def test_another_plant_goes_through_the_checks_and_the_step_size_check():
    s = u.paper_scenario(t_final=T_FINAL, arm=GENERIC)
    u.check_scenario(s)
    assert u.check_step_size(s) == pytest.approx(u.check_step_size(u.paper_scenario(t_final=T_FINAL)),
                                                 rel=1e-9)
    np.testing.assert_allclose(s.x0, [0.8, 1.0], atol=1e-15)
    s2 = s.replace(xdot0=(0.1, -0.2))
    np.testing.assert_allclose(GENERIC.jacobian(s2.q0) @ s2.qdot0, [0.1, -0.2], atol=1e-14)


@H.pytree_dataclass
class KinematicsOnly:
    """Has the kinematics but no dynamics, and does not subclass Plant."""

    l1: jax.Array
    l2: jax.Array
    n_joints = 2
    task_dim = 2

    def forward_kinematics(self, q):
        return ARM.forward_kinematics(q)

    def jacobian(self, q):
        return ARM.jacobian(q)


def test_a_plant_missing_part_of_the_interface_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"Scenario\.arm: expected a Plant .* lacks mass_matrix, bias_torque, "
                                         r"forward_dynamics"):
        u.paper_scenario(arm=KinematicsOnly(jnp.asarray(1.0), jnp.asarray(0.8)))
    s = u.paper_scenario(t_final=T_FINAL)
    with pytest.raises(ValueError, match=r"Scenario\.arm"):
        u.simulate(s.replace(arm=KinematicsOnly(jnp.asarray(1.0), jnp.asarray(0.8))))


def test_checks_that_need_the_table1_arm_say_so():
    three = LagrangianArm(masses=jnp.ones(3), lengths=jnp.full(3, 0.5), inertias=jnp.full(3, 0.1),
                          g=jnp.asarray(9.81))
    # q0 follows the plant's joint count
    with pytest.raises(ValueError, match=r"Scenario\.q0: expected shape \(3,\)"):
        u.paper_scenario(arm=three)
    with pytest.raises(ValueError, match=r"Scenario\.x0: .*inverse kinematics of Table I's Arm"):
        u.paper_scenario(arm=GENERIC, x0=(0.9, 0.6))
    # Sampled-data control takes any plant (in matrix form); its torque
    # limit is a scalar or one per joint.
    u.paper_scenario(arm=GENERIC, sampling=u.controller.sampled_control(period=1e-3))
    with pytest.raises(ValueError, match=r"Scenario\.sampling\.torque_limit: expected a scalar or shape \(2,\)"):
        u.paper_scenario(arm=GENERIC, sampling=u.controller.sampled_control(period=1e-3, torque_limit=(1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match=r"Scenario\.xdot0: needs a square Jacobian"):
        u.paper_scenario(arm=three, q0=jnp.array([1.0, -0.5, -0.5]), qdot0=jnp.zeros(3), xdot0=(0.1, 0.0))
    with pytest.raises(ValueError, match=r"Scenario\.arm: the contact model .* got a LagrangianArm"):
        u.analysis.contact_modes(u.paper_scenario(arm=GENERIC), 1.6)


# About 50 s on a 2-core machine, nearly all of it compiling the vmapped
# matrix form twice (the batch, and the jvp rule's columns).
@pytest.mark.slow
def test_a_batch_and_a_gradient_of_another_plant_match_the_arms():
    """simulate_batch vmaps the matrix form; jax.grad goes through the
    rollout's jvp rule, whose columns are a batch of the matrix form too."""
    s = u.paper_scenario(t_final=T_FINAL)
    members = [s.replace(wall=u.paper_wall(position=p)) for p in (0.82, 0.83)]
    fast = u.simulate_batch(members)
    generic = u.simulate_batch([m.replace(arm=GENERIC) for m in members])
    np.testing.assert_allclose(generic.x, fast.x, rtol=0, atol=1e-9)

    def force(arm, k):
        wall = u.paper_wall(position=0.83, stiffness=k)
        return jnp.sum(u.simulate(s.replace(arm=arm, wall=wall)).f[:, 0])

    g_fast = jax.grad(lambda k: force(ARM, k))(1000.0)
    g_generic = jax.grad(lambda k: force(GENERIC, k))(1000.0)
    assert abs(float(g_fast)) > 1e-4
    np.testing.assert_allclose(g_generic, g_fast, rtol=1e-7)
