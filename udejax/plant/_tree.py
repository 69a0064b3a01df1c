"""An MJCF arm's rigid-body passes in scalar form: udejax's own fast copy of
what MJX computes.

``mjcf_arm`` has two ways to get the kinematics and joint-space dynamics of
a compiled MuJoCo model. MJX's pipeline stages (``_mjcf``) are generic and
array-shaped: under ``jax.vmap`` each stage becomes many small batched
matrix products and scatters, which XLA runs poorly on a CPU. This module
states the same quantities as straight-line arithmetic on scalars, unrolled
over the model's bodies at trace time, with the model's constants folded in
(a zero in a rotation drops its products). Under vmap every scalar is a
(B,) array, so the whole pass is elementwise work that XLA fuses into a few
loops, as the Table I kernel is. Optimization barriers after sin and cos and
between the passes (``_barrier``) keep XLA from recomputing upstream values
inside every fused loop downstream.

The passes, all in world coordinates about the world origin, for a tree of
hinge and slide joints (several to a body allowed):

- kinematics: each body's frame from its parent's, its offset and its
  joints; each joint's world axis a_j and anchor o_j;
- the site's position and translational Jacobian, column j
  a_j × (p − o_j) for a hinge and a_j for a slide, on the joints that move
  the site's body;
- M(q), composite rigid bodies: the subtree's spatial inertia Ic (additive
  in world coordinates), M_ij = S_iᵀ Ic S_j for joint i on the path from
  joint j's body to the root, with S_j = (a_j, o_j × a_j) for a hinge and
  (0, a_j) for a slide; armature on the diagonal;
- b(q, q̇), recursive Newton–Euler with q̈ = 0 and the base accelerated
  by −g: Coriolis, centrifugal and gravity torques, less the passive ones
  (joint damping and springs);
- q̈ from M q̈ = τ − b by an LDLᵀ factorisation, unrolled (``_linalg.ldl_solve``).

These are textbook forms (R. Featherstone, *Rigid Body Dynamics
Algorithms*, 2008, chapters 5 and 6, here in one fixed frame). The pair
with MJX is tied by tests against MuJoCo's C library (``mj_fullM``,
``mj_jacSite``, ``qfrc_bias``) and against the MJX path, at random states.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import add as _add, is_constant as _const, mul as _mul, sub as _sub

# Rotation entries this close to 0 or ±1 are snapped to it when the model is
# read, so that the products they would scale fold away at trace time (a
# quarter turn's quaternion gives cos(π/2) ≈ 2e-16, not 0). The change in
# the model is below 1e-14, far under the 1e-9 the oracle tests ask.
_SNAP = 1e-14


def _snap(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    for v in (0.0, 1.0, -1.0):
        a[np.abs(a - v) < _SNAP] = v
    return a


# -- vector arithmetic on values that are Python floats (model constants, folded
# at trace time) or arrays (anything that depends on the state or a leaf),
# built on _linalg's folding mul, add and sub.

def _dot(u, v):
    return _add(*(_mul(a, b) for a, b in zip(u, v)))


def _matvec(A, v):
    return [_dot(row, v) for row in A]


def _matmul(A, B):
    cols = list(zip(*B))
    return [[_dot(row, col) for col in cols] for row in A]


def _transpose(A):
    return [list(r) for r in zip(*A)]


def _cross(a, b):
    return [_sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
            _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
            _sub(_mul(a[0], b[1]), _mul(a[1], b[0]))]


def _vadd(u, v):
    return [_add(a, b) for a, b in zip(u, v)]


def _vscale(s, v):
    return [_mul(s, a) for a in v]


def _barrier(nested):
    """``nested`` (lists and tuples of values) with its arrays computed once,
    in a kernel of their own.

    XLA fuses each output of a pass into its own loop and recomputes inside
    each loop what it reads upstream; an optimization barrier makes the
    values behind it buffers that the loops after it read instead.
    """
    leaves = []

    def walk(v):
        if isinstance(v, (list, tuple)):
            return type(v)(walk(e) for e in v)
        if _const(v):
            return v
        leaves.append(v)
        return len(leaves) - 1

    shape = walk(nested)
    if not leaves:
        return nested
    common = jnp.broadcast_shapes(*(jnp.shape(v) for v in leaves))
    stacked = jax.lax.optimization_barrier(jnp.stack([jnp.broadcast_to(v, common) for v in leaves]))

    def back(v):
        if isinstance(v, (list, tuple)):
            return type(v)(back(e) for e in v)
        return v if _const(v) else stacked[v]

    return back(shape)


def _floats(a) -> list:
    """A constant array as nested lists of Python floats."""
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else [_floats(r) for r in a]


def _quat_matrix(quat) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class Joint:
    """One hinge or slide joint: its index in q (and q̇), its axis and (for
    a hinge) its anchor in the body's frame."""

    def __init__(self, index: int, hinge: bool, axis, anchor):
        self.index, self.hinge = index, hinge
        self.axis = _floats(_snap(axis))
        self.anchor = _floats(_snap(anchor))
        self.rotation = self._rotation(np.asarray(self.axis)) if hinge else None

    @staticmethod
    def _rotation(k: np.ndarray):
        """Rot(k, q) = c I + s [k]× + (1 − c) k kᵀ as coefficients of
        (1, c, s): each entry is a list of three floats."""
        skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        outer = np.outer(k, k)
        return [[[float(outer[i, j]), float((i == j) - outer[i, j]), float(skew[i, j])] for j in range(3)]
                for i in range(3)]

    def turn(self, c, s):
        """Rot(axis, q) from c = cos q, s = sin q, zeros folded."""
        return [[_add(e[0], _mul(e[1], c), _mul(e[2], s)) for e in row] for row in self.rotation]


class Body:
    """One body of the tree: its parent, its frame's offset in the parent's
    (rotation R0 and position p0), its joints in order, and its inertia
    (mass, centre of mass in its frame, rotational inertia about the
    centre of mass in its frame)."""

    def __init__(self, parent, R0, p0, joints, mass, com, inertia):
        self.parent, self.joints = parent, tuple(joints)
        self.R0, self.p0 = _floats(_snap(R0)), _floats(_snap(p0))
        self.mass, self.com, self.inertia = float(mass), _floats(com), _floats(inertia)


class Tree:
    """The constants of a compiled MuJoCo model that the passes read, taken
    once from its ``MjModel``: static structure, compared by identity.

    ``payload_body``: the body whose mass is the arm's ``payload`` leaf
    rather than a constant. ``site_body``, ``site_pos``: the end-effector
    site.
    """

    def __init__(self, mj, site: int, payload_body: int):
        import mujoco

        hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
        self.n = int(mj.nv)
        bodies = [None]
        for b in range(1, mj.nbody):
            joints = [Joint(int(mj.jnt_dofadr[j]), int(mj.jnt_type[j]) == hinge, mj.jnt_axis[j], mj.jnt_pos[j])
                      for j in range(mj.njnt) if int(mj.jnt_bodyid[j]) == b]
            iq = _quat_matrix(mj.body_iquat[b])
            inertia = iq @ np.diag(mj.body_inertia[b]) @ iq.T
            bodies.append(Body(int(mj.body_parentid[b]), _quat_matrix(mj.body_quat[b]), mj.body_pos[b], joints,
                               mj.body_mass[b], mj.body_ipos[b], inertia))
        self.bodies = bodies
        self.hinge_of = [False] * self.n
        for body in bodies[1:]:
            for j in body.joints:
                self.hinge_of[j.index] = j.hinge
        self.payload_body = payload_body
        self.site_body, self.site_pos = int(mj.site_bodyid[site]), _floats(_snap(mj.site_pos[site]))
        gravity_off = int(mj.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
        self.gravity = _floats(np.zeros(3) if gravity_off else mj.opt.gravity)
        self.armature = _floats(mj.dof_armature)
        self.damping = _floats(mj.dof_damping)
        # Springs per joint, at the joint's own q index (qpos and qvel agree
        # for hinges and slides).
        self.stiffness = [0.0] * self.n
        self.spring_rest = [0.0] * self.n
        for j in range(mj.njnt):
            i = int(mj.jnt_dofadr[j])
            self.stiffness[i] = float(mj.jnt_stiffness[j])
            self.spring_rest[i] = float(mj.qpos_spring[int(mj.jnt_qposadr[j])])
        # For each body, the joints that move it (its own and its ancestors').
        self.moved_by = [()]
        for b in range(1, mj.nbody):
            own = tuple(j.index for j in bodies[b].joints)
            self.moved_by.append(self.moved_by[bodies[b].parent] + own)

    def __repr__(self) -> str:
        return f"Tree(bodies={len(self.bodies) - 1}, n={self.n})"


class Frames:
    """The result of ``kinematics``: per body, its world rotation R (3×3)
    and origin p (3); per joint (by q index), its world axis a and anchor o."""

    def __init__(self, R, p, axis, anchor):
        self.R, self.p, self.axis, self.anchor = R, p, axis, anchor


def kinematics(tree: Tree, q) -> Frames:
    """Every body's world frame and every joint's world axis and anchor at
    ``q: (n,)`` [rad or m]."""

    # sin and cos once, behind a barrier: XLA would otherwise recompute them
    # inside every loop it fuses downstream, and on a CPU they cost tens of
    # multiplications each.
    hinges = [j.index for body in tree.bodies[1:] for j in body.joints if j.hinge]
    trig = _barrier([[jnp.cos(q[i]), jnp.sin(q[i])] for i in hinges])
    trig = dict(zip(hinges, trig))
    R = [[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]]
    p = [[0.0, 0.0, 0.0]]
    axis, anchor = [None] * tree.n, [None] * tree.n
    for body in tree.bodies[1:]:
        Rp, pp = R[body.parent], p[body.parent]
        Rb, pb = _matmul(Rp, body.R0), _vadd(pp, _matvec(Rp, body.p0))
        for j in body.joints:
            a = _matvec(Rb, j.axis)
            qi = q[j.index]
            if j.hinge:
                o = _vadd(pb, _matvec(Rb, j.anchor))
                Rb = _matmul(Rb, j.turn(*trig[j.index]))
                # The anchor stays where it is: the origin moves round it.
                pb = _vadd(o, _vscale(-1.0, _matvec(Rb, j.anchor)))
            else:
                o = pb
                pb = _vadd(pb, _vscale(qi, a))
            axis[j.index], anchor[j.index] = a, o
        R.append(Rb)
        p.append(pb)
    return Frames(*_barrier((R, p, axis, anchor)))


def _point_column(frames: Frames, tree: Tree, j: int, point):
    """Column j of the translational Jacobian of a point moved by joint j."""
    a = frames.axis[j]
    if tree.hinge_of[j]:
        return _cross(a, _vadd(point, _vscale(-1.0, frames.anchor[j])))
    return a


def _motion(frames: Frames, tree: Tree, j: int):
    """Joint j's spatial motion axis S_j = (ω, v) about the world origin."""
    a = frames.axis[j]
    if tree.hinge_of[j]:
        return a, _cross(frames.anchor[j], a)
    return [0.0, 0.0, 0.0], a


def site(tree: Tree, frames: Frames):
    """The site's world position ``p`` (3 values) [m] and its translational
    Jacobian ``J`` (3 rows of n values) [m/rad], ṗ = J q̇."""
    b = tree.site_body
    point = _vadd(frames.p[b], _matvec(frames.R[b], tree.site_pos))
    columns = [[0.0, 0.0, 0.0] for _ in range(tree.n)]
    for j in tree.moved_by[b]:
        columns[j] = _point_column(frames, tree, j, point)
    return point, _transpose(columns)


def _spatial_inertia(tree: Tree, frames: Frames, b: int, payload):
    """Body b's spatial inertia about the world origin: ``(m, h, Ī)`` with
    h = m c its first moment and Ī = I_c + m ([c]×)ᵀ[c]× its rotational
    inertia about the origin."""
    body = tree.bodies[b]
    m = payload if b == tree.payload_body else body.mass
    R = frames.R[b]
    c = _vadd(frames.p[b], _matvec(R, body.com))
    Ic = _matmul(_matmul(R, body.inertia), _transpose(R))
    h = _vscale(m, c)
    cc = _dot(c, c)
    Ibar = [[_add(Ic[i][k], _mul(m, _sub(cc if i == k else 0.0, _mul(c[i], c[k])))) for k in range(3)]
            for i in range(3)]
    return m, h, Ibar


def _apply_inertia(inertia, motion):
    """The spatial force (n, f) = I (ω, v): n = Ī ω + h × v, f = m v − h × ω."""
    m, h, Ibar = inertia
    w, v = motion
    n = _vadd(_matvec(Ibar, w), _cross(h, v))
    f = _vadd(_vscale(m, v), _vscale(-1.0, _cross(h, w)))
    return n, f


def _add_inertia(a, b):
    return _add(a[0], b[0]), _vadd(a[1], b[1]), [_vadd(r, s) for r, s in zip(a[2], b[2])]


def _power(motion, force):
    """Sᵀ F, a motion axis against a spatial force."""
    return _add(_dot(motion[0], force[0]), _dot(motion[1], force[1]))


def _mass_matrix(tree: Tree, frames: Frames, inertia):
    """``M(q)``, n rows of n values [kg m², kg m, kg], by composite rigid
    bodies from the bodies' spatial inertias, armature on the diagonal."""
    # Composite inertias, leaves first: MuJoCo numbers a parent before its children.
    composite = list(inertia)
    for b in range(len(tree.bodies) - 1, 0, -1):
        parent = tree.bodies[b].parent
        if parent > 0:
            composite[parent] = _add_inertia(composite[parent], composite[b])
    M = [[0.0] * tree.n for _ in range(tree.n)]
    for b in range(1, len(tree.bodies)):
        for jj in tree.bodies[b].joints:
            j = jj.index
            force = _apply_inertia(composite[b], _motion(frames, tree, j))
            for i in tree.moved_by[b]:
                if i <= j:
                    M[i][j] = M[j][i] = _power(_motion(frames, tree, i), force)
    for i in range(tree.n):
        M[i][i] = _add(M[i][i], tree.armature[i])
    return M


def _cross_motion(V, S):
    """V ×m S: (ω × s_ω, ω × s_v + v × s_ω)."""
    w, v = V
    return _cross(w, S[0]), _vadd(_cross(w, S[1]), _cross(v, S[0]))


def _cross_force(V, F):
    """V ×f F: (ω × n + v × f, ω × f)."""
    w, v = V
    return _vadd(_cross(w, F[0]), _cross(v, F[1])), _cross(w, F[1])


def _bias_torque(tree: Tree, frames: Frames, inertia, q, qdot):
    """``b(q, q̇)`` (n values) [N m or N]: Newton–Euler with q̈ = 0 and the
    base accelerated by −g (Coriolis, centrifugal, gravity), plus the joint
    damping and springs' torques taken to the left of (1)."""
    zero = [0.0, 0.0, 0.0]
    V = [(zero, zero)]
    A = [(zero, [-g for g in tree.gravity])]
    F = [None]
    for b in range(1, len(tree.bodies)):
        body = tree.bodies[b]
        Vb, Ab = V[body.parent], A[body.parent]
        for jj in body.joints:
            S = _motion(frames, tree, jj.index)
            qd = qdot[jj.index]
            Vb = (_vadd(Vb[0], _vscale(qd, S[0])), _vadd(Vb[1], _vscale(qd, S[1])))
            dS = _cross_motion(Vb, S)
            Ab = (_vadd(Ab[0], _vscale(qd, dS[0])), _vadd(Ab[1], _vscale(qd, dS[1])))
        V.append(Vb)
        A.append(Ab)
        Ia = _apply_inertia(inertia[b], Ab)
        gyro = _cross_force(Vb, _apply_inertia(inertia[b], Vb))
        F.append((_vadd(Ia[0], gyro[0]), _vadd(Ia[1], gyro[1])))
    tau = [0.0] * tree.n
    for b in range(len(tree.bodies) - 1, 0, -1):
        body = tree.bodies[b]
        for jj in body.joints:
            tau[jj.index] = _power(_motion(frames, tree, jj.index), F[b])
        if body.parent > 0:
            Fp = F[body.parent]
            F[body.parent] = (_vadd(Fp[0], F[b][0]), _vadd(Fp[1], F[b][1]))
    return [_add(tau[i], _mul(tree.damping[i], qdot[i]), _mul(tree.stiffness[i], _sub(q[i], tree.spring_rest[i])))
            for i in range(tree.n)]


def dynamics(tree: Tree, frames: Frames, q, qdot, payload):
    """``(M, b)`` of (1) at the state whose ``kinematics`` gave ``frames``:
    M n rows of n values, b n values; ``payload`` [kg] is the mass of the
    tree's payload body."""
    inertia = [None] + _barrier([_spatial_inertia(tree, frames, b, payload) for b in range(1, len(tree.bodies))])
    return _barrier(_mass_matrix(tree, frames, inertia)), _barrier(_bias_torque(tree, frames, inertia, q, qdot))


def as_array(values, dtype):
    """Nested lists of values as one array of ``dtype``: constants become
    filled entries."""
    if isinstance(values, (list, tuple)):
        return jnp.stack([as_array(v, dtype) for v in values])
    return jnp.asarray(values, dtype)
