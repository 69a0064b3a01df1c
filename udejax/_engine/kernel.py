"""The closed loop as scalar arithmetic: the fast path of every rollout.

``loop.closed_loop`` states the loop in (2,)-vectors and 2×2 matrices,
as the paper writes it; it is the reference. This module computes the same
right-hand side with every quantity a scalar, or a ``(B,)`` vector over the
members of a batch. What was measured to matter, on a CPU
(``benchmarks/run.py``; together about 10x on a batch):

- **Structure of arrays.** The state is packed as rows ``(d, B)``: q1, q2,
  q̇1, q̇2, then the controller state of axis 1 and of axis 2 (n each), so
  that each component is one contiguous vector and every operation is
  elementwise. The matrix form instead gives small batched ``dot_general``
  calls and strided slices that XLA does not fuse.
- **Sharing.** A constant that every member shares stays a scalar
  (``Constants``), and so do time terms that every member shares
  (``TERM_ROWS``): they cost the batch nothing per member.
- **Fewer transcendentals.** sin and cos of q1 + q2 follow from those of q1
  and q2; one range reduction serves sin and cos (``sin_cos``); and the RK4
  stages shift them by a series instead of evaluating them again
  (``sincos_shift``).
- **Materialised intermediates.** XLA builds one loop per row of ẏ and
  evaluates in it everything that row needs; optimisation barriers make
  the shared parts (sin/cos, kinematics and wall, controller, each stage's ẏ)
  kernels of their own, computed once (``rk4_step``'s ``split``).

``tests/test_kernel.py`` checks every right-hand side against
``closed_loop`` to 1e-12 and whole rollouts to 1e-9 m.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..plant import Arm, Wall, contact_mode, link2_moments
from ..schedules import reference_derivatives
from . import events


def in_kernel(s) -> bool:
    """Whether this kernel models the scenario ``s``: Table I's ``Arm`` itself
    (not a subclass, which may change its formulas) against the paper's
    ``Wall``, with the same holding for the computed-torque baseline's
    ``model``. Any other arm or surface takes the matrix form (``loop``)."""
    return (type(s.arm) is Arm and isinstance(s.wall, Wall)
            and (s.controller != "computed_torque" or type(s.model) is Arm))


class Constants(NamedTuple):
    """Loop-invariant numbers of a scenario, computed once per rollout.

    Each field is a scalar, or a tuple of scalars. In a batch, a field is
    ``()`` where every member shares it and ``(B,)`` where they differ: a
    shared value costs the step nothing to load, and batching the arm's
    constants that do not vary makes a step several times slower.
    """

    l1: object
    l2: object
    # With the payload m_p (plant.link2_moments): m2' = m2 + m_p,
    # s2 = m2 lc2 + m_p l2, j2 = m2 lc2² + I2 + m_p l2².
    m11_0: object  # m1 lc1² + I1 + m2' l1² + j2: M11 at cos q2 = 0 [kg m²]
    m22: object  # j2 [kg m²]
    h0: object  # l1 s2 [kg m²]
    g1: object  # (m1 lc1 + m2' l1) g [N m]
    g2: object  # s2 g [N m]
    b: tuple  # (b1, b2) joint viscous friction [N m s/rad]
    wall: tuple  # (position, stiffness, damping, friction, 1 / slip_velocity)
    mx0: tuple  # (M_x0,1, M_x0,2) [kg]
    A: tuple  # A[i][j] of the controller's StateSpace
    B: tuple  # B[i][k]
    C: tuple  # C[i]
    D: tuple  # D[k]
    # The computed-torque baseline's nominal arm, as ArmConstants; None for
    # the UDE, which has no model.
    model: object = None


class ArmConstants(NamedTuple):
    """An arm's loop-invariant numbers (see Constants for their meaning)."""

    l1: object
    l2: object
    m11_0: object
    m22: object
    h0: object
    g1: object
    g2: object
    b: tuple


def arm_constants(arm) -> ArmConstants:
    """The numbers of M, C q̇, G and B q̇ of (1) for ``arm`` (leaves ``()`` or
    ``(B,)``; friction ``(2[, B])``)."""
    lc1 = arm.l1 / 2
    mass2, moment2, m22 = link2_moments(arm)
    return ArmConstants(
        l1=arm.l1,
        l2=arm.l2,
        m11_0=arm.m1 * lc1**2 + arm.I1 + mass2 * arm.l1**2 + m22,
        m22=m22,
        h0=arm.l1 * moment2,
        g1=(arm.m1 * lc1 + mass2 * arm.l1) * arm.g,
        g2=moment2 * arm.g,
        b=(arm.friction[0], arm.friction[1]),
    )


def constants(arm, wall, mx0, blocks, model=None) -> Constants:
    """The numbers the step needs.

    ``arm`` and ``wall`` are the scenario's (leaves ``()`` or ``(B,)``);
    ``mx0`` is the pair (M_x0,1, M_x0,2); ``blocks`` the controller's
    StateSpace, with any batch axis last (A: (n, n[, B]), ...); ``model``
    the computed-torque baseline's nominal Arm, or None for the UDE.
    """
    n, m = blocks.B.shape[:2]
    return Constants(
        *arm_constants(arm),
        wall=(wall.position, wall.stiffness, wall.damping, wall.friction, 1 / wall.slip_velocity),
        mx0=tuple(mx0),
        A=tuple(tuple(blocks.A[i, j] for j in range(n)) for i in range(n)),
        B=tuple(tuple(blocks.B[i, k] for k in range(m)) for i in range(n)),
        C=tuple(blocks.C[i] for i in range(n)),
        D=tuple(blocks.D[k] for k in range(m)),
        model=None if model is None else arm_constants(model),
    )


def _dot(coeffs, values):
    """Σ coeffs[i] · values[i], unrolled; 0 for empty inputs."""
    total = 0.0
    for c, v in zip(coeffs, values):
        total = total + c * v
    return total


# ----------------------------------------------------------------- time terms
#
# What depends on time alone is evaluated per block of steps, outside the
# step, as the rows of TERM_ROWS: the reference x_d, ẋ_d, ẍ_d, and the
# impedance schedules on both axes (with 1 / M_d, so that the step
# multiplies instead of dividing). Rows that every member shares are
# computed once for the batch.
TERM_ROWS = (
    "xd1", "xd2", "vd1", "vd2", "ad1", "ad2",
    "md1", "md2", "inv_md1", "inv_md2", "cd1", "cd2", "kd1", "kd2",
)


def reference_terms(s, t):
    """``(6,)``: x_d, ẋ_d, ẍ_d of ``s.reference`` at time t [m, m/s, m/s²]."""
    return jnp.concatenate(reference_derivatives(s.reference, t))


def inertia_terms(s, t):
    """``(4,)``: M_d on both axes [kg], then 1 / M_d [1/kg]."""
    md = jnp.broadcast_to(s.Md(t), (2,))
    return jnp.concatenate([md, 1 / md])


def damping_terms(s, t):
    """``(2,)``: C_d on both axes [N s/m]."""
    return jnp.broadcast_to(s.Cd(t), (2,))


def stiffness_terms(s, t):
    """``(2,)``: K_d on both axes [N/m]."""
    return jnp.broadcast_to(s.Kd(t), (2,))


# The groups of TERM_ROWS, in order: the Scenario field each reads, its
# function and its number of rows.
TERM_GROUPS = (
    ("reference", reference_terms, 6),
    ("Md", inertia_terms, 4),
    ("Cd", damping_terms, 2),
    ("Kd", stiffness_terms, 2),
)


# ------------------------------------------------------------------ the step


# Taylor coefficients 1/n! of sin (odd n) and cos (even n).
_S3, _S5, _S7, _S9 = 1 / 6, 1 / 120, 1 / 5040, 1 / 362880
_C2, _C4, _C6, _C8, _C10 = 1 / 2, 1 / 24, 1 / 720, 1 / 40320, 1 / 3628800


@jax.jit
def sincos_shift(trig, d1, d2):
    """``(sin, cos)`` of (q1 + d1, q2 + d2) from those of (q1, q2).

    The angle-addition formulas with sin d and cos d by their Taylor series
    to d⁹ and d¹⁰: the truncation is below |d|¹¹/11!, i.e. under 1e-18 for
    |d| ≤ 0.1 rad. A stage moves a joint by d = c dt q̇, and a step that
    moves one by more than ``MAX_STEP_ANGLE`` counts as diverged, so this
    replaces 12 of every 16 sin/cos of an RK4 step (the costliest operations
    in it) at no loss of accuracy.
    """
    s1, c1, s2, c2 = trig

    def rotate(s, c, d):
        # Horner form with multiplications only: a division by a constant
        # stays a division in XLA's code, several times the cost.
        d2_ = d * d
        sd = d * (1 - d2_ * (_S3 - d2_ * (_S5 - d2_ * (_S7 - d2_ * _S9))))
        cd = 1 - d2_ * (_C2 - d2_ * (_C4 - d2_ * (_C6 - d2_ * (_C8 - d2_ * _C10))))
        return s * cd + c * sd, c * cd - s * sd

    s1n, c1n = rotate(s1, c1, d1)
    s2n, c2n = rotate(s2, c2, d2)
    return s1n, c1n, s2n, c2n


# A step may turn a joint by at most this [rad]; see sincos_shift.
MAX_STEP_ANGLE = 0.1


def _materialise(values, split: bool):
    """``values`` (a tuple of arrays) computed in a kernel of their own if
    ``split``; see ``rk4_step``."""
    if not split:
        return values
    shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in values))
    out = jax.lax.optimization_barrier(jnp.stack([jnp.broadcast_to(v, shape) for v in values]))
    return tuple(out[i] for i in range(len(values)))


def _measure(k: Constants, trig, w1, w2, mode=None):
    """What the arm's state gives at the end-effector, from its sin/cos.

    Returns ``(s12, c12, J12, J22, x, ẋ, f, (δ, push, mode))``: sin and cos of
    q1 + q2, the Jacobian's second column (its first is (-x2, x1)), the
    pairs x [m], ẋ [m/s] and the wall's force f [N] (plant/_wall.py: push-only
    Kelvin-Voigt along x1, tanh friction along x2), and the penetration
    δ [m] with push = k_w δ + b_w δ̇ [N] and the contact mode used.
    ``mode``: None (or -1) for the wall law as written, else the contact mode
    held through a step (events.py: 1 or True in contact, 0 out of it), in
    which f_n = push in contact and 0 out of it.
    """
    s1, c1, s2, c2 = trig
    s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
    a12, b12 = k.l2 * c12, k.l2 * s12
    x = (k.l1 * c1 + a12, k.l1 * s1 + b12)
    j12, j22 = -b12, a12
    xdot = (-x[1] * w1 + j12 * w2, x[0] * w1 + j22 * w2)
    position, k_w, b_w, mu, inv_slip = k.wall
    depth = x[0] - position
    push = k_w * depth + b_w * xdot[0]
    contact = contact_mode(depth, push, mode)
    fn = jnp.where(contact, push, 0.0)
    f = (-fn, -mu * fn * jnp.tanh(xdot[1] * inv_slip))
    return s12, c12, j12, j22, x, xdot, f, (depth, push, contact)


def rhs(k: Constants, terms, y, trig, split: bool = False, mode=None):
    """``(ẏ, outputs)`` of the closed loop at the state ``y``.

    ``y`` is ``(d, ...)``: q1, q2, q̇1, q̇2, then the controller state of
    axis 1 and of axis 2 (n each). ``terms`` holds the TERM_ROWS at the same
    time, and ``trig`` is (sin q1, cos q1, sin q2, cos q2).
    Trailing axes broadcast. Returns ẏ as a tuple of d arrays and ``outputs
    = (x, ẋ, f, F, τ)``, each a pair [m, m/s, N, N, N m]. ``split``: see
    ``rk4_step``. ``mode``: the contact mode, as in ``_measure``.
    """
    ydot, outputs, _ = _rhs(k, terms, y, trig, split, mode)
    return ydot, outputs


def _rhs(k: Constants, terms, y, trig, split, mode):
    """``rhs``, and ``(δ, δ̇, push, mode)`` for the contact switches (events.py)."""
    n = len(k.C)
    ref, md, inv_md, cd, kd = terms[0:6], terms[6:8], terms[8:10], terms[10:12], terms[12:14]
    w1, w2 = y[2], y[3]
    z = (tuple(y[4 + i] for i in range(n)), tuple(y[4 + n + i] for i in range(n)))
    s1, c1, s2, c2 = trig
    s12, c12, j12, j22, x, xdot, f, (depth, push, contact) = _measure(k, trig, w1, w2, mode)
    x1, x2, xdot1, xdot2, f1, f2 = _materialise((*x, *xdot, *f), split)
    x, xdot, f = (x1, x2), (xdot1, xdot2), (f1, f2)
    # Controller (controller/_law.py), per axis: the inputs of (16) or (17),
    # then the MISO filter ż = A z + B u, y = C z + D u, F = M_x0 / M_d · y.
    F, zdot = [], []
    for a in range(2 if k.model is None else 0):
        e = x[a] - ref[a]
        if len(k.D) == 2:  # (16)
            u = (f[a] + md[a] * ref[4 + a] - cd[a] * (xdot[a] - ref[2 + a]) - kd[a] * e,
                 md[a] * xdot[a])
        else:  # (17)
            u = (f[a] + md[a] * ref[4 + a] - kd[a] * e, cd[a] * e, md[a] * x[a])
        zdot.extend(_dot(k.A[i], z[a]) + _dot(k.B[i], u) for i in range(n))
        F.append(k.mx0[a] * inv_md[a] * (_dot(k.C, z[a]) + _dot(k.D, u)))
    if k.model is not None:
        F = list(_computed_torque(k.model, ref, inv_md, cd, kd, (s1, c1, s2, c2, s12, c12),
                                  w1, w2, x, xdot, f))
    F1, F2, *zdot = _materialise((F[0], F[1], *zdot), split)
    F = (F1, F2)
    # Plant (1): M q̈ = Jᵀ(F + f) - C q̇ - G - B q̇.
    p1, p2 = F[0] + f[0], F[1] + f[1]
    tau = (-x[1] * F[0] + x[0] * F[1], j12 * F[0] + j22 * F[1])
    qdd1, qdd2 = _joint_accel(k, (c1, s2, c2, c12), w1, w2,
                              -x[1] * p1 + x[0] * p2, j12 * p1 + j22 * p2)
    ydot = (w1, w2, qdd1, qdd2, *zdot)
    return ydot, (x, xdot, f, (F[0], F[1]), tau), (depth, xdot[0], push, contact)


def _joint_accel(k, trig, w1, w2, t1, t2):
    """``(q̈1, q̈2)`` of (1) under the total joint torque (t1, t2) [N m]:
    M q̈ = t - C q̇ - G - B q̇, with M inverted by Cramer's rule."""
    c1, s2, c2, c12 = trig
    h = k.h0 * s2
    r1 = t1 + h * w2 * (2 * w1 + w2) - k.g1 * c1 - k.g2 * c12 - k.b[0] * w1
    r2 = t2 - h * w1 * w1 - k.g2 * c12 - k.b[1] * w2
    m12 = k.m22 + k.h0 * c2
    m11 = k.m11_0 + 2 * k.h0 * c2
    # One division for both rows: a division costs several multiplications.
    inv_det = 1 / (m11 * k.m22 - m12 * m12)
    return (k.m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det


def plant_rhs(k: Constants, y, trig, tau):
    """``(ẏ, (x, ẋ, f))`` of the plant alone under a held joint torque.

    For sampled-data control (``sampled``): the controller's torque
    ``tau = (τ1, τ2)`` [N m] is constant between samples (zero-order hold),
    while the wall's force follows the state. ``y: (4, ...)`` is (q, q̇);
    ``trig`` as in ``rhs``.
    """
    w1, w2 = y[2], y[3]
    _, c1, s2, c2 = trig
    _, c12, j12, j22, x, xdot, f, _ = _measure(k, trig, w1, w2)
    qdd1, qdd2 = _joint_accel(k, (c1, s2, c2, c12), w1, w2,
                              tau[0] - x[1] * f[0] + x[0] * f[1], tau[1] + j12 * f[0] + j22 * f[1])
    return (w1, w2, qdd1, qdd2), (x, xdot, f)


def plant_rk4_step(k: Constants, y, dt, tau):
    """One RK4 step of the plant alone, ``y: (4, ...)``, under the held torque ``tau``.

    The wall law is evaluated as written at every stage, without locating
    contact switches (the sampled path's plant, ``sampled``).
    """
    def stage(i, v, trig_v, first):
        return _plant_stage(k, v, trig_v, tau), None

    return _rk4_stages(stage, y, sincos(y), dt, False)[0]


@jax.jit
def _plant_stage(k: Constants, v, trig, tau):
    """ẏ of ``plant_rhs``, stacked like ``v``: one trace for the four stages
    (see ``_stage``)."""
    return _stacked(plant_rhs(k, v, trig, tau)[0], v)


def _computed_torque(km: ArmConstants, ref, inv_md, cd, kd, trig, w1, w2, x, xdot, f):
    """``(F1, F2)`` of the computed-torque baseline (``_baseline.computed_torque``).

    Scalar form of F = Ĵ⁻ᵀ [M̂ Ĵ⁻¹ (a - J̇̂ q̇) + Ĉ q̇ + Ĝ + B̂ q̇] - f, which
    equals M̂_x a + Ĉ_x Ĵ q̇ + Ĝ_x - f of (2), with a the acceleration that
    (4) prescribes; hats are the nominal arm ``km``.
    """
    s1, c1, s2, c2, s12, c12 = trig
    a = [ref[4 + i] + inv_md[i] * (f[i] - cd[i] * (xdot[i] - ref[2 + i]) - kd[i] * (x[i] - ref[i]))
         for i in range(2)]  # (4) solved for ẍ
    # The model's kinematics: Ĵ = [[j11, j12], [j21, j22]] and J̇̂ q̇.
    a12, b12 = km.l2 * c12, km.l2 * s12
    j11, j12, j21, j22 = -km.l1 * s1 - b12, -b12, km.l1 * c1 + a12, a12
    w12sq = (w1 + w2) * (w1 + w2)
    bias = (-km.l1 * c1 * w1 * w1 - a12 * w12sq, -km.l1 * s1 * w1 * w1 - b12 * w12sq)
    det_j = j11 * j22 - j12 * j21  # l1 l2 sin q2
    r = (a[0] - bias[0], a[1] - bias[1])
    v1, v2 = (j22 * r[0] - j12 * r[1]) / det_j, (j11 * r[1] - j21 * r[0]) / det_j  # q̈ wanted
    # Joint torque of the model (1): M̂ v + Ĉ q̇ + Ĝ + B̂ q̇.
    m12 = km.m22 + km.h0 * c2
    m11 = km.m11_0 + 2 * km.h0 * c2
    h = km.h0 * s2
    t1 = m11 * v1 + m12 * v2 - h * w2 * (2 * w1 + w2) + km.g1 * c1 + km.g2 * c12 + km.b[0] * w1
    t2 = m12 * v1 + km.m22 * v2 + h * w1 * w1 + km.g2 * c12 + km.b[1] * w2
    # F + f = Ĵ⁻ᵀ τ̂: solve Ĵᵀ (F + f) = τ̂.
    p1, p2 = (j22 * t1 - j21 * t2) / det_j, (j11 * t2 - j12 * t1) / det_j
    return p1 - f[0], p2 - f[1]


# π/2 split in two: the first 33 bits, so that k · _PIO2_HI is exact for
# |k| < 2^20, and the rest, rounded from π to 60 digits.
_PIO2_HI = 1.5707963267341256
_PIO2_LO = 6.077100506506192e-11
# Taylor coefficients of sin r / r - 1 and cos r - 1 in powers of z = r²: to
# r¹⁵ and r¹⁶, where the series' truncation is below 1e-16 for |r| ≤ π/4.
_SIN_SERIES = tuple((-1) ** i / math.factorial(2 * i + 1) for i in range(1, 8))
_COS_SERIES = tuple((-1) ** i / math.factorial(2 * i) for i in range(1, 9))


def _horner(coeffs, z):
    """Σ coeffs[i] z^i."""
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * z + c
    return acc


@jax.jit
def sin_cos(x):
    """``(sin x, cos x)``, to within 3e-15 of ``jnp.sin``/``jnp.cos`` for |x| < 1e4.

    One reduction to r = x - k π/2 with |r| ≤ π/4 serves both, and each is a
    polynomial in r². XLA's own sin and cos in float64 are separate reductions
    and cost about 10x as much on a CPU (``tests/test_kernel.py`` checks the
    accuracy; joint angles are far below 1e4 rad).
    """
    k = jnp.round(x * (2 / math.pi))
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    z = r * r
    s = r + r * z * _horner(_SIN_SERIES, z)
    c = 1 + z * _horner(_COS_SERIES, z)
    quadrant = k - 4 * jnp.floor(k / 4)  # k mod 4, as a float in {0, 1, 2, 3}
    sin = jnp.where(quadrant == 0, s, jnp.where(quadrant == 1, c, jnp.where(quadrant == 2, -s, -c)))
    cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s, jnp.where(quadrant == 2, -c, s)))
    return sin, cos


def sincos(y):
    """(sin q1, cos q1, sin q2, cos q2) of the state ``y: (d, ...)``.

    In a kernel of their own: otherwise XLA fuses them into the kernel that
    assembles ẏ and evaluates them again for each of its d rows.
    """
    s1, c1 = sin_cos(y[0])
    s2, c2 = sin_cos(y[1])
    return _materialise((s1, c1, s2, c2), True)


def _stacked(values, like):
    """The tuple ``values`` as one array shaped like ``like``: ``(d, ...)``."""
    return jnp.stack([jnp.broadcast_to(v, like.shape[1:]) for v in values])


def _rk4_stages(stage, y, trig, dt, split):
    """One classic RK4 step from ``y: (d, ...)`` over dt [s], the stage
    arithmetic that the closed loop's step and the plant's share.

    ``stage(i, v, trig_v, first)`` returns ``(ẏ, aux)`` at the stage state
    ``v``, at time t + (0, dt/2, dt)[i], with ``trig_v`` its sin/cos, shifted
    from ``trig`` (those of ``y``) by ``sincos_shift``; ``first`` is the first
    stage's aux (None in the first stage itself). ``split``: see
    ``rk4_step``. Returns ``(y_end, (k1, k2, k3, k4), (aux1, ..., aux4))``.
    """
    half = 0.5 * dt

    def shifted(d, kv):
        return _materialise(sincos_shift(trig, d * kv[0], d * kv[1]), split)

    k1, a1 = stage(0, y, trig, None)
    k2, a2 = stage(1, y + half * k1, shifted(half, k1), a1)
    k3, a3 = stage(1, y + half * k2, shifted(half, k2), a1)
    k4, a4 = stage(2, y + dt * k3, shifted(dt, k3), a1)
    y_end = y + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return y_end, (k1, k2, k3, k4), (a1, a2, a3, a4)


@functools.partial(jax.jit, static_argnames="split")
def _stage(k: Constants, terms, v, trig, mode, split):
    """``(ẏ, contact)`` of one RK4 stage at ``v: (d, ...)``, ẏ stacked like ``v``.

    A function of its own under jit so that the stages of every step share
    one trace: a rollout holds eight (two RK4 steps), and its jvp and vmap
    transform each trace once. XLA inlines the call, so the compiled
    program is the same as with the stages written out. ``sin_cos`` and
    ``sincos_shift``, which a step calls several times outside the stages,
    are jitted for the same reason.
    """
    ydot, _, contact = _rhs(k, terms, v, trig, split, mode)
    # Materialise each stage: XLA would otherwise fuse it into the next
    # stage's kernel and recompute it there for every row.
    return jax.lax.optimization_barrier(_stacked(ydot, v)), contact


def _rk4(k: Constants, terms, y, trig, dt, split, mode):
    """One classic RK4 step with the contact mode held (events.py).

    ``mode``: None or -1 for the wall law's mode at ``y``, else 0/1 (one per
    member). Returns ``(y_end, (trig, k1, k2, k3, k4), mode, stages)``, with
    the mode held and ``stages`` the four ``(δ, δ̇, push)`` of
    ``events.suspect``.
    """
    def stage(i, v, trig_v, first):
        # The first stage finds the mode (or takes ``mode``); the others hold it.
        return _stage(k, terms[i], v, trig_v, mode if first is None else first[3], split)

    y_end, ks, contacts = _rk4_stages(stage, y, trig, dt, split)
    return y_end, (trig, *ks), contacts[0][3], tuple(c[:3] for c in contacts)


def _probe(k: Constants, y, stages_k, dt, theta):
    """``(δ, push)`` at θ along a step, on RK4's continuous extension."""
    trig, *ks = stages_k
    b = events.dense_weights(theta)
    dy = [dt * sum(bi * ki[r] for bi, ki in zip(b, ks)) for r in range(4)]
    trig_t = sincos_shift(trig, dy[0], dy[1])
    *_, (depth, push, _) = _measure(k, trig_t, y[2] + dy[2], y[3] + dy[3])
    return depth, push


def rk4_step(k: Constants, terms, y, dt, split: bool = False):
    """One RK4 step from state ``y: (d, ...)`` over dt [s], in one contact mode.

    ``terms``: the TERM_ROWS at t, t + dt/2 and t + dt, three tuples.
    Returns ``(y_end, suspect)``: the step with the wall law's mode at ``y``
    held throughout, and, per member, whether it may have crossed a contact
    switch (``events.suspect``); such a step is redone by ``split_step``.

    XLA builds one kernel per row of ẏ and evaluates in it everything that
    row needs, so the quantities that several rows share are computed
    several times. For one rollout that is cheaper than launching more
    kernels; for a batch it is not, and ``split=True`` computes the shifted
    sin/cos, the kinematics and wall, and the controller in kernels of their
    own.
    """
    y_end, _, held, stages = _rk4(k, terms, y, sincos(y), dt, split, None)
    return y_end, events.suspect(held, stages, dt)


def split_step(k: Constants, terms_at, y, t, dt, split: bool = False):
    """The RK4 step of ``rk4_step`` split at each contact switch it crosses.

    ``terms_at(t)`` gives the TERM_ROWS at any time ``t`` [s] (a scalar or one
    per member), since the sub-steps start where the switches are.
    """
    def rk4(v, t_v, h, mode):
        # The three stage times in one evaluation (one copy of the reference
        # and schedules in the compiled code, and in its derivatives).
        rows = jax.vmap(terms_at)(jnp.stack([t_v, t_v + 0.5 * h, t_v + h]))
        terms = tuple(tuple(r[i] for r in rows) for i in range(3))
        return _rk4(k, terms, v, sincos(v), h, split, mode)

    return events.resolve(rk4, _probe, k, y, t, dt)
