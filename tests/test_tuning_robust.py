"""Robust tuning (``TuningProblem(plants=N, cvar=Q)``): the random plants,
the risk weights, the robust cost and gradient against one-by-one rollouts
and central differences, the held-out evaluation, and the script with
``--robust`` / ``--held-out`` / ``--nominal``.

The rollouts are 1.8 s (the first contact is at 1.59 s, so the force term
is live and the wall's drawn stiffness matters) on 3 training plants; the
script runs are 1.5 s, 2 iterations (so that the nominal run moves off
the paper's schedules), 1 start. Each plant of the loops below
is built on its own from the draws (``table1_arm``, ``paper_wall``), not
through ``plant_batch``, so the batch is held to an independent path.
"""

import json
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
sys.path.insert(0, os.path.join(ROOT, "tuning"))
import _cli  # noqa: E402  (the scripts' shared command line)
import optimize_impedance  # noqa: E402

HORIZON = 1.8
PROBLEM = u.tune.TuningProblem(target="Kd", horizon=HORIZON, plants=3, seed=0)
# The worst ceil(0.5 * 3) = 2 of the 3 plants.
PROBLEM_Q = u.tune.TuningProblem(target="Kd", horizon=HORIZON, plants=3, cvar=0.5, seed=0)


def _theta(problem):
    """The paper's K_d with its frequency moved (so Kd is not the base's) and
    α = 0.2 1/s, below the paper's alpha_min, so the penalty is > 0."""
    return H.initial_theta(problem).at[1].add(0.15).at[4].set(np.log(0.2))


def _plant(draws, i):
    """Plant i of ``draws``, built on its own: ``(arm, wall)``."""
    arm = u.plant.table1_arm(m1=2.0 * float(draws["m1_scale"][i]), m2=0.85 * float(draws["m2_scale"][i]),
                             payload=float(draws["payload"][i]))
    return arm, u.plant.paper_wall(stiffness=float(draws["stiffness"][i]))


def _loop_costs(scenario, draws, weights):
    """J_sim = w_track ‖e_rms‖² + w_force (peak |f1|)² of each plant, one
    ``simulate`` each; and each plant's peak force and diverged flag."""
    js, forces, bad = [], [], []
    for i in range(len(draws["stiffness"])):
        arm, wall = _plant(draws, i)
        tr = u.simulate(scenario.replace(arm=arm, wall=wall))
        track = float(jnp.sum(u.noncontact_rms_error(tr) ** 2))
        f = float(u.peak_contact_force(tr))
        js.append(weights.track * track + weights.force * f**2)
        forces.append(f)
        bad.append(bool(tr.diverged))
    return np.asarray(js), np.asarray(forces), np.asarray(bad)


# ------------------------------------------------------------ draw_plants


def test_draw_plants_is_reproducible_in_range_and_log_uniform_in_stiffness():
    a, b = u.plant.draw_plants(6, 7), u.plant.draw_plants(6, 7)
    assert set(a) == set(u.plant.PLANT_RANGES) == {"m1_scale", "m2_scale", "payload", "stiffness"}
    for k in a:
        assert a[k].shape == (6,)
        np.testing.assert_array_equal(a[k], b[k])
    # A second stream: other plants, and itself reproducible.
    c, c2 = u.plant.draw_plants(6, (7, 1)), u.plant.draw_plants(6, (7, 1))
    for k in a:
        assert np.all(c[k] != a[k]), k
        np.testing.assert_array_equal(c[k], c2[k])
    # Another seed, other plants.
    assert np.all(u.plant.draw_plants(6, 8)["stiffness"] != a["stiffness"])

    n = 20001
    d = u.plant.draw_plants(n, 3)
    assert u.plant.PLANT_RANGES["m1_scale"] == (0.8, 1.2) and u.plant.PLANT_RANGES["payload"] == (0.0, 1.0)
    assert u.plant.PLANT_RANGES["stiffness"] == (300.0, 3000.0)
    for k, (lo, hi) in (("m1_scale", (0.8, 1.2)), ("m2_scale", (0.8, 1.2)), ("payload", (0.0, 1.0)),
                        ("stiffness", (300.0, 3000.0))):
        x = d[k]
        assert np.all((x >= lo) & (x <= hi)), k
        # ... and the draw fills the range (not a narrower one).
        span = hi - lo
        assert x.min() < lo + 0.01 * span and x.max() > hi - 0.01 * span, (k, x.min(), x.max())
    # Uniform: mean at the middle (sd of the mean ~ 0.003 of the span).
    for k in ("m1_scale", "m2_scale", "payload"):
        lo, hi = u.plant.PLANT_RANGES[k]
        assert abs(d[k].mean() - (lo + hi) / 2) < 0.02 * (hi - lo), k
    # Log-uniform: log10 k uniform on [log10 300, log10 3000], so the median
    # is sqrt(300 * 3000) = 948.7 N/m (a uniform draw's would be 1650); the
    # sample median's log10 has sd 1 / (2 sqrt(n)) = 0.0035 here, so 5 % is > 5 sd.
    k = d["stiffness"]
    assert np.median(k) == pytest.approx(math.sqrt(300.0 * 3000.0), rel=0.05)
    logs = np.log10(k)
    assert np.mean(logs) == pytest.approx(0.5 * (np.log10(300.0) + np.log10(3000.0)), abs=0.01)
    # A quarter of the draws below 10^(log10 300 + 1/4).
    assert np.mean(logs < np.log10(300.0) + 0.25) == pytest.approx(0.25, abs=0.02)
    # The masses and payload are drawn independently of each other (not one number reused).
    assert abs(np.corrcoef(d["m1_scale"], d["m2_scale"])[0, 1]) < 0.05


@pytest.mark.parametrize("n", [0, -1, 2.5, "3", None])
def test_draw_plants_refuses_a_bad_n(n):
    with pytest.raises(ValueError, match=r"draw_plants: n must be an int >= 1"):
        u.plant.draw_plants(n, 0)


def test_draw_plants_takes_a_numpy_int():
    assert u.plant.draw_plants(np.int64(2), 0)["stiffness"].shape == (2,)


def test_plant_batch_stacks_the_draws_as_table1_arms_and_paper_walls():
    n = 4
    draws = u.plant.draw_plants(n, 5)
    arm, wall = u.plant.plant_batch(draws)
    leaves = jax.tree_util.tree_leaves((arm, wall))
    assert leaves and all(jnp.shape(x)[0] == n for x in leaves)
    np.testing.assert_allclose(arm.m1, 2.0 * draws["m1_scale"], rtol=1e-15)
    np.testing.assert_allclose(arm.m2, 0.85 * draws["m2_scale"], rtol=1e-15)
    np.testing.assert_allclose(arm.payload, draws["payload"], rtol=1e-15)
    np.testing.assert_allclose(wall.stiffness, draws["stiffness"], rtol=1e-15)
    # Every field, plant by plant, is the one built on its own.
    for i in range(n):
        want = _plant(draws, i)
        got = jax.tree_util.tree_map(lambda x, i=i: x[i], (arm, wall))
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_allclose(g, w, rtol=1e-15)
    assert float(arm.l1[0]) == 1.0 and float(wall.position[0]) == 1.16
    bad = dict(draws)
    del bad["payload"]
    with pytest.raises(ValueError, match="payload"):
        u.plant.plant_batch(bad)


# ------------------------------------------------------------ risk weights


def test_risk_weights_average_the_worst_fraction():
    costs = jnp.asarray([3.0, 1.0, 4.0, 1.5, 9.0, 2.0, 6.0, 5.0])
    np.testing.assert_array_equal(u.tune.risk_weights(costs, 1.0), np.full(8, 1 / 8))
    # cvar = 0.25 of 8: the two largest, 9 (index 4) and 6 (index 6), 1/2 each.
    w = np.asarray(u.tune.risk_weights(costs, 0.25))
    np.testing.assert_array_equal(w, [0, 0, 0, 0, 0.5, 0, 0.5, 0])
    assert float(w @ costs) == 7.5
    # 0.5 of 3 plants: ceil(1.5) = 2 of them.
    np.testing.assert_allclose(u.tune.risk_weights(jnp.asarray([1.0, 3.0, 2.0]), 0.5), [0, 0.5, 0.5])
    # 0.3 of 10 is 3 plants (3.0000000000000004 in floating point must not round up to 4).
    w = np.asarray(u.tune.risk_weights(jnp.arange(10.0), 0.3))
    np.testing.assert_allclose(w, [0] * 7 + [1 / 3] * 3)
    # A tiny fraction still takes the worst one.
    np.testing.assert_array_equal(u.tune.risk_weights(costs, 0.01), [0, 0, 0, 0, 1, 0, 0, 0])
    # NaN counts as the worst (ahead of inf and of any finite cost).
    w = np.asarray(u.tune.risk_weights(jnp.asarray([1.0, np.nan, 3.0, 2.0]), 0.25))
    np.testing.assert_array_equal(w, [0, 1, 0, 0])
    w = np.asarray(u.tune.risk_weights(jnp.asarray([1.0, np.nan, 3.0, 2.0]), 0.5))
    np.testing.assert_array_equal(w, [0, 0.5, 0.5, 0])
    # The weights are constants under differentiation: d(w·c)/dc = w.
    c = jnp.asarray([1.0, 3.0, 2.0])
    g = jax.grad(lambda x: u.tune.risk_weights(x, 0.5) @ x)(c)
    np.testing.assert_allclose(g, [0, 0.5, 0.5])


# ------------------------------------------------------------ the problem


@pytest.mark.parametrize("kwargs, field", [
    (dict(plants=-1), "plants"),
    (dict(plants=2.0), "plants"),
    (dict(plants=2, arm="panda"), "plants"),
    (dict(plants=2, cvar=0), "cvar"),
    (dict(plants=2, cvar=1.5), "cvar"),
    (dict(plants=2, cvar=-0.5), "cvar"),
    (dict(plants=2, cvar=float("nan")), "cvar"),
    (dict(plants=0, cvar=0.5), "cvar"),
    (dict(cvar=0.5), "cvar"),
])
def test_a_bad_robust_problem_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        u.tune.TuningProblem(**kwargs)


def test_a_robust_problem_is_hashable_and_keeps_its_settings():
    p = u.tune.TuningProblem(plants=2, cvar=0.5, seed=3)
    assert (p.plants, p.cvar, p.seed) == (2, 0.5, 3)
    assert hash(p) == hash(u.tune.TuningProblem(plants=2, cvar=0.5, seed=3))
    assert p != u.tune.TuningProblem(plants=2, cvar=0.5, seed=4)
    assert u.tune.TuningProblem(plants=2, cvar=1).cvar == 1.0
    assert u.tune.held_out_seed(p) == (3, 1)


# ------------------------------------------------------ cost and gradient


@pytest.fixture(scope="module")
def loop():
    """Each training plant's J_sim at ``_theta``, one rollout each, and the penalty."""
    theta = _theta(PROBLEM)
    (kd,), _ = H.decode_schedules(theta)
    draws = u.plant.draw_plants(PROBLEM.plants, PROBLEM.seed)
    js, forces, bad = _loop_costs(PROBLEM.base().replace(Kd=kd), draws, PROBLEM.weights)
    penalty = float(H.penalty_term(theta, PROBLEM))
    return dict(theta=theta, js=js, forces=forces, bad=bad, penalty=penalty, kd=kd)


@pytest.mark.slow
def test_the_robust_cost_is_the_mean_of_one_by_one_rollouts(loop):
    js, theta = loop["js"], loop["theta"]
    assert not loop["bad"].any() and np.all(loop["forces"] > 0)  # every plant touches the wall
    assert loop["penalty"] > 0
    # The plants are not alike (else a mean of one plant would pass).
    assert js.max() > 1.05 * js.min(), js
    w_stab = PROBLEM.weights.stab
    assert H.cost(theta, PROBLEM) == pytest.approx(js.mean() + w_stab * loop["penalty"], rel=1e-9)
    # cvar = 0.5 of 3: the mean of the worst two, clearly not the mean of all.
    worst2 = np.sort(js)[-2:].mean()
    assert abs(worst2 - js.mean()) > 1e-3 * js.mean()
    assert H.cost(theta, PROBLEM_Q) == pytest.approx(worst2 + w_stab * loop["penalty"], rel=1e-9)
    # The nominal problem's cost is not any of these (the plants are used).
    nominal = u.tune.TuningProblem(target="Kd", horizon=HORIZON)
    tr = u.simulate(nominal.base().replace(Kd=loop["kd"]))
    j_nom = PROBLEM.weights.track * float(jnp.sum(u.noncontact_rms_error(tr) ** 2)) \
        + PROBLEM.weights.force * float(u.peak_contact_force(tr)) ** 2
    assert all(abs(j_nom - j) > 1e-3 * j for j in js)
    # A robust problem of another seed sees other plants.
    other = u.tune.TuningProblem(target="Kd", horizon=HORIZON, plants=3, seed=1)
    assert abs(H.cost(theta, other) - H.cost(theta, PROBLEM)) > 1e-3 * H.cost(theta, PROBLEM)


@pytest.mark.slow
def test_the_robust_cvar_gradient_matches_central_differences_and_grad_mode(loop):
    theta = loop["theta"]
    js = np.sort(loop["js"])
    # The worst two stay the worst two within ±h (else the cost has a kink there).
    assert js[1] > 1.01 * js[0]
    j, g, terms = H.batched_cost_and_grad(theta[None], PROBLEM_Q, "forward")
    j, g = float(j[0]), np.asarray(g[0])
    assert j == pytest.approx(H.cost(theta, PROBLEM_Q), rel=1e-9)
    assert float(terms["stab"][0]) > 0 and float(terms["force"][0]) > 0 and not bool(terms["bad"][0])
    h = 1e-5
    for i in (0, 1, 4):  # amplitude's s, log ω, log α
        fd = (H.cost(theta.at[i].add(h), PROBLEM_Q) - H.cost(theta.at[i].add(-h), PROBLEM_Q)) / (2 * h)
        assert abs(fd) > 1e-6, (i, fd)
        assert g[i] == pytest.approx(fd, rel=3e-3, abs=1e-7), (i, g[i], fd)
    # Untuned entries (offset, phase) get no gradient.
    assert g[2] == 0.0 and g[3] == 0.0
    jg, gg, _ = H.batched_cost_and_grad(theta[None], PROBLEM_Q, "grad")
    assert float(jg[0]) == pytest.approx(j, rel=1e-9)
    np.testing.assert_allclose(np.asarray(gg[0]), g, rtol=1e-6, atol=1e-10)


# ------------------------------------------------------- held-out plants


@pytest.mark.slow
def test_held_out_costs_are_one_by_one_rollouts_on_the_second_stream():
    m = 2
    seed = u.tune.held_out_seed(PROBLEM)
    assert seed == (0, 1)
    draws = u.plant.draw_plants(m, seed)
    train = u.plant.draw_plants(PROBLEM.plants, PROBLEM.seed)
    assert not set(draws["stiffness"]) & set(train["stiffness"])  # plants the optimiser never saw
    bad_kd = u.sinusoid(1.0, 1.0, 1e9, 0.0)  # far beyond what RK4 at the rollout's step can hold
    out = u.tune.evaluate_held_out(PROBLEM, {"paper": {}, "stiff": {"Kd": bad_kd}}, m)
    js, forces, bad = _loop_costs(PROBLEM.base(), draws, PROBLEM.weights)
    assert not bad.any() and np.all(forces > 0)
    p = out["paper"]
    np.testing.assert_allclose(p["costs"], js, rtol=1e-9)
    assert p["mean"] == pytest.approx(js.mean(), rel=1e-9)
    assert p["max"] == pytest.approx(js.max(), rel=1e-9)
    assert p["p95"] == pytest.approx(np.percentile(js, 95), rel=1e-9)
    assert js.min() < p["p95"] < js.max() and p["diverged"] == 0
    # A diverged plant counts as J = inf, and is counted.
    s = out["stiff"]
    assert s["diverged"] == m and s["costs"] == [math.inf] * m
    assert s["mean"] == s["p95"] == s["max"] == math.inf
    # An explicit seed takes those plants instead.
    again = u.tune.evaluate_held_out(PROBLEM, {"paper": {}}, m, seed=(0, 1))
    assert again["paper"]["costs"] == p["costs"]
    other = u.tune.evaluate_held_out(PROBLEM, {"paper": {}}, m, seed=5)
    assert all(abs(a - b) > 1e-6 * b for a, b in zip(other["paper"]["costs"], p["costs"]))


def test_held_out_refuses_bad_input():
    with pytest.raises(ValueError, match="held out plants: must be an int >= 1"):
        u.tune.evaluate_held_out(PROBLEM, {"paper": {}}, 0)
    with pytest.raises(ValueError, match="arm='panda'"):
        u.tune.evaluate_held_out(u.tune.TuningProblem(arm="panda", horizon=1.0), {"paper": {}}, 2)


# ---------------------------------------------------------------- script


@pytest.fixture(scope="module")
def script_runs(tmp_path_factory):
    """A robust run of the impedance script that runs its own nominal run
    first, then one that reuses that nominal run."""
    a, b = tmp_path_factory.mktemp("robust"), tmp_path_factory.mktemp("reuse")
    kw = dict(horizon=1.5, steps=2, starts=1, robust=2, held_out=2, progress=False)
    first = optimize_impedance.main(out=str(a), **kw)
    second = optimize_impedance.main(out=str(b), nominal=str(a / "nominal"), **kw)
    return dict(first=first, second=second, a=a, b=b, kw=kw)


@pytest.mark.slow
def test_the_robust_script_runs_its_nominal_run_and_evaluates_held_out_plants(script_runs):
    a = script_runs["a"]
    with open(a / "result.json") as fh:
        d = json.load(fh)
    assert d["plants"] == 2 and d["cvar"] == 1.0 and d["seed"] == 0 and d["horizon"] == 1.5
    h = d["held_out"]
    assert h["plants"] == 2 and h["seed"] == [0, 1]
    for k in ("tuned", "nominal_tuned", "paper"):
        costs = np.asarray(h["costs"][k])
        assert costs.shape == (2,) and np.all(np.isfinite(costs)), k
        assert h[k] == pytest.approx(costs.mean(), rel=1e-12), k
        assert h["p95"][k] == pytest.approx(np.percentile(costs, 95), rel=1e-12), k
        assert h["diverged"][k] == 0
    # The nominal run, into out/nominal: the nominal problem (0 plants), 4 starts.
    nominal = u.tune.TuningResult.load(str(a / "nominal" / "result.json"))
    assert nominal.plants == 0 and nominal.horizon == 1.5 and nominal.target == "Kd+Cd" and nominal.starts == 4
    assert os.path.exists(a / "nominal" / "state.npz")
    # The nominally tuned schedules are not the paper's (else the comparison says nothing).
    assert h["nominal_tuned"] != h["paper"]
    # The robust run starts from the nominal optimum (start 0), and reports
    # the paper's J on the robust problem as its initial cost.
    r = script_runs["first"]
    robust = u.tune.TuningProblem(target="Kd+Cd", horizon=1.5, plants=2)
    assert r.plants == 2 and r.iterations == 2 and r.rollouts == 4
    s = nominal.schedules()
    theta_nom = H.encode_schedules([s["Kd"], s["Cd"]], nominal.alpha)
    assert r.history["costs"][0][0] == pytest.approx(H.cost(theta_nom, robust), rel=1e-9)
    assert r.initial_cost == pytest.approx(H.cost(H.initial_theta(robust), robust), rel=1e-9)
    assert r.initial_cost != pytest.approx(r.history["costs"][0][0], rel=1e-6)


@pytest.mark.slow
def test_the_robust_script_reuses_a_given_nominal_run(script_runs, capsys):
    first, second, b = script_runs["first"], script_runs["second"], script_runs["b"]
    assert not os.path.exists(b / "nominal")
    with open(b / "result.json") as fh:
        h = json.load(fh)["held_out"]
    # The same nominal optimum, so the same start and the same held-out numbers.
    assert h["costs"]["nominal_tuned"] == first.held_out["costs"]["nominal_tuned"]
    assert h["costs"]["paper"] == first.held_out["costs"]["paper"]
    assert second.history["costs"][0][0] == pytest.approx(first.history["costs"][0][0], rel=1e-12)


@pytest.mark.slow
def test_a_nominal_run_of_another_problem_is_refused(script_runs, tmp_path):
    a, kw = script_runs["a"], script_runs["kw"]
    nominal = str(a / "nominal")
    with pytest.raises(ValueError, match=r"nominal: .*differs in \['horizon'\]"):
        optimize_impedance.main(out=str(tmp_path / "h"), nominal=nominal, **dict(kw, horizon=1.2))
    with pytest.raises(ValueError, match=r"nominal: .*differs in \['weights'\]"):
        optimize_impedance.main(out=str(tmp_path / "w"), nominal=nominal, w_track=1.0, **kw)
    # A robust run is no nominal one.
    with pytest.raises(ValueError, match=r"nominal: .*differs in \['plants'\]"):
        optimize_impedance.main(out=str(tmp_path / "p"), nominal=str(a), **kw)
    # Refused before any run: no nominal run of its own, no result.
    for n in ("h", "w", "p"):
        assert not (tmp_path / n / "nominal").exists() and not (tmp_path / n / "result.json").exists()


@pytest.mark.parametrize("argv, flag", [
    (["--cvar", "0.5"], "--cvar"),
    (["--nominal", "somewhere"], "--nominal"),
    (["--robust", "2", "--arm", "panda"], "--robust"),
    (["--held-out", "4", "--arm", "panda"], "--held-out"),
    (["--robust", "2", "--cvar", "0"], "--cvar"),
    (["--robust", "2", "--cvar", "1.5"], "--cvar"),
    (["--robust", "0"], "--robust"),
])
def test_the_command_line_refuses_robust_flags_that_do_not_fit(argv, flag, monkeypatch, capsys):
    called = []
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: called.append(kw))
    with pytest.raises(SystemExit) as e:
        _cli.run_script("Kd+Cd", argv + ["--no-progress"])
    assert e.value.code == 2 and not called
    assert flag in capsys.readouterr().err


def test_the_command_line_passes_the_robust_flags_on(monkeypatch):
    seen = {}
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: seen.update(kw, target=target))
    _cli.run_script("Kd+Cd", ["--robust", "2", "--cvar", "0.5", "--no-progress"])
    assert seen["robust"] == 2 and seen["cvar"] == 0.5 and seen["nominal"] is None and seen["plant_seed"] == 0
    # --robust defaults: 32 held-out plants, one start (the nominal optimum).
    assert seen["held_out"] == 32 and seen["starts"] == 1
    seen.clear()
    _cli.run_script("Kd", ["--robust", "3", "--held-out", "5", "--plant-seed", "7", "--nominal", "d",
                           "--starts", "2", "--no-progress"])
    assert (seen["robust"], seen["held_out"], seen["plant_seed"], seen["nominal"], seen["starts"]) == \
        (3, 5, 7, "d", 2)
    seen.clear()
    _cli.run_script("Kd", ["--no-progress"])
    assert seen["robust"] == 0 and seen["held_out"] == 0 and seen["starts"] == 4 and seen["cvar"] == 1.0
