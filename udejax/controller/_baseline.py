"""A model-based baseline: impedance control by computed torque.

The classical alternative to the UDE law (16). It realizes the same target
impedance (4),

    M_d (ẍ - ẍ_d) + C_d ė + K_d e = f,

by asking for the Cartesian acceleration that (4) prescribes,

    a = ẍ_d + M_d⁻¹ (f - C_d ė - K_d e),                       (4) solved for ẍ

and inverting the arm's dynamics with a NOMINAL model, ``Scenario.model``
(any Plant; Table I's ``Arm`` by default). With τ = Jᵀ (F + f) + τ_n the
end effector accelerates as ẍ = J M⁻¹ (τ - b) + J̇ q̇, so the model asks for

    F = Λ̂ (a - Ĵ̇ q̇ + Ĵ M̂⁻¹ (b̂ - τ_n)) - f,   Λ̂ = (Ĵ M̂⁻¹ Ĵᵀ)⁻¹,      from (1)

the operational-space form of (2), with the measured contact force f and
τ_n a redundant arm's posture torque (zero otherwise). For a square J it is
(2) solved for F, F = M̂_x a + Ĉ_x ẋ̂ + Ĝ_x - f with M̂_x = Λ̂ (Ĝ_x holds
the model's joint friction, as in ``plant.cartesian_dynamics``). With an
exact model, ẍ = a and (4) holds at every instant, in contact too; with a
wrong one it does not. Unlike the UDE, the baseline measures the joint
state (q, q̇) to evaluate its model, and it has no controller state.

Shapes: ``q, qdot, tau_n: (n,)``; ``x, xdot, f, F: (m,)``.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._linalg import solve
from ..plant import jacobian, jacobian_dot
from ..schedules import reference_derivatives
from ._law import impedance


def impedance_acceleration(scenario, t, x, xdot, f) -> jnp.ndarray:
    """``a: (m,)`` [m/s²]: the ẍ that makes (4) hold at (t, x, ẋ, f).

    ``t`` [s]; ``x, xdot: (m,)`` measured position [m] and velocity [m/s];
    ``f: (m,)`` measured contact force [N]. The scenario's schedules and
    reference give M_d, C_d, K_d and x_d, ẋ_d, ẍ_d at t.
    """
    xd, vd, ad = reference_derivatives(scenario.reference, t)
    md, cd, kd = impedance(scenario, t)
    return ad + (f - cd * (xdot - vd) - kd * (x - xd)) / md  # (4)


def computed_torque(scenario, t, q, qdot, x, xdot, f, tau_n=None) -> jnp.ndarray:
    """Cartesian control ``F: (m,)`` [N] of the computed-torque baseline.

    Args:
      scenario: its ``model`` (the nominal Plant), schedules and reference are used.
      t: time [s]. q, qdot: (n,) measured joint angles [rad] and rates [rad/s].
      x, xdot: (m,) measured position [m] and velocity [m/s]. f: (m,) measured
        contact force [N]. tau_n: (n,) the posture torque applied beside
        Jᵀ F, which the model compensates (None: none).
    """
    a = impedance_acceleration(scenario, t, x, xdot, f)
    model = scenario.model
    M, b = model.dynamics(q, qdot)
    J = jacobian(model, q)
    if tau_n is not None:
        b = b - tau_n
    # Ĵ M̂⁻¹ = (M̂⁻¹ Ĵᵀ)ᵀ, M̂ being symmetric: solves rather than an inverse.
    JMinv = solve(M, J.T).T
    Lam = jnp.linalg.inv(JMinv @ J.T)
    return Lam @ (a - jacobian_dot(model, q, qdot) @ qdot + JMinv @ b) - f  # (1) solved for F
