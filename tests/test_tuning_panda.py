"""Tuning on the 7-DOF panda (``TuningProblem(arm="panda")``, the scripts'
``--arm panda``): the rollout's gradient against central differences, and
a short run that saves, reloads and certifies.

Every rollout is 0.3 s, before the panda scenario's circle meets the
surface (at about 1.52 s): the tracking term is live, the force term is 0.
One compiled program (the cost and its forward-mode gradient at one start)
serves every test. All slow; a file of its own, so that the test workers
run it beside the others.
"""

import os
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "tuning"))
import _cli  # noqa: E402  (the scripts' shared command line)

HORIZON = 0.3
PROBLEM = u.tune.TuningProblem(target="Kd", horizon=HORIZON, arm="panda")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("panda"))
    return u.tune.tune_schedule(PROBLEM, steps=2, starts=1, out=out, progress=False), out


def test_the_panda_problem_is_the_panda_scenario():
    base = PROBLEM.base()
    assert base.arm.n_joints == 7 and base.arm.task_dim == 3
    assert isinstance(base.wall, u.plant.HalfSpace) and base.posture is not None
    # The paper's schedules, which Theorem 1 certifies.
    paper = u.paper_scenario()
    for name in ("Md", "Cd", "Kd"):
        assert getattr(base, name) == getattr(paper, name)
    with pytest.raises(ValueError, match="arm: must be one of"):
        u.tune.TuningProblem(arm="ur5")


def test_the_scripts_take_arm_panda(monkeypatch):
    """``--arm panda`` reaches the problem, with the panda's own default
    horizon and output folder (the run itself is stubbed out here)."""
    seen = {}
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: seen.update(kw, target=target))
    _cli.run_script("Cd", ["--arm", "panda", "--steps", "3"])
    assert seen["arm"] == "panda" and seen["horizon"] == _cli.HORIZON["panda"] and seen["target"] == "Cd"
    assert seen["out"].endswith("tune_damping_panda")
    with pytest.raises(SystemExit):
        _cli.run_script("Kd", ["--arm", "panda", "--refresh-committed"])


@pytest.mark.slow
def test_the_7dof_rollout_gradient_matches_central_differences(run):
    theta = H.initial_theta(PROBLEM)
    # One start, as the run's: the same compiled program.
    j, g, terms = H.batched_cost_and_grad(theta[None], PROBLEM, "forward")
    assert float(terms["track"][0]) > 0 and not bool(terms["bad"][0])
    # Each tuned entry on its own, so that a swapped or misplaced column fails.
    h = 1e-5
    for i in (0, 1):  # amplitude and log ω
        jp, jm = (float(H.batched_cost_and_grad((theta.at[i].add(d))[None], PROBLEM, "forward")[0][0])
                  for d in (h, -h))
        fd = (jp - jm) / (2 * h)
        assert abs(fd) > 1e-6
        assert abs(float(g[0, i]) - fd) <= 1e-4 * abs(fd) + 1e-9, (i, float(g[0, i]), fd)


@pytest.mark.slow
def test_a_run_on_the_panda_saves_reloads_and_certifies(run):
    result, out = run
    assert result.arm == "panda" and result.iterations == 2
    assert np.isfinite(result.final_cost) and result.final_cost <= result.initial_cost
    for name in ("result.json", "state.npz"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    again = u.tune.TuningResult.load(os.path.join(out, "result.json"))
    assert again.arm == "panda" and again.params == result.params
    assert again.base().arm.n_joints == 7
    # Theorem 1 is about the target impedance alone: the tuned K_d with the
    # paper's M_d and C_d, certified afresh.
    base = PROBLEM.base()
    fresh = u.check_stability(base.Md, base.Cd, result.schedule(), HORIZON)
    assert result.stability["feasible"] is True and bool(fresh.feasible)
    assert result.stability["alpha_min"] == pytest.approx(float(fresh.alpha_min), rel=1e-9)
    # The saved tracking term is that of a fresh rollout of the tuned schedule.
    tr = u.simulate(base.replace(Kd=result.schedule()), check=False)
    track = float(jnp.sum(u.noncontact_rms_error(tr) ** 2))
    assert result.cost_terms["track"] == pytest.approx(track, rel=1e-6)
