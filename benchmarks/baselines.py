"""Plain NumPy and SciPy versions of ``udejax.paper_scenario()``'s closed loop.

This is what a user without JAX would write: the same plant, wall, reference,
schedules and UDE law, hand-coded, with a Python loop over time steps.

- ``rk4_batch``: fixed-step classic RK4 (dt = 1e-4 s, like udejax), vectorised
  over a batch of B rollouts that differ in their stiffness offset dK [N/m]
  (K_d(t) = 10 sin(πt/2) + 20 + dK).
- ``solve_ivp_single``: one rollout with ``scipy.integrate.solve_ivp``.

The loop (docs/model.md): Table I arm, centres of mass at l_i/2, gravity
along -x2, q(0) = (π/2, -π/2) at rest; circle (28); frictionless compliant wall
x1 = 1.16 m, f_n = max(0, k δ + b δ̇) for δ > 0; first-order filter T = 0.01 s,
M_x0 = 0.15 kg, schedules (29)-(31), full-state law (16). For the first-order
filter, per axis, H1 = 1 + 1/(Ts) and H2 = 1/T, so (16) is

    u1 = f + M_d ẍ_d - C_d ė - K_d e,   ż = u1 / T,   z(0) = 0,
    F  = (M_x0 / M_d) (u1 + z - M_d ẋ / T).

State layout: ``Y: (B, 6)`` = (q1, q2, q̇1, q̇2, z1, z2) [rad, rad/s, N].
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

# Table I arm [kg, m, kg m², m/s²].
M1, M2, L1, L2, I1, I2, GRAV = 2.00, 0.85, 1.00, 0.80, 0.500, 0.136, 9.81
LC1, LC2 = L1 / 2, L2 / 2
# Wall [m, N/m, N s/m].
WALL_X, WALL_K, WALL_B = 1.16, 1000.0, 1.0
# Circle (28) [m, m, rad/s].
CX, CY, RADIUS, OMEGA = 1.0, 1.0, 0.2, np.pi / 2
# Controller: filter time constant [s], nominal inertia [kg], schedules
# (amplitude, offset) of a sin(ωt) + b for M_d [kg], C_d [N s/m], K_d [N/m].
T_FILTER, MX0 = 0.01, 0.15
MD_A, MD_B = 0.0005, 0.001
CD_A, CD_B = 0.5, 1.0
KD_A, KD_B = 10.0, 20.0
Q0 = (np.pi / 2, -np.pi / 2)
DT = 1e-4


def initial_state(batch: int) -> np.ndarray:
    """``Y0: (B, 6)``: the paper's pose at rest, controller integrators at zero."""
    y = np.zeros((batch, 6))
    y[:, 0], y[:, 1] = Q0
    return y


def end_effector(Y: np.ndarray) -> np.ndarray:
    """End-effector position ``x: (B, 2)`` [m] of states ``Y: (B, 6)``."""
    q1, q12 = Y[:, 0], Y[:, 0] + Y[:, 1]
    return np.stack([L1 * np.cos(q1) + L2 * np.cos(q12), L1 * np.sin(q1) + L2 * np.sin(q12)], axis=1)


def closed_loop(t: float, Y: np.ndarray, dk: np.ndarray) -> np.ndarray:
    """Closed-loop derivative ``Ẏ: (B, 6)`` at time t [s].

    ``Y: (B, 6)`` states; ``dk: (B,)`` stiffness offsets [N/m].
    """
    q1, q2, qd1, qd2, z1, z2 = Y.T
    # Kinematics.
    s1, c1 = np.sin(q1), np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    s2, c2 = np.sin(q2), np.cos(q2)
    j11, j12 = -L1 * s1 - L2 * s12, -L2 * s12
    j21, j22 = L1 * c1 + L2 * c12, L2 * c12
    x1, x2 = L1 * c1 + L2 * c12, L1 * s1 + L2 * s12
    v1, v2 = j11 * qd1 + j12 * qd2, j21 * qd1 + j22 * qd2
    # Wall: push-only Kelvin-Voigt contact, frictionless. f = (-f_n, 0).
    depth = x1 - WALL_X
    fn = np.where(depth > 0, np.maximum(WALL_K * depth + WALL_B * v1, 0.0), 0.0)
    f1 = -fn
    # Reference (28) and its analytic derivatives; schedules (29)-(31).
    swt, cwt = np.sin(OMEGA * t), np.cos(OMEGA * t)
    xd1, xd2 = CX - RADIUS * cwt, CY + RADIUS * swt
    vd1, vd2 = RADIUS * OMEGA * swt, RADIUS * OMEGA * cwt
    ad1, ad2 = RADIUS * OMEGA**2 * cwt, -RADIUS * OMEGA**2 * swt
    md = MD_A * swt + MD_B
    cd = CD_A * swt + CD_B
    kd = KD_A * swt + KD_B + dk
    # UDE law (16), first-order filter.
    u1 = f1 + md * ad1 - cd * (v1 - vd1) - kd * (x1 - xd1)
    u2 = md * ad2 - cd * (v2 - vd2) - kd * (x2 - xd2)
    gain = MX0 / md
    F1 = gain * (u1 + z1 - md * v1 / T_FILTER)
    F2 = gain * (u2 + z2 - md * v2 / T_FILTER)
    # Joint torque: control plus contact, both through Jᵀ.
    tau1 = j11 * (F1 + f1) + j21 * F2
    tau2 = j12 * (F1 + f1) + j22 * F2
    # Joint-space dynamics (1): M q̈ = τ - C q̇ - G.
    m22 = M2 * LC2**2 + I2
    m12 = m22 + M2 * L1 * LC2 * c2
    m11 = M1 * LC1**2 + I1 + M2 * L1**2 + 2 * m12 - m22
    h = M2 * L1 * LC2 * s2
    g2 = M2 * LC2 * GRAV * c12
    g1 = (M1 * LC1 + M2 * L1) * GRAV * c1 + g2
    r1 = tau1 + h * qd2 * qd1 + h * (qd1 + qd2) * qd2 - g1
    r2 = tau2 - h * qd1 * qd1 - g2
    det = m11 * m22 - m12 * m12
    qdd1 = (m22 * r1 - m12 * r2) / det
    qdd2 = (m11 * r2 - m12 * r1) / det
    return np.stack([qd1, qd2, qdd1, qdd2, u1 / T_FILTER, u2 / T_FILTER], axis=1)


def rk4_batch(dk, t_final: float, dt: float = DT, record_every: int = 10):
    """Fixed-step RK4 rollouts of B members at once.

    ``dk: (B,)`` stiffness offsets [N/m]; horizon ``t_final`` [s], step ``dt``
    [s]. Returns ``(t, x, Y)``: record times ``t: (N,)`` [s], end-effector
    positions ``x: (B, N, 2)`` [m] every ``record_every`` steps (the initial
    state included, N = n_steps // record_every + 1), and the final state
    ``Y: (B, 6)``.
    """
    dk = np.atleast_1d(np.asarray(dk, dtype=float))
    n_steps = int(round(t_final / dt))
    Y = initial_state(dk.shape[0])
    xs = [end_effector(Y)]
    h2, h6, h3 = 0.5 * dt, dt / 6, dt / 3
    for i in range(n_steps):
        t = i * dt
        k1 = closed_loop(t, Y, dk)
        k2 = closed_loop(t + h2, Y + h2 * k1, dk)
        k3 = closed_loop(t + h2, Y + h2 * k2, dk)
        k4 = closed_loop(t + dt, Y + dt * k3, dk)
        Y = Y + h6 * k1 + h3 * k2 + h3 * k3 + h6 * k4
        if (i + 1) % record_every == 0:
            xs.append(end_effector(Y))
    t_rec = np.arange(len(xs)) * record_every * dt
    return t_rec, np.stack(xs, axis=1), Y


def solve_ivp_single(dk: float, t_eval, method: str = "DOP853", rtol: float = 1e-8,
                     atol: float = 1e-10, max_step: float = 1e-3):
    """One rollout with ``scipy.integrate.solve_ivp``.

    ``dk`` [N/m] stiffness offset; ``t_eval: (N,)`` [s] output times, from 0 to
    the horizon. ``max_step`` [s] keeps steps short enough to resolve the
    wall's contact (its force jumps by b δ̇ at first touch). Returns
    ``(x, sol)``: end-effector positions ``x: (N, 2)`` [m] and the
    ``OdeResult``.
    """
    dk_b = np.array([float(dk)])
    t_eval = np.asarray(t_eval, dtype=float)

    def rhs(t, y):
        return closed_loop(t, y[None], dk_b)[0]

    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), initial_state(1)[0], method=method,
                    t_eval=t_eval, rtol=rtol, atol=atol, max_step=max_step)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    return end_effector(sol.y.T), sol
