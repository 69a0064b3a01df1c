"""Tuning K_d and C_d together (``TuningProblem(target="Kd+Cd")``,
tuning/optimize_impedance.py): θ's layout, the gradient against central
differences, a run that resumes where it stopped, and the saved result.

Every rollout is 1.8 s (the first contact is at 1.59 s, so both cost terms
are live) with 2 starts: one compiled program serves every test. A file of
its own, so that the test workers run it beside test_tuning.py.
"""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
sys.path.insert(0, os.path.join(ROOT, "tuning"))
import _cli  # noqa: E402  (the scripts' shared command line)

PROBLEM = u.tune.TuningProblem(target="Kd+Cd", horizon=1.8)
STARTS = 2


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 3-iteration run straight through, and the same run stopped after 1 and resumed."""
    a, b = str(tmp_path_factory.mktemp("straight")), str(tmp_path_factory.mktemp("resumed"))
    straight = u.tune.tune_schedule(PROBLEM, steps=3, starts=STARTS, out=a, progress=False)
    u.tune.tune_schedule(PROBLEM, steps=3, starts=STARTS, out=b, stop_after=1, progress=False)
    resumed = u.tune.tune_schedule(PROBLEM, steps=3, starts=STARTS, resume=b, progress=False)
    return dict(straight=straight, resumed=resumed, dir_a=a)


def test_theta_holds_each_schedule_then_alpha():
    assert PROBLEM.schedules == ("Kd", "Cd") and PROBLEM.alpha_index == 8
    assert PROBLEM.tuned_index == (0, 1, 4, 5)
    assert PROBLEM.labels() == ("Kd.amplitude", "Kd.frequency", "Cd.amplitude", "Cd.frequency")
    base = PROBLEM.base()
    theta = H.initial_theta(PROBLEM)
    (kd, cd), alpha = H.decode_schedules(theta)
    for got, want in ((kd, base.Kd), (cd, base.Cd)):
        for name in ("amplitude", "frequency", "offset", "phase"):
            assert float(getattr(got, name)) == pytest.approx(float(getattr(want, name)), rel=1e-12, abs=1e-12)
    assert float(alpha) > 0
    # The penalty sees both tuned schedules: at α = 1 1/s, where P2's
    # margin is short for the paper's, moving either schedule's amplitude or
    # frequency moves it.
    low = theta.at[8].set(0.0)
    base_penalty = float(H.penalty_term(low, PROBLEM))
    assert base_penalty > 0.0
    for i in (0, 1, 4, 5):
        moved = float(H.penalty_term(low.at[i].add(1.0), PROBLEM))
        assert abs(moved - base_penalty) > 1e-3 * base_penalty, (i, moved, base_penalty)
    with pytest.raises(ValueError, match="decode: θ of one schedule has 5 entries"):
        H.decode(theta)
    with pytest.raises(ValueError, match=r"target: must be one of \('Kd', 'Cd', 'Kd\+Cd'\)"):
        u.tune.TuningProblem(target="Md")


@pytest.mark.slow
def test_the_joint_gradient_matches_central_differences():
    # α below the paper's alpha_min, so the Theorem 1 penalty enters too.
    theta = H.initial_theta(PROBLEM).at[8].set(np.log(0.2))
    j, g, terms = H.batched_cost_and_grad(jnp.stack([theta] * STARTS), PROBLEM, "forward")
    assert float(terms["stab"][0]) > 0 and float(terms["force"][0]) > 0
    h = 1e-5
    for i in (0, 1, 4, 5, 8):  # K_d's a and log ω, C_d's a and log ω, log α
        pair = jnp.stack([theta.at[i].add(h), theta.at[i].add(-h)])
        jp, jm = np.asarray(H.batched_cost_and_grad(pair, PROBLEM, "forward")[0])
        fd = (jp - jm) / (2 * h)
        assert abs(fd) > 1e-6
        assert abs(float(g[0, i]) - fd) <= 1e-4 * abs(fd) + 1e-7, (i, float(g[0, i]), fd)
    # Untuned entries (each schedule's offset and phase) get no gradient.
    assert np.all(np.asarray(g[0, [2, 3, 6, 7]]) == 0.0)



@pytest.mark.slow
def test_a_joint_run_resumes_saves_and_certifies_both_schedules(runs):
    r, again = runs["straight"], runs["resumed"]
    assert again.params == r.params and again.final_cost == r.final_cost
    assert r.final_cost <= r.initial_cost and set(r.params) == {"Kd", "Cd"}
    assert r.initial_params["Cd"] == {"amplitude": 0.5, "frequency": pytest.approx(np.pi / 2),
                                      "offset": 1.0, "phase": 0.0}
    with pytest.raises(ValueError, match="use schedules"):
        r.schedule()
    loaded = u.tune.TuningResult.load(os.path.join(runs["dir_a"], "result.json"))
    assert loaded.target == "Kd+Cd" and loaded.params == r.params
    with open(os.path.join(runs["dir_a"], "result.json")) as fh:
        assert json.load(fh)["gradient_mode"] == "forward"
    # Theorem 1 on both tuned schedules at once, afresh.
    s = r.schedules()
    base = PROBLEM.base()
    fresh = u.check_stability(base.Md, s["Cd"], s["Kd"], PROBLEM.horizon)
    assert r.stability["feasible"] is True and bool(fresh.feasible)
    assert r.stability["alpha_min"] == pytest.approx(float(fresh.alpha_min), rel=1e-9)
    # The saved terms are those of a fresh rollout with both tuned schedules.
    tr = u.simulate(base.replace(**s))
    assert r.cost_terms["track"] == pytest.approx(float(jnp.sum(u.noncontact_rms_error(tr) ** 2)), rel=1e-6)
    assert r.cost_terms["force"] == pytest.approx(float(u.peak_contact_force(tr)) ** 2, rel=1e-6)


def test_the_impedance_script_takes_every_flag_of_the_others(monkeypatch):
    seen = {}
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: seen.update(kw, target=target))
    _cli.run_script("Kd+Cd", ["--steps", "3", "--tune", "phase", "--grid", "3", "--no-progress"])
    assert seen["target"] == "Kd+Cd" and seen["steps"] == 3 and seen["grid"] == 3
    assert seen["tune"] == ("amplitude", "frequency", "phase") and seen["out"].endswith("tune_impedance")
    assert _cli._flat({"Kd": {"amplitude": 1.0}, "Cd": {"amplitude": 2.0}}) == \
        {"Kd.amplitude": 1.0, "Cd.amplitude": 2.0}


@pytest.mark.slow
def test_a_joint_run_killed_mid_run_resumes_to_the_same_result(tmp_path):
    """The script, SIGKILLed once its state holds an iteration, then resumed:
    the same result as a run straight through (the state is written
    atomically, so a kill loses at most the iteration under way)."""
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    cache = jax.config.jax_compilation_cache_dir
    if cache:  # the subprocess reads the suite's compiled programs
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    proc = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "tuning", "optimize_impedance.py"), "--out", str(out), "--steps", "8",
         "--starts", str(STARTS), "--horizon", str(PROBLEM.horizon), "--no-progress"],
        cwd=str(tmp_path), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done, deadline = 0, time.monotonic() + 600
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if (out / "state.npz").exists():
                with np.load(out / "state.npz") as z:
                    done = json.loads(str(z["meta"]))["iteration"]
                if done >= 1:
                    break
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert 1 <= done < 8, done  # killed mid-run, after an iteration was saved
    resumed = u.tune.tune_schedule(PROBLEM, steps=8, starts=STARTS, resume=str(out), progress=False)
    straight = u.tune.tune_schedule(PROBLEM, steps=8, starts=STARTS, progress=False)
    assert resumed.iterations == 8 and resumed.final_cost == pytest.approx(straight.final_cost, rel=1e-12)
    for name in ("Kd", "Cd"):
        for k, v in straight.params[name].items():
            assert resumed.params[name][k] == pytest.approx(v, rel=1e-12, abs=1e-15)
