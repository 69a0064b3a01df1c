"""The UDE-based variable impedance control laws (16) and (17).

The controller sees only what a robot measures: the end-effector position x,
its velocity ẋ (full-state law only), the contact force f, the time t, and
the one model it is given, the constant nominal inertia M_x0. It never sees
M(q), C(q, q̇) or G(q).

Per axis, with diagonal schedules, the law is F = M_x0 M_d⁻¹ y, where y is the
output of the MISO filter of ``ude_blocks``:

    (16)  y = H1 ∗ [f + M_d ẍ_d - C_d ė - K_d e] - H2 ∗ [M_d ẋ]
    (17)  y = H1 ∗ [f + M_d ẍ_d - K_d e] - H3/(τ_d s + 1) ∗ [C_d e] - H4 ∗ [M_d x]

Shapes: ``x, xdot, f, F: (2,)``; controller state ``z: (2, n)``, one row per
Cartesian axis. ``law_inputs`` and ``law_output`` are the law on arrays
alone, on any number k of axes: ``control`` evaluates them on a scenario at
time t, and the linearised contact loop (``_contact_model``) on frozen
schedules.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._reference import reference_derivatives


def impedance(scenario, t):
    """``(M_d, C_d, K_d)`` at time t, each broadcast to ``(2,)`` [kg, N s/m, N/m].

    The matrix form's one place that reads the schedules per axis: the UDE
    laws, the computed-torque baseline, the sampled-data path and the
    linearised contact loop take them from here (the fast path's own copy
    is ``kernel``'s time terms).
    """
    return tuple(jnp.broadcast_to(s(t), (2,)) for s in (scenario.Md, scenario.Cd, scenario.Kd))


def law_inputs(feedback, target, reference, x, xdot, f):
    """The signals the UDE blocks filter, from arrays: ``(k, m)``, m = 2 for
    (16), 3 for (17).

    Args:
      feedback: "full" (16) or "output" (17).
      target: the target impedance ``(M_d, C_d, K_d)``, each (k,) [kg, N s/m, N/m].
      reference: ``(x_d, ẋ_d, ẍ_d)``, each (k,) [m, m/s, m/s²].
      x, xdot, f: (k,) position [m], velocity [m/s] (unused by (17)) and
        contact force [N], on k Cartesian axes.
    """
    md, cd, kd = target
    xd, vd, ad = reference
    e = x - xd
    if feedback == "full":
        edot = xdot - vd
        return jnp.stack([f + md * ad - cd * edot - kd * e, md * xdot], axis=-1)  # (16)
    return jnp.stack([f + md * ad - kd * e, cd * e, md * x], axis=-1)  # (17)


def law_output(blocks, mx0, md, z, u):
    """The UDE blocks on the inputs ``u: (k, m)`` at state ``z: (k, n)``:
    ``(F, zdot)``, F = M_x0 M_d⁻¹ (C z + D u): (k,) [N] with ``mx0, md:
    (k,)`` [kg], and zdot = A z + B u: (k, n) (for (Φ, Γ) in place of (A,
    B), the next sample's state; see ``control``)."""
    zdot = z @ blocks.A.T + u @ blocks.B.T
    y = z @ blocks.C + u @ blocks.D
    return mx0 / md * y, zdot


def control_inputs(scenario, t, x, xdot, f):
    """The signals the UDE blocks filter, ``(2, m)``; m = 2 for (16), 3 for (17)."""
    return law_inputs(scenario.feedback, impedance(scenario, t),
                      reference_derivatives(scenario.reference, t), x, xdot, f)


def control(scenario, blocks, t, z, x, xdot, f):
    """Control force and controller state derivative.

    Args:
      scenario: the Scenario (schedules, reference, M_x0, feedback mode).
      blocks: ``StateSpace`` of ``ude_blocks(scenario.filter, ...)``; or its
        exact-ZOH discretisation, (Φ, Γ) in place of (A, B), for which the
        second output is the next sample's state z[k+1] = Φ z[k] + Γ u[k]
        instead of ż (the sampled-data path).
      t: time [s]. z: (2, n) controller state. x: (2,) position [m].
      xdot: (2,) velocity [m/s]; unused by (17). f: (2,) contact force [N].

    Returns:
      ``(F, zdot)``: F (2,) Cartesian control force [N]; zdot (2, n).
    """
    u = control_inputs(scenario, t, x, xdot, f)
    md, _, _ = impedance(scenario, t)
    return law_output(blocks, jnp.broadcast_to(scenario.Mx0, (2,)), md, z, u)
