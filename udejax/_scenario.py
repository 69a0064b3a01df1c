"""The Scenario pytree: everything one rollout needs, and its checks.

``paper_scenario(**overrides)`` is Section IV-B's setup. Numeric fields are
pytree leaves (vmap and grad reach them); the feedback mode, the controller's
start, the horizon, the step and the recording stride are static structure.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import as_float, check_finite_leaves, is_concrete, is_plain_number, pytree_dataclass, static_field
from .controller import CONTROLLERS, Filter, Posture, Sampling, check_filter, filter_bandwidth, first_order, ude_blocks
from .plant import (
    Arm,
    HalfSpace,
    Plant,
    Wall,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    paper_wall,
    reach,
    table1_arm,
)
from .schedules import Circle, Schedule, circle, sinusoid

FEEDBACK_MODES = ("full", "output")
START_MODES = ("zero", "rest")

# A rollout longer than this many RK4 steps is refused: 1e9 steps take
# minutes even on the native kernel, and a horizon that long is almost
# always a slip in dt (1e-12 for 1e-4, say), which would otherwise hang.
MAX_STEPS = 10**9
# A rollout whose record would take more memory than this is refused.
MAX_RECORD_BYTES = 4 * 2**30
# A schedule or reference is refused when one period of it spans fewer RK4
# steps than this: the stages sample it every dt/2, and below 4 steps a
# period (8 samples) it begins to alias, so the rollout no longer follows
# the schedule it was given.
MIN_STEPS_PER_PERIOD = 4


@pytree_dataclass
class Scenario:
    """One robot–wall rollout.

    Fields:
      arm: the plant, a ``Plant`` (Table I's ``Arm`` by default; another
        Plant rolls out through the matrix form, see docs/architecture.md).
        Only the simulation sees it.
      wall: the compliant surface: the paper's ``Wall`` (x1 = position, in
        the plane), or a ``HalfSpace`` of any normal (``udejax.plant.half_space``).
      reference: x_d(t), a pytree callable returning (m,) [m], m the task
        space's dimension (``arm.task_dim``: 2 for the paper, 2 or 3).
      filter: the UDE filter G_f(s).
      Mx0: (m,) or a scalar (every axis), nominal Cartesian inertia [kg],
        the UDE controller's only model.
      Md, Cd, Kd: impedance schedules of (4), scalar or per-axis (m,).
      q0, qdot0: (n_joints,) initial joint angles [rad] and rates [rad/s]
        ((2,) for the Table I arm).
      tau_d: roll-off time [s] of H3/(τ_d s + 1) in (17); unused by (16).
      model: the nominal Plant of the computed-torque baseline, with the
        arm's joints and task axes (Table I's Arm by default, without
        payload or friction; for an MJCF arm, the same arm with another
        payload, say); unused by the UDE.
      posture: None (the default), or for a redundant arm (more joints than
        task axes) a ``Posture`` (``udejax.controller.posture(rest, ...)``):
        joint stiffness and damping about a rest posture, applied in the
        null space of J, without which the self-motion drifts; required
        then, refused otherwise.
      sampling: None for continuous-time control (the default), or a
        ``Sampling`` (``udejax.controller.sampled_control(...)``): controller rate with ZOH,
        measurement noise and delay, torque saturation (the engine's sampled-data rollout).
      feedback: "full" for (16) or "output" for (17) (static).
      controller: "ude" (the paper's law) or "computed_torque" (the
        model-based baseline, full state only) (static).
      start: "zero" (the default) starts every controller state at zero:
        (16) and (17) read in the Laplace domain, the zero-initial-condition
        convolution of each block from t = 0. "rest" is a bumpless option:
        every non-integrating controller mode starts at its equilibrium for
        the measurements at t = 0, as if they had been constant before, and
        every integrator at zero. It needs those modes stable, and
        ``check_scenario`` refuses a controller with a mode at Re >= 0
        (literal (33)); under jit/vmap/grad such a member starts from a NaN
        controller state instead and comes back ``diverged``. For the
        first-order filter, whose controller is one integrator, the two
        starts coincide (static).
      t_final: horizon [s] (static). dt: fixed RK4 step [s] (static).
      record_every: keep every k-th step in the Trajectory (static).
    """

    arm: Plant
    wall: Wall | HalfSpace
    reference: Circle
    filter: Filter
    Mx0: jax.Array
    Md: Schedule
    Cd: Schedule
    Kd: Schedule
    q0: jax.Array
    qdot0: jax.Array
    tau_d: jax.Array
    model: Plant
    sampling: Sampling | None = None
    posture: Posture | None = None
    feedback: str = static_field(default="full")
    controller: str = static_field(default="ude")
    start: str = static_field(default="zero")
    t_final: float = static_field(default=16.0)
    dt: float = static_field(default=1e-4)
    record_every: int = static_field(default=10)

    @property
    def x0(self) -> jax.Array:
        """Initial end-effector position (m,) [m]."""
        return forward_kinematics(self.arm, self.q0)

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps in the horizon."""
        return int(round(self.t_final / self.dt))

    @property
    def n_records(self) -> int:
        """Number of recorded samples, the initial state included."""
        return self.n_steps // self.record_every + 1

    def replace(self, **changes) -> "Scenario":
        """A copy with fields changed.

        Besides the fields, ``x0=(x1, x2)`` [m] sets q0 by inverse kinematics on
        the elbow branch of the current pose (Table I's ``Arm`` only), and
        ``xdot0`` [m/s] sets qdot0 through the Jacobian (a square one). ``x0``
        is applied after every other change, so a new arm is used for it.
        """
        x0 = changes.pop("x0", None)
        xdot0 = changes.pop("xdot0", None)
        names = {f.name for f in dataclasses.fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise ValueError(
                f"Scenario: unknown field(s) {sorted(unknown)}; fields are {sorted(names)} "
                "plus x0 and xdot0"
            )
        # Plain numbers given for a leaf become arrays, as in every
        # pytree_dataclass.replace; static fields (t_final, dt, ...) stay numbers.
        leaves = {f.name for f in dataclasses.fields(self) if not f.metadata.get("static")}
        changes = {
            k: as_float(v) if k in leaves and is_plain_number(v) else v for k, v in changes.items()
        }
        new = dataclasses.replace(self, **changes)
        if x0 is not None:
            new = dataclasses.replace(new, q0=_initial_joints(new.arm, _as_numbers(x0, "Scenario.x0"), new.q0))
        if xdot0 is not None:
            xdot0 = _as_numbers(xdot0, "Scenario.xdot0")
            if xdot0.shape != (new.arm.task_dim,):
                raise ValueError(f"Scenario.xdot0: expected shape ({new.arm.task_dim},), got {xdot0.shape}")
            check_finite_leaves(xdot0, "Scenario.xdot0")
            J = jacobian(new.arm, new.q0)
            if J.shape[0] != J.shape[1]:
                raise ValueError(
                    f"Scenario.xdot0: needs a square Jacobian to solve for qdot0, but Scenario.arm "
                    f"({type(new.arm).__name__}) has J of shape {J.shape}; give qdot0")
            new = dataclasses.replace(new, qdot0=jnp.linalg.solve(J, xdot0))
        return new

    def astype(self, dtype) -> "Scenario":
        """The same scenario with every floating leaf cast to ``dtype``.

        ``scenario.astype(jnp.float32)`` gives a float32 rollout even with
        x64 enabled.
        """
        def cast(leaf):
            leaf = jnp.asarray(leaf)
            if not jnp.issubdtype(leaf.dtype, jnp.floating) or leaf.dtype == dtype:
                return leaf  # the same object, so batches still see it shared
            return leaf.astype(dtype)

        return jax.tree_util.tree_map(cast, self)


def _initial_joints(arm, x0, q_branch):
    if not isinstance(arm, Arm):
        raise ValueError(
            f"Scenario.x0: the start is set by the inverse kinematics of Table I's Arm, and "
            f"Scenario.arm is a {type(arm).__name__}; give q0 instead")
    if x0.shape != (2,):
        raise ValueError(f"Scenario.x0: expected shape (2,), got {x0.shape}")
    check_finite_leaves(x0, "Scenario.x0")
    if is_concrete(arm, x0):
        _check_reachable(arm, np.asarray(x0)[None], "Scenario.x0")
    # Same elbow branch as the pose it replaces (q2 <= 0 for the paper's pose).
    elbow = jnp.where(q_branch[1] > 0, 1.0, -1.0)
    return inverse_kinematics(arm, x0, elbow)


def _check_reachable(arm, points: np.ndarray, where: str, times=None):
    inner, outer = (float(v) for v in reach(arm))
    r = np.linalg.norm(points, axis=-1)
    bad = (r < inner) | (r > outer)
    if np.any(bad):
        i = int(np.argmax(bad))
        when = f" at t = {times[i]:.4g} s" if times is not None else ""
        raise ValueError(
            f"{where}: point {np.round(points[i], 6).tolist()}{when} is {r[i]:.6g} m from the "
            f"shoulder, outside the arm's reach [{inner:.6g}, {outer:.6g}] m"
        )


def paper_scenario(**overrides) -> Scenario:
    """Section IV-B's setup, with any field changed by keyword.

    Defaults: Table I arm from q(0) = (π/2, -π/2), i.e. x(0) = (0.8, 1.0) m at
    rest; the circle (28); the wall x1 = 1.16 m (k_w = 1000 N/m, b_w = 1 N s/m,
    frictionless); first-order filter T = 0.01 s; M_x0 = diag(0.15, 0.15);
    schedules (29)–(31); full-state law (16); every controller state zero at
    t = 0 (``start="zero"``); 16 s at dt = 1e-4 s, recorded every 10 steps
    (1 ms). ``controller="computed_torque"`` swaps in the
    model-based baseline, whose nominal model is ``model`` (Table I).

    Example: ``paper_scenario(Kd=constant(10.0), filter=butterworth(0.001),
    feedback="output", x0=(0.9, 0.6))``.
    """
    w = jnp.pi / 2
    base = Scenario(
        arm=table1_arm(),
        wall=paper_wall(),
        reference=circle(),
        filter=first_order(0.01),
        Mx0=as_float([0.15, 0.15]),
        Md=sinusoid(0.0005, w, 0.001),  # (29)
        Cd=sinusoid(0.5, w, 1.0),  # (30)
        Kd=sinusoid(10.0, w, 20.0),  # (31)
        q0=as_float([np.pi / 2, -np.pi / 2]),
        qdot0=as_float([0.0, 0.0]),
        tau_d=as_float(1e-4),
        model=table1_arm(),
    )
    scenario = base.replace(**overrides)
    check_scenario(scenario, numeric=False)
    return scenario


# --------------------------------------------------------------------- checks


def _shape_of(leaf):
    return tuple(jnp.shape(leaf))


def _check_numbers(value, where: str) -> None:
    """Refuse a field that should hold numbers but holds None, a string or
    another object (a tracer is numbers)."""
    if isinstance(value, jax.core.Tracer):
        return
    if value is None or isinstance(value, (str, bytes)) or not np.issubdtype(np.asarray(value).dtype, np.number):
        raise ValueError(f"{where}: expected numbers, got {value!r:.60}")


def _as_numbers(value, where: str):
    """``value`` as a float array, or a ValueError naming ``where``."""
    if isinstance(value, (str, bytes)) or value is None:
        raise ValueError(f"{where}: expected numbers, got {value!r:.60}")
    try:
        return as_float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: expected numbers, got {value!r:.60}") from err


def check_scenario(s: Scenario, numeric: bool = True) -> None:
    """Raise ValueError, naming the field, for a scenario that cannot run.

    Shapes and static settings are always checked. With ``numeric=True`` and
    concrete values, so are the values: positive masses, schedules that
    stay above 0 over the horizon, a stable strictly proper filter, a reachable
    reference, and for ``start="rest"`` a controller whose non-integrating
    modes are all stable. Under jit/vmap/grad the value checks are skipped;
    the rollout's ``diverged`` flag covers them there (a rest start with an
    unstable controller mode starts from NaN, see ``StateSpace.rest_state``).
    The step-size check lives in ``check_step_size``.
    """
    _check_structure(s)
    if numeric and is_concrete(s):
        _check_values(s)


# What ``Plant`` asks of an arm (see ``plant.Plant``).
PLANT_INTERFACE = ("n_joints", "task_dim", "forward_kinematics", "jacobian", "mass_matrix",
                   "bias_torque", "forward_dynamics")


def _check_plant(s: Scenario) -> None:
    """Scenario.arm is a Plant with a task space of 2 or 3 axes, whose
    methods give the shapes the rollout expects.
    Table I's Arm passes as it is: its fields are checked with the wall's and the model's."""
    arm = s.arm
    if isinstance(arm, Arm):
        return
    name = type(arm).__name__
    missing = [n for n in PLANT_INTERFACE if not hasattr(arm, n)]
    if missing or not isinstance(arm, Plant):
        why = f"lacks {', '.join(missing)}" if missing else "does not subclass it"
        raise ValueError(
            f"Scenario.arm: expected a Plant (udejax.plant.Plant, with {', '.join(PLANT_INTERFACE)}), "
            f"got a {name}, which {why}")
    n, m = arm.n_joints, arm.task_dim
    if not (isinstance(n, int) and isinstance(m, int) and n >= 1):
        raise ValueError(f"Scenario.arm: n_joints and task_dim must be static ints, got {n!r} and {m!r}")
    if m not in (2, 3):
        raise ValueError(f"Scenario.arm: task_dim must be 2 or 3, got {m}")
    dtype = jnp.result_type(s.q0)
    # Tracing an arm's methods can take seconds (an MJX arm's are thousands
    # of operations), and every scenario built from the same arm would trace
    # them again: a structure whose shapes passed once passes.
    leaves, treedef = jax.tree_util.tree_flatten(arm)
    key = (treedef, tuple((jnp.shape(v), jnp.result_type(v)) for v in leaves), dtype)
    if key in _CHECKED_PLANTS:
        return
    q = jax.ShapeDtypeStruct((n,), dtype)
    calls = (("forward_kinematics", (q,), (m,)), ("jacobian", (q,), (m, n)),
             ("mass_matrix", (q,), (n, n)), ("bias_torque", (q, q), (n,)))
    for method, args, want in calls:
        try:
            got = jax.eval_shape(lambda a, *v: getattr(a, method)(*v), arm, *args).shape  # noqa: B023
        except (NotImplementedError, AttributeError, TypeError) as err:
            raise ValueError(f"Scenario.arm: {name}.{method} fails on q: ({n},): {err}") from err
        if tuple(got) != want:
            raise ValueError(f"Scenario.arm: {name}.{method} returns shape {tuple(got)}, expected {want}")
    _CHECKED_PLANTS.add(key)


# The structures (treedef, leaf shapes and dtypes, q's dtype) of arms whose
# methods gave the right shapes.
_CHECKED_PLANTS: set = set()


def _check_surface(wall, m: int) -> None:
    """The wall is a Wall (the plane only) or a HalfSpace of the task space's dimension."""
    if isinstance(wall, HalfSpace):
        if _shape_of(wall.normal) != (m,):
            raise ValueError(f"Scenario.wall.normal: expected shape ({m},) for the arm's task space, got "
                             f"{_shape_of(wall.normal)}")
    elif not isinstance(wall, Wall):
        raise ValueError(f"Scenario.wall: expected a Wall or a HalfSpace, got {type(wall).__name__}")
    elif m != 2:
        raise ValueError(f"Scenario.wall: the paper's Wall is a line of the plane; a task space of {m} axes "
                         f"needs a HalfSpace (udejax.plant.half_space(normal, offset, ...))")


def _check_posture(s: Scenario) -> None:
    """A posture exactly for a redundant arm, with the arm's joint count."""
    n, m = s.arm.n_joints, s.arm.task_dim
    if s.posture is None:
        if n > m:
            raise ValueError(
                f"Scenario.posture: the arm has {n} joints for {m} task axes, and its self-motion in the "
                f"null space of J would drift; give one, e.g. posture=udejax.controller.posture(q0)")
        return
    if not isinstance(s.posture, Posture):
        raise ValueError(f"Scenario.posture: expected a Posture or None, got {type(s.posture).__name__}")
    if n <= m:
        raise ValueError(f"Scenario.posture: the arm has {n} joints for {m} task axes, so J has no null space; "
                         f"use posture=None")
    if _shape_of(s.posture.rest) != (n,):
        raise ValueError(f"Scenario.posture.rest: expected shape ({n},), got {_shape_of(s.posture.rest)}")
    for name in ("stiffness", "damping"):
        if _shape_of(getattr(s.posture, name)) not in ((), (n,)):
            raise ValueError(f"Scenario.posture.{name}: expected a scalar or shape ({n},), got "
                             f"{_shape_of(getattr(s.posture, name))}")


def _check_structure(s: Scenario) -> None:
    _check_plant(s)
    m = s.arm.task_dim
    if not isinstance(s.filter, Filter):
        raise ValueError(f"Scenario.filter: expected a Filter, got {type(s.filter).__name__}")
    for name in ("Md", "Cd", "Kd"):
        sched = getattr(s, name)
        if not isinstance(sched, Schedule):
            raise ValueError(
                f"Scenario.{name}: expected a schedule (constant, sinusoid, ...), "
                f"got {type(sched).__name__}"
            )
        shape = sched.shape
        if shape not in ((), (m,)):
            raise ValueError(
                f"Scenario.{name}: the simulation takes scalar or per-axis ({m},) schedules, got "
                f"values of shape {shape}"
            )
    for name in ("Mx0", "q0", "qdot0", "tau_d"):
        _check_numbers(getattr(s, name), f"Scenario.{name}")
    for name in ("feedback", "controller", "start"):
        if not isinstance(getattr(s, name), str):
            raise ValueError(f"Scenario.{name}: expected a string, got {type(getattr(s, name)).__name__}")
    if not callable(s.reference):
        raise ValueError("Scenario.reference: expected a callable x_d(t) (udejax.schedules.circle(...), "
                         f"say), got {type(s.reference).__name__}")
    joints = (s.arm.n_joints,)
    for name in ("q0", "qdot0"):
        if _shape_of(getattr(s, name)) != joints:
            raise ValueError(f"Scenario.{name}: expected shape {joints}, got {_shape_of(getattr(s, name))}")
    if _shape_of(s.Mx0) not in ((), (m,)):
        raise ValueError(f"Scenario.Mx0: expected shape () or ({m},), got {_shape_of(s.Mx0)}")
    if _shape_of(s.tau_d) != ():
        raise ValueError(f"Scenario.tau_d: expected a scalar, got shape {_shape_of(s.tau_d)}")
    if not isinstance(s.model, Plant):
        raise ValueError(f"Scenario.model: expected a Plant (an Arm, an MjcfArm, ...), got {type(s.model).__name__}")
    if s.controller == "computed_torque" and (s.model.n_joints, s.model.task_dim) != (s.arm.n_joints, m):
        raise ValueError(
            f"Scenario.model: the computed-torque baseline evaluates its model at the arm's joint state, "
            f"but the model has {s.model.n_joints} joints and {s.model.task_dim} task axes and the arm "
            f"{s.arm.n_joints} and {m}")
    _check_surface(s.wall, m)
    _check_posture(s)
    # Another Plant's fields are its own; its methods' shapes are checked above.
    groups = [g for g in ("arm", "wall", "model") if g == "wall" or isinstance(getattr(s, g), Arm)]
    for group in groups:
        for f in dataclasses.fields(getattr(s, group)):
            want = (2,) if f.name == "friction" and group != "wall" else ()
            if group == "wall" and f.name == "normal":
                want = (m,)
            if _shape_of(getattr(getattr(s, group), f.name)) != want:
                raise ValueError(
                    f"Scenario.{group}.{f.name}: expected "
                    f"{f'shape {want}' if want else 'a scalar'}, got shape "
                    f"{_shape_of(getattr(getattr(s, group), f.name))}"
                )
    ref_shape = jax.eval_shape(s.reference, jnp.zeros(())).shape
    if ref_shape != (m,):
        raise ValueError(f"Scenario.reference: must return shape ({m},) (the arm's task space), returns {ref_shape}")
    if s.feedback not in FEEDBACK_MODES:
        raise ValueError(f"Scenario.feedback: must be one of {FEEDBACK_MODES}, got {s.feedback!r}")
    if s.controller not in CONTROLLERS:
        raise ValueError(f"Scenario.controller: must be one of {CONTROLLERS}, got {s.controller!r}")
    if s.controller == "computed_torque" and s.feedback != "full":
        raise ValueError(
            "Scenario.feedback: the computed-torque baseline measures the full state; "
            f"feedback must be 'full', got {s.feedback!r}"
        )
    if s.sampling is not None:
        _check_sampling_structure(s)
    if s.start not in START_MODES:
        raise ValueError(f"Scenario.start: must be one of {START_MODES}, got {s.start!r}")
    if s.feedback == "output" and s.filter.relative_degree < 2:
        raise ValueError(
            "Scenario.filter: output feedback (17) needs a filter of relative degree >= 2 "
            f"(so that s²G_f/(1 - G_f) is proper); this one has {s.filter.relative_degree}. "
            "Use butterworth(T1), for example"
        )
    if isinstance(s.t_final, bool) or not (isinstance(s.t_final, (int, float)) and 0 < s.t_final < float("inf")):
        raise ValueError(f"Scenario.t_final: must be a finite number > 0 [s], got {s.t_final!r}")
    if isinstance(s.dt, bool) or not (isinstance(s.dt, (int, float)) and 0 < s.dt <= s.t_final):
        raise ValueError(f"Scenario.dt: must be a number in (0, t_final], got {s.dt!r}")
    _check_step_count(s)  # before n_steps: t_final / dt may be too large to round
    if abs(s.n_steps * s.dt - s.t_final) > 1e-9 * s.t_final:
        raise ValueError(
            f"Scenario.dt: t_final = {s.t_final} is not a whole number of steps dt = {s.dt}"
        )
    if isinstance(s.record_every, bool) or not (isinstance(s.record_every, int) and s.record_every >= 1):
        raise ValueError(f"Scenario.record_every: must be an int >= 1, got {s.record_every!r}")
    if s.n_steps % s.record_every:
        raise ValueError(
            f"Scenario.record_every: must divide the step count {s.n_steps}, got {s.record_every}"
        )
    _check_size(s)


def _sample_bytes(s: Scenario) -> int:
    """A lower bound on the memory [bytes] of one sample of ``s``'s
    Trajectory: t, q, qdot, tau (n_joints each) and x, xdot, xd, xd_dot, e,
    f, F (m each), in the scenario's float type; z adds the controller's
    states."""
    n, m = int(s.arm.n_joints), int(s.arm.task_dim)
    return (1 + 3 * n + 7 * m) * jnp.dtype(jnp.result_type(s.q0)).itemsize


def _gb(size: float) -> str:
    return f"{size / 1e9:.3g} GB"


def _check_step_count(s: Scenario) -> None:
    """Refuse a horizon of more than MAX_STEPS steps, naming the limit and
    what its record would take: checked before anything is traced, so that
    a slip in dt cannot hang, and in floats, which an inf count fits."""
    steps = s.t_final / s.dt
    if steps > MAX_STEPS:
        every = s.record_every if isinstance(s.record_every, int) and s.record_every >= 1 else 1
        raise ValueError(
            f"Scenario.dt: t_final / dt = {s.t_final:g} s / {s.dt:g} s is {steps:.3g} RK4 steps, "
            f"beyond the limit of {MAX_STEPS:.0e} steps (its record alone would take at least "
            f"{_gb(steps / every * _sample_bytes(s))}); use a larger dt or a shorter t_final")


def _check_size(s: Scenario) -> None:
    """Refuse a record of more than MAX_RECORD_BYTES, naming the limit and
    what it would take, before anything is traced."""
    need = s.n_records * _sample_bytes(s)
    if need > MAX_RECORD_BYTES:
        raise ValueError(
            f"Scenario.record_every: {s.n_records} samples (every {s.record_every} of "
            f"{s.n_steps} steps) would take at least {_gb(need)}, beyond the limit of "
            f"{_gb(MAX_RECORD_BYTES)} per rollout; record less often (a larger record_every)")


def _check_rest_start(s: Scenario, modes: np.ndarray | None = None) -> None:
    """Refuse start="rest" when a non-integrating controller mode has Re >= 0.

    The rest start puts those modes at the equilibrium of constant inputs,
    the state a constant history from t = -inf would leave them in; an
    unstable or marginal mode has no such history, and starting there puts
    the arm on a diverging branch (literal (33): D - N = s² - 0.033).
    ``modes``: those of ``s``'s controller [1/s], if already computed.
    """
    if modes is None:
        modes = ude_blocks(s.filter, s.feedback, s.tau_d).non_integrating_modes()
    # A mode on the imaginary axis comes out of eigvals with Re ~ ±1e-17:
    # count it as marginal (Re = 0), as the traced Routh test does.
    tol = 1e-9 * (1.0 + np.abs(modes))
    bad = modes[modes.real >= -tol]
    if bad.size == 0:
        return
    lam = bad[np.argmax(bad.real)]
    lam = complex(0.0 if abs(lam.real) < 1e-9 * (1 + abs(lam)) else lam.real, lam.imag)
    num, den = np.asarray(s.filter.num), np.asarray(s.filter.den)
    # The form of (33): (T2 s + c)/(s² + T2 s + 0.25π²), for which exact=True
    # gives unit DC gain and integrators in place of the bad mode.
    is_33 = (num.shape == (2,) and den.shape == (3,) and den[0] == 1.0 and num[0] == den[1]
             and np.isclose(den[2], 0.25 * np.pi**2, rtol=1e-12))
    instead = 'start="zero"' + (
        f", or internal_model({num[0]:g}, exact=True), whose controller has integrators instead"
        if is_33 else "")
    raise ValueError(
        f'Scenario.start: start="rest" needs every non-integrating controller mode stable, but '
        f"this filter's controller (roots of D - N other than s = 0) has a mode at "
        f"s = {lam.real:.6g}{lam.imag:+.6g}j 1/s (Re >= 0), which no input history brings to "
        f"rest. Use {instead}"
    )


_ARM_RULES = dict(m1=">0", m2=">0", l1=">0", l2=">0", I1=">0", I2=">0", g=">=0", payload=">=0")
_WALL_RULES = dict(position="any", stiffness=">=0", damping=">=0", friction=">=0", slip_velocity=">0")


def _rules(group: str, rules: dict):
    def check(s: Scenario) -> None:
        obj = getattr(s, group)
        if group in ("arm", "model") and not isinstance(obj, Arm):
            return  # Table I's rules, for the Arm's fields; another Plant has its own
        if isinstance(obj, HalfSpace):
            # The half-space's offset in place of the wall's position, and a unit normal.
            named = {("offset" if k == "position" else k): r for k, r in rules.items()}
            size = float(jnp.linalg.norm(obj.normal))
            if not abs(size - 1.0) <= 1e-9:
                raise ValueError(f"Scenario.{group}.normal: must be a unit vector, has length {size} "
                                 f"(udejax.plant.half_space scales it)")
        else:
            named = rules
        for name, rule in named.items():
            v = float(getattr(obj, name))
            ok = np.isfinite(v) and (rule == "any" or (v > 0 if rule == ">0" else v >= 0))
            if not ok:
                raise ValueError(f"Scenario.{group}.{name}: must be finite and {rule}, got {v}")

    return check


def _joint_friction(group: str):
    def check(s: Scenario) -> None:
        if not isinstance(getattr(s, group), Arm):
            return  # joint friction is an Arm field; another Plant folds it in its bias torque
        b = np.asarray(getattr(s, group).friction)
        if not np.all(np.isfinite(b) & (b >= 0)):
            raise ValueError(f"Scenario.{group}.friction: joint friction must be finite and >= 0, "
                             f"got {b.tolist()}")

    return check


def _whole(ratio: float) -> bool:
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, abs(ratio))


def _check_sampling_structure(s) -> None:
    """Static checks of ``s.sampling`` (shapes, rates as whole numbers of
    steps); ValueError naming the field."""
    smp = s.sampling
    if not isinstance(smp, Sampling):
        raise ValueError("Scenario.sampling: expected None or a Sampling "
                         "(udejax.controller.sampled_control(...)), "
                         f"got {type(smp).__name__}")
    for name in ("noise_x", "noise_xdot", "noise_f"):
        if jnp.shape(getattr(smp, name)) != ():
            raise ValueError(f"Scenario.sampling.{name}: expected a scalar, got shape "
                             f"{jnp.shape(getattr(smp, name))}")
    n = s.arm.n_joints
    if jnp.shape(smp.torque_limit) not in ((), (n,)):
        raise ValueError(f"Scenario.sampling.torque_limit: expected a scalar or shape ({n},), one per "
                         f"joint, got {jnp.shape(smp.torque_limit)}")
    if jnp.shape(smp.key) != (2,) or jnp.asarray(smp.key).dtype != jnp.uint32:
        raise ValueError("Scenario.sampling.key: expected a jax.random.PRNGKey, shape (2,) uint32")
    if not (isinstance(smp.period, float) and math.isfinite(smp.period) and smp.period > 0):
        raise ValueError(f"Scenario.sampling.period: must be a finite number > 0 [s], got {smp.period!r}")
    if not (isinstance(smp.delay, float) and math.isfinite(smp.delay)):
        raise ValueError(f"Scenario.sampling.delay: must be a finite number >= 0 [s], got {smp.delay!r}")
    if not _whole(smp.period / s.dt) or round(smp.period / s.dt) < 1:
        raise ValueError(f"Scenario.sampling.period: {smp.period:g} s is not a whole number of "
                         f"plant steps dt = {s.dt:g} s")
    if not (smp.delay >= 0 and _whole(smp.delay / smp.period)):
        raise ValueError(f"Scenario.sampling.delay: {smp.delay:g} s is not a whole number (>= 0) "
                         f"of controller samples of {smp.period:g} s")
    if not _whole(s.record_every * s.dt / smp.period):
        raise ValueError(f"Scenario.record_every: the record interval {s.record_every * s.dt:g} s "
                         f"must be a whole number of controller periods {smp.period:g} s")


def _check_sampling_values(s) -> None:
    """Value checks of ``s.sampling`` (concrete inputs only)."""
    smp = s.sampling
    for name in ("noise_x", "noise_xdot", "noise_f"):
        v = float(getattr(smp, name))
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"Scenario.sampling.{name}: must be finite and >= 0, got {v}")
    lim = np.asarray(smp.torque_limit, dtype=float)
    if not np.all(lim > 0):
        raise ValueError(f"Scenario.sampling.torque_limit: must be > 0 (inf: none), got {lim.tolist()}")
    if s.controller == "ude":
        rate = 2 * math.pi / smp.period
        band = filter_bandwidth(s.filter)
        if rate <= band:
            raise ValueError(
                f"Scenario.sampling.period: the controller rate 2π/period = {rate:.4g} rad/s is below "
                f"the filter bandwidth {band:.4g} rad/s (G_f's fastest pole); sample faster"
            )


def _check_sampling(s: Scenario) -> None:
    if s.sampling is not None:
        _check_sampling_values(s)


def _check_nominal_and_initial(s: Scenario) -> None:
    mx0 = np.asarray(s.Mx0)
    if not np.all(np.isfinite(mx0) & (mx0 > 0)):
        raise ValueError(f"Scenario.Mx0: nominal inertia must be > 0, got {mx0.tolist()}")
    if s.feedback == "output" and not (np.isfinite(float(s.tau_d)) and float(s.tau_d) > 0):
        raise ValueError(f"Scenario.tau_d: must be finite and > 0 [s], got {float(s.tau_d)}")
    check_finite_leaves(s.q0, "Scenario.q0")
    check_finite_leaves(s.qdot0, "Scenario.qdot0")


def _check_filter_values(s: Scenario) -> None:
    check_filter(s.filter, "Scenario.filter")


def _check_start(s: Scenario, modes: np.ndarray | None = None) -> None:
    if s.start == "rest" and s.controller == "ude":
        _check_rest_start(s, modes)


def _check_resolved(where: str, period: float, s: Scenario) -> None:
    """Refuse a schedule or reference whose fastest period [s] spans fewer
    than MIN_STEPS_PER_PERIOD steps, and warn when it spans fewer than two
    record intervals (the rollout is right; its samples alias)."""
    if not np.isfinite(period):
        return
    if period < MIN_STEPS_PER_PERIOD * s.dt:
        raise ValueError(
            f"{where}: varies with a period of {period:.3g} s, {period / s.dt:.3g} steps of dt = "
            f"{s.dt:g} s; a rollout resolves no fewer than {MIN_STEPS_PER_PERIOD} steps a period. "
            "Use a smaller dt or a slower schedule")
    interval = s.record_every * s.dt
    if period < 2 * interval:
        warnings.warn(
            f"{where}: varies with a period of {period:.3g} s, under two record intervals "
            f"(record_every · dt = {interval:g} s): the rollout follows it, but the Trajectory's "
            "samples alias it; lower record_every to see it",
            RuntimeWarning, stacklevel=_caller_level())


def _caller_level() -> int:
    """``warnings.warn``'s stacklevel that points at the first frame outside
    udejax: the user's call, however deep the checks run."""
    package = os.path.dirname(os.path.abspath(__file__))
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def _check_schedule(name: str):
    def check(s: Scenario) -> None:
        schedule = getattr(s, name)
        check_finite_leaves(schedule, f"Scenario.{name}")
        low, t_at = schedule.minimum(s.t_final)
        if not np.isfinite(low):
            raise ValueError(f"Scenario.{name}: the schedule is not finite: {low} at t = {t_at:.4g} s")
        if not low > 0:
            raise ValueError(
                f"Scenario.{name}: the schedule must stay > 0, but reaches {low:.6g} at "
                f"t = {t_at:.4g} s"
            )
        _check_resolved(f"Scenario.{name}", schedule.fastest_period(), s)

    return check


def _reference_times(s: Scenario) -> np.ndarray:
    """(2001,) times [s] at which the reference must be within reach."""
    return np.linspace(0.0, s.t_final, 2001)


def _reference_points(s: Scenario) -> np.ndarray:
    """(2001, 2) [m]: the reference at ``_reference_times``."""
    return np.asarray(jax.vmap(s.reference)(jnp.asarray(_reference_times(s))))


def _check_reference(s: Scenario, points: np.ndarray | None = None) -> None:
    """``points``: ``_reference_points(s)``, if already computed.

    The reach is the Arm's annulus; another Plant states no reach, and a
    reference beyond it shows as the rollout's tracking error instead.
    """
    check_finite_leaves(s.reference, "Scenario.reference")
    frequency = getattr(s.reference, "frequency", None)
    if frequency is not None:
        w = float(np.max(np.abs(np.asarray(frequency))))
        _check_resolved("Scenario.reference.frequency", 2 * np.pi / w if w > 0 else np.inf, s)
    pts = _reference_points(s) if points is None else points
    bad = ~np.all(np.isfinite(pts), axis=-1)
    if np.any(bad):
        t = _reference_times(s)[int(np.argmax(bad))]
        raise ValueError(f"Scenario.reference: x_d(t) is not finite at t = {t:.4g} s")
    if not isinstance(s.arm, Arm):
        return
    _check_reachable(s.arm, pts, "Scenario.reference", _reference_times(s))


# The value checks in the order they run, each with the leaves it reads (a
# field, or a dotted part of one; static settings are shared by a batch):
# a batch runs each once per distinct value of those (``first_failing_member``),
# so a leaf missing here would let a bad member through.
_VALUE_CHECKS = (
    (tuple(f"arm.{name}" for name in _ARM_RULES), _rules("arm", _ARM_RULES)),
    (tuple(f"model.{name}" for name in _ARM_RULES), _rules("model", _ARM_RULES)),
    (("wall",), _rules("wall", _WALL_RULES)),
    (("arm.friction",), _joint_friction("arm")),
    (("model.friction",), _joint_friction("model")),
    (("sampling", "filter"), _check_sampling),
    (("Mx0", "tau_d", "q0", "qdot0"), _check_nominal_and_initial),
    (("filter",), _check_filter_values),
    (("filter", "tau_d"), _check_start),
    (("Md",), _check_schedule("Md")),
    (("Cd",), _check_schedule("Cd")),
    (("Kd",), _check_schedule("Kd")),
    (("reference", "arm.l1", "arm.l2"), _check_reference),
)


def _check_values(s: Scenario) -> None:
    for _, check in _VALUE_CHECKS:
        check(s)


# ------------------------------------------------------------ batched checks


def _reads(path: str, reads: tuple) -> bool:
    """Whether the leaf at ``path`` (``jax.tree_util.keystr``: ".arm.l1")
    is among ``reads`` ("arm" or "arm.l1")."""
    return any(path == f".{r}" or path.startswith(f".{r}.") for r in reads)


def _distinct(columns: list, size: int):
    """``(first, group)``: the first member of each distinct value of
    ``columns`` (each ``(B, ...)``), ascending, and for each of the B
    members the index of its value in ``first``. Values are told apart
    bitwise."""
    if not columns:
        return np.zeros(1, int), np.zeros(size, int)
    key = np.concatenate(
        [np.ascontiguousarray(c).reshape(size, -1).view(np.uint8) for c in columns], axis=1)
    key = np.ascontiguousarray(key).view(np.dtype((np.void, key.shape[1]))).reshape(size)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[inverse.reshape(size)]


def first_failing_member(batch: Scenario, batched, stop: int | None = None):
    """The lowest-index member of a ``share_scenarios`` batch, among the
    first ``stop`` (all by default), that ``check_scenario``'s value checks
    refuse: ``(i, error)``, the ValueError they raise for member i alone,
    or None. When no leaf is batched, member 0 stands for all.

    Shapes and static settings are not checked here (the members share
    them). Each value check runs once per distinct value of the leaves it
    reads, on the first member that has it, in ``check_scenario``'s order;
    the reference and the rest start's controller modes are evaluated for
    every distinct value in one call (``_BATCHED_PARTS``).
    """
    with_paths, treedef = jax.tree_util.tree_flatten_with_path(batch)
    paths = [jax.tree_util.keystr(p) for p, _ in with_paths]
    flags = jax.tree_util.tree_leaves(batched)
    # Batched leaves as numpy rows: a member is rebuilt for each value checked.
    leaves = [np.asarray(v) if f else v for (_, v), f in zip(with_paths, flags)]
    size = next((v.shape[0] for v, f in zip(leaves, flags) if f), 1)
    stop = size if stop is None else min(stop, size)

    def member(i):
        return jax.tree_util.tree_unflatten(
            treedef, [v[i] if f else v for v, f in zip(leaves, flags)])

    def distinct(reads):
        return _distinct([v for v, f, p in zip(leaves, flags, paths) if f and _reads(p, reads)],
                         size)

    found = None
    for reads, check in _VALUE_CHECKS:
        first, _ = distinct(reads)
        first = first[first < (stop if found is None else found[0])]
        if not first.size:
            continue
        args = lambda i: ()  # noqa: E731
        if check in _BATCHED_PARTS:
            part_reads, evaluate = _BATCHED_PARTS[check]
            args = evaluate(batch, batched, member, *distinct(part_reads))
        for i in first.tolist():
            try:
                check(member(i), *args(i))
            except ValueError as err:
                found = (i, err)
                break
    return found


def _reference_part(batch, batched, member, first, group):
    """For member i, ``(points,)``: its ``_reference_points``. They are
    evaluated for every distinct reference, members ``first: (G,)``, in
    one call; ``group: (B,)``: which of them each member has."""
    if first.size == 1:
        points = _reference_points(member(int(first[0])))[None]
    else:
        refs = jax.tree_util.tree_map(lambda v, b: v[first] if b else v, batch.reference,
                                      batched.reference)
        axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched.reference)
        ts = jnp.asarray(_reference_times(batch))
        points = np.asarray(jax.vmap(lambda r: jax.vmap(r)(ts), in_axes=(axes,))(refs))
    return lambda i: (points[group[i]],)


def _rest_part(batch, batched, member, first, group):
    """For member i, ``(modes,)``: its controller's non-integrating modes,
    realized for every distinct (filter, tau_d), members ``first``, in one
    call; ``(None,)`` when the start needs none."""
    if batch.start != "rest" or batch.controller != "ude":
        return lambda i: (None,)
    if first.size == 1:
        rep = member(int(first[0]))
        modes = ude_blocks(rep.filter, rep.feedback, rep.tau_d).non_integrating_modes()[None]
    else:
        pick = lambda v, b: v[first] if b else v  # noqa: E731
        filters = jax.tree_util.tree_map(pick, batch.filter, batched.filter)
        tau_d = pick(batch.tau_d, batched.tau_d)
        axes = jax.tree_util.tree_map(lambda b: 0 if b else None, (batched.filter, batched.tau_d))
        blocks = jax.vmap(lambda f, t: ude_blocks(f, batch.feedback, t), in_axes=axes)(filters, tau_d)
        m = blocks.A.shape[-1] - blocks.n_integrators
        modes = np.linalg.eigvals(np.asarray(blocks.A[:, :m, :m], dtype=float))
    return lambda i: (modes[group[i]],)


# The value checks whose costly part, in JAX, is evaluated for a whole batch
# at once: check -> (the leaves that part reads, how to evaluate it).
_BATCHED_PARTS = {
    _check_reference: (("reference",), _reference_part),
    _check_start: (("filter", "tau_d"), _rest_part),
}
