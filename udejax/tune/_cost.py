"""The cost of a tuning problem's θ, its gradient, and the evaluations of
tuned schedules beside it (held-out plants, the nominal plant, certificates).

    J = w_track · ‖e_rms‖² + w_force · g² + w_stab · penalty

``e_rms (2,)`` [m] is the noncontact RMS tracking error, ``g`` the peak
contact force [N] (or the wall deformation [m]); on a robust problem the
rollout part is the risk-weighted mean over its plants (``risk_weights``).
The penalty is Theorem 1's conditions (P1, P2, β) as a smooth function, 0
where they hold with a margin (or the Floquet decay rate's shortfall), plus
the contact damping's when the filter is tuned. Gradients of the rollout
come from forward mode (``forward_gradient``: the tuned directions as
members of one batch, per plant); the penalty's from reverse mode.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._gradient import forward_gradient
from .._simulate import simulate
from ..analysis import (
    check_floquet,
    check_stability,
    contact_stability,
    contact_times,
    floquet_log_multiplier,
    floquet_steps,
    stability_penalty,
)
from ..metrics import max_wall_deformation, noncontact_rms_error, peak_contact_force
from ..plant import draw_plants, plant_batch
from ._names import GRADIENT_MODES
from ._problem import (
    TuningProblem,
    base_scenario,
    decode_theta,
    scenario_of,
    training_plants,
)

# Samples of the penalty's time grid: 32 per period for ω ≤ 2π · 4000 / (32 T).
_PENALTY_POINTS = 4001


# ------------------------------------------------------------------ cost


def trajectory_terms(traj, problem: TuningProblem, wall=None):
    """Weighted rollout cost of a trajectory and its terms: ``(J_sim, (track, force, bad))``.

    track = ‖noncontact RMS error‖² [m²]; force = peak |f1|² [N²] (or the
    deformation² [m²]) against ``wall`` (default: the problem's); bad: the
    rollout diverged or is not finite.
    """
    track = jnp.sum(noncontact_rms_error(traj) ** 2)
    wall = problem.base().wall if wall is None else wall
    if problem.force_metric == "force":
        g = peak_contact_force(traj, wall)
    else:
        g = max_wall_deformation(traj, wall)
    force = g**2
    w = problem.weights
    j = w.track * track + w.force * force
    bad = traj.diverged | ~jnp.isfinite(j)
    return j, (track, force, bad)


def risk_weights(costs, cvar: float) -> jax.Array:
    """``(P,)`` weights that average the worst k = ``ceil(cvar · P)`` of
    ``costs (P,)``, one per plant (1/k on each of them, 0 elsewhere;
    ``cvar = 1``: the plain mean). Held constant under differentiation: the
    gradient is that of the mean of the plants that are worst at this point
    (a subgradient of the CVaR)."""
    n = jnp.shape(costs)[0]
    k = max(1, math.ceil(cvar * n - 1e-9))
    worst = jnp.argsort(-jnp.where(jnp.isnan(costs), jnp.inf, costs))[:k]
    return jax.lax.stop_gradient(jnp.zeros(n, costs.dtype).at[worst].set(1.0 / k))


def _aggregate(js, terms, problem: TuningProblem, jac=None):
    """The plants' rollout costs ``js (N,)`` (and their Jacobians ``jac (N, k)``)
    as one: the ``risk_weights`` mean, bad if any plant is."""
    w = risk_weights(js, problem.cvar)
    track, force, bad = terms
    out = (w @ js, (w @ track, w @ force, jnp.any(bad)))
    return out if jac is None else out + (w @ jac,)


def rollout_terms(theta, problem: TuningProblem):
    """``trajectory_terms`` of the rollout at θ: of the nominal plant, or the
    risk-weighted mean over the robust problem's plants."""
    s = scenario_of(theta, problem)
    if not problem.plants:
        return trajectory_terms(simulate(s), problem)
    arms, walls = training_plants(problem.plants, problem.seed)
    js, terms = jax.vmap(lambda a, w: trajectory_terms(simulate(s.replace(arm=a, wall=w)), problem, w))(
        arms, walls)
    return _aggregate(js, terms, problem)


def _forward_terms(theta, problem: TuningProblem):
    """``(J_sim, ∂J_sim/∂θ[tuned], terms)`` by ``forward_gradient``, over the
    nominal plant or each robust plant (then aggregated as ``rollout_terms``)."""
    idx = jnp.asarray(problem.tuned_index)
    v0 = theta[idx]

    def one(arm, wall):
        def make(v):
            s = scenario_of(theta.at[idx].set(v), problem)
            return s if arm is None else s.replace(arm=arm, wall=wall)

        return forward_gradient(make, lambda traj: trajectory_terms(traj, problem, wall), v0, has_aux=True)

    if not problem.plants:
        return one(None, None)
    js, jac, terms = jax.vmap(one)(*training_plants(problem.plants, problem.seed))
    j, terms, g = _aggregate(js, terms, problem, jac)
    return j, g, terms


def penalty_term(theta, problem: TuningProblem):
    """The penalty at θ: Theorem 1's on the tuned schedules with the paper's
    others (α from θ's last entry), or with ``certificate="floquet"``
    ``((r_min - r) / r_min)²`` where the decay rate r over the horizon is
    below r_min = ``min_decay_rate``; plus, when the filter is tuned, the
    contact damping's ``((ζ_margin - ζ) / ζ_margin)²`` where ζ < ζ_margin."""
    base = problem.base()
    schedules, T, alpha = decode_theta(theta, problem)
    s = {"Md": base.Md, "Cd": base.Cd, "Kd": base.Kd, **dict(zip(problem.schedules, schedules))}
    if problem.certificate == "floquet":
        rate = -horizon_log_multiplier(problem, s["Md"], s["Cd"], s["Kd"]) / problem.horizon
        pen = (jax.nn.relu(problem.min_decay_rate - rate) / problem.min_decay_rate) ** 2
    else:
        ts = jnp.linspace(0.0, problem.horizon, _PENALTY_POINTS)
        pen = stability_penalty(s["Md"], s["Cd"], s["Kd"], alpha, ts, margin=problem.margin)
    if problem.tune_filter:
        zeta = contact_damping(problem, scenario_of(theta, problem))
        pen = pen + (jax.nn.relu(problem.zeta_margin - zeta) / problem.zeta_margin) ** 2
    return pen


def contact_damping(problem: TuningProblem, s) -> jax.Array:
    """ζ [-] of the least-damped mode of ``s``'s linearised contact loop over
    the nominal plant's contact instants (``contact_times`` of the problem's
    scenario): ``contact_stability(s, times).damping``."""
    return contact_stability(s, _contact_times(problem.arm, problem.horizon)).damping


def horizon_log_multiplier(problem: TuningProblem, Md, Cd, Kd) -> jax.Array:
    """ln |μ| of the largest multiplier of (4) over [0, horizon]: the
    monodromy of the schedules repeated with the horizon as their period.
    Traceable (its steps are fixed per problem, ``_horizon_steps``)."""
    return floquet_log_multiplier(Md, Cd, Kd, problem.horizon,
                                  steps=_horizon_steps(problem.arm, problem.horizon))


@functools.lru_cache(maxsize=16)
def _horizon_steps(arm: str, horizon: float) -> int:
    # Twice what the paper's schedules need (``floquet_steps``): a tuned
    # schedule may be faster, and the steps must be fixed to trace.
    with jax.ensure_compile_time_eval():
        base = base_scenario(arm, horizon)
        return 2 * floquet_steps(base.Md, base.Cd, base.Kd, horizon)


@functools.lru_cache(maxsize=16)
def _contact_times(arm: str, horizon: float):
    with jax.ensure_compile_time_eval():  # concrete even when first asked inside a trace
        return contact_times(base_scenario(arm, horizon))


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
        return rollout_terms(theta.at[idx].set(v), problem)

    if mode == "forward":
        # The tuned directions ride as members of one batch (forward_gradient).
        j_sim, jac, aux = _forward_terms(theta, problem)
    elif mode == "grad":
        (j_sim, aux), jac = jax.value_and_grad(sub, has_aux=True)(theta[idx])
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
def batched_cost(thetas, problem):
    def one(theta):
        j_sim, (track, force, bad) = rollout_terms(theta, problem)
        stab = penalty_term(theta, problem)
        j = jnp.where(bad, jnp.inf, j_sim + problem.weights.stab * stab)
        return j, dict(track=track, force=force, stab=stab, bad=bad)

    return jax.vmap(one)(thetas)


def cost(theta, problem: TuningProblem) -> float:
    """J at one θ (no gradient), as a float."""
    return float(batched_cost(jnp.asarray(theta)[None], problem)[0][0])


def certificate(problem: TuningProblem, replacements: dict) -> dict:
    """``check_stability`` of the tuned schedules in ``replacements`` (name ->
    schedule, as ``Scenario.replace`` takes them) with the paper's others;
    when the problem tunes the filter, also the contact damping ζ of the
    tuned scenario and whether it meets ``zeta_margin``."""
    base = problem.base()
    s = {"Md": base.Md, "Cd": base.Cd, "Kd": base.Kd, **replacements}
    r = check_stability(s["Md"], s["Cd"], s["Kd"], problem.horizon)
    out = dict(feasible=bool(r.feasible), alpha_min=float(r.alpha_min),
               alpha_max=float(r.alpha_max), alpha_best=float(r.alpha_best), margin=float(r.margin))
    out["certificate"] = problem.certificate
    if problem.certificate == "floquet":
        fl = check_floquet(s["Md"], s["Cd"], s["Kd"], period=problem.horizon,
                           steps=_horizon_steps(problem.arm, problem.horizon))
        out.update(floquet_stable=bool(fl.feasible), floquet_log_mu=fl.log_max_multiplier,
                   floquet_decay_rate=fl.decay_rate, floquet_period=fl.period,
                   floquet_rate_ok=fl.decay_rate >= problem.min_decay_rate)
    if problem.tune_filter:
        zeta = float(contact_damping(problem, base.replace(**replacements)))
        out.update(contact_damping=zeta, contact_damping_ok=zeta >= problem.zeta_margin)
    return out


# ------------------------------------------------------- held-out plants


def held_out_seed(problem: TuningProblem):
    """The seed of the held-out plants: a second stream, ``(seed, 1)``, beside
    the training plants' ``seed``, so that no held-out plant is one the
    optimiser saw."""
    return (problem.seed, 1)


def evaluate_held_out(problem: TuningProblem, candidates: dict, plants: int, seed=None) -> dict:
    """Rollout cost J_sim on ``plants`` fresh random plants, per candidate.

    ``candidates``: ``{label: {schedule name: schedule}}``, e.g. ``{"tuned":
    result.schedules(), "paper": {}}`` (an empty dict: the paper's
    schedules). ``seed``: the plants' seed (default ``held_out_seed``).
    J_sim is J without the penalty (which does not depend on the plant):
    ``w_track ‖e_rms‖² + w_force g²`` on each plant's own wall. Returns
    ``{label: {"mean", "p95", "max", "diverged", "costs"}}``; a diverged
    plant counts as J = inf, so the mean and p95 are inf if any diverged.
    """
    if problem.arm != "table1":
        raise ValueError(f"held out plants: drawn from Table I's arm and the paper's wall; arm={problem.arm!r}")
    if not (isinstance(plants, int) and plants >= 1):
        raise ValueError(f"held out plants: must be an int >= 1, got {plants!r}")
    arms, walls = plant_batch(draw_plants(plants, held_out_seed(problem) if seed is None else seed))
    out = {}
    for label, schedules in candidates.items():
        js, bad = _plant_costs(problem.base().replace(**schedules), arms, walls, problem)
        js = np.where(np.asarray(bad), np.inf, np.asarray(js))
        out[label] = dict(mean=float(np.mean(js)), p95=float(np.percentile(js, 95, method="linear"))
                          if np.all(np.isfinite(js)) else math.inf,
                          max=float(np.max(js)), diverged=int(np.sum(~np.isfinite(js))), costs=js.tolist())
    return out


def rollout_cost(problem: TuningProblem, replacements: dict) -> dict:
    """J_sim and its terms on the problem's own (nominal) plant, for the
    scenario ``problem.base().replace(**replacements)`` (e.g. a result's
    ``replacements()``; ``{}``: the paper's): ``{"J", "track", "force", "bad"}``
    (track [m²], force [N²] or [m²])."""
    j, (track, force, bad) = _nominal_terms(problem.base().replace(**replacements), problem)
    return dict(J=float(j), track=float(track), force=float(force), bad=bool(bad))


@functools.partial(jax.jit, static_argnums=1)
def _nominal_terms(s, problem):
    return trajectory_terms(simulate(s), problem)


@functools.partial(jax.jit, static_argnums=3)
def _plant_costs(s, arms, walls, problem):
    def one(arm, wall):
        j, (_, _, bad) = trajectory_terms(simulate(s.replace(arm=arm, wall=wall)), problem, wall)
        return j, bad

    return jax.vmap(one)(arms, walls)
