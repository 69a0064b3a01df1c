"""What a tuning problem is: its settings, and the vector θ the optimiser moves.

``TuningProblem`` names the tuned schedules (K_d, C_d or both), their form
(a sinusoid ``a · sin(ω t + φ) + b``, or a C² spline through K knots), the
horizon, the weights, the plants (the nominal one, or N random ones) and the
stability test of the penalty. θ holds, in this order, each tuned
schedule's block, the first-order filter's log T when it is tuned, and log α
(Theorem 1's constant) last. Validity by construction, with no clipping:

    sinusoid:  b = exp(log b),  a = b · sigmoid(s),  ω = exp(log ω)   (b > a > 0, ω > 0)
    spline:    each knot's value = exp(θ_k)                            (> 0 at the knots)
    filter:    T = exp(log T);   α = exp(log α)

``encode_theta`` and ``decode_theta`` map schedules to θ and back;
``scenario_of(theta, problem)`` is the scenario a rollout of θ runs. The
cost of θ is in ``_cost``, the optimiser in ``_search``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._scenario import paper_scenario
from ..controller import first_order
from ..plant import draw_plants, plant_batch
from ..plant.models import scenario
from ..schedules import Sampled, Sinusoid, sampled, sinusoid
from ._names import (
    ARMS,
    CERTIFICATES,
    DEFAULT_TUNE,
    FORCE_METRICS,
    JOINT,
    PARAMETER_INDEX,
    PARAMETERS,
    SINUSOID,
    SINUSOID_BLOCK,
    TARGETS,
    TuningWeights,
    spline_knots,
)

# ---------------------------------------------------------------- problem


@dataclasses.dataclass(frozen=True)
class TuningProblem:
    """Static description of one tuning problem (hashable: a jit static arg).

    ``target``: "Kd", "Cd" or "Kd+Cd" (both, ``JOINT``); ``tune``: names
    from PARAMETERS, tuned on each target schedule; ``horizon``
    [s]; ``weights``; ``force_metric``: "force" (peak |f1| [N]) or
    "deformation" (max wall penetration [m]); ``margin``: the penalty's
    relative margin; ``arm``: "table1", the paper's scenario, or "panda",
    the 7-DOF arm's (``udejax.plant.models.scenario("panda")``: a circle in a
    vertical plane against a compliant half-space, the peak force taken
    along its normal). Theorem 1 is about the target impedance alone, so
    the penalty and the certificate are the same for both.

    ``schedule``: "sinusoid" (the default), or "spline:K": each tuned
    schedule a C² natural spline (``udejax.schedules.sampled``) through K
    knots evenly spaced over the horizon, every knot's value tuned (``tune``
    stays at its default: it names sinusoid parameters).

    ``tune_filter``: also tune the first-order filter's T [s]. Its
    constraint joins the penalty: the least-damped mode of the linearised
    contact loop (``udejax.analysis.contact_stability`` at the nominal
    plant's contact instants) must keep ζ ≥ ``zeta_margin`` (default 0.15:
    every filter-map cell above it settled).

    ``certificate``: which stability test the penalty holds the schedules
    to. "theorem1" (the default): Theorem 1's sufficient conditions, with α
    tuned. "floquet": the exact test of the homogeneous target impedance
    (4) with the horizon's schedules repeated from t = 0 (its monodromy
    over [0, horizon], ``udejax.analysis.monodromy``): the slowest mode
    must decay at ``min_decay_rate`` [1/s] or faster on average. Where the
    schedules' common period divides the horizon this is their Floquet
    test; α is then unused. A Floquet-tuned schedule is stable for (4),
    and not, unless Theorem 1 also says so, certified by Theorem 1.

    Robust tuning: ``plants`` > 0 replaces the nominal plant by that many
    random ones (``udejax.plant.draw_plants(plants, seed)``: masses,
    payload, wall stiffness), rolled out as one batch, and the rollout cost
    becomes the mean over the worst ``cvar`` fraction of them (1: the
    mean over all; 0.25: the mean of the worst quarter, a CVaR).
    """

    target: str = "Kd"
    tune: tuple = DEFAULT_TUNE
    horizon: float = 16.0
    weights: TuningWeights = TuningWeights()
    force_metric: str = "force"
    margin: float = 0.01
    arm: str = "table1"
    plants: int = 0
    cvar: float = 1.0
    seed: int = 0
    schedule: str = SINUSOID
    tune_filter: bool = False
    zeta_margin: float = 0.15
    certificate: str = "theorem1"
    min_decay_rate: float = 1.0

    def __post_init__(self):
        if self.target not in TARGETS + (JOINT,):
            raise ValueError(f"target: must be one of {TARGETS + (JOINT,)}, got {self.target!r}")
        if self.arm not in ARMS:
            raise ValueError(f"arm: must be one of {ARMS}, got {self.arm!r}")
        tune = tuple(self.tune)
        if not tune:
            raise ValueError(f"tune: name at least one of {PARAMETERS}")
        for name in tune:
            if name not in PARAMETERS:
                raise ValueError(f"tune: unknown parameter {name!r}; choose from {PARAMETERS}")
        if len(set(tune)) != len(tune):
            raise ValueError(f"tune: repeated parameter in {tune}")
        object.__setattr__(self, "tune", tuple(sorted(tune, key=PARAMETERS.index)))
        if not (isinstance(self.horizon, (int, float)) and math.isfinite(self.horizon)
                and self.horizon > 0):
            raise ValueError(f"horizon: must be a number > 0 [s], got {self.horizon!r}")
        object.__setattr__(self, "horizon", float(self.horizon))
        for name in ("track", "force", "stab"):
            w = getattr(self.weights, name)
            if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
                raise ValueError(f"weights.{name}: must be a finite number >= 0, got {w!r}")
        if self.force_metric not in FORCE_METRICS:
            raise ValueError(f"force_metric: must be one of {FORCE_METRICS}, "
                             f"got {self.force_metric!r}")
        if not self.margin >= 0:
            raise ValueError(f"margin: must be >= 0, got {self.margin!r}")
        if not (isinstance(self.plants, (int, np.integer)) and not isinstance(self.plants, bool)
                and self.plants >= 0):
            raise ValueError(f"plants: must be an int >= 0 (0: the nominal plant), got {self.plants!r}")
        object.__setattr__(self, "plants", int(self.plants))
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ValueError(f"seed: the plants' seed must be an int >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        if self.plants and self.arm != "table1":
            raise ValueError(f"plants: robust tuning draws Table I's masses and the paper's wall; "
                             f"arm={self.arm!r} has no such draw")
        if not (isinstance(self.cvar, (int, float)) and 0 < self.cvar <= 1):
            raise ValueError(f"cvar: must be a fraction in (0, 1], got {self.cvar!r}")
        if self.cvar != 1 and not self.plants:
            raise ValueError("cvar: the worst fraction of plants needs plants >= 1")
        object.__setattr__(self, "cvar", float(self.cvar))
        knots = spline_knots(self.schedule)  # raises, naming the field, if malformed
        if knots and set(tune) != set(DEFAULT_TUNE):
            raise ValueError(f"tune: a spline schedule tunes its knot values; tune={tune} is for sinusoids")
        if not isinstance(self.tune_filter, bool):
            raise ValueError(f"tune_filter: must be True or False, got {self.tune_filter!r}")
        if self.tune_filter and self.arm != "table1":
            raise ValueError(f"tune_filter: the linearised contact model is of the paper's wall; arm={self.arm!r}")
        if self.tune_filter and jnp.shape(self.base().filter.den) != (2,):
            raise ValueError("tune_filter: tunes a first-order filter's T; this scenario's filter is of order "
                             f"{jnp.shape(self.base().filter.den)[0] - 1}")
        if self.certificate not in CERTIFICATES:
            raise ValueError(f"certificate: must be one of {CERTIFICATES}, got {self.certificate!r}")
        if not (isinstance(self.min_decay_rate, (int, float)) and math.isfinite(self.min_decay_rate)
                and self.min_decay_rate > 0):
            raise ValueError(f"min_decay_rate: must be a number > 0 [1/s], got {self.min_decay_rate!r}")
        # > 0: the penalty is relative to it.
        if not (isinstance(self.zeta_margin, (int, float)) and 0 < self.zeta_margin < 1):
            raise ValueError(f"zeta_margin: must be a damping ratio in (0, 1), got {self.zeta_margin!r}")

    def base(self):
        """The problem's scenario (the paper's, or the panda's) on this horizon."""
        return base_scenario(self.arm, self.horizon)

    @property
    def schedules(self) -> tuple:
        """The tuned schedules' names, in θ's order: ("Kd",), ("Cd",) or ("Kd", "Cd")."""
        return TARGETS if self.target == JOINT else (self.target,)

    @property
    def block(self) -> int:
        """Entries of θ per tuned schedule: 4 for a sinusoid, K for a spline."""
        return spline_knots(self.schedule) or SINUSOID_BLOCK

    @property
    def filter_index(self) -> int | None:
        """Index of log T in θ (after the schedules), or None if T is not tuned."""
        return self.block * len(self.schedules) if self.tune_filter else None

    @property
    def alpha_index(self) -> int:
        """Index of log α in θ, its last entry."""
        return self.block * len(self.schedules) + int(self.tune_filter)

    @property
    def tuned_index(self) -> tuple:
        """Indices into θ of the tuned entries (all but log α)."""
        if spline_knots(self.schedule):
            index = tuple(range(self.block * len(self.schedules)))
        else:
            index = tuple(SINUSOID_BLOCK * i + PARAMETER_INDEX[n]
                          for i in range(len(self.schedules)) for n in self.tune)
        return index + ((self.filter_index,) if self.tune_filter else ())

    def labels(self) -> tuple:
        """A name per tuned entry of θ (``tuned_index``): the parameter's, or
        "Kd.amplitude" and so on when both schedules are tuned; "Kd.knot3"
        for a spline's knots; "T" for the filter."""
        if spline_knots(self.schedule):
            names = tuple(f"{t}.knot{j}" for t in self.schedules for j in range(self.block))
        elif self.target != JOINT:
            names = self.tune
        else:
            names = tuple(f"{t}.{n}" for t in self.schedules for n in self.tune)
        return names + (("T",) if self.tune_filter else ())

    def knot_times(self) -> np.ndarray:
        """``(K,)`` [s]: a spline schedule's knots, evenly over [0, horizon]."""
        return np.linspace(0.0, self.horizon, self.block)


@functools.lru_cache(maxsize=16)
def training_plants(n: int, seed: int):
    """A robust problem's n training plants, ``plant_batch(draw_plants(n, seed))``:
    ``(arm, wall)`` stacked, as constants (the cache outlives any trace that
    first asks for them)."""
    with jax.ensure_compile_time_eval():
        return plant_batch(draw_plants(n, seed))


@functools.lru_cache(maxsize=16)
def base_scenario(arm: str, horizon: float):
    """The scenario a problem tunes on (``TuningProblem.base``), built once
    per arm and horizon: the panda's start needs its kinematics."""
    if arm == "panda":
        return scenario("panda", t_final=horizon)
    return paper_scenario(t_final=horizon)


# ------------------------------------------------------- parameterisation


def encode(schedule: Sinusoid, alpha) -> jax.Array:
    """θ ``(5,)`` of a scalar sinusoid with ``offset > |amplitude| > 0`` and α [1/s].

    A negative amplitude is stored as |a| with φ + π (the same function).
    """
    a, w, b, p = (np.asarray(v, float) for v in
                  (schedule.amplitude, schedule.frequency, schedule.offset, schedule.phase))
    if a.shape or w.shape or b.shape or p.shape:
        raise ValueError("encode: tuning takes scalar schedules")
    if a < 0:
        a, p = -a, p + np.pi
    if not (b > a > 0 and w > 0 and alpha > 0):
        raise ValueError(f"encode: need offset > |amplitude| > 0, frequency > 0 and alpha > 0, "
                         f"got a={a}, b={b}, ω={w}, α={alpha}")
    r = a / b
    return jnp.asarray([np.log(r / (1 - r)), np.log(w), np.log(b), p, np.log(alpha)])


def decode(theta) -> tuple[Sinusoid, jax.Array]:
    """``(schedule, alpha)`` of θ ``(5,)``: b > a > 0, ω > 0, α > 0 by construction."""
    if jnp.shape(theta) != (SINUSOID_BLOCK + 1,):
        raise ValueError(f"decode: θ of one schedule has {SINUSOID_BLOCK + 1} entries, got shape {jnp.shape(theta)}")
    (schedule,), alpha = decode_schedules(theta)
    return schedule, alpha


def _block(theta, i: int) -> Sinusoid:
    o = SINUSOID_BLOCK * i
    b = jnp.exp(theta[o + 2])
    return sinusoid(b * jax.nn.sigmoid(theta[o]), jnp.exp(theta[o + 1]), b, theta[o + 3])


def encode_schedules(schedules, alpha) -> jax.Array:
    """θ ``(4 k + 1,)`` of k scalar sinusoids (each as ``encode`` takes it) and α [1/s]."""
    return jnp.concatenate([encode(s, alpha)[:SINUSOID_BLOCK] for s in schedules] + [jnp.log(jnp.asarray([alpha]))])


def decode_schedules(theta) -> tuple[tuple, jax.Array]:
    """``(schedules, alpha)`` of θ ``(4 k + 1,)``: k sinusoids and α [1/s]."""
    k = (jnp.shape(theta)[0] - 1) // SINUSOID_BLOCK
    return tuple(_block(theta, i) for i in range(k)), jnp.exp(theta[-1])


def encode_theta(problem: TuningProblem, schedules, alpha, T=None) -> jax.Array:
    """θ of ``problem``'s layout: the tuned ``schedules`` (in ``problem.schedules``'
    order: sinusoids as ``encode`` takes them, or for a spline problem any
    schedules, sampled at its knots, which must be > 0 there), the filter's
    ``T`` [s] when the problem tunes it, and α [1/s]."""
    if spline_knots(problem.schedule):
        ts = jnp.asarray(problem.knot_times())
        blocks = []
        for name, sch in zip(problem.schedules, schedules):
            values = np.asarray(jax.vmap(sch)(ts))
            if values.ndim != 1 or not np.all(values > 0):
                raise ValueError(f"encode: {name} must be scalar and > 0 at the spline's knots, got {values}")
            blocks.append(jnp.log(jnp.asarray(values)))
    else:
        blocks = [encode(sch, alpha)[:SINUSOID_BLOCK] for sch in schedules]
    if problem.tune_filter:
        if T is None or not T > 0:
            raise ValueError(f"encode: the problem tunes the filter; T must be > 0 [s], got {T!r}")
        blocks.append(jnp.log(jnp.asarray([float(T)])))
    return jnp.concatenate(blocks + [jnp.log(jnp.asarray([float(alpha)]))])


def decode_theta(theta, problem: TuningProblem) -> tuple[tuple, jax.Array | None, jax.Array]:
    """``(schedules, T, alpha)`` of θ in ``problem``'s layout: the tuned
    schedules (sinusoids with b > a > 0, or splines through exp(θ) at the
    knots, so positive at them), the filter's T [s] (None if not tuned) and
    α [1/s], all valid by construction."""
    if jnp.shape(theta) != (problem.alpha_index + 1,):
        raise ValueError(f"decode: θ of this problem has {problem.alpha_index + 1} entries, "
                         f"got shape {jnp.shape(theta)}")
    k, n = problem.block, len(problem.schedules)
    if spline_knots(problem.schedule):
        ts = jnp.asarray(problem.knot_times())
        schedules = tuple(sampled(ts, jnp.exp(theta[k * i:k * (i + 1)])) for i in range(n))
    else:
        schedules = tuple(_block(theta, i) for i in range(n))
    T = jnp.exp(theta[problem.filter_index]) if problem.tune_filter else None
    return schedules, T, jnp.exp(theta[-1])


def schedule_params(schedule) -> dict:
    """A schedule as floats: ``{amplitude, frequency, offset, phase}`` of a
    sinusoid (the ``sinusoid`` keys), ``{times, values}`` of a spline (``sampled``'s)."""
    if isinstance(schedule, Sampled):
        return {"times": np.asarray(schedule.times).tolist(), "values": np.asarray(schedule.values).tolist()}
    return {n: float(getattr(schedule, n)) for n in PARAMETERS}


def schedule_of(params: dict):
    """The schedule ``schedule_params`` gave ``params`` of."""
    if "values" in params:
        return sampled(params["times"], params["values"])
    return sinusoid(**params)


def replacements_of(problem: TuningProblem, schedules, T) -> dict:
    """``Scenario.replace`` keywords of tuned schedules (and a tuned filter T)."""
    out = dict(zip(problem.schedules, schedules))
    if T is not None:
        out["filter"] = first_order(T)
    return out


def scenario_of(theta, problem: TuningProblem):
    """The problem's scenario with the schedules (and filter) that θ encodes."""
    schedules, T, _ = decode_theta(theta, problem)
    return problem.base().replace(**replacements_of(problem, schedules, T))
