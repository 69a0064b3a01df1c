"""The closed loop in matrix form, and what every rollout path shares.

``closed_loop`` states the loop in vectors and matrices, as controller._law and
plant._arm do: the reference form that ``kernel``'s scalar right-hand side is
held to (tests/test_kernel.py). It sees the arm only through the ``Plant``
interface (kinematics, Jacobian, forward dynamics), so that it runs any
plant, not only Table I's ``Arm``. Beside it: the integrated ``State``, the
recorded ``Trajectory``, the controller's realization and start, the health
test of a packed state, and the small helpers that the continuous paths
(``fast``, ``reference``) and the sampled-data path (``sampled``) share.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._pytree import pytree_dataclass, vary_with
from ..controller import StateSpace, computed_torque, control, control_inputs, null_space_torque, ude_blocks
from ..plant import contact_force
from . import kernel

MAX_JOINT_RATE = 1e3
"""A joint rate beyond this, a float [rad/s] (about 9 500 rpm), counts as
divergence: the rollout is flagged ``diverged`` from that step on."""


class State(NamedTuple):
    """Integrated state. q, qdot: (n_joints,) [rad, rad/s] (2 for the Table I
    arm); z: (m, d) controller state, one row per task axis (m = 2 for the
    paper), d the order of the controller's realization (``controller_blocks``)."""

    q: jax.Array
    qdot: jax.Array
    z: jax.Array


@pytree_dataclass
class Trajectory:
    """A recorded rollout, time-major: N samples every ``record_every`` steps.

    t: (N,) [s]. q, qdot: (N, n_joints) joint angles [rad] and rates [rad/s].
    x, xdot: (N, m) end-effector position [m] and velocity [m/s], m the
    task space's dimension (2 for the paper's planar task).
    xd, xd_dot: (N, m) reference [m] and its velocity [m/s].
    e: (N, m) tracking error x - x_d [m].
    f: (N, m) contact force on the arm [N]. F: (N, m) Cartesian control [N].
    tau: (N, n_joints) joint torques Jᵀ F [N m] (with a redundant arm's
    posture torque). z: (N, m, d) controller states, d the order of the
    controller's realization.
    diverged: () bool, True if the rollout blew up (non-finite state or a
    joint rate above MAX_JOINT_RATE); every sample from then on is NaN.
    """

    t: jax.Array
    q: jax.Array
    qdot: jax.Array
    x: jax.Array
    xdot: jax.Array
    xd: jax.Array
    xd_dot: jax.Array
    e: jax.Array
    f: jax.Array
    F: jax.Array
    tau: jax.Array
    z: jax.Array
    diverged: jax.Array


def controller_blocks(s) -> StateSpace:
    """The scenario's UDE filter realized for its feedback mode; for the
    computed-torque baseline, which has no controller state, an empty system
    (n = 0, with the two inputs of (16))."""
    if s.controller == "computed_torque":
        dtype = jnp.result_type(s.q0)
        return StateSpace(jnp.zeros((0, 0), dtype), jnp.zeros((0, 2), dtype), jnp.zeros((0,), dtype),
                          jnp.zeros((2,), dtype))
    return ude_blocks(s.filter, s.feedback, s.tau_d)


def measure(s, q, qdot, mode=None):
    """x, ẋ (m,), J (m, n_joints) and the wall's force f (m,) of the matrix
    form at the joint state ``q, qdot: (n_joints,)``: what every matrix-form
    path measures."""
    x, xdot, J = s.arm.end_effector(q, qdot)
    return x, xdot, J, contact_force(s.wall, x, xdot, mode)


def closed_loop(s, blocks: StateSpace, t, y: State, mode=None):
    """Right-hand side of the closed loop: ``(ẏ, outputs)``.

    ``s``: the Scenario; ``blocks``: its ``controller_blocks(s)``; ``t``: time
    [s]; ``y``: the ``State`` at t. ``ẏ`` is a ``State`` of the rates: q̇
    [rad/s], q̈ [rad/s²] (n_joints,) and ż (m, d). ``outputs`` holds x [m],
    ẋ [m/s], f [N], F [N] (m,) and τ [N m] (n_joints,) at (t, y). ``mode``: the
    wall's contact mode (``plant.normal_force``); None for the law as written.
    """
    x, xdot, J, f = measure(s, y.q, y.qdot, mode)
    # A redundant arm's self-motion, in J's null space.
    tau_n = None if s.posture is None else null_space_torque(s.posture, J, y.q, y.qdot)
    if s.controller == "ude":
        F, zdot = control(s, blocks, t, y.z, x, xdot, f)
    elif s.controller == "computed_torque":
        F, zdot = computed_torque(s, t, y.q, y.qdot, x, xdot, f, tau_n), jnp.zeros_like(y.z)
    else:
        raise NotImplementedError(f"Scenario.controller {s.controller!r}")
    tau = J.T @ F if tau_n is None else J.T @ F + tau_n
    qddot = s.arm.forward_dynamics(y.q, y.qdot, tau + J.T @ f)
    return State(y.qdot, qddot, zdot), dict(x=x, xdot=xdot, f=f, F=F, tau=tau)


def plant_rate(s, y, tau):
    """``ẏ: (2n,)`` of the plant alone, ``y = (q, q̇): (2n,)``, under the held
    joint torque ``tau: (n,)`` [N m] and the surface's force as written: the
    matrix form of ``kernel.plant_rhs``, for the sampled-data path."""
    n = s.arm.n_joints
    q, qdot = y[:n], y[n:]
    _, _, J, f = measure(s, q, qdot)
    return jnp.concatenate([qdot, s.arm.forward_dynamics(q, qdot, tau + J.T @ f)])


# The classic RK4 tableau: stage times c_i, the weight a_{i+1} of stage i's
# derivative in the next stage's state, and the final weights b_i.
RK4_C = (0.0, 0.5, 0.5, 1.0)
RK4_A = (0.5, 0.5, 1.0, 0.0)
RK4_B = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def rk4_step(rate, y, dt):
    """One classic RK4 step of ẏ = ``rate(y)`` (autonomous), its four stages
    one ``lax.scan`` so that the compiled step holds one copy of ``rate``."""
    def stage(carry, coefficients):
        v, total = carry
        a, b = coefficients
        k = rate(v)
        return (y + a * dt * k, total + b * dt * k), None

    dtype = jnp.result_type(dt)
    coefficients = (jnp.asarray(RK4_A, dtype), jnp.asarray(RK4_B, dtype))
    (_, total), _ = jax.lax.scan(stage, (y, vary_with(jnp.zeros_like(y), y)), coefficients)
    return y + total


def initial_state(s, blocks: StateSpace) -> State:
    """State at t = 0: the scenario's q0, qdot0 (n_joints,) [rad, rad/s] and
    the controller's start z (m, d), d the order of ``blocks``
    (``controller_blocks(s)``): zero, or at rest for ``Scenario.start="rest"``."""
    n = blocks.A.shape[0]
    dtype = jnp.result_type(s.q0)
    if s.start == "zero" or n == 0:
        z0 = jnp.zeros((s.arm.task_dim, n), dtype)
    else:
        x, xdot, _, f = measure(s, s.q0, s.qdot0)
        t0 = jnp.zeros((), dtype)
        z0 = blocks.rest_state(control_inputs(s, t0, x, xdot, f))
    return State(s.q0, s.qdot0, z0)


def packed_initial_state(s):
    """Initial state of one scenario, packed: ``(d,) = (q, q̇, z_axis1, z_axis2)``."""
    y0 = initial_state(s, controller_blocks(s))
    return jnp.concatenate([y0.q, y0.qdot, y0.z.reshape(-1)])


def healthy(y, dt, n_joints: int = 2):
    """Per member: the state is finite and every joint rate is below the
    divergence limit; ``y: (d, ...)`` packed as (q, q̇, z) with q and q̇
    ``n_joints`` rows each, returns shape ``y.shape[1:]``.

    The limit is MAX_JOINT_RATE, or a turn of ``kernel.MAX_STEP_ANGLE``
    per step if that is lower (only for dt > 1e-4 s), beyond which the fast
    step's sin/cos series would lose accuracy.
    """
    limit = min(MAX_JOINT_RATE, kernel.MAX_STEP_ANGLE / dt)
    ok = jnp.all(jnp.isfinite(y), axis=0)
    for i in range(n_joints, 2 * n_joints):
        ok = ok & (jnp.abs(y[i]) < limit)
    return ok


def axis_pair(value, batched: bool):
    """Per-axis pair of a leaf that is a scalar or (2,) per member."""
    if batched:
        v = jnp.moveaxis(value, 0, -1)  # (B,) or (2, B)
        return (v, v) if v.ndim == 1 else (v[0], v[1])
    v = jnp.broadcast_to(value, (2,))
    return v[0], v[1]


def nominal_model(s, model):
    """The nominal arm the fast path's controller uses: ``model`` for the
    computed-torque baseline, None for the UDE (which has no model)."""
    return model if s.controller == "computed_torque" else None


def trajectory(recs, bad) -> Trajectory:
    """A Trajectory from the records of a rollout's scan, moving the batch
    axis (if any, last in the records) to the front: fields ``([B,] N, ...)``."""
    if bad.ndim:
        recs = {
            name: jnp.broadcast_to(v, bad.shape + v.shape) if name == "t" else jnp.moveaxis(v, -1, 0)
            for name, v in recs.items()
        }
    return Trajectory(diverged=bad, **recs)
