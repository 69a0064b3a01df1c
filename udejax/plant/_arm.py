"""The plant interface, and the 2-link planar arm of Table I that implements it.

``Plant`` is what the controller's closed loop and the matrix-form rollout
need of an arm: forward kinematics, the Jacobian, M(q) and the rest of (1)
as one bias torque, and the joint acceleration solved from them. ``Arm`` is
Table I's arm; its kinematics and dynamics (1) are written below as its
methods, and the module-level functions of the same names (``jacobian(arm,
q)``, ...) call them, so that they take any Plant where the interface has
the method.

Conventions (docs/model.md): q1 is measured from the x1 axis, q2 relative
to link 1; the arm moves in a vertical plane with gravity along -x2. Each
link's centre of mass sits at ``lc_i = l_i / 2`` and ``I_i`` is taken about it.

Plant uncertainty beyond Table I, both zero by default:

- ``payload`` m_p [kg], a point mass at the end-effector. It rides on link 2
  at distance l2 from the elbow, so link 2 with its payload has mass
  m2 + m_p, first moment m2 lc2 + m_p l2 about the elbow, and inertia
  m2 lc2² + I2 + m_p l2² about the elbow (``link2_moments``). Every plant
  quantity below is written in those three numbers, so the payload enters
  M, C, G and the energies by construction.
- ``friction`` b = (b1, b2) [N m s/rad], joint viscous friction: the
  torque -b_i q̇_i acts on joint i, so (1) becomes
  M q̈ + C q̇ + G + B q̇ = τ + Jᵀ f with B = diag(b), and the energy
  obeys dE/dt = q̇ᵀ(τ + Jᵀ f) - q̇ᵀ B q̇.

The UDE controller never sees any of this: it knows only M_x0.
The computed-torque baseline (_baseline.py) sees a nominal Arm, its `model`.

Shapes: ``q, qdot: (2,)`` [rad, rad/s]; ``x: (2,)`` end-effector position [m].
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp

from .._linalg import solve
from .._pytree import as_float, pytree_dataclass


class Plant(abc.ABC):
    """What a rollout needs of an arm: its kinematics and joint-space dynamics.

    The arm moves as (1): M(q) q̈ + b(q, q̇) = τ, with the bias torque b the
    sum of everything but the inertial term (Coriolis and centrifugal
    C(q, q̇) q̇, gravity G(q), joint friction) and τ the total joint torque,
    the actuators' Jᵀ F plus the contact force's Jᵀ f. The controller and
    the wall see the arm only through x = FK(q) and ẋ = J(q) q̇.

    A subclass must be a pytree (a ``pytree_dataclass``, say) whose numbers
    are leaves, and give ``n_joints`` and ``task_dim`` as static ints (class
    attributes or static fields). Shapes, with n = n_joints and
    m = task_dim (2 for the planar wall and controller of the paper):
    ``q, qdot, tau: (n,)`` [rad, rad/s, N m]; ``x: (m,)`` [m].
    """

    @property
    @abc.abstractmethod
    def n_joints(self) -> int:
        """Number of joints n (static)."""

    @property
    @abc.abstractmethod
    def task_dim(self) -> int:
        """Dimension m of the task space x (static)."""

    @abc.abstractmethod
    def forward_kinematics(self, q) -> jax.Array:
        """End-effector position ``x: (m,)`` [m] at joint angles ``q: (n,)``."""

    @abc.abstractmethod
    def jacobian(self, q) -> jax.Array:
        """Jacobian ``J: (m, n)`` with ẋ = J(q) q̇ [m/rad]."""

    @abc.abstractmethod
    def mass_matrix(self, q) -> jax.Array:
        """Joint-space inertia ``M(q): (n, n)`` [kg m²] of (1), symmetric positive definite."""

    @abc.abstractmethod
    def bias_torque(self, q, qdot) -> jax.Array:
        """``b(q, q̇): (n,)`` [N m]: C(q, q̇) q̇ + G(q) + joint friction, the
        torque (1) needs beyond M q̈ to hold the motion."""

    def end_effector(self, q, qdot) -> tuple:
        """``(x, ẋ, J)`` at the joint state ``q, qdot: (n,)``: position (m,)
        [m], velocity J q̇ (m,) [m/s] and Jacobian (m, n) [m/rad], what the
        controller and the wall measure. An arm whose kinematics and
        Jacobian share a pass (an MJCF arm) overrides it to run that pass
        once."""
        J = self.jacobian(q)
        return self.forward_kinematics(q), J @ qdot, J

    def dynamics(self, q, qdot) -> tuple:
        """``(M(q), b(q, q̇))``, the two terms of (1). An arm that computes
        both in one pass (an MJCF arm) overrides it to run that pass once."""
        return self.mass_matrix(q), self.bias_torque(q, qdot)

    def forward_dynamics(self, q, qdot, tau) -> jax.Array:
        """Joint acceleration ``q̈: (n,)`` [rad/s²] from (1): M q̈ = tau - b(q, q̇).

        ``tau: (n,)`` [N m] is the total joint torque, the actuators' plus
        the contact force's Jᵀ f.
        """
        M, b = self.dynamics(q, qdot)
        return solve(M, tau - b)


@pytree_dataclass
class Arm(Plant):
    """Physical parameters of the Table I arm, a ``Plant`` with n = m = 2.
    Every field is a leaf (vmap and grad reach it).

    m1, m2 [kg]: link masses. l1, l2 [m]: link lengths. I1, I2 [kg m²]: link
    inertias about their centres of mass. g [m/s²]: gravity along -x2.
    payload [kg]: point mass at the end-effector (scalar). friction: (2,)
    joint viscous friction (b1, b2) [N m s/rad].
    """

    m1: jax.Array
    m2: jax.Array
    l1: jax.Array
    l2: jax.Array
    I1: jax.Array
    I2: jax.Array
    g: jax.Array
    payload: jax.Array
    friction: jax.Array

    # Not dataclass fields (no annotation): static structure, as Plant asks.
    n_joints = 2
    task_dim = 2

    def forward_kinematics(self, q) -> jax.Array:
        """End-effector position ``x: (2,)`` [m] at joint angles ``q: (2,)``."""
        q12 = q[0] + q[1]
        return jnp.stack(
            [
                self.l1 * jnp.cos(q[0]) + self.l2 * jnp.cos(q12),
                self.l1 * jnp.sin(q[0]) + self.l2 * jnp.sin(q12),
            ]
        )

    def jacobian(self, q) -> jax.Array:
        """Jacobian ``J: (2, 2)`` with ẋ = J(q) q̇ [m/rad]."""
        s1, c1 = jnp.sin(q[0]), jnp.cos(q[0])
        s12, c12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
        return jnp.array(
            [
                [-self.l1 * s1 - self.l2 * s12, -self.l2 * s12],
                [self.l1 * c1 + self.l2 * c12, self.l2 * c12],
            ]
        )

    def mass_matrix(self, q) -> jax.Array:
        """Joint-space inertia ``M(q): (2, 2)`` [kg m²] of (1), payload included."""
        lc1 = self.l1 / 2
        mass2, moment2, m22 = link2_moments(self)
        c2 = jnp.cos(q[1])
        m12 = m22 + self.l1 * moment2 * c2
        m11 = self.m1 * lc1**2 + self.I1 + mass2 * self.l1**2 + 2 * m12 - m22
        return jnp.array([[m11, m12], [m12, m22]])

    def coriolis_matrix(self, q, qdot) -> jax.Array:
        """Coriolis/centrifugal matrix ``C(q, q̇): (2, 2)`` [kg m²/s] of (1).

        Built from the Christoffel symbols of M(q), so that Ṁ - 2C is
        skew-symmetric (the joint-space counterpart of Property 2). The payload
        enters through link 2's first moment; friction is not part of C (it is
        ``friction_torque``).
        """
        h = self.l1 * link2_moments(self)[1] * jnp.sin(q[1])
        return jnp.array(
            [
                [-h * qdot[1], -h * (qdot[0] + qdot[1])],
                [h * qdot[0], jnp.zeros_like(h)],
            ]
        )

    def gravity(self, q) -> jax.Array:
        """Gravity torque ``G(q): (2,)`` [N m] of (1), gravity along -x2, payload included."""
        lc1 = self.l1 / 2
        mass2, moment2, _ = link2_moments(self)
        c1, c12 = jnp.cos(q[0]), jnp.cos(q[0] + q[1])
        g2 = moment2 * self.g * c12
        return jnp.stack([(self.m1 * lc1 + mass2 * self.l1) * self.g * c1 + g2, g2])

    def friction_torque(self, qdot) -> jax.Array:
        """Joint viscous friction B q̇ ``: (2,)`` [N m], B = diag(friction).

        It opposes the motion: (1) reads M q̈ + C q̇ + G + B q̇ = τ + Jᵀ f.
        """
        return self.friction * qdot

    def bias_torque(self, q, qdot) -> jax.Array:
        """``C(q, q̇) q̇ + G(q) + B q̇: (2,)`` [N m] of (1)."""
        return self.coriolis_matrix(q, qdot) @ qdot + self.gravity(q) + self.friction_torque(qdot)


def table1_arm(**overrides) -> Arm:
    """The arm of Table I, with any field overridden by keyword.

    ``payload`` (default 0 kg) and ``friction`` (default (0, 0) N m s/rad; a
    scalar is used for both joints) extend Table I.
    """
    values = dict(m1=2.00, m2=0.85, l1=1.00, l2=0.80, I1=0.500, I2=0.136, g=9.81,
                  payload=0.0, friction=(0.0, 0.0))
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(f"table1_arm: unknown field(s) {sorted(unknown)}; known: {sorted(values)}")
    values.update(overrides)
    arm = {k: as_float(v) for k, v in values.items()}
    if jnp.ndim(arm["friction"]) == 0:
        arm["friction"] = jnp.broadcast_to(arm["friction"], (2,))
    return Arm(**arm)


def link2_moments(arm: Arm) -> tuple:
    """Link 2 with the payload, about the elbow: ``(mass, first moment, inertia)``.

    mass m2 + m_p [kg]; first moment m2 lc2 + m_p l2 [kg m]; inertia
    m2 lc2² + I2 + m_p l2² [kg m²] (a point payload at distance l2 from the
    elbow adds no inertia about its own centre). With m_p = 0 these are the
    Table I link's m2, m2 lc2 and m2 lc2² + I2.
    """
    lc2 = arm.l2 / 2
    mass = arm.m2 + arm.payload
    moment = arm.m2 * lc2 + arm.payload * arm.l2
    inertia = arm.m2 * lc2**2 + arm.I2 + arm.payload * arm.l2**2
    return mass, moment, inertia


def forward_kinematics(arm: Plant, q) -> jax.Array:
    """End-effector position ``x: (m,)`` [m] at joint angles ``q: (n,)`` [rad]:
    ``arm.forward_kinematics(q)``, for any ``Plant``."""
    return arm.forward_kinematics(q)


def jacobian(arm: Plant, q) -> jax.Array:
    """Jacobian ``J: (m, n)`` [m/rad] at ``q: (n,)`` [rad], with ẋ = J(q) q̇:
    ``arm.jacobian(q)``, for any ``Plant``."""
    return arm.jacobian(q)


def jacobian_dot(arm: Plant, q, qdot) -> jax.Array:
    """Time derivative ``J̇: (m, n)`` [m/(rad s)] at ``q`` along the motion
    ``qdot``, both ``(n,)`` [rad, rad/s], by autodiff; for any ``Plant``."""
    return jax.jvp(arm.jacobian, (q,), (qdot,))[1]


def mass_matrix(arm: Plant, q) -> jax.Array:
    """Joint-space inertia ``M(q): (n, n)`` [kg m²] of (1) at ``q: (n,)`` [rad]:
    ``arm.mass_matrix(q)``, for any ``Plant``."""
    return arm.mass_matrix(q)


def coriolis_matrix(arm: Arm, q, qdot) -> jax.Array:
    """Coriolis/centrifugal matrix ``C(q, q̇): (2, 2)`` [kg m²/s] at ``q, qdot:
    (2,)`` [rad, rad/s]: ``arm.coriolis_matrix``, Table I's ``Arm`` only."""
    return arm.coriolis_matrix(q, qdot)


def gravity(arm: Arm, q) -> jax.Array:
    """Gravity torque ``G(q): (2,)`` [N m] at ``q: (2,)`` [rad]:
    ``arm.gravity(q)``, Table I's ``Arm`` only."""
    return arm.gravity(q)


def friction_torque(arm: Arm, qdot) -> jax.Array:
    """Joint viscous friction B q̇ ``: (2,)`` [N m] at ``qdot: (2,)`` [rad/s]:
    ``arm.friction_torque(qdot)``, Table I's ``Arm`` only."""
    return arm.friction_torque(qdot)


def forward_dynamics(arm: Plant, q, qdot, tau) -> jax.Array:
    """Joint acceleration ``q̈: (n,)`` [rad/s²] from (1) at ``q, qdot: (n,)``
    [rad, rad/s] for the total joint torque ``tau: (n,)`` [N m] (the
    actuators' plus the contact force's Jᵀ f):
    ``arm.forward_dynamics(q, qdot, tau)``, for any ``Plant``."""
    return arm.forward_dynamics(q, qdot, tau)


def kinetic_energy(arm: Plant, q, qdot) -> jax.Array:
    """Kinetic energy ½ q̇ᵀ M(q) q̇, a scalar [J], at ``q, qdot: (n,)``
    [rad, rad/s]; for any ``Plant``."""
    return 0.5 * qdot @ arm.mass_matrix(q) @ qdot


def potential_energy(arm: Arm, q) -> jax.Array:
    """Gravitational potential energy, a scalar [J], at ``q: (2,)`` [rad],
    zero at the shoulder's height, payload included; Table I's ``Arm`` only."""
    lc1 = arm.l1 / 2
    mass2, moment2, _ = link2_moments(arm)
    y1 = lc1 * jnp.sin(q[0])
    # Σ m y over link 2 and payload: (m2 + m_p) l1 sin q1 + (m2 lc2 + m_p l2) sin(q1 + q2).
    return arm.g * (arm.m1 * y1 + mass2 * arm.l1 * jnp.sin(q[0]) + moment2 * jnp.sin(q[0] + q[1]))


def cartesian_dynamics(arm: Arm, q, qdot):
    """The Cartesian quantities of (2): ``(M_x, C_x, G_x)``, at ``q, qdot:
    (2,)`` [rad, rad/s] of Table I's ``Arm`` (J must be square).

    ``M_x = J⁻ᵀ M J⁻¹ : (2, 2)`` [kg], ``C_x = J⁻ᵀ (C - M J⁻¹ J̇) J⁻¹ : (2, 2)``
    [kg/s] and ``G_x = J⁻ᵀ (G + B q̇) : (2,)`` [N]: joint friction is folded
    into G_x (it is zero by default, and it would break Property 2 if put in
    C_x), so that M_x ẍ + C_x ẋ + G_x = F + f holds as (2) for every arm.
    The UDE controller never sees these; the computed-torque baseline sees
    those of its nominal arm.
    """
    J = jacobian(arm, q)
    Jinv = jnp.linalg.inv(J)
    M = mass_matrix(arm, q)
    C = coriolis_matrix(arm, q, qdot)
    Jdot = jacobian_dot(arm, q, qdot)
    Mx = Jinv.T @ M @ Jinv
    Cx = Jinv.T @ (C - M @ Jinv @ Jdot) @ Jinv
    Gx = Jinv.T @ (gravity(arm, q) + friction_torque(arm, qdot))
    return Mx, Cx, Gx


def reach(arm: Arm) -> tuple:
    """Inner and outer radius [m] of the workspace annulus."""
    return jnp.abs(arm.l1 - arm.l2), arm.l1 + arm.l2


def inverse_kinematics(arm: Arm, x, elbow: float = -1.0) -> jax.Array:
    """Joint angles ``q: (2,)`` that put the end-effector at ``x: (2,)``.

    ``elbow = -1`` picks q2 ≤ 0, the branch of the paper's initial pose
    q(0) = (π/2, -π/2); ``elbow = +1`` picks the mirror branch. A point outside
    the reach gives NaN here; ``Scenario`` construction checks reach first and
    raises.
    """
    x = as_float(x)
    r2 = x @ x
    c2 = (r2 - arm.l1**2 - arm.l2**2) / (2 * arm.l1 * arm.l2)
    q2 = elbow * jnp.arccos(c2)
    q1 = jnp.arctan2(x[1], x[0]) - jnp.arctan2(arm.l2 * jnp.sin(q2), arm.l1 + arm.l2 * jnp.cos(q2))
    return jnp.stack([q1, q2])
