"""The 2-link planar arm of Table I: kinematics and joint-space dynamics (1).

Conventions (design/model.md): q1 is measured from the x1 axis, q2 relative
to link 1; the arm moves in a vertical plane with gravity along -x2. Each
link's centre of mass sits at ``lc_i = l_i / 2`` and ``I_i`` is taken about it.

Shapes: ``q, qdot: (2,)`` [rad, rad/s]; ``x: (2,)`` end-effector position [m].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._pytree import as_float, pytree_dataclass


@pytree_dataclass
class Arm:
    """Physical parameters of the arm. Every field is a scalar leaf.

    m1, m2 [kg]: link masses. l1, l2 [m]: link lengths. I1, I2 [kg m²]: link
    inertias about their centres of mass. g [m/s²]: gravity along -x2.
    """

    m1: jax.Array
    m2: jax.Array
    l1: jax.Array
    l2: jax.Array
    I1: jax.Array
    I2: jax.Array
    g: jax.Array


def table1_arm(**overrides) -> Arm:
    """The arm of Table I, with any field overridden by keyword."""
    values = dict(m1=2.00, m2=0.85, l1=1.00, l2=0.80, I1=0.500, I2=0.136, g=9.81)
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(f"table1_arm: unknown field(s) {sorted(unknown)}; known: {sorted(values)}")
    values.update(overrides)
    return Arm(**{k: as_float(v) for k, v in values.items()})


def forward_kinematics(arm: Arm, q) -> jax.Array:
    """End-effector position ``x: (2,)`` [m] at joint angles ``q: (2,)``."""
    q12 = q[0] + q[1]
    return jnp.stack(
        [
            arm.l1 * jnp.cos(q[0]) + arm.l2 * jnp.cos(q12),
            arm.l1 * jnp.sin(q[0]) + arm.l2 * jnp.sin(q12),
        ]
    )


def jacobian(arm: Arm, q) -> jax.Array:
    """Jacobian ``J: (2, 2)`` with ẋ = J(q) q̇ [m/rad]."""
    s1, c1 = jnp.sin(q[0]), jnp.cos(q[0])
    s12, c12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
    return jnp.array(
        [
            [-arm.l1 * s1 - arm.l2 * s12, -arm.l2 * s12],
            [arm.l1 * c1 + arm.l2 * c12, arm.l2 * c12],
        ]
    )


def jacobian_dot(arm: Arm, q, qdot) -> jax.Array:
    """Time derivative ``J̇: (2, 2)`` along the motion q̇ [m/(rad s)]."""
    return jax.jvp(lambda qq: jacobian(arm, qq), (q,), (qdot,))[1]


def mass_matrix(arm: Arm, q) -> jax.Array:
    """Joint-space inertia ``M(q): (2, 2)`` [kg m²] of (1)."""
    lc1, lc2 = arm.l1 / 2, arm.l2 / 2
    c2 = jnp.cos(q[1])
    m22 = arm.m2 * lc2**2 + arm.I2
    m12 = m22 + arm.m2 * arm.l1 * lc2 * c2
    m11 = arm.m1 * lc1**2 + arm.I1 + arm.m2 * arm.l1**2 + 2 * m12 - m22
    return jnp.array([[m11, m12], [m12, m22]])


def coriolis_matrix(arm: Arm, q, qdot) -> jax.Array:
    """Coriolis/centrifugal matrix ``C(q, q̇): (2, 2)`` [kg m²/s] of (1).

    Built from the Christoffel symbols of M(q), so that Ṁ - 2C is
    skew-symmetric (the joint-space counterpart of Property 2).
    """
    h = arm.m2 * arm.l1 * (arm.l2 / 2) * jnp.sin(q[1])
    return jnp.array(
        [
            [-h * qdot[1], -h * (qdot[0] + qdot[1])],
            [h * qdot[0], jnp.zeros_like(h)],
        ]
    )


def gravity(arm: Arm, q) -> jax.Array:
    """Gravity torque ``G(q): (2,)`` [N m] of (1), gravity along -x2."""
    lc1, lc2 = arm.l1 / 2, arm.l2 / 2
    c1, c12 = jnp.cos(q[0]), jnp.cos(q[0] + q[1])
    g2 = arm.m2 * lc2 * arm.g * c12
    return jnp.stack([(arm.m1 * lc1 + arm.m2 * arm.l1) * arm.g * c1 + g2, g2])


def forward_dynamics(arm: Arm, q, qdot, tau) -> jax.Array:
    """Joint acceleration ``q̈: (2,)`` [rad/s²] from (1): M q̈ + C q̇ + G = tau.

    ``tau: (2,)`` [N m] is the total joint torque, the actuators' plus the
    contact force's Jᵀ f.
    """
    rhs = tau - coriolis_matrix(arm, q, qdot) @ qdot - gravity(arm, q)
    return solve2(mass_matrix(arm, q), rhs)


def solve2(A, b) -> jax.Array:
    """Solve the 2×2 system A v = b in closed form (Cramer's rule).

    A LAPACK call per step costs more than the whole arm model on a CPU.
    """
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det


def kinetic_energy(arm: Arm, q, qdot) -> jax.Array:
    """½ q̇ᵀ M(q) q̇ [J]."""
    return 0.5 * qdot @ mass_matrix(arm, q) @ qdot


def potential_energy(arm: Arm, q) -> jax.Array:
    """Gravitational potential energy [J], zero at the shoulder's height."""
    lc1, lc2 = arm.l1 / 2, arm.l2 / 2
    y1 = lc1 * jnp.sin(q[0])
    y2 = arm.l1 * jnp.sin(q[0]) + lc2 * jnp.sin(q[0] + q[1])
    return arm.g * (arm.m1 * y1 + arm.m2 * y2)


def cartesian_dynamics(arm: Arm, q, qdot):
    """The Cartesian quantities of (2): ``(M_x, C_x, G_x)``.

    ``M_x = J⁻ᵀ M J⁻¹ : (2, 2)`` [kg], ``C_x = J⁻ᵀ (C - M J⁻¹ J̇) J⁻¹ : (2, 2)``
    [kg/s] and ``G_x = J⁻ᵀ G : (2,)`` [N]. Only the simulation and the tests
    see these: the controller never does.
    """
    J = jacobian(arm, q)
    Jinv = jnp.linalg.inv(J)
    M = mass_matrix(arm, q)
    C = coriolis_matrix(arm, q, qdot)
    Jdot = jacobian_dot(arm, q, qdot)
    Mx = Jinv.T @ M @ Jinv
    Cx = Jinv.T @ (C - M @ Jinv @ Jdot) @ Jinv
    Gx = Jinv.T @ gravity(arm, q)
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
