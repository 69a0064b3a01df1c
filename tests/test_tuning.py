"""Schedule tuning (udejax.tune): gradients, descent, resume, constraints, flags.

Every rollout here is 1.8 s (the first contact is at 1.59 s, so both cost
terms are live) with 2 starts, so one compiled program serves every test.
"""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "tuning"))
import _cli  # noqa: E402  (the scripts' shared command line)

PROBLEM = u.tune.TuningProblem(target="Kd", horizon=1.8)
STARTS = 2


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 4-iteration run straight through, and the same run stopped after 2 and resumed."""
    a = str(tmp_path_factory.mktemp("straight"))
    b = str(tmp_path_factory.mktemp("resumed"))
    straight = u.tune.tune_schedule(PROBLEM, steps=4, starts=STARTS, out=a, progress=False)
    first = u.tune.tune_schedule(PROBLEM, steps=4, starts=STARTS, out=b, stop_after=2, progress=False)
    resumed = u.tune.tune_schedule(PROBLEM, steps=4, starts=STARTS, resume=b, progress=False)
    return dict(straight=straight, first=first, resumed=resumed, dir_a=a, dir_b=b)


@pytest.mark.slow
def test_gradient_matches_finite_differences():
    # α = 0.2 1/s is below the paper's alpha_min (0.43), so the Theorem 1
    # penalty is active too and all three terms enter the gradient.
    theta = H.initial_theta(PROBLEM).at[4].set(np.log(0.2))
    j, g, terms = H.batched_cost_and_grad(jnp.stack([theta] * STARTS), PROBLEM, "forward")
    assert float(terms["stab"][0]) > 0 and float(terms["force"][0]) > 0
    # h = 1e-5: at 1e-4 the central difference of the peak force picks up the
    # ripple of RK4 stepping through the wall's kink (0.8 % off in ω); at 1e-5
    # and 1e-6 it agrees with forward mode to 1e-6.
    for i, h in ((0, 1e-5), (1, 1e-5), (4, 1e-5)):
        pair = jnp.stack([theta.at[i].add(h), theta.at[i].add(-h)])
        jp, jm = np.asarray(H.batched_cost_and_grad(pair, PROBLEM, "forward")[0])
        fd = (jp - jm) / (2 * h)
        assert abs(float(g[0, i]) - fd) <= 1e-4 * abs(fd) + 1e-7, (i, float(g[0, i]), fd)
    # Untuned entries (offset, phase) get no gradient.
    assert float(g[0, 2]) == 0.0 and float(g[0, 3]) == 0.0


@pytest.mark.slow
def test_steps_lower_cost_from_paper_schedule(runs):
    r = runs["straight"]
    assert r.initial_params == {"amplitude": 10.0, "frequency": pytest.approx(np.pi / 2),
                                "offset": 20.0, "phase": 0.0}
    # The run's cost comes from a batch of starts, this one from a single
    # rollout: a block that one start takes across a contact switch is
    # redone for the whole batch, which moves the last digits only.
    assert r.initial_cost == pytest.approx(H.cost(H.initial_theta(PROBLEM), PROBLEM), rel=1e-10)
    assert r.final_cost < 0.97 * r.initial_cost
    # The reported final cost is the cost of the reported parameters.
    theta = H.encode(r.schedule(), r.alpha)
    assert H.cost(theta, PROBLEM) == pytest.approx(r.final_cost, rel=1e-9)
    assert r.iterations == 4 and r.rollouts == 4 * STARTS


@pytest.mark.slow
def test_resume_continues_where_it_left_off(runs):
    first, resumed, straight = runs["first"], runs["resumed"], runs["straight"]
    assert first.iterations == 2 and resumed.iterations == 4
    np.testing.assert_allclose(resumed.history["costs"][:2], first.history["costs"], rtol=1e-12)
    np.testing.assert_allclose(resumed.history["costs"], straight.history["costs"], rtol=1e-9)
    assert resumed.params == pytest.approx(straight.params, rel=1e-9)
    # Resuming with other settings is refused.
    with pytest.raises(ValueError, match="different run"):
        u.tune.tune_schedule(PROBLEM, steps=5, starts=STARTS, resume=runs["dir_b"], progress=False)


def test_parameters_satisfy_constraints_by_construction(runs):
    rng = np.random.default_rng(0)
    thetas = rng.normal(scale=8.0, size=(2000, 5))
    for theta in thetas:
        s, alpha = H.decode(jnp.asarray(theta))
        a, w, b = float(s.amplitude), float(s.frequency), float(s.offset)
        assert b > abs(a) > 0 and w > 0 and float(alpha) > 0
    for key in ("straight", "resumed"):
        p = runs[key].params
        assert p["offset"] > abs(p["amplitude"]) > 0 and p["frequency"] > 0


def test_the_cost_terms_are_the_metrics_of_a_fresh_rollout(runs):
    """The saved terms are the cost as documented, recomputed from a rollout of
    the tuned schedule through the public API: track = ‖noncontact RMS
    error‖² [m²], force = (peak |f1|)² [N²], J = w·(track, force, stab)."""
    r = runs["straight"]
    tr = u.simulate(u.paper_scenario(t_final=PROBLEM.horizon, Kd=r.schedule()))
    track = float(np.sum(np.asarray(u.noncontact_rms_error(tr)) ** 2))
    force = float(u.peak_contact_force(tr)) ** 2
    assert track > 0 and force > 0
    # measured: the batch of starts against this single rollout, 1.6e-14 (track)
    # and 8.9e-16 (force)
    assert r.cost_terms["track"] == pytest.approx(track, rel=2e-13)
    assert r.cost_terms["force"] == pytest.approx(force, rel=2e-13)
    w = PROBLEM.weights
    assert r.final_cost == pytest.approx(w.track * track + w.force * force + w.stab * r.cost_terms["stab"],
                                         rel=1e-10)


def test_decode_inverts_encode():
    """θ ↔ (schedule, α): b = e^θ2, a = b σ(θ0), ω = e^θ1, φ = θ3, α = e^θ4,
    and encode undoes it (a negative amplitude as |a| with φ + π)."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        b = rng.uniform(5.0, 40.0)
        s = u.sinusoid(rng.uniform(0.05, 0.95) * b, rng.uniform(0.2, 5.0), b, rng.uniform(-3.0, 3.0))
        alpha = rng.uniform(0.1, 10.0)
        back, alpha_back = H.decode(H.encode(s, alpha))
        for name in ("amplitude", "frequency", "offset", "phase"):
            assert float(getattr(back, name)) == pytest.approx(float(getattr(s, name)), rel=1e-12), name
        assert float(alpha_back) == pytest.approx(alpha, rel=1e-12)
    theta = jnp.array([0.0, np.log(2.0), np.log(20.0), 0.3, np.log(0.5)])
    s, alpha = H.decode(theta)
    assert (float(s.amplitude), float(s.frequency), float(s.offset), float(s.phase), float(alpha)) == \
        pytest.approx((10.0, 2.0, 20.0, 0.3, 0.5), rel=1e-14)


def test_certificate_in_result_json_matches_fresh_check(runs):
    with open(os.path.join(runs["dir_a"], "result.json")) as fh:
        saved = json.load(fh)
    for key in ("initial_params", "initial_cost", "params", "final_cost", "cost_terms",
                "iterations", "stability", "gradient_mode", "seconds"):
        assert key in saved
    base = u.paper_scenario(t_final=PROBLEM.horizon)
    fresh = u.check_stability(base.Md, base.Cd, u.sinusoid(**saved["params"]), PROBLEM.horizon)
    assert saved["stability"]["feasible"] is bool(fresh.feasible) is True
    for k in ("alpha_min", "alpha_max", "margin"):
        assert saved["stability"][k] == pytest.approx(getattr(fresh, k), rel=1e-9)
    assert u.tune.TuningResult.load(os.path.join(runs["dir_a"], "result.json")) == runs["straight"]


@pytest.mark.parametrize("argv, flag", [
    (["--w-track", "-1"], "--w-track"),
    (["--w-stab", "-0.5"], "--w-stab"),
    (["--tune", "phase,stiffness"], "--tune"),
    (["--horizon", "0"], "--horizon"),
    (["--steps", "0"], "--steps"),
])
def test_bad_flags_name_the_flag(argv, flag, capsys):
    with pytest.raises(SystemExit) as err:
        _cli.run_script("Kd", argv)
    assert err.value.code == 2
    assert f"argument {flag}:" in capsys.readouterr().err


def test_bad_api_arguments_raise_value_error():
    with pytest.raises(ValueError, match="horizon"):
        u.tune.TuningProblem(horizon=0.0)
    with pytest.raises(ValueError, match="unknown parameter 'stiffness'"):
        u.tune.TuningProblem(tune=("stiffness",))
    with pytest.raises(ValueError, match="weights.force"):
        u.tune.TuningProblem(weights=u.tune.TuningWeights(force=-1.0))
    with pytest.raises(ValueError, match="target"):
        u.tune.TuningProblem(target="Md")


def test_frequency_step_shrinks_with_the_horizon():
    """One log-ω step shifts the phase by about ω·t·δ at time t, so the step is
    scaled by 4 s / horizon beyond 4 s (and left alone below)."""
    assert H.frequency_step_scale(2.0) == 1.0
    assert H.frequency_step_scale(16.0) == pytest.approx(0.25)


def test_progress_line_counts_and_leaves_out_unknown_terms(capsys):
    bar = H.Progress(81, True, unit="rollouts")
    bar.update(8, 1.5, None, 1.4)
    bar.close()  # captured stderr is a log: a count between logged ones is written at the end
    line = capsys.readouterr().err
    assert "rollouts 8/81" in line and "J=1.5" in line and "best 1.4" in line
    assert "nan" not in line and "track" not in line
    H.Progress(20, True).update(3, 2.0, dict(track=1e-7, force=0.5, stab=0.0), 1.9)
    line = capsys.readouterr().err
    assert "it 3/20" in line and "track 1e-07 force 0.5 stab 0" in line


def test_signatures_and_reprs_use_the_public_names():
    import inspect
    import re

    import udejax as u

    text = str(inspect.signature(u.tune.tune_schedule)) + repr(u.tune.TuningProblem())
    assert "TuningProblem(" in text and "TuningWeights(" in text
    assert re.search(r"(?<!Tuning)(Problem|Weights)\b", text) is None, text


def test_history_says_which_iterates_were_certified(runs):
    for name in ("straight", "resumed"):
        r = runs[name]
        certified = np.array(r.history["certified"])
        assert certified.shape == np.array(r.history["costs"]).shape == (r.iterations, STARTS)
        assert certified.dtype == bool
    np.testing.assert_array_equal(runs["resumed"].history["certified"], runs["straight"].history["certified"])


# The best-iterate rule, on scripted iterates: (J, Theorem 1 penalty) per
# iteration and start. A zero penalty certifies; J = NaN marks a start
# whose rollout failed.
SCRIPT = [
    [(1.0, 0.3), (np.nan, 0.0)],  # uncertified; certified, but not finite
    [(2.0, 0.0), (0.5, 0.2)],  # the first certified, dearer than what came before; a cheaper uncertified
    [(0.4, 0.1), (3.0, 0.0)],  # the cheapest of all, uncertified; a dearer certified
    [(5.0, 0.2), (1.5, 0.0)],  # a cheaper certified one: the best
]


def test_a_certified_iterate_beats_every_cheaper_uncertified_one(monkeypatch):
    """tune_schedule keeps the lowest J among the certified iterates once
    one is certified, and the lowest J of all before that; a J that is not
    finite is never kept. J and its gradient are scripted in place of the
    rollouts (the rule reads nothing else), and Adam steps on the scripted
    gradient, so each iterate is a θ of its own."""
    seen = []

    def scripted(thetas, problem, mode):
        it = len(seen)
        seen.append(np.asarray(thetas))
        j, stab = (jnp.asarray(v) for v in zip(*SCRIPT[it]))
        grad = jnp.ones_like(thetas) * jnp.array([[1.0], [-1.0]]) * (it + 1)
        return j, grad, dict(track=j / 2, force=j / 4, stab=stab, bad=jnp.isnan(j))

    # The module's own global, the one tune_schedule calls.
    monkeypatch.setitem(u.tune.tune_schedule.__globals__, "batched_cost_and_grad", scripted)
    r = u.tune.tune_schedule(PROBLEM, steps=len(SCRIPT), starts=2, progress=False)
    assert len(seen) == len(SCRIPT) and not np.allclose(seen[3][1], seen[0][1])
    assert r.history["best"] == [1.0, 2.0, 2.0, 1.5]
    np.testing.assert_array_equal(r.history["certified"],
                                  [[False, True], [True, False], [False, True], [False, True]])
    assert r.final_cost == 1.5 and r.initial_cost == 1.0
    assert r.cost_terms == dict(track=0.75, force=0.375, stab=0.0, J=1.5)
    schedule, _ = H.decode(jnp.asarray(seen[3][1]))  # iteration 3's start 1
    assert r.params == pytest.approx(H.schedule_params(schedule), rel=1e-12)


GRID = u.tune.TuningProblem(target="Kd", tune=("offset", "phase"), horizon=0.3)


def test_grid_search_over_several_chunks_finds_the_least_cost_of_all_points():
    """A 3 x 3 grid (offsets 10, 20, 40; phases 0, 2π/3, 4π/3) in chunks of
    2: five chunks, the last padded. The least J is at point 7 (offset 40,
    phase 2π/3), the second point of the fourth chunk, and the last chunk's
    is higher. Each point's J is computed apart: its own rollout's terms
    through the public API, plus the least Theorem 1 penalty over the
    grid's 25 α from 1 to 1e5 1/s."""
    g = u.tune.grid_search(GRID, 3, batch=2, progress=False)
    assert g.rollouts == 9
    alphas = jnp.log(jnp.logspace(0.0, 5.0, 25))
    least_penalty = jax.jit(jax.vmap(lambda th, a: H.penalty_term(th.at[GRID.alpha_index].set(a), GRID),
                                     in_axes=(None, 0)))
    w = GRID.weights
    js = []
    for offset in (10.0, 20.0, 40.0):
        for phase in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
            kd = u.sinusoid(offset / 2, np.pi / 2, offset, phase)  # amplitude at the paper's ratio, 1/2
            tr = u.simulate(u.paper_scenario(t_final=GRID.horizon, Kd=kd))
            track = float(np.sum(np.asarray(u.noncontact_rms_error(tr)) ** 2))
            force = float(u.peak_contact_force(tr)) ** 2
            stab = float(jnp.min(least_penalty(H.encode(kd, 1.0), alphas)))
            js.append(w.track * track + w.force * force + w.stab * stab)
    assert int(np.argmin(js)) == 7 and js[8] > js[7]
    assert g.cost == pytest.approx(min(js), rel=1e-10)
    assert g.params == pytest.approx(dict(amplitude=20.0, frequency=np.pi / 2, offset=40.0, phase=2 * np.pi / 3),
                                     rel=1e-12)
