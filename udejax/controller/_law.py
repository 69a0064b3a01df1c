"""The UDE-based variable impedance control laws (16) and (17).

The controller sees only what a robot measures: the end-effector position x,
its velocity ẋ (full-state law only), the contact force f, the time t, and
the one model it is given, the constant nominal inertia M_x0. It never sees
M(q), C(q, q̇) or G(q).

Per axis, with diagonal schedules, the law is F = M_x0 M_d⁻¹ y, where y is the
output of the MISO filter of ``ude_blocks``:

    (16)  y = H1 ∗ [f + M_d ẍ_d - C_d ė - K_d e] - H2 ∗ [M_d ẋ]
    (17)  y = H1 ∗ [f + M_d ẍ_d - K_d e] - H3/(τ_d s + 1) ∗ [C_d e] - H4 ∗ [M_d x]

Shapes: ``x, xdot, f, F: (m,)``, m the task space's dimension (2 for the
paper; ``Scenario.arm.task_dim``); controller state ``z: (m, n)``, one row
per task axis. A redundant arm (more joints than task axes) also gets a
posture torque in the null space of its Jacobian (``Posture``,
``null_space_torque``). ``law_inputs`` and ``law_output`` are the law on
arrays alone, on any number k of axes: ``control`` evaluates them on a
scenario at time t, and the linearised contact loop (``_contact_model``) on
frozen schedules.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._linalg import solve_spd
from .._pytree import as_float, pytree_dataclass
from ..schedules import reference_derivatives

CONTROLLERS = ("ude", "computed_torque")
"""The values ``Scenario.controller`` takes, a tuple of str: "ude", the UDE
law (16)/(17), which knows only M_x0; "computed_torque", the model-based
baseline (``computed_torque``), which inverts (2) with ``Scenario.model``."""


def impedance(scenario, t):
    """``(M_d, C_d, K_d)`` at time ``t`` [s], each broadcast to ``(m,)`` [kg, N s/m, N/m].

    The matrix form's one place that reads the schedules per axis: the UDE
    laws, the computed-torque baseline, the sampled-data path and the
    linearised contact loop take them from here (the fast path's own copy
    is ``kernel``'s time terms).
    """
    m = scenario.arm.task_dim
    return tuple(jnp.broadcast_to(s(t), (m,)) for s in (scenario.Md, scenario.Cd, scenario.Kd))


def law_inputs(feedback, target, reference, x, xdot, f):
    """The signals the UDE blocks filter, from arrays: ``(k, 2)`` for (16),
    ``(k, 3)`` for (17), one row per axis, one column per input of
    ``ude_blocks``.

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
    """The UDE blocks on the inputs ``u: (k, c)`` (``law_inputs``: c = 2 for
    (16), 3 for (17)) at state ``z: (k, d)``, d the order of ``blocks``:
    ``(F, zdot)``, F = M_x0 M_d⁻¹ (C z + D u): (k,) [N] with ``mx0, md:
    (k,)`` [kg], and zdot = A z + B u: (k, d) (for (Φ, Γ) in place of (A,
    B), the next sample's state; see ``control``)."""
    zdot = z @ blocks.A.T + u @ blocks.B.T
    y = z @ blocks.C + u @ blocks.D
    return mx0 / md * y, zdot


def control_inputs(scenario, t, x, xdot, f):
    """The signals the UDE blocks filter at time ``t`` [s], from the measured
    ``x, xdot, f: (m,)`` [m, m/s, N] (``xdot`` unused by (17)): ``(m, 2)``
    for (16), ``(m, 3)`` for (17), one row per task axis (``law_inputs``)."""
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
      t: time [s]. z: (k, d) controller state, k the task axes and d the
        order of ``blocks``. x: (k,) position [m].
      xdot: (k,) velocity [m/s]; unused by (17). f: (k,) contact force [N].

    Returns:
      ``(F, zdot)``: F (k,) Cartesian control force [N]; zdot (k, d).
    """
    u = control_inputs(scenario, t, x, xdot, f)
    md, _, _ = impedance(scenario, t)
    return law_output(blocks, jnp.broadcast_to(scenario.Mx0, md.shape), md, z, u)


@pytree_dataclass
class Posture:
    """A joint-space posture for a redundant arm's self-motion, applied in
    the null space of its Jacobian (``null_space_torque``); every field is a
    leaf.

    rest: (n,) rest posture q_r [rad]. stiffness K_n [N m/rad]. damping D_n
    [N m s/rad]: scalars, or (n,) per joint.
    """

    rest: jax.Array
    stiffness: jax.Array
    damping: jax.Array


def posture(rest, stiffness=10.0, damping=2.0) -> Posture:
    """A ``Posture`` about ``rest: (n,)`` [rad]; K_n = 10 N m/rad and
    D_n = 2 N m s/rad by default."""
    return Posture(as_float(rest), as_float(stiffness), as_float(damping))


def null_space_torque(p: Posture, J, q, qdot):
    """``τ_n = N (-K_n (q - q_r) - D_n q̇): (n,)`` [N m], with
    N = I - Jᵀ (J Jᵀ)⁻¹ J the projector onto the null space of ``J: (m, n)``,
    at the joint state ``q, qdot: (n,)`` [rad, rad/s].

    N is the orthogonal projector of the Moore–Penrose pseudo-inverse, the
    one that needs no model of the arm, as the UDE controller has none.
    Jᵀ F and τ_n then act on orthogonal subspaces of joint torque, but τ_n
    is not dynamically consistent: through M(q)⁻¹ it accelerates the end
    effector a little, and the UDE estimates that as one more part of the
    disturbance it cancels (the dynamically consistent projector would need
    M(q)). With J square and of full rank, N = 0.
    """
    # N w = w - Jᵀ (J Jᵀ)⁻¹ (J w): one m-vector solve, N never formed.
    w = -p.stiffness * (q - p.rest) - p.damping * qdot
    return w - J.T @ solve_spd(J @ J.T, J @ w)
