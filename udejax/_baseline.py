"""A model-based baseline: impedance control by computed torque.

The classical alternative to the UDE law (16). It realizes the same target
impedance (4),

    M_d (ẍ - ẍ_d) + C_d ė + K_d e = f,

by asking for the Cartesian acceleration that (4) prescribes,

    a = ẍ_d + M_d⁻¹ (f - C_d ė - K_d e),                       (4) solved for ẍ

and inverting the Cartesian dynamics (2) with a NOMINAL model (M̂_x, Ĉ_x, Ĝ_x)
computed from ``Scenario.model``, an ``Arm``:

    F = M̂_x(q) a + Ĉ_x(q, q̇) ẋ̂ + Ĝ_x(q, q̇) - f,               from (2)

with the measured contact force f, and ẋ̂ = Ĵ(q) q̇ the velocity the model
predicts. Ĝ_x includes the model's joint friction (``_plant.cartesian_dynamics``).
With an exact model (``model`` = the true arm), (2) gives M_x ẍ = M_x a, so
ẍ = a and (4) holds at every instant, in contact too. With a wrong model it
does not: M_x ẍ = M̂_x a + (Ĉ_x - C_x) ẋ + Ĝ_x - G_x. Unlike the UDE, the
baseline measures the joint state (q, q̇) to evaluate its model, and it has
no controller state.

Shapes: ``q, qdot, x, xdot, f, F: (2,)``.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._controller import impedance
from ._plant import cartesian_dynamics, jacobian
from ._reference import reference_derivatives


def impedance_acceleration(scenario, t, x, xdot, f) -> jnp.ndarray:
    """``a: (2,)`` [m/s²]: the ẍ that makes (4) hold at (t, x, ẋ, f)."""
    xd, vd, ad = reference_derivatives(scenario.reference, t)
    md, cd, kd = impedance(scenario, t)
    return ad + (f - cd * (xdot - vd) - kd * (x - xd)) / md  # (4)


def computed_torque(scenario, t, q, qdot, x, xdot, f) -> jnp.ndarray:
    """Cartesian control ``F: (2,)`` [N] of the computed-torque baseline.

    Args:
      scenario: its ``model`` (the nominal Arm), schedules and reference are used.
      t: time [s]. q, qdot: (2,) measured joint angles [rad] and rates [rad/s].
      x, xdot: (2,) measured position [m] and velocity [m/s]. f: (2,) measured
        contact force [N].
    """
    a = impedance_acceleration(scenario, t, x, xdot, f)
    Mx, Cx, Gx = cartesian_dynamics(scenario.model, q, qdot)
    xdot_model = jacobian(scenario.model, q) @ qdot
    return Mx @ a + Cx @ xdot_model + Gx - f  # (2) solved for F
