"""Fixed-step RK4 rollout of the closed loop in ``lax.scan``.

The state is (q, q̇, z): joint angles and rates of the plant (1), and the
UDE controller's filter states z: (2, n). The joint dynamics are integrated
with the control τ = Jᵀ(q) F and the wall's force through Jᵀ(q) f.

Steps are grouped in blocks of ``record_every``; one sample is kept per block
(memory grows with the number of samples, not steps), and each block is
``jax.checkpoint``-ed so that reverse-mode gradients store one state per
block and recompute the steps inside it.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._controller import control, control_inputs
from ._filters import StateSpace, ude_blocks
from ._plant import forward_dynamics, forward_kinematics, jacobian
from ._pytree import is_concrete, pytree_dataclass
from ._reference import reference_derivatives
from ._scenario import Scenario, check_scenario
from ._wall import contact_force

# A joint rate beyond this [rad/s] (25 000 rpm) counts as divergence.
MAX_JOINT_RATE = 1e3
# Safety factor on the RK4 stability limit of the fastest linearised mode.
_STEP_SAFETY = 0.8


class State(NamedTuple):
    """Integrated state. q, qdot: (2,) [rad, rad/s]; z: (2, n) controller."""

    q: jax.Array
    qdot: jax.Array
    z: jax.Array


@pytree_dataclass
class Trajectory:
    """A recorded rollout, time-major: N samples every ``record_every`` steps.

    t: (N,) [s]. q, qdot: (N, 2) joint angles [rad] and rates [rad/s].
    x, xdot: (N, 2) end-effector position [m] and velocity [m/s].
    xd, xd_dot: (N, 2) reference [m] and its velocity [m/s].
    e: (N, 2) tracking error x - x_d [m].
    f: (N, 2) contact force on the arm [N]. F: (N, 2) Cartesian control [N].
    tau: (N, 2) joint torques Jᵀ F [N m]. z: (N, 2, n) controller states.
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


def controller_blocks(s: Scenario) -> StateSpace:
    """The scenario's UDE filter realized for its feedback mode."""
    return ude_blocks(s.filter, s.feedback, s.tau_d)


def _measure(s: Scenario, y: State):
    x = forward_kinematics(s.arm, y.q)
    J = jacobian(s.arm, y.q)
    xdot = J @ y.qdot
    return x, xdot, J, contact_force(s.wall, x, xdot)


def closed_loop(s: Scenario, blocks: StateSpace, t, y: State):
    """Right-hand side of the closed loop: ``(ẏ, outputs)``.

    ``outputs`` holds x, ẋ, f, F, τ at (t, y), each (2,).
    """
    x, xdot, J, f = _measure(s, y)
    F, zdot = control(s, blocks, t, y.z, x, xdot, f)
    tau = J.T @ F
    qddot = forward_dynamics(s.arm, y.q, y.qdot, tau + J.T @ f)
    return State(y.qdot, qddot, zdot), dict(x=x, xdot=xdot, f=f, F=F, tau=tau)


def initial_state(s: Scenario, blocks: StateSpace) -> State:
    """State at t = 0: the scenario's q0, qdot0 and the controller's start."""
    n = blocks.A.shape[0]
    dtype = jnp.result_type(s.q0)
    if s.start == "zero":
        z0 = jnp.zeros((2, n), dtype)
    else:
        y = State(s.q0, s.qdot0, jnp.zeros((2, n), dtype))
        x, xdot, _, f = _measure(s, y)
        t0 = jnp.zeros((), dtype)
        z0 = blocks.rest_state(control_inputs(s, t0, x, xdot, f))
    return State(s.q0, s.qdot0, z0)


# Classic RK4 as a scan over its four stages: stage i evaluates the closed loop
# at t + c_i dt, y + c_i dt k_(i-1), and adds w_i dt k_i. With one copy of the
# closed loop in the compiled program instead of four, a rollout compiles
# about 10x faster (1.4 s against 14 s, measured side by side on a 2-core CPU);
# its effect on run time is within this machine's noise (up to ~30 %).
_RK4_C = (0.0, 0.5, 0.5, 1.0)
_RK4_W = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def _rk4(s, blocks, t, y, dt):
    coeffs = jnp.asarray([_RK4_C, _RK4_W], dtype=dt.dtype).T

    def stage(carry, cw):
        k_prev, acc = carry
        c, w = cw[0], cw[1]
        y_i = jax.tree_util.tree_map(lambda a, k: a + c * dt * k, y, k_prev)
        k = closed_loop(s, blocks, t + c * dt, y_i)[0]
        acc = jax.tree_util.tree_map(lambda a, kk: a + w * dt * kk, acc, k)
        return (k, acc), None

    zero = jax.tree_util.tree_map(jnp.zeros_like, y)
    (_, y_next), _ = jax.lax.scan(stage, (zero, y), coeffs)
    return y_next


def _healthy(y: State):
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in y]))
    return finite & jnp.all(jnp.abs(y.qdot) < MAX_JOINT_RATE)


def _rollout(s: Scenario) -> Trajectory:
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    dtype = jnp.result_type(s.q0)
    dt = jnp.asarray(s.dt, dtype)
    stride, n_blocks = s.record_every, s.n_steps // s.record_every

    def sample(t, y, bad):
        _, out = closed_loop(s, blocks, t, y)
        xd, xd_dot, _ = reference_derivatives(s.reference, t)
        rec = dict(t=t, q=y.q, qdot=y.qdot, xd=xd, xd_dot=xd_dot, e=out["x"] - xd, z=y.z, **out)
        return {k: jnp.where(bad, jnp.nan, v) if k != "t" else v for k, v in rec.items()}

    def step(carry, _):
        i, y, bad = carry
        y_new = _rk4(s, blocks, i * dt, y, dt)
        bad = bad | ~_healthy(y_new)
        # Hold the last healthy state so no inf/NaN feeds later steps.
        y = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), y, y_new)
        return (i + 1, y, bad), None

    @jax.checkpoint
    def block(carry, _):
        i, y, bad = carry
        rec = sample(i * dt, y, bad)
        carry, _ = jax.lax.scan(step, carry, None, length=stride)
        return carry, rec

    start = (jnp.zeros((), jnp.int32), y0, ~_healthy(y0))
    (i, y, bad), recs = jax.lax.scan(block, start, None, length=n_blocks)
    last = sample(i * dt, y, bad)
    recs = {k: jnp.concatenate([v, last[k][None]]) for k, v in recs.items()}
    return Trajectory(diverged=bad, **recs)


_rollout_jit = jax.jit(_rollout)


def simulate(scenario: Scenario, check: bool = True) -> Trajectory:
    """Roll out ``scenario`` and return its Trajectory.

    jit-compiled; a second call with a scenario of the same structure does
    not recompile. Works under ``jax.vmap``, ``jax.grad`` and ``jax.jacfwd``.

    With concrete inputs and ``check=True`` it first validates the scenario
    (``check_scenario``, ``check_step_size``), raising ValueError naming the
    field, and warns if the rollout diverged. Under a transformation the
    value checks are skipped and ``Trajectory.diverged`` reports failure.
    """
    check_scenario(scenario, numeric=check)
    concrete = is_concrete(scenario)
    if check and concrete:
        check_step_size(scenario)
    traj = _rollout_jit(scenario)
    if concrete and bool(traj.diverged):
        t = np.asarray(traj.t)[np.isnan(np.asarray(traj.x[:, 0]))]
        when = f" by t = {t[0]:.4g} s" if t.size else ""
        warnings.warn(
            f"udejax.simulate: the rollout diverged{when}; samples from then on are NaN "
            "(Trajectory.diverged is True)",
            RuntimeWarning,
            stacklevel=2,
        )
    return traj


# ----------------------------------------------------------- step-size check


def _rk4_amplification(z):
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def _rk4_limit(lam: complex) -> float:
    """Largest h with |R(h λ)| ≤ 1 along the ray, for Re λ < 0 (bisection)."""
    lo, hi = 0.0, 3.0 / abs(lam)
    if _rk4_amplification(hi * lam) <= 1:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _rk4_amplification(mid * lam) <= 1 else (lo, mid)
    return lo


@jax.jit
def _linearised_modes(s: Scenario, ts):
    """Closed-loop Jacobians at the initial state: (2 · len(ts), d, d).

    The first half is the loop in free space; the second half the same loop
    with the wall just engaged at the initial pose, so that its spring and
    damper enter the linearisation.
    """
    blocks = controller_blocks(s)
    y0 = initial_state(s, blocks)
    flat, unravel = jax.flatten_util.ravel_pytree(y0)
    x0 = forward_kinematics(s.arm, s.q0)

    def jac(position, t):
        scn = s.replace(wall=s.wall.replace(position=position))

        def rhs(v):
            return jax.flatten_util.ravel_pytree(closed_loop(scn, blocks, t, unravel(v))[0])[0]

        return jax.jacfwd(rhs)(flat)

    positions = jnp.stack([s.wall.position, x0[0] - 1e-9])
    return jax.vmap(lambda p: jax.vmap(lambda t: jac(p, t))(ts))(positions).reshape(
        (-1, flat.shape[0], flat.shape[0])
    )


def check_step_size(s: Scenario) -> float:
    """Raise ValueError if ``s.dt`` is too large for RK4 to integrate stably.

    Linearises the closed loop at the initial state, free and in contact with
    the wall, at 64 times over the horizon, and finds the fastest decaying
    mode. Returns the largest stable step (times a 0.8 safety factor) [s].
    This is an estimate, since the loop is nonlinear and time-varying; the
    ``diverged`` flag catches what it misses.
    """
    ts = jnp.linspace(0.0, s.t_final, 64, dtype=jnp.result_type(s.q0))
    jacs = np.asarray(_linearised_modes(s, ts), dtype=float)
    lams = np.linalg.eigvals(jacs).reshape(-1)
    stable = lams[lams.real < -1e-9]
    if stable.size == 0:
        return float("inf")
    limits = np.array([_rk4_limit(lam) for lam in stable])
    worst = int(np.argmin(limits))
    bound = _STEP_SAFETY * limits[worst]
    if s.dt > bound:
        lam = stable[worst]
        raise ValueError(
            f"Scenario.dt: {s.dt:g} s is too large; the fastest closed-loop mode "
            f"(λ ≈ {lam.real:.4g}{lam.imag:+.4g}j 1/s, |λ| = {abs(lam):.4g}) needs "
            f"dt < {bound:.3g} s for a stable RK4 step ({_STEP_SAFETY} × its stability limit)"
        )
    return float(bound)
