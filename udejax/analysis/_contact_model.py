"""The closed loop in contact, linearised: a prediction of where it chatters.

Against the wall the UDE loop is, per Cartesian axis i, with the schedules,
the pose and the wall frozen at one instant (homogeneous part: x_d, ẋ_d, ẍ_d,
gravity and the wall's rest position only shift the equilibrium):

    M_x ẍ = F + f                                 the arm, (2) without C_x ẋ, G_x
    f_1 = -(k_w x_1 + b_w ẋ_1),  f_2 = σ f_1       the Kelvin–Voigt wall, pushing;
                                                   σ = friction · tanh(ẋ_d2 / v_ε)
    ż_i = A z_i + B u_i,  y_i = C z_i + D u_i      ``ude_blocks``: the controller
    F_i = (M_x0,i / M_d) y_i                       (16) or (17)

with the filter inputs u_i = (f_i - C_d ẋ_i - K_d x_i, M_d ẋ_i) for (16) and
u_i = (f_i - K_d x_i, C_d x_i, M_d x_i) for (17). M_x(q) is the arm's true
Cartesian inertia at the contact pose (x_w, x_d2(t)), which the controller
never sees; it knows only M_x0. ``contact_matrix`` is the state matrix of
this linear system, state (x, ẋ, z_1, z_2); its eigenvalues are the loop's
modes in contact.

Both axes are kept by default, because M_x is far from diagonal at the wall
(M_x12 ≈ 0.53 kg against M_x11 ≈ 2.5 kg at first contact) and the x2 loop's
reaction to the coupling changes the contact mode's decay rate up to
2.4-fold. Kept, the model agrees with a numerical linearisation of the whole
nonlinear closed loop (``udejax.controller.closed_loop``, joint space, gravity and
Coriolis included): the critical mode to 0.1 %, every mode to 2 %. With the
normal axis alone (``normal_only=True``, M_x11 as a 1-DOF mass) the contact
mode's frequency is within 3 %, but its real part is off by 1.3 to 2.4
times (first-order T = 0.01: -13.7 against -33.0 1/s).

For a first-order filter and the normal axis alone the characteristic
polynomial is the cubic (ρ = M_d/M_x0, μ = M_x/M_x0)

    μ T M_d s³ + (M_d + T C_d + T b_w (1 + ρ)) s² + (C_d + b_w + T (K_d + k_w (1 + ρ))) s + K_d + k_w

and Routh's test a2 a1 > a3 a0 fails in a band of T (``first_order_band``).
Neglecting K_d and ρ, with the contact mode of the target impedance
ω_c = sqrt(k_w/M_d) and its damping ratio ζ_c = (C_d + b_w)/(2 sqrt(M_d k_w)),
the band is T ω_c ∈ (τ₋, τ₊), τ₋ τ₊ = 1, τ₋ + τ₊ = (μ - 1)/(2 ζ_c) - 2 ζ_c:
centred on T = 1/ω_c, and present only if μ > (1 + 2 ζ_c)². Its lower edge
is where the UDE's effective bandwidth 1/(μ T) reaches about ω_c/(2 ζ_c);
above the upper edge the filter is so slow that the arm's own inertia
carries the contact.

Frozen schedules: ``contact_stability`` evaluates the model at several
instants across the reference's first pass beyond the wall
(``contact_times``), each with the schedules and the pose of that instant,
and calls the loop unstable if any of them is.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._engine import ray_limits
from ..controller import StateSpace, impedance, law_inputs, law_output, ude_blocks
from ..plant import Arm, cartesian_dynamics, inverse_kinematics
from ..schedules import reference_derivatives

# A mode counts as oscillatory when |Im λ| exceeds this fraction of |λ|.
_OSCILLATORY = 1e-6


@functools.partial(jax.jit, static_argnames="feedback")
def contact_matrix(blocks: StateSpace, Mx, Mx0, Md, Cd, Kd, stiffness, damping, slip=0.0,
                   feedback: str = "full") -> jax.Array:
    """State matrix of the linearised loop in contact, ``(2k + k n, 2k + k n)`` [1/s].

    Args:
      blocks: the controller's ``ude_blocks(filter, feedback, tau_d)``, n states per axis.
      Mx: (k, k) true Cartesian inertia [kg]; k = 2 for both axes, k = 1 for
        the wall's normal alone.
      Mx0: (k,) nominal inertia [kg]. Md [kg], Cd [N s/m], Kd [N/m]: (k,)
        (or scalar) frozen impedance.
      stiffness k_w [N/m], damping b_w [N s/m]: the wall, along axis 0.
      slip: σ = μ tanh(ẋ2 / v_ε), friction's share of the normal force on
        axis 1 (k = 2 only; 0 for the frictionless wall).
      feedback: "full" (16) or "output" (17) (static).

    State order: x (k,) [m], ẋ (k,) [m/s], then z of axis 0, z of axis 1.
    The matrix is the Jacobian of the linear right-hand side below, whose
    controller is the controller's law itself (``law_inputs``,
    ``law_output``), so the two cannot disagree. jit-compiled.
    """
    Mx = jnp.atleast_2d(jnp.asarray(Mx))
    k = Mx.shape[0]
    n = blocks.A.shape[0]
    dtype = jnp.result_type(Mx, blocks.A)
    if feedback not in ("full", "output"):
        raise ValueError(f"feedback must be 'full' or 'output', got {feedback!r}")
    Mx0, Md, Cd, Kd = (jnp.broadcast_to(jnp.asarray(v, dtype), (k,)) for v in (Mx0, Md, Cd, Kd))
    share = jnp.ones((k,), dtype).at[1:].set(slip)  # f_i = share_i · f_1
    # x_d, ẋ_d, ẍ_d only shift the equilibrium: the homogeneous part has none.
    still = (jnp.zeros((k,), dtype),) * 3

    def rhs(state):
        x, v, z = state[:k], state[k:2 * k], state[2 * k:].reshape(k, n)
        f = -share * (stiffness * x[0] + damping * v[0])
        u = law_inputs(feedback, (Md, Cd, Kd), still, x, v, f)  # (16) or (17)
        F, zdot = law_output(blocks, Mx0, Md, z, u)
        a = jnp.linalg.solve(Mx, F + f)
        return jnp.concatenate([v, a, zdot.reshape(-1)])

    return jax.jacfwd(rhs)(jnp.zeros((2 * k + k * n,), dtype))


@jax.jit
def contact_pose(s, t) -> jax.Array:
    """Joint angles ``(2,)`` [rad] of the arm on the wall at the reference's
    height at time ``t`` [s]: x = (x_w, x_d2(t)), on the elbow branch of
    ``s.q0``. Table I's ``Arm`` and the paper's ``Wall`` only."""
    if not isinstance(s.arm, Arm):
        # The pose comes from the Table I arm's closed-form inverse
        # kinematics, which another plant need not have.
        raise ValueError(
            f"Scenario.arm: the contact model puts the arm on the wall by the inverse "
            f"kinematics of Table I's Arm; got a {type(s.arm).__name__}"
        )
    xd = s.reference(t)
    elbow = jnp.where(s.q0[1] > 0, 1.0, -1.0)
    return inverse_kinematics(s.arm, jnp.stack([s.wall.position, xd[1]]), elbow)


@jax.jit
def normal_inertia(arm, q) -> jax.Array:
    """[kg]: the arm's true Cartesian inertia along the wall's normal x1,
    M_x11(q) of (2), a scalar, at ``q: (2,)`` [rad] of Table I's ``Arm``.
    About 2.5 kg at first contact in the paper's scenario (2.0 kg by the end
    of the contact phase), against M_x0 = 0.15."""
    return cartesian_dynamics(arm, q, jnp.zeros_like(q))[0][0, 0]


def _loop_at(s, t):
    """What the linear model freezes at time t: the controller's realization
    and the arguments of ``contact_matrix`` for both axes."""
    q = contact_pose(s, t)
    Mx = cartesian_dynamics(s.arm, q, jnp.zeros_like(q))[0]
    md, cd, kd = impedance(s, t)
    _, vd, _ = reference_derivatives(s.reference, t)
    slip = s.wall.friction * jnp.tanh(vd[1] / s.wall.slip_velocity)
    blocks = ude_blocks(s.filter, s.feedback, s.tau_d)
    return blocks, Mx, jnp.broadcast_to(s.Mx0, (2,)), md, cd, kd, slip


def _eigenvalues(s, t, on, normal_only):
    """Eigenvalues at time t with the wall scaled by ``on`` (1: engaged, 0: removed)."""
    blocks, Mx, Mx0, md, cd, kd, slip = _loop_at(s, t)
    if normal_only:
        Mx, Mx0, md, cd, kd = Mx[:1, :1], Mx0[:1], md[:1], cd[:1], kd[:1]
    A = contact_matrix(blocks, Mx, Mx0, md, cd, kd, on * s.wall.stiffness, on * s.wall.damping,
                       on * slip, s.feedback)
    return jnp.linalg.eigvals(A)


@functools.partial(jax.jit, static_argnames=("wall", "normal_only"))
def contact_modes(s, t, wall: bool = True, normal_only: bool = False) -> jax.Array:
    """Eigenvalues [1/s] of the linearised loop of scenario ``s`` frozen at time ``t`` [s].

    Pose ``contact_pose(s, t)``; schedules M_d(t), C_d(t), K_d(t); the
    scenario's filter, feedback mode and M_x0. ``wall=False`` removes the
    wall (k_w = b_w = 0): the same loop in free space. ``normal_only`` keeps
    the normal axis alone with the 1-DOF mass M_x11. Returns ``(d,)``
    complex, d = 2k + k n as in ``contact_matrix``: k = 2 axes (1 with
    ``normal_only``), n the controller's states per axis. jit-compiled;
    works under vmap (eigenvalues need a CPU).
    """
    return _eigenvalues(s, t, 1.0 if wall else 0.0, normal_only)


def contact_times(s, n: int = 5) -> np.ndarray:
    """``(n,)`` [s]: n instants evenly across the reference's first pass beyond
    the wall (x_d1(t) > x_w), ends included. Needs a concrete scenario.

    In the paper's scenario this is [1.591, 2.409] s. Raises ValueError if
    the reference never passes the wall within the horizon.
    """
    ts = np.linspace(0.0, s.t_final, int(round(s.t_final / 1e-3)) + 1)
    beyond = np.asarray(jax.vmap(s.reference)(jnp.asarray(ts)))[:, 0] > float(s.wall.position)
    if not beyond.any():
        raise ValueError(
            "contact_times: the reference never passes the wall "
            f"(x_w = {float(s.wall.position):.4g} m) within t_final = {s.t_final} s"
        )
    first = int(np.argmax(beyond))
    after = np.flatnonzero(~beyond[first:])
    last = first + (int(after[0]) - 1 if after.size else beyond.size - 1 - first)
    return np.linspace(ts[first], ts[last], n)


class ContactStability(NamedTuple):
    """The linear model's verdict on a scenario (each field ``()``, or with
    the leading batch axes of a vmapped call).

    stable: bool, every mode in contact decays at every frozen instant.
    growth: [1/s] the largest real part of any mode in contact, over the
      instants (> 0: unstable; its time constant is 1/growth).
    damping: [-] the smallest damping ratio -Re λ/|λ| of an oscillatory mode
      in contact (< 0 when that mode grows); 1 if no mode oscillates.
    frequency: [Hz] |Im λ|/2π of that least-damped mode; 0 if none.
    free_growth: [1/s] the largest real part with the wall removed.
    normal_growth: [1/s] ``growth`` of the model of the normal axis alone
      (``normal_only``), for comparison.
    fastest: [1/s] the largest |λ|, in contact or free.
    max_step: [s] the largest step at which classic RK4 keeps every decaying
      mode (in contact and free) inside its stability region; a rollout of
      that loop needs dt below it.
    """

    stable: jax.Array
    growth: jax.Array
    damping: jax.Array
    frequency: jax.Array
    free_growth: jax.Array
    normal_growth: jax.Array
    fastest: jax.Array
    max_step: jax.Array


def rk4_max_step(lam) -> jax.Array:
    """[s]: the largest h with |R(h λ)| ≤ 1 for every λ of ``lam: (d,)`` with
    Re λ < 0, R the amplification of classic RK4 (by bisection along each
    ray, ``_engine.rk4_region``); inf if no mode decays."""
    lam = jnp.asarray(lam).reshape(-1)
    decays = lam.real < 0
    limits = ray_limits(jnp.where(decays, lam, -1.0), jnp)
    return jnp.min(jnp.where(decays, limits, jnp.inf))


@jax.jit
def contact_stability(s, times) -> ContactStability:
    """The linearised loop of ``s`` at each of ``times: (K,)`` [s], summarised
    over the K instants in one ``ContactStability``.

    jit-compiled; vmap it over a stacked Scenario (``stack_scenarios``) for
    a grid. ``times`` usually comes from ``contact_times(s)``.
    """
    times = jnp.asarray(times)

    def at(t):
        # In contact and free share one trace (the wall scaled by 1 or 0).
        both = jax.vmap(lambda on: _eigenvalues(s, t, on, False))(jnp.array([1.0, 0.0]))
        return both[0], both[1], _eigenvalues(s, t, 1.0, True)

    lam, lam_free, lam_normal = (v.reshape(-1) for v in jax.vmap(at)(times))
    mag = jnp.abs(lam)
    zeta = -lam.real / jnp.where(mag > 0, mag, 1.0)
    osc = jnp.abs(lam.imag) > _OSCILLATORY * mag
    zeta_osc = jnp.where(osc, zeta, jnp.inf)
    i = jnp.argmin(zeta_osc)
    any_osc = jnp.any(osc)
    growth = jnp.max(lam.real)
    return ContactStability(
        stable=growth < 0,
        growth=growth,
        damping=jnp.where(any_osc, zeta_osc[i], 1.0),
        frequency=jnp.where(any_osc, jnp.abs(lam.imag[i]) / (2 * jnp.pi), 0.0),
        free_growth=jnp.max(lam_free.real),
        normal_growth=jnp.max(lam_normal.real),
        fastest=jnp.maximum(jnp.max(mag), jnp.max(jnp.abs(lam_free))),
        max_step=rk4_max_step(jnp.concatenate([lam, lam_free])),
    )


def first_order_band(Mx, Mx0, Md, Cd, Kd, stiffness, damping) -> tuple[jax.Array, jax.Array]:
    """``(T_low, T_high)`` [s]: the first-order filters T that destabilise the
    contact, by Routh's test on the normal-axis cubic (module docstring).

    Args are scalars or arrays that broadcast: Mx, Mx0 [kg] the true and
    nominal inertia along the normal, Md [kg], Cd [N s/m], Kd [N/m] the
    frozen impedance, stiffness k_w [N/m], damping b_w [N s/m] the wall.

    a2 a1 - a3 a0 is a quadratic in T, positive at T = 0; the loop is
    unstable between its roots. NaN, NaN where it has none (no T
    destabilises). Neglecting K_d and M_d/M_x0, and with ω_c = sqrt(k_w/M_d),
    ζ_c = (C_d + b_w)/(2 sqrt(M_d k_w)), μ = M_x/M_x0, the band is
    T ω_c ∈ (τ₋, τ₊) with τ₋ τ₊ = 1 and τ₋ + τ₊ = (μ - 1)/(2 ζ_c) - 2 ζ_c:
    it is centred on the contact mode's time constant 1/ω_c, and exists
    only if μ > (1 + 2 ζ_c)².
    """
    rho, mu = Md / Mx0, Mx / Mx0
    c = Cd + damping
    q0 = Md * c
    q1 = Md * (Kd + stiffness * (1 + rho)) + (Cd + damping * (1 + rho)) * c - mu * Md * (Kd + stiffness)
    q2 = (Cd + damping * (1 + rho)) * (Kd + stiffness * (1 + rho))
    disc = q1**2 - 4 * q2 * q0
    has = (q1 < 0) & (disc > 0)
    root = jnp.sqrt(jnp.where(has, disc, 0.0))
    low = jnp.where(has, (-q1 - root) / (2 * q2), jnp.nan)
    high = jnp.where(has, (-q1 + root) / (2 * q2), jnp.nan)
    return low, high
