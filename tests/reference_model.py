"""An independent NumPy/SciPy reference for udejax's closed loop.

Written from the paper (eqs (1), (2), (16), (17), (28)-(33), Table I) and from
the project's design notes only; it imports nothing from udejax and uses no JAX.

Plant: the 2-link arm of Table I, joint-space dynamics (1)
    M(q) q'' + C(q, q') q' + G(q) = J^T(q) F + J^T(q) f,
centres of mass at l_i/2, I_i about the centre, q1 from the x1 axis, q2
relative to link 1, gravity g along -x2.

Wall: the plane x1 = x_w, Kelvin-Voigt, push only:
    delta = x1 - x_w,  f_n = max(0, k_w delta + b_w x1') if delta > 0 else 0,
    f = (-f_n, -mu f_n tanh(x2' / v_eps)).
The normal force is not smooth where contact starts or ends (it even jumps by
b_w x1' on entry), so the integration is split at those instants: an event on
min(delta, k_w delta + b_w x1') switches the contact mode, and within a
segment the right-hand side is smooth.

Controller, per axis i, with G_f = N/D:
    full state (16):
        y = H1 * [f + M_d xdd_d - C_d (x' - xd') - K_d (x - xd)] - H2 * [M_d x']
    output feedback (17), H3 regularised by 1/(tau_d s + 1):
        y = H1 * [f + M_d xdd_d - K_d e] - H3r * [C_d e] - H4 * [M_d x]
    F = M_x0 / M_d(t) * y,
with H1 = D/(D-N), H2 = sN/(D-N), H3r = sD/((D-N)(tau_d s + 1)),
H4 = s^2 N/(D-N). Each block is realised with ``scipy.signal.tf2ss`` after the
powers of s that numerator and denominator share are cancelled, and all block
states start at zero (zero-initial-condition convolution from t = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal
from scipy.integrate import solve_ivp

# --------------------------------------------------------------------------
# Paper constants (Table I, (28)-(31), Section IV-A/B, docs/model.md)
# --------------------------------------------------------------------------

TABLE1 = dict(m1=2.00, m2=0.85, l1=1.00, l2=0.80, I1=0.500, I2=0.136, g=9.81)
WALL = dict(position=1.16, stiffness=1000.0, damping=1.0, friction=0.0, slip_velocity=1e-3)
CIRCLE = dict(center=(1.0, 1.0), radius=0.2, frequency=0.5 * math.pi)
MX0 = (0.15, 0.15)
Q0 = (0.5 * math.pi, -0.5 * math.pi)


@dataclass(frozen=True)
class Sinusoid:
    """amplitude * sin(frequency t + phase) + offset (scalar, same on each axis)."""

    amplitude: float
    frequency: float
    offset: float
    phase: float = 0.0

    def __call__(self, t: float) -> float:
        return self.amplitude * math.sin(self.frequency * t + self.phase) + self.offset


def constant(value: float) -> Sinusoid:
    return Sinusoid(0.0, 0.0, float(value))


W = 0.5 * math.pi
MD_29 = Sinusoid(0.0005, W, 0.001)
CD_30 = Sinusoid(0.5, W, 1.0)
KD_31 = Sinusoid(10.0, W, 20.0)


def first_order(T: float):
    """G_f = 1/(T s + 1): (num, den), highest power first."""
    return np.array([1.0]), np.array([T, 1.0])


def butterworth(T1: float):
    """G_f = 1/((T1 s)^2 + sqrt(2) T1 s + 1), eq. (32)."""
    return np.array([1.0]), np.array([T1 * T1, math.sqrt(2.0) * T1, 1.0])


def internal_model(T2: float, exact: bool = False):
    """G_f = (T2 s + 2.5)/(s^2 + T2 s + 0.25 pi^2), eq. (33) as printed.

    D - N = s^2 + (0.25 pi^2 - 2.5) has no root at s = 0 (roots +-0.18), so
    ``cancel_s`` leaves every block whole. ``exact=True`` writes 0.25 pi^2 in
    place of 2.5 (unit DC gain; D - N = s^2, cancelled against sN in H2).
    """
    w2 = 0.25 * math.pi ** 2
    return np.array([T2, w2 if exact else 2.5]), np.array([1.0, T2, w2])


# --------------------------------------------------------------------------
# Kinematics and dynamics of the arm
# --------------------------------------------------------------------------


def forward_kinematics(q, arm=TABLE1):
    l1, l2 = arm["l1"], arm["l2"]
    q1, q12 = q[0], q[0] + q[1]
    return np.array([l1 * math.cos(q1) + l2 * math.cos(q12), l1 * math.sin(q1) + l2 * math.sin(q12)])


def inverse_kinematics(x, arm=TABLE1, elbow_sign=-1.0):
    """Joint angles for end-effector position x; elbow_sign is the sign of q2."""
    l1, l2 = arm["l1"], arm["l2"]
    x1, x2 = float(x[0]), float(x[1])
    c2 = (x1 * x1 + x2 * x2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if abs(c2) > 1.0:
        raise ValueError("target out of reach")
    q2 = elbow_sign * math.acos(c2)
    q1 = math.atan2(x2, x1) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return np.array([q1, q2])


def jacobian(q, arm=TABLE1):
    l1, l2 = arm["l1"], arm["l2"]
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])


def _plant_terms(q1, q2, qd1, qd2, arm):
    """Mass matrix entries, Coriolis/centrifugal vector, gravity, as floats."""
    m1, m2, l1, l2, I1, I2, g = (arm[k] for k in ("m1", "m2", "l1", "l2", "I1", "I2", "g"))
    lc1, lc2 = 0.5 * l1, 0.5 * l2
    c2, s2 = math.cos(q2), math.sin(q2)
    m11 = m1 * lc1 * lc1 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I2
    m12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2
    m22 = m2 * lc2 * lc2 + I2
    h = m2 * l1 * lc2 * s2
    cq1 = -h * (2.0 * qd1 * qd2 + qd2 * qd2)
    cq2 = h * qd1 * qd1
    c1, c12 = math.cos(q1), math.cos(q1 + q2)
    g1 = (m1 * lc1 + m2 * l1) * g * c1 + m2 * lc2 * g * c12
    g2 = m2 * lc2 * g * c12
    return m11, m12, m22, cq1, cq2, g1, g2


def mass_matrix(q, arm=TABLE1):
    m11, m12, m22, *_ = _plant_terms(q[0], q[1], 0.0, 0.0, arm)
    return np.array([[m11, m12], [m12, m22]])


# --------------------------------------------------------------------------
# Transfer-function blocks
# --------------------------------------------------------------------------


def _trim_leading(p):
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(p != 0.0)
    if nz.size == 0:
        return np.array([0.0])
    return p[nz[0]:]


def cancel_s(num, den):
    """Cancel the factors s common to num and den (trailing zero coefficients)."""
    num, den = _trim_leading(num), _trim_leading(den)
    while len(num) > 1 and len(den) > 1 and num[-1] == 0.0 and den[-1] == 0.0:
        num, den = num[:-1], den[:-1]
    return num, den


@dataclass
class Block:
    """A SISO state-space block x' = A x + B u, y = C x + D u."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    num: np.ndarray = field(default=None)
    den: np.ndarray = field(default=None)

    @property
    def order(self) -> int:
        return self.A.shape[0]


def realize(num, den) -> Block:
    """Controllable-canonical realization (scipy.signal.tf2ss) of num/den.

    The states are rescaled so that each one enters the output with unit weight
    (where it enters at all), which keeps absolute tolerances meaningful.
    """
    num, den = cancel_s(num, den)
    if len(num) > len(den):
        raise ValueError("improper block")
    if len(den) == 1:
        return Block(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[0] / den[0]), num, den)
    A, B, C, D = signal.tf2ss(num, den)
    B, C, D = B[:, 0], C[0, :], float(D[0, 0])
    scale = np.where(np.abs(C) > 0.0, np.abs(C), 1.0)
    A = (scale[:, None] * A) / scale[None, :]
    B = scale * B
    C = C / scale
    return Block(A, B, C, D, num, den)


def ude_blocks(num, den, tau_d=None):
    """H1, H2 (and H3r, H4 when tau_d is given) for the filter G_f = num/den."""
    num, den = _trim_leading(num), _trim_leading(den)
    dmn = np.polysub(den, num)
    s = np.array([1.0, 0.0])
    blocks = {
        "H1": realize(den, dmn),
        "H2": realize(np.polymul(s, num), dmn),
    }
    if tau_d is not None:
        blocks["H3r"] = realize(np.polymul(s, den), np.polymul(dmn, [tau_d, 1.0]))
        blocks["H4"] = realize(np.polymul(np.polymul(s, s), num), dmn)
    return blocks


class LinearController:
    """y = sum_k sign_k H_k * u_k, with all blocks stacked (same on each axis)."""

    def __init__(self, blocks_and_signs):
        n = sum(b.order for b, _ in blocks_and_signs)
        k = len(blocks_and_signs)
        self.A = np.zeros((n, n))
        self.B = np.zeros((n, k))
        self.C = np.zeros(n)
        self.D = np.zeros(k)
        i = 0
        for j, (b, sign) in enumerate(blocks_and_signs):
            m = b.order
            self.A[i:i + m, i:i + m] = b.A
            self.B[i:i + m, j] = b.B
            self.C[i:i + m] = sign * b.C
            self.D[j] = sign * b.D
            i += m
        self.n = n
        self.k = k
        # [z'; y] = G [z; u], one product per right-hand-side evaluation
        self.G = np.block([[self.A, self.B], [self.C[None, :], self.D[None, :]]])

    def derivative(self, z, u):
        """z (n, 2), u (k, 2) -> z' (n, 2)."""
        return self.A @ z + self.B @ u

    def output(self, z, u):
        """y (2,)."""
        return self.C @ z + self.D @ u


# --------------------------------------------------------------------------
# Closed loop
# --------------------------------------------------------------------------


@dataclass
class ReferenceLoop:
    arm: dict = field(default_factory=lambda: dict(TABLE1))
    wall: dict = field(default_factory=lambda: dict(WALL))
    circle: dict = field(default_factory=lambda: dict(CIRCLE))
    Mx0: tuple = MX0
    Md: Sinusoid = MD_29
    Cd: Sinusoid = CD_30
    Kd: Sinusoid = KD_31
    filter: tuple = field(default_factory=lambda: first_order(0.01))
    feedback: str = "full"
    tau_d: float = 1e-4
    q0: tuple = Q0
    qdot0: tuple = (0.0, 0.0)

    def __post_init__(self):
        num, den = self.filter
        if self.feedback == "full":
            b = ude_blocks(num, den)
            self.ctrl = LinearController([(b["H1"], 1.0), (b["H2"], -1.0)])
        elif self.feedback == "output":
            b = ude_blocks(num, den, self.tau_d)
            self.ctrl = LinearController([(b["H1"], 1.0), (b["H3r"], -1.0), (b["H4"], -1.0)])
        else:
            raise ValueError(self.feedback)
        self.blocks = b
        self.mx0 = np.asarray(self.Mx0, dtype=float)
        self.nz = self.ctrl.n
        self._buf = np.zeros((self.ctrl.n + self.ctrl.k, 2))
        self._mx0 = tuple(float(v) for v in self.Mx0)
        self.arm = {k: float(v) for k, v in self.arm.items()}
        self.wall = {k: float(v) for k, v in self.wall.items()}
        m1, m2, l1, l2, I1, I2, g = (self.arm[k] for k in ("m1", "m2", "l1", "l2", "I1", "I2", "g"))
        lc1, lc2 = 0.5 * l1, 0.5 * l2
        # M11 = a + 2 b cos q2, M12 = d + b cos q2, M22 = d; Coriolis h sin q2; gravity
        self._pc = (m1 * lc1 ** 2 + I1 + m2 * (l1 ** 2 + lc2 ** 2) + I2, m2 * l1 * lc2,
                    m2 * lc2 ** 2 + I2, m2 * l1 * lc2, (m1 * lc1 + m2 * l1) * g, m2 * lc2 * g)
        self.circle = dict(center=tuple(float(v) for v in self.circle["center"]),
                           radius=float(self.circle["radius"]), frequency=float(self.circle["frequency"]))

    # -- pieces ------------------------------------------------------------

    def reference(self, t):
        c, r, w = self.circle["center"], self.circle["radius"], self.circle["frequency"]
        cw, sw = math.cos(w * t), math.sin(w * t)
        xd = np.array([c[0] - r * cw, c[1] + r * sw])
        xd_dot = np.array([r * w * sw, r * w * cw])
        xd_ddot = np.array([r * w * w * cw, -r * w * w * sw])
        return xd, xd_dot, xd_ddot

    def contact_switch(self, x1, xd1):
        """min(delta, k_w delta + b_w x1'): contact is active iff it is > 0."""
        delta = x1 - self.wall["position"]
        return min(delta, self.wall["stiffness"] * delta + self.wall["damping"] * xd1)

    def wall_force(self, x, xdot, in_contact):
        if not in_contact:
            return np.zeros(2)
        delta = x[0] - self.wall["position"]
        fn = self.wall["stiffness"] * delta + self.wall["damping"] * xdot[0]
        ft = self.wall["friction"] * fn * math.tanh(xdot[1] / self.wall["slip_velocity"])
        return np.array([-fn, -ft])

    def wall_force_switch_free(self, x, xdot):
        """The wall law as written (for checking recorded samples)."""
        delta = x[0] - self.wall["position"]
        if delta <= 0.0:
            return np.zeros(2)
        fn = max(0.0, self.wall["stiffness"] * delta + self.wall["damping"] * xdot[0])
        ft = self.wall["friction"] * fn * math.tanh(xdot[1] / self.wall["slip_velocity"])
        return np.array([-fn, -ft])

    def signals(self, t, q, qdot, z, in_contact):
        """Everything at one instant: x, xdot, f, F, tau, and block inputs."""
        x = forward_kinematics(q, self.arm)
        J = jacobian(q, self.arm)
        xdot = J @ qdot
        f = self.wall_force(x, xdot, in_contact)
        xd, xd_dot, xd_ddot = self.reference(t)
        md, cd, kd = self.Md(t), self.Cd(t), self.Kd(t)
        e = x - xd
        if self.feedback == "full":
            u = np.stack([f + md * xd_ddot - cd * (xdot - xd_dot) - kd * e, md * xdot])
        else:
            u = np.stack([f + md * xd_ddot - kd * e, cd * e, md * x])
        y = self.ctrl.output(z, u)
        F = self.mx0 / md * y
        return x, xdot, xd, e, f, F, J, u

    def rhs(self, t, s, in_contact):
        """State derivative; scalar float arithmetic for speed (same law as rhs_slow())."""
        arm, wall = self.arm, self.wall
        l1, l2 = arm["l1"], arm["l2"]
        q1, q2, qd1, qd2 = s[:4].tolist()
        s1, c1 = math.sin(q1), math.cos(q1)
        s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
        j11, j12 = -l1 * s1 - l2 * s12, -l2 * s12
        j21, j22 = l1 * c1 + l2 * c12, l2 * c12
        x1, x2 = l1 * c1 + l2 * c12, l1 * s1 + l2 * s12
        v1, v2 = j11 * qd1 + j12 * qd2, j21 * qd1 + j22 * qd2
        if in_contact:
            fn = wall["stiffness"] * (x1 - wall["position"]) + wall["damping"] * v1
            f1 = -fn
            f2 = -wall["friction"] * fn * math.tanh(v2 / wall["slip_velocity"])
        else:
            f1 = f2 = 0.0
        c, r, w = self.circle["center"], self.circle["radius"], self.circle["frequency"]
        cw, sw = math.cos(w * t), math.sin(w * t)
        e1, e2 = x1 - (c[0] - r * cw), x2 - (c[1] + r * sw)
        vd1, vd2 = r * w * sw, r * w * cw
        ad1, ad2 = r * w * w * cw, -r * w * w * sw
        md, cd, kd = self.Md(t), self.Cd(t), self.Kd(t)
        n = self.nz
        buf = self._buf
        buf[:n] = s[4:].reshape(n, 2)
        if self.feedback == "full":
            buf[n:] = ((f1 + md * ad1 - cd * (v1 - vd1) - kd * e1, f2 + md * ad2 - cd * (v2 - vd2) - kd * e2),
                       (md * v1, md * v2))
        else:
            buf[n:] = ((f1 + md * ad1 - kd * e1, f2 + md * ad2 - kd * e2),
                       (cd * e1, cd * e2),
                       (md * x1, md * x2))
        res = self.ctrl.G @ buf
        y1, y2 = res[n].tolist()
        F1 = self._mx0[0] / md * y1 + f1
        F2 = self._mx0[1] / md * y2 + f2
        t1 = j11 * F1 + j21 * F2
        t2 = j12 * F1 + j22 * F2
        a, b, d, h, gg1, gg2 = self._pc
        c2, s2 = math.cos(q2), math.sin(q2)
        m11, m12, m22 = a + 2.0 * b * c2, d + b * c2, d
        hs = h * s2
        r1 = t1 + hs * (2.0 * qd1 * qd2 + qd2 * qd2) - gg1 * c1 - gg2 * c12
        r2 = t2 - hs * qd1 * qd1 - gg2 * c12
        det = m11 * m22 - m12 * m12
        out = np.empty_like(s)
        out[:4] = (qd1, qd2, (m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det)
        out[4:] = res[:n].ravel()
        return out

    def rhs_slow(self, t, s, in_contact):
        """The same derivative written with the vector helpers (cross-check)."""
        q, qdot = s[0:2], s[2:4]
        z = s[4:].reshape(self.nz, 2)
        x, xdot, xd, e, f, F, J, u = self.signals(t, q, qdot, z, in_contact)
        tau_total = J.T @ (F + f)
        M = mass_matrix(q, self.arm)
        _, _, _, cq1, cq2, g1, g2 = _plant_terms(q[0], q[1], qdot[0], qdot[1], self.arm)
        qdd = np.linalg.solve(M, tau_total - np.array([cq1 + g1, cq2 + g2]))
        return np.concatenate([qdot, qdd, self.ctrl.derivative(z, u).ravel()])

    # -- integration -------------------------------------------------------

    def initial_state(self):
        return np.concatenate([np.asarray(self.q0, float), np.asarray(self.qdot0, float), np.zeros(2 * self.nz)])

    def simulate(self, t_eval, method="DOP853", rtol=1e-10, atol=1e-12, max_step=5e-3):
        """Integrate from t = 0 to t_eval[-1]; return recorded signals at t_eval.

        The run is split at every contact switch (a terminal event), so each
        segment has a smooth right-hand side; max_step only has to keep one step
        from jumping over a whole contact episode (they last > 10 ms here).
        """
        t_eval = np.asarray(t_eval, dtype=float)
        t_end = float(t_eval[-1])
        s = self.initial_state()
        t = 0.0
        x0 = forward_kinematics(s[0:2], self.arm)
        xdot0 = jacobian(s[0:2], self.arm) @ s[2:4]
        in_contact = bool(self.contact_switch(x0[0], xdot0[0]) > 0.0)
        states = np.empty((t_eval.size, s.size))
        modes = np.zeros(t_eval.size, dtype=bool)
        filled = 0
        switches = []
        nfev = 0
        while True:
            def event(tt, ss, _mode, _loop=self):
                arm = _loop.arm
                s1, s12 = math.sin(ss[0]), math.sin(ss[0] + ss[1])
                x1 = arm["l1"] * math.cos(ss[0]) + arm["l2"] * math.cos(ss[0] + ss[1])
                xd1 = -(arm["l1"] * s1 + arm["l2"] * s12) * ss[2] - arm["l2"] * s12 * ss[3]
                return _loop.contact_switch(x1, xd1)

            event.terminal = True
            event.direction = -1.0 if in_contact else 1.0
            # sample times not yet filled that fall in [t, t_end]
            te = t_eval[filled:]
            sol = solve_ivp(
                self.rhs, (t, t_end), s, method=method, rtol=rtol, atol=atol,
                max_step=max_step, events=event, args=(in_contact,), dense_output=True,
            )
            if not sol.success:
                raise RuntimeError(sol.message)
            nfev += sol.nfev
            t_stop = sol.t[-1]
            take = te[te <= t_stop] if sol.status == 1 else te
            if take.size:
                states[filled:filled + take.size] = sol.sol(take).T
                modes[filled:filled + take.size] = in_contact
                filled += take.size
            if sol.status != 1:
                break
            t = float(sol.t_events[0][0])
            s = sol.y_events[0][0].copy()
            in_contact = not in_contact
            switches.append((t, in_contact))
        return self._record(t_eval, states, modes, switches, nfev)

    def _record(self, t_eval, states, modes, switches, nfev):
        N = t_eval.size
        out = {k: np.empty((N, 2)) for k in ("q", "qdot", "x", "xdot", "xd", "e", "f", "F", "tau")}
        for i in range(N):
            s = states[i]
            q, qdot, z = s[0:2], s[2:4], s[4:].reshape(self.nz, 2)
            x, xdot, xd, e, f, F, J, _ = self.signals(t_eval[i], q, qdot, z, modes[i])
            out["q"][i], out["qdot"][i], out["x"][i], out["xdot"][i] = q, qdot, x, xdot
            out["xd"][i], out["e"][i], out["f"][i], out["F"][i] = xd, e, f, F
            out["tau"][i] = J.T @ F
        out["t"] = t_eval
        out["z"] = states[:, 4:]
        out["contact"] = modes
        out["switches"] = switches
        out["nfev"] = nfev
        return out
