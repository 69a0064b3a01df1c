"""Stability and chatter maps: a 2-D grid of one scenario, one batched rollout.

``filter_map(base, "T", Ts, "kw", kws)`` changes two parameters of ``base``
over a grid, rolls every member out as ONE ``simulate_batch`` call (one
compile, one batch), and measures each with ``contact_chatter`` and
``free_rms_error``. Beside the simulation it evaluates the linearised
contact loop of ``_contact_model`` on the same grid, so a map carries its own
prediction. Arrays are ``(ny, nx)``: rows follow ``y_values``, columns
``x_values``.

Step size: the members are not run through ``check_step_size`` (one
linearisation per member would cost more than the batch). Instead the
linear model's modes, in contact and free, give each member's largest stable
RK4 step, and the map runs at ``base.dt`` unless some member needs less, in
which case dt is divided by the smallest whole number that suffices (the
recording stride grows with it, so samples stay ``base.dt · record_every``
apart). A member that still blows up is flagged in ``diverged``, and its
``rebounds`` and ``ripple`` are inf, never a silent NaN.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float
from .._scenario import Scenario, check_scenario
from ..batch import simulate_batch, stack_scenarios
from ..controller import butterworth, first_order
from ..metrics import MIN_STEADY_TIME, contact_chatter, free_rms_error, noncontact_rms_error
from ..schedules import Constant, Sinusoid
from ._contact_model import contact_pose, contact_stability, contact_times, normal_inertia

# Safety factor on the linear model's RK4 limit, as in check_step_size.
_STEP_SAFETY = 0.8
# The most that a map divides base.dt by before it gives up.
_MAX_REFINE = 16


def _scaled(schedule, value, where):
    """``schedule`` scaled so that its offset (a Sinusoid) or value (a
    Constant) becomes ``value``; the shape in time is kept."""
    if isinstance(schedule, Sinusoid):
        factor = value / schedule.offset
        return schedule.replace(amplitude=schedule.amplitude * factor, offset=schedule.offset * factor)
    if isinstance(schedule, Constant):
        return schedule.replace(value=as_float(value) + 0.0 * schedule.value)
    raise ValueError(f"filter_map: axis {where!r} scales a sinusoid or constant schedule, "
                     f"got {type(schedule).__name__}")


def _normal_mass(base: Scenario) -> float:
    """M_x11 [kg] at the first instant of the reference's pass beyond the wall."""
    return float(normal_inertia(base.arm, contact_pose(base, contact_times(base, 2)[0])))


@dataclasses.dataclass(frozen=True)
class Axis:
    """One axis a map can sweep: its label, unit and how it changes a scenario.

    ``apply(scenario, value, mx11)`` returns the scenario with the parameter
    set to ``value``; ``mx11`` [kg] is the arm's M_x11 at the base
    scenario's first contact, for the axis defined relative to it.
    """

    label: str
    unit: str
    apply: object
    about: str


AXES = {
    "T": Axis("first-order filter T", "s",
              lambda s, v, mx11: s.replace(filter=first_order(v)),
              "G_f = 1/(Ts + 1); bandwidth 1/T [rad/s]"),
    "T1": Axis("Butterworth filter T1", "s",
               lambda s, v, mx11: s.replace(filter=butterworth(v)),
               "G_f = 1/((T1 s)² + √2 T1 s + 1), (32); bandwidth 1/T1 [rad/s]"),
    "kw": Axis("wall stiffness k_w", "N/m",
               lambda s, v, mx11: s.replace(wall=s.wall.replace(stiffness=v)),
               "Kelvin–Voigt spring of the wall"),
    "bw": Axis("wall damping b_w", "N s/m",
               lambda s, v, mx11: s.replace(wall=s.wall.replace(damping=v)),
               "Kelvin–Voigt damper of the wall"),
    "mismatch": Axis("M_x0,1 / M_x11", "-",
                     lambda s, v, mx11: s.replace(Mx0=jnp.broadcast_to(s.Mx0, (2,)).at[0].set(
                         v * mx11)),
                     "nominal inertia along the wall's normal against the arm's true M_x11 "
                     "at first contact; M_x0,2 is kept"),
    "Md": Axis("target inertia M_d (offset)", "kg",
               lambda s, v, mx11: s.replace(Md=_scaled(s.Md, v, "Md")),
               "the offset of M_d(t), its amplitude scaled with it ((29): a = b/2)"),
    "Cd": Axis("target damping C_d (offset)", "N s/m",
               lambda s, v, mx11: s.replace(Cd=_scaled(s.Cd, v, "Cd")),
               "the offset of C_d(t), its amplitude scaled with it"),
    "Kd": Axis("target stiffness K_d (offset)", "N/m",
               lambda s, v, mx11: s.replace(Kd=_scaled(s.Kd, v, "Kd")),
               "the offset of K_d(t), its amplitude scaled with it"),
}
"""The parameters a map can sweep, ``{name: Axis}``: each ``Axis`` has a
``label``, a ``unit`` (a str), ``about`` (a sentence) and ``apply``, which
sets the value on a scenario. "T" [s]: the first-order filter's T; "T1"
[s]: the Butterworth filter's T1, (32); "kw" [N/m] and "bw" [N s/m]: the
wall's stiffness and damping; "mismatch" [-]: M_x0,1 / M_x11, the nominal
inertia along the normal over the arm's true one at first contact; "Md"
[kg], "Cd" [N s/m], "Kd" [N/m]: the offset of a sinusoid (its amplitude
scaled with it) or the value of a constant schedule."""

# Fields of a FilterMap that are (ny, nx) arrays, saved and loaded by name.

@dataclasses.dataclass(frozen=True)
class FilterMap:
    """A chatter and tracking map over two parameters, with the linear prediction.

    x_name, y_name: keys of ``AXES``. x_values (nx,), y_values (ny,): the grid.
    From the simulation, each (ny, nx) (``rms_error`` and ``noncontact_rms``
    (ny, nx, 2), per axis of the paper's plane, where every map runs):
      rebounds, ripple, frequency [Hz], steady_time [s]: ``contact_chatter``
        (inf or NaN where diverged).
      rms_error [m]: ``free_rms_error`` per axis, the tracking error outside
        the contact phases (NaN where diverged). noncontact_rms [m]:
        ``noncontact_rms_error``, which also counts the flights of chatter.
      diverged: bool.
    From the linearised contact loop (``contact_stability``), each (ny, nx):
      stable (bool), growth [1/s], damping [-], mode_frequency [Hz],
      free_growth [1/s], max_step [s]; normal_growth [1/s]: the growth of
      the 1-DOF model along the normal alone.
    times (n_times,) [s]: the instants the linear model is frozen at.
    t_final, dt [s]: the horizon and step of the rollouts.
    seconds [s]: wall time of the batched rollout and its metrics.
    """

    x_name: str
    y_name: str
    x_values: np.ndarray
    y_values: np.ndarray
    rebounds: np.ndarray
    ripple: np.ndarray
    frequency: np.ndarray
    steady_time: np.ndarray
    rms_error: np.ndarray
    noncontact_rms: np.ndarray
    diverged: np.ndarray
    stable: np.ndarray
    growth: np.ndarray
    damping: np.ndarray
    mode_frequency: np.ndarray
    free_growth: np.ndarray
    max_step: np.ndarray
    normal_growth: np.ndarray
    times: np.ndarray
    t_final: float
    dt: float
    seconds: float

    @property
    def shape(self) -> tuple:
        """``(ny, nx)``."""
        return (len(self.y_values), len(self.x_values))

    @property
    def chatters(self) -> np.ndarray:
        """(ny, nx) bool: the simulation re-strikes the wall after the impact
        transient (or diverged)."""
        return self.rebounds > 0

    @property
    def no_contact(self) -> np.ndarray:
        """(ny, nx) bool: the arm does not hold the wall (under
        ``MIN_STEADY_TIME`` of steady contact), although the reference passes
        it, and neither chatters nor diverges: it flails, or glances off the
        wall. With ``chatters`` and ``diverged``: the three ways of not
        settling, each cell in one."""
        return ~self.chatters & (self.steady_time < MIN_STEADY_TIME)

    @property
    def settles(self) -> np.ndarray:
        """(ny, nx) bool: the arm holds the wall and does not re-strike it."""
        return ~self.chatters & ~self.no_contact

    def predicted(self, min_damping: float = 0.0) -> np.ndarray:
        """(ny, nx) bool: the linear model expects the contact to settle.

        The loop must be stable against the wall (``stable``) and off it
        (``free_growth`` < 0: else the arm does not arrive at the wall in a
        state to settle), and the least-damped mode in contact must have a
        damping ratio above ``min_damping``.
        """
        return self.stable & (self.free_growth < 0) & (self.damping > min_damping)

    def agreement(self, min_damping: float = 0.0) -> dict:
        """How often the linear verdict (``predicted``) matches the simulation's.

        The simulation's verdict is ``settles``; chattering, diverging and
        never holding the wall all count as losing the contact. Returns
        counts: ``both_stable`` (settles, predicted to), ``both_unstable``
        (does not settle, predicted not to), ``missed`` (does not settle,
        predicted to), ``false_alarm`` (settles, predicted not to),
        ``chatter``, ``diverged`` and ``no_contact`` (the three ways of not
        settling), and ``match``, the agreeing share.
        """
        bad, pred = ~self.settles, ~self.predicted(min_damping)
        out = dict(both_stable=int(np.sum(~bad & ~pred)), both_unstable=int(np.sum(bad & pred)),
                   missed=int(np.sum(bad & ~pred)), false_alarm=int(np.sum(~bad & pred)),
                   chatter=int(np.sum(self.chatters & ~self.diverged)),
                   diverged=int(np.sum(self.diverged)), no_contact=int(np.sum(self.no_contact)))
        out["match"] = (out["both_stable"] + out["both_unstable"]) / bad.size
        return out

    def save(self, path) -> None:
        """Write the map to ``path`` (.npz)."""
        arrays = {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path) -> "FilterMap":
        """Read a map written by ``save``."""
        with np.load(path) as data:
            kw = {}
            for f in dataclasses.fields(cls):
                v = data[f.name]
                kw[f.name] = v.item() if v.ndim == 0 else v
        for name in ("x_name", "y_name"):
            kw[name] = str(kw[name])
        for name in ("t_final", "dt", "seconds"):
            kw[name] = float(kw[name])
        return cls(**kw)


@jax.jit
def _stability_batch(stacked, times):
    return jax.vmap(lambda s: contact_stability(s, times))(stacked)


@jax.jit
def _measure_batch(traj):
    # noncontact_rms_error of a diverged run would be finite (its NaN samples
    # count as contact), so it is masked here, as summary does.
    bad = traj.diverged[:, None]
    return (jax.vmap(contact_chatter)(traj), jax.vmap(free_rms_error)(traj),
            jnp.where(bad, jnp.nan, jax.vmap(noncontact_rms_error)(traj)))


def map_scenarios(base: Scenario, x_name: str, x_values, y_name: str, y_values) -> list:
    """The members of a map, row-major: ``[s(x_0, y_0), s(x_1, y_0), ...]``.

    Each axis's values are checked once, on ``base`` with that one change
    (``check_scenario``); a bad value raises ValueError naming the axis.
    """
    for name in (x_name, y_name):
        if name not in AXES:
            raise ValueError(f"filter_map: unknown axis {name!r}; axes are {sorted(AXES)}")
    if x_name == y_name:
        raise ValueError(f"filter_map: x and y are both {x_name!r}")
    mx11 = _normal_mass(base) if "mismatch" in (x_name, y_name) else math.nan
    for name, values in ((x_name, x_values), (y_name, y_values)):
        arr = np.asarray(values, float)
        if arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr)):
            raise ValueError(f"filter_map: {name} values must be a non-empty 1-D array of finite "
                             f"numbers, got {values!r}")
        for v in arr:
            try:
                check_scenario(AXES[name].apply(base, float(v), mx11))
            except ValueError as err:
                raise ValueError(f"filter_map: {name} = {v:g}: {err}") from None
    ax, ay = AXES[x_name], AXES[y_name]
    return [ax.apply(ay.apply(base, float(y), mx11), float(x), mx11)
            for y in np.asarray(y_values, float) for x in np.asarray(x_values, float)]


def step_for(base: Scenario, max_step: np.ndarray) -> tuple[float, int]:
    """``(dt, record_every)``: base.dt, or base.dt / k for the smallest whole k
    that keeps every member's step within its RK4 limit."""
    limit = _STEP_SAFETY * float(np.min(max_step))
    k = max(1, math.ceil(base.dt / limit - 1e-12))
    if k > _MAX_REFINE:
        raise ValueError(
            f"filter_map: a member's fastest mode needs dt < {limit:.3g} s, under "
            f"base.dt / {_MAX_REFINE}; narrow the grid or lower base.dt"
        )
    return base.dt / k, base.record_every * k


def filter_map(base: Scenario, x_name: str, x_values, y_name: str, y_values,
               t_final: float = 4.0, n_times: int = 5, dt: float | None = None) -> FilterMap:
    """Sweep ``base`` over ``x_values`` × ``y_values`` of two ``AXES``.

    Every member is rolled out over ``t_final`` [s] in ONE batched
    ``simulate_batch`` call. ``n_times``: how many instants of the
    reference's first pass beyond the wall the linear model is frozen at
    (``contact_times``). ``dt`` [s]: None picks the step from the linear
    model (see the module's docstring); a number is used as given (with
    ``base.record_every``), and a member it cannot integrate comes back
    diverged. Returns a ``FilterMap``.
    """
    base = base.replace(t_final=float(t_final))
    check_scenario(base)
    members = map_scenarios(base, x_name, x_values, y_name, y_values)
    times = contact_times(base, n_times)
    stacked = stack_scenarios(members)
    shape = (len(y_values), len(x_values))

    def grid(a):
        a = np.asarray(a)
        return a.reshape(shape + a.shape[1:])

    lin = jax.tree_util.tree_map(grid, _stability_batch(stacked, jnp.asarray(times)))
    if dt is None:
        dt, stride = step_for(base, lin.max_step)
    else:
        dt, stride = float(dt), base.record_every
    if dt != base.dt:
        members = [s.replace(dt=dt, record_every=stride) for s in members]
        check_scenario(members[0], numeric=False)  # a whole number of steps and strides

    start = time.perf_counter()
    with warnings.catch_warnings():
        # The map records divergence per member; no need to warn as well.
        warnings.filterwarnings("ignore", message=".*diverged", category=RuntimeWarning)
        traj = simulate_batch(members, check=False)
    chatter, rms, rms_f0 = jax.block_until_ready(_measure_batch(traj))
    diverged = grid(traj.diverged)
    seconds = time.perf_counter() - start
    return FilterMap(
        x_name=x_name, y_name=y_name,
        x_values=np.asarray(x_values, float), y_values=np.asarray(y_values, float),
        rebounds=grid(chatter.rebounds), ripple=grid(chatter.ripple),
        frequency=grid(chatter.frequency), steady_time=grid(chatter.steady_time),
        rms_error=grid(rms), noncontact_rms=grid(rms_f0), diverged=diverged,
        stable=lin.stable, growth=lin.growth, damping=lin.damping,
        mode_frequency=lin.frequency, free_growth=lin.free_growth, max_step=lin.max_step,
        normal_growth=lin.normal_growth, times=np.asarray(times), t_final=float(t_final), dt=float(dt),
        seconds=seconds,
    )
