"""Gradient-based tuning of sinusoidal impedance schedules, with optax.

One schedule of the target model (4), ``K_d(t)`` or ``C_d(t)``, or both at
once (``target="Kd+Cd"``), is written ``a · sin(ω t + φ) + b``
(``sinusoid``) and tuned against

    J = w_track · ‖e_rms‖² + w_force · g² + w_stab · stability_penalty

where ``e_rms (2,)`` [m] is the noncontact RMS tracking error, ``g`` is the
peak contact force [N] (or the wall deformation [m]), and the penalty is
Theorem 1's conditions (P1, P2, β) as a smooth function, 0 where they hold
with a margin, on all three schedules. The untuned ones stay at the paper's
(29)–(31).

Validity by construction (no clipping): the optimiser moves an
unconstrained vector θ of four entries ``(s, log ω, log b, φ)`` per tuned
schedule (K_d's first when both are), then ``log α``, and

    b = exp(log b),  a = b · sigmoid(s),  ω = exp(log ω),  α = exp(log α)

so ``b > a > 0``, ``ω > 0`` and ``α > 0`` for every finite θ. Entries that
are not tuned keep their initial (paper) values; α is always tuned.

The optimiser is Adam (per-coordinate step sizes, so the very different
scales of ∂J/∂s and ∂J/∂log ω need no hand tuning) with a cosine-decayed
learning rate, run from several starts at once under ``jax.vmap`` because J
is not convex in ω. The best iterate whose penalty is 0 is kept. Gradients
of the rollout come from forward mode (``forward_gradient``: the 2–4 tuned
directions as members of one batch); the penalty's from reverse mode.
``measure_gradient_modes`` times that against ``jax.value_and_grad``
through ``simulate``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._gradient import forward_gradient
from ._metrics import max_wall_deformation, noncontact_rms_error, peak_contact_force
from ._models import scenario
from ._scenario import paper_scenario
from ._schedules import Sinusoid, sinusoid
from ._simulate import simulate
from ._stability import check_stability, stability_penalty

PARAMETERS = ("amplitude", "frequency", "offset", "phase")
TARGETS = ("Kd", "Cd")
# Both schedules tuned at once, K_d's entries first in θ.
JOINT = "Kd+Cd"
FORCE_METRICS = ("force", "deformation")
GRADIENT_MODES = ("forward", "grad")
# The scenarios a problem can tune on: the paper's (Table I's analytic arm,
# the fast path) and the 7-DOF panda's (``udejax.models.scenario``).
ARMS = ("table1", "panda")
DEFAULT_TUNE = ("amplitude", "frequency")
# Index of each schedule parameter within its schedule's block of θ.
_INDEX = {"amplitude": 0, "frequency": 1, "offset": 2, "phase": 3}
_BLOCK = len(_INDEX)
# Samples of the penalty's time grid: 32 per period for ω ≤ 2π · 4000 / (32 T).
_PENALTY_POINTS = 4001


# ---------------------------------------------------------------- problem


@dataclasses.dataclass(frozen=True)
class TuningWeights:
    """Cost weights: ``w_track`` [1/m²], ``w_force`` [1/N²] (or [1/m²] for the
    deformation), ``w_stab`` (dimensionless). The defaults put the tracking
    and force terms at about 1 each for the paper's schedules."""

    track: float = 1.5e6
    force: float = 1.5
    stab: float = 10.0


@dataclasses.dataclass(frozen=True)
class TuningProblem:
    """Static description of one tuning problem (hashable: a jit static arg).

    ``target``: "Kd", "Cd" or "Kd+Cd" (both, ``JOINT``); ``tune``: names
    from PARAMETERS, tuned on each target schedule; ``horizon``
    [s]; ``weights``; ``force_metric``: "force" (peak |f1| [N]) or
    "deformation" (max wall penetration [m]); ``margin``: the penalty's
    relative margin; ``arm``: "table1", the paper's scenario, or "panda",
    the 7-DOF arm's (``udejax.models.scenario("panda")``: a circle in a
    vertical plane against a compliant half-space, the peak force taken
    along its normal). Theorem 1 is about the target impedance alone, so
    the penalty and the certificate are the same for both.
    """

    target: str = "Kd"
    tune: tuple = DEFAULT_TUNE
    horizon: float = 16.0
    weights: TuningWeights = TuningWeights()
    force_metric: str = "force"
    margin: float = 0.01
    arm: str = "table1"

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

    def base(self):
        """The problem's scenario (the paper's, or the panda's) on this horizon."""
        return _base(self.arm, self.horizon)

    @property
    def schedules(self) -> tuple:
        """The tuned schedules' names, in θ's order: ("Kd",), ("Cd",) or ("Kd", "Cd")."""
        return TARGETS if self.target == JOINT else (self.target,)

    @property
    def alpha_index(self) -> int:
        """Index of log α in θ, its last entry."""
        return _BLOCK * len(self.schedules)

    @property
    def tuned_index(self) -> tuple:
        """Indices into θ of the tuned schedule parameters."""
        return tuple(_BLOCK * i + _INDEX[n] for i in range(len(self.schedules)) for n in self.tune)

    def labels(self) -> tuple:
        """A name per tuned entry of θ (``tuned_index``): the parameter's, or
        "Kd.amplitude" and so on when both schedules are tuned."""
        if self.target != JOINT:
            return self.tune
        return tuple(f"{t}.{n}" for t in self.schedules for n in self.tune)


@functools.lru_cache(maxsize=16)
def _base(arm: str, horizon: float):
    # Built once per problem: the panda's start needs its kinematics.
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
    if jnp.shape(theta) != (_BLOCK + 1,):
        raise ValueError(f"decode: θ of one schedule has {_BLOCK + 1} entries, got shape {jnp.shape(theta)}")
    (schedule,), alpha = decode_schedules(theta)
    return schedule, alpha


def _block(theta, i: int) -> Sinusoid:
    o = _BLOCK * i
    b = jnp.exp(theta[o + 2])
    return sinusoid(b * jax.nn.sigmoid(theta[o]), jnp.exp(theta[o + 1]), b, theta[o + 3])


def encode_schedules(schedules, alpha) -> jax.Array:
    """θ ``(4 k + 1,)`` of k scalar sinusoids (each as ``encode`` takes it) and α [1/s]."""
    return jnp.concatenate([encode(s, alpha)[:_BLOCK] for s in schedules] + [jnp.log(jnp.asarray([alpha]))])


def decode_schedules(theta) -> tuple[tuple, jax.Array]:
    """``(schedules, alpha)`` of θ ``(4 k + 1,)``: k sinusoids and α [1/s]."""
    k = (jnp.shape(theta)[0] - 1) // _BLOCK
    return tuple(_block(theta, i) for i in range(k)), jnp.exp(theta[-1])


def schedule_params(schedule: Sinusoid) -> dict:
    """``{amplitude, frequency, offset, phase}`` as floats (the ``sinusoid`` keys)."""
    return {n: float(getattr(schedule, n)) for n in PARAMETERS}


# ------------------------------------------------------------------ cost


def _scenario_of(theta, problem: TuningProblem):
    """The problem's scenario with the schedules that θ encodes."""
    schedules, _ = decode_schedules(theta)
    return problem.base().replace(**dict(zip(problem.schedules, schedules)))


def _trajectory_terms(traj, problem: TuningProblem):
    """Weighted rollout cost of a trajectory and its terms: ``(J_sim, (track, force, bad))``.

    track = ‖noncontact RMS error‖² [m²]; force = peak |f1|² [N²] (or the
    deformation² [m²]); bad: the rollout diverged or is not finite.
    """
    track = jnp.sum(noncontact_rms_error(traj) ** 2)
    wall = problem.base().wall
    if problem.force_metric == "force":
        g = peak_contact_force(traj, wall)
    else:
        g = max_wall_deformation(traj, wall)
    force = g**2
    w = problem.weights
    j = w.track * track + w.force * force
    bad = traj.diverged | ~jnp.isfinite(j)
    return j, (track, force, bad)


def _rollout_terms(theta, problem: TuningProblem):
    """``_trajectory_terms`` of the rollout at θ."""
    return _trajectory_terms(simulate(_scenario_of(theta, problem)), problem)


def penalty_term(theta, problem: TuningProblem):
    """Theorem 1 penalty at θ: the tuned schedules with the paper's others, α from θ's last entry."""
    base = problem.base()
    schedules, alpha = decode_schedules(theta)
    s = {"Md": base.Md, "Cd": base.Cd, "Kd": base.Kd, **dict(zip(problem.schedules, schedules))}
    ts = jnp.linspace(0.0, problem.horizon, _PENALTY_POINTS)
    return stability_penalty(s["Md"], s["Cd"], s["Kd"], alpha, ts, margin=problem.margin)


def cost_and_grad(theta, problem: TuningProblem, mode: str = "forward"):
    """J and ∂J/∂θ at θ ``(4 k + 1,)`` for one start.

    Returns ``(J, grad (4 k + 1,), terms)`` with ``terms = dict(track, force, stab,
    bad)``; the gradient is zero for entries that are not tuned. ``mode``:
    "forward" (``forward_gradient`` over the tuned entries) or "grad"
    (``jax.value_and_grad`` through ``simulate``, whose jvp rule also builds
    the Jacobian by forward mode for so few parameters). A diverged
    rollout gives J = inf and a zero gradient.
    """
    idx = jnp.asarray(problem.tuned_index)

    def sub(v):
        return _rollout_terms(theta.at[idx].set(v), problem)

    v0 = theta[idx]
    if mode == "forward":
        # The tuned directions ride as members of one batch (forward_gradient).
        j_sim, jac, aux = forward_gradient(
            lambda v: _scenario_of(theta.at[idx].set(v), problem),
            lambda traj: _trajectory_terms(traj, problem), v0, has_aux=True,
        )
    elif mode == "grad":
        (j_sim, aux), jac = jax.value_and_grad(sub, has_aux=True)(v0)
    else:
        raise ValueError(f"gradient mode: must be one of {GRADIENT_MODES}, got {mode!r}")
    track, force, bad = aux
    stab, g_stab = jax.value_and_grad(penalty_term)(theta, problem)
    w = problem.weights.stab
    j = j_sim + w * stab
    grad = (w * g_stab).at[idx].add(jac)
    keep = jnp.zeros(jnp.shape(theta), bool).at[idx].set(True).at[problem.alpha_index].set(True)
    grad = jnp.where(keep & ~bad & jnp.all(jnp.isfinite(grad)), grad, 0.0)
    j = jnp.where(bad, jnp.inf, j)
    return j, grad, dict(track=track, force=force, stab=stab, bad=bad)


@functools.partial(jax.jit, static_argnums=(1, 2))
def batched_cost_and_grad(thetas, problem, mode):
    return jax.vmap(lambda t: cost_and_grad(t, problem, mode))(thetas)


@functools.partial(jax.jit, static_argnums=1)
def _batched_cost(thetas, problem):
    def one(theta):
        j_sim, (track, force, bad) = _rollout_terms(theta, problem)
        stab = penalty_term(theta, problem)
        j = jnp.where(bad, jnp.inf, j_sim + problem.weights.stab * stab)
        return j, dict(track=track, force=force, stab=stab, bad=bad)

    return jax.vmap(one)(thetas)


def cost(theta, problem: TuningProblem) -> float:
    """J at one θ (no gradient), as a float."""
    return float(_batched_cost(jnp.asarray(theta)[None], problem)[0][0])


# ------------------------------------------------------------- optimiser


def _optimizer(learning_rate: float, steps: int, problem: TuningProblem):
    """Adam with a cosine decay to 10 % of the initial rate over the run.

    The step in log ω is shrunk by ``frequency_step_scale(horizon)``: a change
    of log ω by δ shifts the schedule's phase by about ω t δ at time t, so the
    same δ moves a long rollout's cost much more than a short one's.
    """
    sched = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.1)
    frequencies = [_BLOCK * i + _INDEX["frequency"] for i in range(len(problem.schedules))]
    scale = jnp.ones(problem.alpha_index + 1).at[jnp.asarray(frequencies)].set(
        frequency_step_scale(problem.horizon))
    return optax.chain(
        optax.adam(sched), optax.stateless(lambda updates, params=None: updates * scale)
    )


def frequency_step_scale(horizon: float) -> float:
    """Factor on the log-ω step: 1 up to 4 s, then 4 / horizon [s]. It keeps
    the phase shift that one step causes at the end of the horizon, about
    ω₀ · horizon · δ(log ω), near what it is over 4 s."""
    return min(1.0, 4.0 / float(horizon))


def initial_theta(problem: TuningProblem) -> jax.Array:
    """θ of the paper's schedules, α at their certificate's alpha_best (≈ 500 1/s)."""
    base = problem.base()
    report = check_stability(base.Md, base.Cd, base.Kd, problem.horizon)
    return encode_schedules([getattr(base, n) for n in problem.schedules], report.alpha_best)


def start_points(problem: TuningProblem, starts: int) -> jax.Array:
    """``(starts, 4 k + 1)``: start 0 is the paper's schedules. For one
    tuned schedule the others spread ω over factors 2, 1/2, 3, 1/3, ... of
    the paper's, and the other tuned parameters over fixed offsets in θ
    (deterministic). For two, the starts take turns: start 1 moves K_d as a
    single-schedule run's start 1 does and leaves C_d at the paper's, start
    2 moves C_d so, start 3 is K_d's second, and so on. So the joint run
    starts from every point that each single-schedule run starts from."""
    theta0 = initial_theta(problem)
    out = [theta0]
    n_blocks = len(problem.schedules)
    for k in range(1, starts):
        t = theta0
        o = _BLOCK * ((k - 1) % n_blocks)
        j = (k - 1) // n_blocks + 1  # the single-schedule pattern's index
        m = (j + 1) // 2
        sign = 1.0 if j % 2 else -1.0
        if "frequency" in problem.tune:
            t = t.at[o + 1].add(sign * np.log(1.0 + m))
        if "amplitude" in problem.tune:
            t = t.at[o].add(0.5 * sign * m)
        if "phase" in problem.tune:
            t = t.at[o + 3].add(np.pi * k / starts)
        if "offset" in problem.tune:
            t = t.at[o + 2].add(-0.2 * sign * m)
        out.append(t)
    return jnp.stack(out)


@dataclasses.dataclass(frozen=True)
class TuningResult:
    """The outcome of ``tune_schedule``; reload with ``TuningResult.load(path)``.

    ``initial_params``/``params``: the paper's and the tuned schedule
    (``amplitude``, ``frequency`` [rad/s], ``offset``, ``phase`` [rad]); for
    ``target="Kd+Cd"`` one such dict per schedule, ``{"Kd": {...}, "Cd": {...}}``;
    ``initial_cost``, ``final_cost``: J; ``initial_terms``, ``cost_terms``:
    dict(track [m²], force [N² or m²], stab, J) unweighted terms and J;
    ``alpha`` [1/s]: the tuned α of the penalty; ``iterations``: optimiser
    iterations done; ``rollouts``: rollouts spent (starts × iterations);
    ``stability``: the tuned schedule's certificate (feasible, alpha_min,
    alpha_max, alpha_best, margin); ``history``: per iteration, the cost of
    every start ``costs (iterations, starts)``, whether each iterate had a
    zero Theorem 1 penalty ``certified (iterations, starts)`` (only those can
    become the best once one has), and the ``best`` so far;
    ``gradient_mode``; ``seconds``: wall time of the run (resumed runs add
    up); ``arm``: the problem's scenario ("table1" or "panda").
    """

    target: str
    tune: tuple
    horizon: float
    weights: dict
    initial_params: dict
    initial_cost: float
    initial_terms: dict
    params: dict
    final_cost: float
    cost_terms: dict
    alpha: float
    iterations: int
    rollouts: int
    starts: int
    stability: dict
    gradient_mode: str
    seconds: float
    history: dict
    arm: str = "table1"

    def schedule(self) -> Sinusoid:
        """The tuned schedule as a ``sinusoid`` (a result of one target; see ``schedules``)."""
        if self.target == JOINT:
            raise ValueError("schedule: this result tunes K_d and C_d together; use schedules()")
        return sinusoid(**self.params)

    def schedules(self) -> dict:
        """Every tuned schedule as a ``sinusoid``, by name ("Kd", "Cd")."""
        if self.target == JOINT:
            return {n: sinusoid(**self.params[n]) for n in TARGETS}
        return {self.target: sinusoid(**self.params)}

    def base(self):
        """The scenario tuned on (``TuningProblem.base``), with its untuned schedules."""
        return TuningProblem(target=self.target, horizon=self.horizon, arm=self.arm).base()

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["tune"] = list(self.tune)
        return d

    def save(self, path: str, **extra) -> None:
        """Write the result as JSON (atomically), with ``extra`` fields beside it
        (e.g. a grid search's result); ``load`` ignores fields it does not know."""
        _write_json(path, {**self.to_dict(), **extra})

    @classmethod
    def load(cls, path: str) -> "TuningResult":
        with open(path) as fh:
            d = json.load(fh)
        d["tune"] = tuple(d["tune"])
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _write_json(path, obj):
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, default=_jsonable)
    os.replace(tmp, path)


def _jsonable(v):
    if isinstance(v, (np.generic, jax.Array)):
        return np.asarray(v).tolist()
    raise TypeError(type(v).__name__)


def certificate(problem: TuningProblem, schedules: dict) -> dict:
    """``check_stability`` of the tuned ``schedules`` (name -> schedule) with the paper's others."""
    base = problem.base()
    s = {"Md": base.Md, "Cd": base.Cd, "Kd": base.Kd, **schedules}
    r = check_stability(s["Md"], s["Cd"], s["Kd"], problem.horizon)
    return dict(feasible=bool(r.feasible), alpha_min=float(r.alpha_min),
                alpha_max=float(r.alpha_max), alpha_best=float(r.alpha_best),
                margin=float(r.margin))


class Progress:
    """A one-line progress bar on stderr: count (``unit``: iterations, or a
    grid's rollouts), cost, its terms where known, best cost, elapsed time."""

    def __init__(self, total: int, enabled: bool, unit: str = "it"):
        self.total, self.enabled, self.unit, self.t0 = total, enabled, unit, time.perf_counter()

    def update(self, it: int, j: float, terms: dict | None, best: float):
        if not self.enabled:
            return
        n = 24
        done = int(n * it / max(self.total, 1))
        el = time.perf_counter() - self.t0
        parts = "" if terms is None else (
            f"(track {terms['track']:.3g} force {terms['force']:.3g} stab {terms['stab']:.3g}) ")
        sys.stderr.write(
            f"\r[{'#' * done}{'.' * (n - done)}] {self.unit} {it}/{self.total} J={j:.4g} "
            f"{parts}best {best:.4g}  {el:.0f}s ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _config(problem: TuningProblem, starts, learning_rate, mode) -> dict:
    return dict(target=problem.target, tune=list(problem.tune), horizon=problem.horizon,
                weights=dataclasses.asdict(problem.weights), force_metric=problem.force_metric,
                margin=problem.margin, starts=starts, learning_rate=learning_rate,
                gradient_mode=mode, arm=problem.arm)


def tune_schedule(problem: TuningProblem = TuningProblem(), *, steps: int = 20, starts: int = 4,
                  learning_rate: float = 0.15, gradient_mode: str = "forward",
                  out: str | None = None, resume: str | None = None,
                  stop_after: int | None = None, progress: bool = True) -> TuningResult:
    """Tune ``problem.target``'s sinusoid with Adam from ``starts`` points at once.

    Each iteration evaluates J and ∂J/∂θ at every start (one vmapped batch,
    ``starts`` rollouts), records the best iterate whose Theorem 1 penalty is
    0 (or the lowest J if none is), and takes one Adam step. Runs until
    ``steps`` iterations in all are done. ``out``: a directory; each
    iteration saves the optimiser state to ``out/state.npz``, and
    ``out/result.json`` is written whenever the best improves and at the end.
    ``resume``: a directory written by an earlier run of the same problem; the
    run continues from its last saved iteration (and saves there unless
    ``out`` says otherwise); it must use the same settings, ``steps`` included.
    ``stop_after``: stop after this many iterations of this call (an
    interruption on purpose; resume later). Returns a TuningResult, certified
    afresh by ``check_stability``.
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps: must be an int >= 1, got {steps!r}")
    if not (isinstance(starts, int) and starts >= 1):
        raise ValueError(f"starts: must be an int >= 1, got {starts!r}")
    if not (learning_rate > 0):
        raise ValueError(f"learning_rate: must be > 0, got {learning_rate!r}")
    if gradient_mode not in GRADIENT_MODES:
        raise ValueError(f"gradient_mode: must be one of {GRADIENT_MODES}, got {gradient_mode!r}")
    if resume is not None and out is None:
        out = resume
    config = dict(_config(problem, starts, learning_rate, gradient_mode), steps=steps)
    opt = _optimizer(learning_rate, steps, problem)
    theta0 = initial_theta(problem)

    if resume is not None:
        st = _load_state(resume, config, opt, starts)
    else:
        thetas = start_points(problem, starts)
        st = dict(thetas=thetas, opt_state=jax.vmap(opt.init)(thetas), iteration=0,
                  best_theta=np.asarray(thetas[0]), best_cost=math.inf, best_terms=None,
                  best_certified=False, costs=[], certified=[], best_so_far=[], seconds=0.0,
                  initial_cost=math.nan, initial_terms=None)
    if out is not None:
        os.makedirs(out, exist_ok=True)

    update = jax.jit(jax.vmap(opt.update))
    bar = Progress(steps, progress)
    t_start = time.perf_counter() - st["seconds"]
    thetas, opt_state = st["thetas"], st["opt_state"]
    it = st["iteration"]
    last = steps if stop_after is None else min(steps, it + stop_after)
    try:
        while it < last:
            j, grad, terms = batched_cost_and_grad(thetas, problem, gradient_mode)
            j_np = np.asarray(j)
            terms_np = {k: np.asarray(v) for k, v in terms.items()}
            if it == 0:
                st["initial_cost"] = float(j_np[0])
                st["initial_terms"] = _terms_at(terms_np, j_np, 0)
            # Prefer iterates that Theorem 1 covers with the margin on the grid.
            certified = terms_np["stab"] <= 0.0
            for k in range(starts):
                better = (certified[k] and (not st["best_certified"] or j_np[k] < st["best_cost"])) \
                    or (not st["best_certified"] and not certified[k] and j_np[k] < st["best_cost"])
                if better and np.isfinite(j_np[k]):
                    st.update(best_theta=np.asarray(thetas[k]), best_cost=float(j_np[k]),
                              best_terms=_terms_at(terms_np, j_np, k),
                              best_certified=bool(certified[k]), new_best=True)
            updates, opt_state = update(grad, opt_state)
            thetas = optax.apply_updates(thetas, updates)
            it += 1
            st["costs"].append(j_np.tolist())
            st["certified"].append(certified.tolist())
            st["best_so_far"].append(st["best_cost"])
            st.update(thetas=thetas, opt_state=opt_state, iteration=it,
                      seconds=time.perf_counter() - t_start)
            kbest = int(np.nanargmin(np.where(np.isfinite(j_np), j_np, np.nan))) \
                if np.any(np.isfinite(j_np)) else 0
            bar.update(it, float(j_np[kbest]), _terms_at(terms_np, j_np, kbest), st["best_cost"])
            if out is not None:
                _save_state(out, st, config)
                if st.pop("new_best", False):
                    _result(problem, st, theta0, gradient_mode, starts, certify=False).save(
                        os.path.join(out, "result.json"))
    finally:
        bar.close()
    st["seconds"] = time.perf_counter() - t_start
    result = _result(problem, st, theta0, gradient_mode, starts, certify=True)
    if out is not None:
        _save_state(out, st, config)
        result.save(os.path.join(out, "result.json"))
    return result


def _terms_at(terms, j, k) -> dict:
    return dict(track=float(terms["track"][k]), force=float(terms["force"][k]),
                stab=float(terms["stab"][k]), J=float(j[k]))


def _params(problem: TuningProblem, schedules) -> dict:
    """``schedule_params`` of each of ``schedules`` (in ``problem.schedules``'
    order): one dict for one target, one per name for both."""
    if problem.target != JOINT:
        return schedule_params(schedules[0])
    return {n: schedule_params(v) for n, v in zip(problem.schedules, schedules)}


def _result(problem, st, theta0, mode, starts, certify: bool) -> TuningResult:
    schedules, alpha = decode_schedules(jnp.asarray(st["best_theta"]))
    initial = [getattr(problem.base(), n) for n in problem.schedules]  # exact, not through θ
    stability = certificate(problem, dict(zip(problem.schedules, schedules))) if certify else dict(
        feasible=None, alpha_min=None, alpha_max=None, alpha_best=None, margin=None)
    return TuningResult(
        target=problem.target, tune=problem.tune, horizon=problem.horizon,
        weights=dict(dataclasses.asdict(problem.weights), force_metric=problem.force_metric),
        initial_params=_params(problem, initial), initial_cost=st["initial_cost"],
        initial_terms=st["initial_terms"], params=_params(problem, schedules),
        final_cost=st["best_cost"], cost_terms=st["best_terms"], alpha=float(alpha),
        iterations=st["iteration"], rollouts=st["iteration"] * starts, starts=starts,
        stability=stability, gradient_mode=mode, seconds=float(st["seconds"]),
        history=dict(costs=st["costs"], certified=st["certified"], best=st["best_so_far"]), arm=problem.arm)


def _save_state(path, st, config):
    leaves = jax.tree_util.tree_leaves(st["opt_state"])
    meta = dict(config=config, iteration=st["iteration"], best_cost=st["best_cost"],
                best_terms=st["best_terms"], best_certified=st["best_certified"],
                costs=st["costs"], certified=st["certified"], best_so_far=st["best_so_far"],
                seconds=st["seconds"],
                initial_cost=st["initial_cost"], initial_terms=st["initial_terms"])
    tmp = os.path.join(path, "state.tmp.npz")
    np.savez(tmp, thetas=np.asarray(st["thetas"]), best_theta=np.asarray(st["best_theta"]),
             meta=np.asarray(json.dumps(meta)),
             **{f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)})
    os.replace(tmp, os.path.join(path, "state.npz"))


def _load_state(path, config, opt, starts):
    file = os.path.join(path, "state.npz")
    if not os.path.exists(file):
        raise ValueError(f"resume: no saved state at {file}")
    with np.load(file) as z:
        meta = json.loads(str(z["meta"]))
        # A state saved before iterates were marked: unknown (None) for each.
        meta.setdefault("certified", [[None] * len(row) for row in meta["costs"]])
        saved = meta["config"]
        if saved != json.loads(json.dumps(config)):
            diff = sorted(k for k in config if saved.get(k) != json.loads(json.dumps(config))[k])
            raise ValueError(f"resume: {file} was saved for a different run (differs in {diff})")
        thetas = jnp.asarray(z["thetas"])
        template = jax.vmap(opt.init)(thetas)
        treedef = jax.tree_util.tree_structure(template)
        leaves = [jnp.asarray(z[f"opt_{i}"]) for i in range(treedef.num_leaves)]
        best_theta = np.asarray(z["best_theta"])
    st = dict(meta, thetas=thetas, opt_state=jax.tree_util.tree_unflatten(treedef, leaves),
              best_theta=best_theta)
    st.pop("config")
    return st


# ------------------------------------------------------------ grid search


@dataclasses.dataclass(frozen=True)
class GridResult:
    """``grid_search``: the best grid point's ``params``, ``cost`` (J with the
    penalty at the best α of a log grid), ``rollouts`` (grid size), ``seconds``."""

    params: dict
    cost: float
    rollouts: int
    seconds: float


def grid_axes(problem: TuningProblem, n: int) -> dict:
    """The grid's values per tuned entry of θ, keyed by ``problem.labels()``,
    in θ's coordinates.

    amplitude: a/b in (0, 1) evenly (n interior points); frequency: ω0 · [1/4, 8]
    log-spaced; offset: b0 · [1/2, 2] log-spaced; phase: [0, 2π) evenly.
    """
    theta0 = np.asarray(initial_theta(problem))
    axes = {}
    for label, index in zip(problem.labels(), problem.tuned_index):
        name = label.split(".")[-1]
        if name == "amplitude":
            r = (np.arange(n) + 0.5) / n
            axes[label] = np.log(r / (1 - r))
        elif name == "frequency":
            axes[label] = theta0[index] + np.linspace(np.log(0.25), np.log(8.0), n)
        elif name == "offset":
            axes[label] = theta0[index] + np.linspace(np.log(0.5), np.log(2.0), n)
        else:
            axes[label] = 2 * np.pi * np.arange(n) / n
    return axes


def grid_search(problem: TuningProblem, n: int, *, batch: int = 8, progress: bool = True) -> GridResult:
    """Evaluate J on an ``n^k`` grid of the k tuned parameters (vmapped batches).

    α is not a grid axis: each point takes the least penalty over 25
    log-spaced α in [1, 1e5] 1/s (cheap, no rollout).
    """
    if not (isinstance(n, int) and n >= 2):
        raise ValueError(f"grid: must be an int >= 2, got {n!r}")
    theta0 = np.asarray(initial_theta(problem))
    axes = grid_axes(problem, n)
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    pts = np.tile(theta0, (mesh[0].size, 1))
    for index, m in zip(problem.tuned_index, mesh):
        pts[:, index] = m.reshape(-1)
    alphas = np.log(np.logspace(0, 5, 25))
    t0 = time.perf_counter()
    best_j, best_k = math.inf, 0
    bar = Progress(len(pts), progress, unit="rollouts")
    for s in range(0, len(pts), batch):
        chunk = pts[s:s + batch]
        pad = np.concatenate([chunk, np.tile(chunk[-1:], (batch - len(chunk), 1))])
        j = np.asarray(_grid_cost(jnp.asarray(pad), jnp.asarray(alphas), problem))[:len(chunk)]
        k = int(np.argmin(np.where(np.isfinite(j), j, np.inf)))
        if j[k] < best_j:
            best_j, best_k = float(j[k]), s + k
        # The grid's cost comes without its terms: show none rather than NaN.
        bar.update(min(s + batch, len(pts)), float(j[k]), None, best_j)
    bar.close()
    schedules, _ = decode_schedules(jnp.asarray(pts[best_k]))
    return GridResult(_params(problem, schedules), best_j, len(pts), time.perf_counter() - t0)


@functools.partial(jax.jit, static_argnums=2)
def _grid_cost(thetas, log_alphas, problem):
    def one(theta):
        j_sim, (_, _, bad) = _rollout_terms(theta, problem)
        stab = jnp.min(jax.vmap(lambda la: penalty_term(theta.at[problem.alpha_index].set(la), problem))(
            log_alphas))
        return jnp.where(bad, jnp.inf, j_sim + problem.weights.stab * stab)

    return jax.vmap(one)(thetas)


# ----------------------------------------------------- gradient benchmark


def measure_gradient_modes(problem: TuningProblem, starts: int = 1, repeats: int = 1) -> dict:
    """Seconds per call (after compiling) and to compile, for J and ∂J/∂θ at
    ``starts`` points, by ``forward_gradient`` and by ``jax.value_and_grad``.
    Also the largest relative difference of the two gradients."""
    thetas = start_points(problem, starts)
    out, grads = {}, {}
    for mode in GRADIENT_MODES:
        t = time.perf_counter()
        jax.block_until_ready(batched_cost_and_grad(thetas, problem, mode))
        first = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(repeats):
            r = jax.block_until_ready(batched_cost_and_grad(thetas + 1e-9, problem, mode))
        run = (time.perf_counter() - t) / repeats
        grads[mode] = np.asarray(r[1])
        out[mode] = dict(compile_s=first - run, run_s=run)
    g1, g2 = grads["forward"], grads["grad"]
    out["max_rel_diff"] = float(np.max(np.abs(g1 - g2)) / max(np.max(np.abs(g1)), 1e-300))
    return out
