"""Gradient-based tuning of impedance schedules with optax: the optimiser,
its starts, its saved state and its result, and a grid search beside it.

The optimiser is Adam (per-coordinate step sizes, so the very different
scales of ∂J/∂s and ∂J/∂log ω need no hand tuning) with a cosine-decayed
learning rate, run from several starts at once under ``jax.vmap`` because J
is not convex in ω. The best iterate whose penalty is 0 is kept. What the
problem and θ are is in ``_problem``; J and its gradient in
``_cost``. ``measure_gradient_modes`` times forward mode against
``jax.value_and_grad`` through ``simulate``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._progress import Progress as _Progress
from ..analysis import check_stability
from ..controller import first_order
from ._cost import (
    batched_cost,
    batched_cost_and_grad,
    certificate,
    penalty_term,
    rollout_terms,
)
from ._names import GRADIENT_MODES, JOINT, PARAMETER_INDEX, SINUSOID, SINUSOID_BLOCK, TARGETS, spline_knots
from ._problem import (
    TuningProblem,
    decode_theta,
    encode_theta,
    replacements_of,
    schedule_of,
    schedule_params,
)

# ------------------------------------------------------------- optimiser


def _optimizer(learning_rate: float, steps: int, problem: TuningProblem):
    """Adam with a cosine decay to 10 % of the initial rate over the run.

    The step in log ω is shrunk by ``frequency_step_scale(horizon)``: a change
    of log ω by δ shifts the schedule's phase by about ω t δ at time t, so the
    same δ moves a long rollout's cost much more than a short one's.
    """
    sched = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.1)
    scale = jnp.ones(problem.alpha_index + 1)
    if not spline_knots(problem.schedule):
        frequencies = [SINUSOID_BLOCK * i + PARAMETER_INDEX["frequency"] for i in range(len(problem.schedules))]
        scale = scale.at[jnp.asarray(frequencies)].set(frequency_step_scale(problem.horizon))
    return optax.chain(
        optax.adam(sched), optax.stateless(lambda updates, params=None: updates * scale)
    )


def frequency_step_scale(horizon: float) -> float:
    """Factor on the log-ω step: 1 up to 4 s, then 4 / horizon [s]. It keeps
    the phase shift that one step causes at the end of the horizon, about
    ω₀ · horizon · δ(log ω), near what it is over 4 s."""
    return min(1.0, 4.0 / float(horizon))


def initial_theta(problem: TuningProblem) -> jax.Array:
    """θ of the paper's schedules (sampled at the knots for a spline) and
    filter, α at their certificate's alpha_best (≈ 500 1/s)."""
    base = problem.base()
    report = check_stability(base.Md, base.Cd, base.Kd, problem.horizon)
    T = float(base.filter.den[0]) if problem.tune_filter else None
    return encode_theta(problem, [getattr(base, n) for n in problem.schedules], report.alpha_best, T)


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
        o = problem.block * ((k - 1) % n_blocks)
        j = (k - 1) // n_blocks + 1  # the single-schedule pattern's index
        m = (j + 1) // 2
        sign = 1.0 if j % 2 else -1.0
        if spline_knots(problem.schedule):  # the whole spline scaled by e^(±0.3 m)
            out.append(t.at[o:o + problem.block].add(0.3 * sign * m))
            continue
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
    iterations done; ``rollouts``: rollouts spent (starts × iterations ×
    plants); ``stability``: the tuned schedule's certificate
    (``_cost.certificate``: Theorem 1's feasible, alpha_min,
    alpha_max, alpha_best, margin, and the Floquet test's or the contact
    damping's numbers when the problem used them); ``history``: per
    iteration, the cost of every start ``costs (iterations, starts)``,
    whether each iterate had a zero penalty ``certified (iterations,
    starts)`` (only those can become the best once one has; under the
    Floquet penalty this means stable with its margin, not certified by
    Theorem 1), and the ``best`` so far;
    ``gradient_mode``; ``seconds``: wall time of the run (resumed runs add
    up); ``arm``: the problem's scenario ("table1" or "panda");
    ``plants``, ``cvar``, ``seed``: the robust problem's (0 plants: the
    nominal plant); ``held_out``: ``evaluate_held_out``'s statistics, when a
    run asked for them, else None; ``schedule_form``: "sinusoid" or
    "spline:K" (a spline's ``params`` are ``{times, values}``);
    ``filter_T``, ``initial_filter_T`` [s]: the tuned and the starting
    first-order T, when the run tuned it, else None.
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
    plants: int = 0
    cvar: float = 1.0
    seed: int = 0
    held_out: dict | None = None
    schedule_form: str = SINUSOID
    filter_T: float | None = None
    initial_filter_T: float | None = None

    def schedule(self):
        """The tuned schedule (a result of one target; see ``schedules``): a
        ``sinusoid``, or a ``sampled`` spline."""
        if self.target == JOINT:
            raise ValueError("schedule: this result tunes K_d and C_d together; use schedules()")
        return schedule_of(self.params)

    def schedules(self) -> dict:
        """Every tuned schedule, by name ("Kd", "Cd")."""
        if self.target == JOINT:
            return {n: schedule_of(self.params[n]) for n in TARGETS}
        return {self.target: schedule_of(self.params)}

    def replacements(self) -> dict:
        """``Scenario.replace`` keywords of what was tuned: the schedules, and
        ``filter`` (a ``first_order``) when T was."""
        out = self.schedules()
        if self.filter_T is not None:
            out["filter"] = first_order(self.filter_T)
        return out

    def base(self):
        """The scenario tuned on (``TuningProblem.base``), with its untuned schedules."""
        return TuningProblem(target=self.target, horizon=self.horizon, arm=self.arm).base()

    def scenario(self):
        """The tuned scenario: ``base()`` with ``replacements()``."""
        return self.base().replace(**self.replacements())

    def to_dict(self) -> dict:
        """The result as a dict of plain values (``tune`` a list), what ``save`` writes."""
        d = dataclasses.asdict(self)
        d["tune"] = list(self.tune)
        return d

    def save(self, path: str, **extra) -> None:
        """Write the result as JSON (atomically), with ``extra`` fields beside it
        (e.g. a grid search's result); ``load`` ignores fields it does not know."""
        _write_json(path, {**self.to_dict(), **extra})

    @classmethod
    def load(cls, path: str) -> "TuningResult":
        """Read a result written by ``save``, ignoring fields it does not know."""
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


class Progress(_Progress):
    """Tuning's progress line: count (``unit``: iterations, or a grid's
    rollouts), cost, its terms where known, best cost, elapsed time."""

    def __init__(self, total: int, enabled: bool, unit: str = "it"):
        super().__init__(total, enabled)
        self.unit = unit

    def update(self, it: int, j: float, terms: dict | None, best: float):
        n = 24
        done = int(n * it / max(self.total, 1))
        parts = "" if terms is None else (
            f"(track {terms['track']:.3g} force {terms['force']:.3g} stab {terms['stab']:.3g}) ")
        self.show(it, f"[{'#' * done}{'.' * (n - done)}] {self.unit} {it}/{self.total} J={j:.4g} "
                      f"{parts}best {best:.4g}  {self.elapsed:.0f}s ")


def _config(problem: TuningProblem, starts, learning_rate, mode) -> dict:
    return dict(target=problem.target, tune=list(problem.tune), horizon=problem.horizon,
                weights=dataclasses.asdict(problem.weights), force_metric=problem.force_metric,
                margin=problem.margin, starts=starts, learning_rate=learning_rate,
                gradient_mode=mode, arm=problem.arm, plants=problem.plants, cvar=problem.cvar,
                seed=problem.seed, schedule=problem.schedule, tune_filter=problem.tune_filter,
                zeta_margin=problem.zeta_margin, certificate=problem.certificate,
                min_decay_rate=problem.min_decay_rate)


def tune_schedule(problem: TuningProblem = TuningProblem(), *, steps: int = 20, starts: int = 4,
                  learning_rate: float = 0.15, gradient_mode: str = "forward",
                  out: str | None = None, resume: str | None = None,
                  stop_after: int | None = None, progress: bool = True,
                  start=None) -> TuningResult:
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
    interruption on purpose; resume later). ``start``: a TuningResult of
    the same target and tuned parameters (say, the nominal run's, to start
    a robust one from), or None; start 0 is then its schedules, with α at
    its certificate's alpha_best (as for the paper's), and the rest are
    ``start_points``' starts 1, 2, .... ``initial_cost`` is always J at the
    paper's schedules. Returns a TuningResult, certified afresh by
    ``check_stability``.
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
    theta0 = initial_theta(problem)
    first = theta0 if start is None else theta_of(problem, start)
    config = dict(_config(problem, starts, learning_rate, gradient_mode), steps=steps,
                  start=None if start is None else np.asarray(first).tolist())
    opt = _optimizer(learning_rate, steps, problem)

    if resume is not None:
        st = _load_state(resume, config, opt, starts)
    else:
        thetas = start_points(problem, starts).at[0].set(first)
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
                if start is None:
                    st["initial_cost"] = float(j_np[0])
                    st["initial_terms"] = _terms_at(terms_np, j_np, 0)
                else:  # start 0 is not the paper's: evaluate the paper's once
                    j0, terms0 = batched_cost(theta0[None], problem)
                    st["initial_cost"] = float(j0[0])
                    st["initial_terms"] = _terms_at({k: np.asarray(v) for k, v in terms0.items()},
                                                    np.asarray(j0), 0)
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


def theta_of(problem: TuningProblem, result) -> jax.Array:
    """θ of a ``TuningResult``'s schedules and α, for ``problem`` (same target and tune)."""
    if (result.target, tuple(result.tune)) != (problem.target, problem.tune):
        raise ValueError(f"start: a result of target {result.target!r} tuning {tuple(result.tune)} cannot "
                         f"start a run of {problem.target!r} tuning {problem.tune}")
    if (result.schedule_form, result.filter_T is not None) != (problem.schedule, problem.tune_filter):
        raise ValueError(f"start: a result of schedule {result.schedule_form!r}, filter tuned "
                         f"{result.filter_T is not None}, cannot start a run of {problem.schedule!r}, "
                         f"filter tuned {problem.tune_filter}")
    schedules = result.schedules()
    # α as initial_theta takes it: the certificate's alpha_best, the middle
    # of the interval in log. The tuned α may sit near an end of it (the
    # penalty is flat inside), and a step from there would leave it.
    alpha = (result.stability or {}).get("alpha_best") or result.alpha
    return encode_theta(problem, [schedules[n] for n in problem.schedules], alpha, result.filter_T)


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
    schedules, T, alpha = decode_theta(jnp.asarray(st["best_theta"]), problem)
    initial = [getattr(problem.base(), n) for n in problem.schedules]  # exact, not through θ
    stability = certificate(problem, replacements_of(problem, schedules, T)) if certify else dict(
        feasible=None, alpha_min=None, alpha_max=None, alpha_best=None, margin=None)
    return TuningResult(
        target=problem.target, tune=problem.tune, horizon=problem.horizon,
        weights=dict(dataclasses.asdict(problem.weights), force_metric=problem.force_metric),
        initial_params=_params(problem, initial), initial_cost=st["initial_cost"],
        initial_terms=st["initial_terms"], params=_params(problem, schedules),
        final_cost=st["best_cost"], cost_terms=st["best_terms"], alpha=float(alpha),
        iterations=st["iteration"], rollouts=st["iteration"] * starts * max(problem.plants, 1), starts=starts,
        stability=stability, gradient_mode=mode, seconds=float(st["seconds"]),
        history=dict(costs=st["costs"], certified=st["certified"], best=st["best_so_far"]), arm=problem.arm,
        plants=problem.plants, cvar=problem.cvar, seed=problem.seed, schedule_form=problem.schedule,
        filter_T=None if T is None else float(T),
        initial_filter_T=float(problem.base().filter.den[0]) if problem.tune_filter else None)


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
    """``grid_search``: the best grid point's ``params``, ``cost`` (J [-] with
    the penalty at the best α of a log grid), ``rollouts`` (grid size),
    ``seconds`` [s] (wall time)."""

    params: dict
    cost: float
    rollouts: int
    seconds: float


def grid_axes(problem: TuningProblem, n: int) -> dict:
    """The grid's values per tuned entry of θ, keyed by ``problem.labels()``,
    in θ's coordinates.

    amplitude: a/b in (0, 1) evenly (n interior points); frequency: ω0 · [1/4, 8]
    log-spaced; offset: b0 · [1/2, 2] log-spaced; phase: [0, 2π) evenly;
    the filter's T: T0 · [1/2, 4] log-spaced. A spline has no grid.
    """
    if spline_knots(problem.schedule):
        raise ValueError(f"grid: a grid over {problem.block} knots per schedule is not searched; "
                         f"schedule={problem.schedule!r}")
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
        elif name == "T":
            axes[label] = theta0[index] + np.linspace(np.log(0.5), np.log(4.0), n)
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
    axes = grid_axes(problem, n)
    theta0 = np.asarray(initial_theta(problem))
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
    schedules, _, _ = decode_theta(jnp.asarray(pts[best_k]), problem)
    return GridResult(_params(problem, schedules), best_j, len(pts), time.perf_counter() - t0)


@functools.partial(jax.jit, static_argnums=2)
def _grid_cost(thetas, log_alphas, problem):
    def one(theta):
        j_sim, (_, _, bad) = rollout_terms(theta, problem)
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
