"""The exported C controller (``udejax.export``) against udejax's own sampled path.

Each export is compiled as a strict C99 shared library and driven through
ctypes with the inputs that ``simulate(sampled_scenario(s, rate))``
recorded at every controller sample (its t, q, x, ẋ, f); what it commands
must be what that rollout commanded. A small C program
(``export_harness/closed_loop.c``) also closes the loop in C around Table
I's arm and the paper's wall, and its path must be udejax's. Then the
safety checks: refused exports, the clip and rate limit in the C, a
non-finite input, unsupported scenarios, and the files written.

"Relative" below is always |C − JAX| / max(peak |τ_j| over the run, 1e-12)
per joint j (for F: per task axis, with the peak |F_a|), the maximum over
every sample.

Costs: the quick tests share the 2 s paper export (the first wall contact
is at t = 1.591 s, so 2 s includes the impact); each other case is a
rollout of another structure, which JAX compiles afresh (about 2.5 s each
on a 2-core machine from an empty cache), so only the joint tuning result
(sinusoids: the paper's structure) joins it in the quick tier; the rest,
the spline result and the robust check on a tuning result's training
plants (a batch, a program of its own) included, are slow.
"""

import dataclasses
import json
import math
import re
import subprocess
from pathlib import Path

import jax
import numpy as np
import pytest
from exported import BAD_INPUT, CC, CFLAGS, OK, RATE_LIMITED, TORQUE_LIMITED, Controller, relative

import udejax as u
from udejax import controller as C, export, schedules as S
from udejax.plant import draw_plants, plant_batch
from udejax.tune import TuningResult

HARNESS = Path(__file__).resolve().parent / "export_harness"
# The bound on the C-against-JAX comparisons of F and τ, relative as above.
EXACT = 1e-12
# The quick tier's horizon [s], and the first wall contact within it [s].
QUICK_T, FIRST_IMPACT = 2.0, 1.591

pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler: `cc` is not on PATH, "
                                                   "so the exported C cannot be built")

# ------------------------------------------------------------------- cases


def joint_result(horizon: float) -> tuple[TuningResult, dict]:
    """A "Kd+Cd" tuning result, written by hand (no optimisation run), and
    the schedules it stands for: sinusoids in K_d [N/m] and C_d [N s/m]
    other than the paper's."""
    kd = dict(amplitude=8.0, frequency=2.1, offset=24.0, phase=0.4)
    cd = dict(amplitude=0.3, frequency=1.3, offset=1.4, phase=-0.2)
    return _result("Kd+Cd", ("amplitude", "frequency", "offset", "phase"), horizon,
                   {"Kd": kd, "Cd": cd}), dict(Kd=S.sinusoid(**kd), Cd=S.sinusoid(**cd))


def spline_result(horizon: float) -> tuple[TuningResult, dict]:
    """A K_d tuning result of ``schedule_form="spline:5"``: five knots evenly
    over the horizon [s], values [N/m]."""
    times = np.linspace(0.0, horizon, 5).tolist()
    values = [20.0, 26.0, 17.0, 23.0, 21.0]
    result = _result("Kd", ("amplitude", "frequency", "offset", "phase"), horizon,
                     dict(times=times, values=values), schedule_form="spline:5")
    return result, dict(Kd=S.sampled(times, values))


def _result(target, tune, horizon, params, schedule_form="sinusoid") -> TuningResult:
    paper = {"Kd": dict(amplitude=10.0, frequency=math.pi / 2, offset=20.0, phase=0.0),
             "Cd": dict(amplitude=0.5, frequency=math.pi / 2, offset=1.0, phase=0.0)}
    terms = dict(track=1e-4, force=10.0, stab=0.0, J=1.0)
    return TuningResult(
        target=target, tune=tune, horizon=horizon, weights=dict(track=1.0, force=1.0, stab=1.0),
        initial_params=paper if target == "Kd+Cd" else paper[target], initial_cost=1.0,
        initial_terms=terms, params=params, final_cost=0.9, cost_terms=terms, alpha=500.0,
        iterations=0, rollouts=0, starts=1, stability=dict(feasible=True), gradient_mode="forward",
        seconds=0.0, history=dict(costs=[], certified=[], best=[]), schedule_form=schedule_form)


def case(name: str, horizon: float, folder: Path):
    """``(source for export_c, the scenario it stands for, rate [Hz])``.

    The tuning results go to ``folder/result.json`` and are exported from
    that path; their scenario is built here from the schedules directly,
    not through ``TuningResult.scenario``, so that a misread result fails.
    """
    paper = u.paper_scenario(t_final=horizon)
    if name in ("joint_result", "spline_result"):
        result, schedules = (joint_result if name == "joint_result" else spline_result)(horizon)
        folder.mkdir(parents=True, exist_ok=True)
        result.save(str(folder / "result.json"))
        return str(folder / "result.json"), paper.replace(**schedules), 1000.0
    if name == "paper":
        s, rate = paper, 1000.0
    elif name == "butterworth":
        s, rate = paper.replace(filter=C.butterworth(0.001)), 1000.0
    elif name == "output_rest":
        # (17) with a bumpless start. At 10 kHz: at 1 kHz its sampled-data
        # rollout diverges (test_output_feedback_diverges_at_1_khz).
        s, rate = paper.replace(filter=C.butterworth(0.001), feedback="output", start="rest"), 10000.0
    elif name == "per_axis":
        s = paper.replace(Md=S.sinusoid([0.0005, 0.0003], [1.5, 2.0], [0.001, 0.0012]),
                          Cd=S.sinusoid([0.5, 0.3], [1.5, 1.0], [1.0, 1.2]),
                          Kd=S.sinusoid([10.0, 5.0], [1.5, 1.0], [20.0, 25.0], [0.0, 0.7]))
        rate = 1000.0
    else:
        raise KeyError(name)
    return s, s, rate


class Built:
    """One case exported, compiled and rolled out in JAX: ``export``,
    ``controller``, ``scenario``, ``rate`` [Hz] and ``traj`` (the sampled
    rollout, one record per controller sample)."""

    def __init__(self, name, horizon, folder):
        source, self.scenario, self.rate = case(name, horizon, folder)
        self.export = export.export_c(source, str(folder / "out"), rate=self.rate)
        self.controller = Controller(self.export)
        self.traj = u.simulate(export.sampled_scenario(self.scenario, self.rate))
        self.manifest = json.loads(Path(self.export.manifest).read_text())


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    """``build(case, horizon)``: a ``Built``, made once per module."""
    cache = {}

    def get(name, horizon=QUICK_T):
        if (name, horizon) not in cache:
            cache[name, horizon] = Built(name, horizon, tmp_path_factory.mktemp(f"{name}_{horizon:g}s"))
        return cache[name, horizon]

    return get


@pytest.fixture(scope="module")
def paper(build):
    """The paper's scenario over 2 s, exported at 1 kHz with no limits."""
    return build("paper")


# ------------------------------------------------------- 1. bit-level equivalence

# The quick tier keeps the cases whose rollout it compiles anyway (the
# paper's; the joint result's sinusoids share its structure); each other
# case is a structure of its own, about 2.5 s to compile, and slow.
QUICK_CASES = ["paper", "joint_result"]
SLOW_CASES = ["spline_result", "butterworth", "output_rest", "per_axis"]


def rounding_bound(name: str, horizon: float) -> float:
    """The relative bound a case's C and JAX commands are held to.

    Both evaluate the same law on the same doubles in a different order, so
    they differ by rounding, amplified where the law cancels: F = M_x0 M_d⁻¹
    (C z + D u) is a small difference of large terms, and its gain
    M_x0 / M_d peaks at 300 where M_d (29) is least, at t = 3 + 4 k s,
    beyond the 2 s horizon. An 80-bit evaluation of the law on the recorded
    inputs is as far from the C as from JAX (about 1e-12 of the peak F on
    the 16 s paper run), so these bounds are double precision's floor, not
    slack: EXACT over 2 s (measured: at most 7e-14); 5e-12 over 16 s
    (measured: at most 1.3e-12, on joint 2, whose peak is 2.6x below
    joint 1's); and 3e-11 for output feedback (17) at 10 kHz, whose exact
    ZOH map Γ has entries of 1e9 (measured: 7.8e-12, on joint 2, whose peak
    is 31x below joint 1's).
    """
    if name == "output_rest":
        return 3e-11
    return EXACT if horizon <= QUICK_T else 5e-12


def check_equivalent(b: Built, bound: float):
    """The C, fed the recorded inputs, commands the recorded F and τ at every
    sample to ``bound`` relative, and says OK on every one (no limits given)."""
    F, tau, status = b.controller.drive(b.traj)
    assert len(b.traj.t) == round(b.scenario.t_final * b.rate) + 1
    assert np.isfinite(np.asarray(b.traj.tau)).all()
    err_tau, err_F = relative(tau, b.traj.tau), relative(F, b.traj.F)
    assert err_tau <= bound, f"τ differs from JAX's by {err_tau:.3g} relative"
    assert err_F <= bound, f"F differs from JAX's by {err_F:.3g} relative"
    assert np.array_equal(status, np.zeros_like(status)), f"statuses seen: {sorted(set(status))}"
    assert (np.asarray(b.traj.f)[:, 0] < 0).sum() > 10  # the run includes contact
    return err_tau, err_F


@pytest.mark.parametrize("name", QUICK_CASES)
def test_the_c_commands_what_the_sampled_path_commands(build, name):
    check_equivalent(build(name), rounding_bound(name, QUICK_T))


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_CASES)
def test_the_c_commands_what_the_sampled_path_commands_for_other_cases(build, name):
    # About 3 s each (a rollout structure of its own to compile; output
    # feedback at 10 kHz takes 20000 samples through ctypes).
    check_equivalent(build(name), rounding_bound(name, QUICK_T))


@pytest.mark.slow
@pytest.mark.parametrize("name", QUICK_CASES + SLOW_CASES)
def test_the_c_commands_what_the_sampled_path_commands_over_16_s(build, name):
    # About 3-5 s each: the 16 s rollout is compiled afresh for each case,
    # and 16001 samples (160001 at 10 kHz) go through ctypes.
    check_equivalent(build(name, 16.0), rounding_bound(name, 16.0))


# About 15 s: the panda's sampled-data rollout compiles the MJCF path.
@pytest.mark.slow
def test_the_pandas_exported_controller_with_its_posture_torque_is_the_rollouts(tmp_path):
    s = u.plant.models.scenario("panda", t_final=0.5)
    done = export.export_c(s, tmp_path)
    ctl = Controller(done)
    traj = u.simulate(export.sampled_scenario(s, 1000.0))
    Js = np.asarray(jax.vmap(s.arm.jacobian)(traj.q))  # what the host's model library gives
    q, qdot, x, xdot, f = (np.asarray(getattr(traj, k)) for k in ("q", "qdot", "x", "xdot", "f"))
    got = np.empty((traj.t.shape[0], 7))
    for k in range(traj.t.shape[0]):
        F, _ = ctl.force(x[k], xdot[k], f[k])
        got[k], _ = ctl.torque(Js[k], F, q[k], qdot[k])
    want = np.asarray(traj.tau)
    assert relative(got, want) <= 1e-12
    # The posture term matters: without it the torques would differ.
    jtf = np.einsum("kaj,ka->kj", Js, np.asarray(traj.F))
    assert np.abs(jtf - want).max() > 1e-3
    with pytest.raises(export.ExportError, match=r"refused, the simulated controller exceeds its limits: joint"):
        export.export_c(u.plant.models.scenario("panda", t_final=2.0), tmp_path / "limited", limits="panda")


def test_a_certified_export_is_certified(paper):
    """The paper's schedules: Theorem 1 holds over the horizon, and the OK on
    every sample of the quick equivalence test is the C's, not a default."""
    assert paper.manifest["certificate"]["theorem1"]["feasible"] is True
    assert paper.export.certificate["theorem1"]["feasible"] is True
    # A sample that the C does flag, so that the status is read at all.
    _, status = paper.controller.force([math.nan, 1.0], [0.0, 0.0], [0.0, 0.0])
    assert status == BAD_INPUT


@pytest.mark.slow
def test_output_feedback_diverges_at_1_khz(tmp_path):
    # About 3 s: (17) with butterworth(0.001) and a bumpless start, sampled
    # at 1 kHz, diverges in its sampled-data rollout, so the exporter refuses
    # it; at 10 kHz (the equivalence case) it does not.
    s = u.paper_scenario(t_final=QUICK_T, filter=C.butterworth(0.001), feedback="output", start="rest")
    with pytest.warns(RuntimeWarning, match="diverged"):
        assert bool(u.simulate(export.sampled_scenario(s, 1000.0)).diverged)
    with pytest.raises(export.ExportError, match="diverged"), pytest.warns(RuntimeWarning, match="diverged"):
        export.export_c(s, str(tmp_path / "out"), rate=1000.0)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------- 2. the loop closed in C


def closed_loop_path(b: Built, folder: Path) -> np.ndarray:
    """``(N, 5)``: k, x1, x2 [m], τ1, τ2 [N m] per controller sample, from
    ``closed_loop.c`` linked with the export of ``b``."""
    exe = folder / "closed_loop"
    out_dir = Path(b.export.source).parent
    subprocess.run([CC, *CFLAGS, "-I", str(out_dir), str(HARNESS / "closed_loop.c"), b.export.source,
                    "-o", str(exe), "-lm"], check=True, capture_output=True, text=True)
    run = subprocess.run([str(exe), repr(b.scenario.t_final)], check=True, capture_output=True, text=True)
    return np.loadtxt(run.stdout.splitlines())


def check_closed_loop(b: Built, folder: Path) -> float:
    path = closed_loop_path(b, folder)
    x = np.asarray(b.traj.x)
    assert path.shape == (x.shape[0], 5)
    assert np.array_equal(path[:, 0], np.arange(x.shape[0]))
    err = float(np.abs(path[:, 1:3] - x).max())
    # Measured: 2e-15 m over 2 s, 5e-15 m over 16 s: rounding, since the C
    # takes libm's sin and cos where udejax's kernel shifts them by a
    # series. 1e-11 m leaves room for another libm.
    assert err <= 1e-11, f"the C loop's x is {err:.3g} m from udejax's"
    # It is the loop with contact: x1 went past the wall at 1.16 m.
    assert path[:, 1].max() > 1.16
    return err


def test_the_loop_closed_in_c_follows_udejax(paper, tmp_path):
    """x(t) [m] at every controller sample of the 2 s paper run, through
    the first impact."""
    check_closed_loop(paper, tmp_path)


@pytest.mark.slow
def test_the_loop_closed_in_c_follows_udejax_over_16_s(build, tmp_path):
    # About 3 s: the 16 s paper export (its rollout compiled afresh) and the
    # C loop, which takes well under a second.
    check_closed_loop(build("paper", 16.0), tmp_path)


# ------------------------------------------------------- 3. the safety checks


def peak_rate(traj, rate):
    """Per joint: the peak |Δτ| · rate [N m/s] of the recorded commands and
    the time [s] of the later sample of that step."""
    tau, t = np.asarray(traj.tau), np.asarray(traj.t)
    r = np.abs(np.diff(tau, axis=0)) * rate
    i = r.argmax(axis=0)
    return r[i, [0, 1]], t[i + 1]


def test_an_export_over_the_torque_rate_limit_is_refused(paper, tmp_path):
    """The paper's controller steps at ~4e4 N m/s on joint 1 at the impact,
    t ≈ 1.591 s: a 1000 N m/s limit refuses it, naming the joint, the time
    and the excess; nothing is written."""
    peak, at = peak_rate(paper.traj, paper.rate)
    assert peak[0] > 3e4 and abs(at[0] - FIRST_IMPACT) < 2e-3
    out = tmp_path / "refused"
    with pytest.raises(export.ExportError) as err:
        export.export_c(u.paper_scenario(t_final=QUICK_T), str(out), limits=dict(torque_rate=1000.0))
    msg = str(err.value)
    for j in (0, 1):  # both joints exceed it (joint 2 at the start)
        hit = re.search(rf"joint {j + 1}: torque rate (\S+) N m/s at t = (\S+) s exceeds its limit "
                        rf"1000 N m/s by (\S+) N m/s", msg)
        assert hit, msg
        assert float(hit[1]) == pytest.approx(peak[j], rel=1e-3)
        assert float(hit[2]) == pytest.approx(at[j], abs=1e-4)
        assert float(hit[3]) == pytest.approx(peak[j] - 1000.0, rel=1e-3)
    assert "force=True" in msg
    assert not out.exists()


def test_a_forced_export_records_its_violations(paper, tmp_path):
    """force=True writes the refused export; the manifest and README list
    what it exceeds."""
    exp = export.export_c(u.paper_scenario(t_final=QUICK_T), str(tmp_path), limits=dict(torque_rate=1000.0),
                          force=True)
    manifest = json.loads(Path(exp.manifest).read_text())
    assert manifest["forced"] is True
    assert manifest["violations"] == exp.violations and len(exp.violations) == 2
    assert "joint 1: torque rate" in exp.violations[0] and "t = 1.591" in exp.violations[0]
    assert manifest["limits"]["torque_rate"] == [1000.0, 1000.0]
    readme = Path(exp.readme).read_text()
    assert "force=True" in readme and exp.violations[0] in readme
    # An export within its limits is not forced, even with force=True.
    ok = export.export_c(u.paper_scenario(t_final=QUICK_T), str(tmp_path / "ok"), limits=dict(torque=1e3),
                         force=True)
    assert json.loads(Path(ok.manifest).read_text())["forced"] is False and ok.violations == []


def test_an_export_over_the_torque_limit_is_refused(paper, tmp_path):
    """Joint 1 peaks at ~95 N m at the impact: a 90 N m limit on it (and
    50 N m, above its peak, on joint 2) is refused for joint 1 alone."""
    tau, t = np.abs(np.asarray(paper.traj.tau)), np.asarray(paper.traj.t)
    peak, at = tau[:, 0].max(), t[tau[:, 0].argmax()]
    assert 90.0 < peak and tau[:, 1].max() < 50.0
    with pytest.raises(export.ExportError) as err:
        export.export_c(u.paper_scenario(t_final=QUICK_T), str(tmp_path / "out"), limits=dict(torque=(90.0, 50.0)))
    msg = str(err.value)
    hit = re.search(r"joint 1: torque (\S+) N m at t = (\S+) s exceeds its limit 90 N m by (\S+) N m", msg)
    assert hit, msg
    assert float(hit[1]) == pytest.approx(peak, rel=1e-3)
    assert float(hit[2]) == pytest.approx(at, abs=1e-4)
    assert float(hit[3]) == pytest.approx(peak - 90.0, rel=1e-3)
    assert "joint 2" not in msg


# About 3 s from an empty cache (1.1 s warm): the export rolls the two plants
# out as one batch, a program of its own to compile.
@pytest.mark.slow
def test_a_robust_results_limits_are_checked_on_each_of_its_training_plants(build, tmp_path):
    """A robust tuning result (the joint one, with 2 training plants drawn
    from seed 3) is also rolled out on each of its plants. With joint 1's
    torque limit between the nominal plant's peak and the worst plant's, the
    export is refused for that plant alone, naming it; forced, it records
    each joint's worst peaks over the plants, which are those of each
    plant's own rollout (``u.simulate``, one plant at a time)."""
    plants, seed = 2, 3
    nominal = build("joint_result")
    result, _ = joint_result(QUICK_T)
    path = tmp_path / "robust" / "result.json"
    path.parent.mkdir()
    dataclasses.replace(result, plants=plants, seed=seed).save(str(path))
    arms, walls = plant_batch(draw_plants(plants, seed))
    peaks, rates = [], []
    for i in range(plants):
        def pick(v, i=i):
            # A plant's scalars as Python floats, weakly typed as the nominal
            # plant's are: its rollout is then the nominal's compiled program.
            return jax.numpy.asarray(v[i].item()) if v.ndim == 1 else v[i]
        s = nominal.scenario.replace(arm=jax.tree_util.tree_map(pick, arms), wall=jax.tree_util.tree_map(pick, walls))
        traj = u.simulate(export.sampled_scenario(s, nominal.rate))
        peaks.append(np.abs(np.asarray(traj.tau)).max(axis=0))
        rates.append(peak_rate(traj, nominal.rate)[0])
    peaks, rates = np.array(peaks), np.array(rates)
    nominal_peak = np.abs(np.asarray(nominal.traj.tau)).max(axis=0)
    # Plant 0 alone peaks above the nominal plant on joint 1 (92.1 against 89.7 N m).
    assert peaks[1, 0] < nominal_peak[0] < peaks[0, 0]
    limit = (0.5 * (nominal_peak[0] + peaks[0, 0]), 2.0 * peaks[:, 1].max())
    out = tmp_path / "refused"
    with pytest.raises(export.ExportError) as err:
        export.export_c(str(path), str(out), limits=dict(torque=limit))
    msg = str(err.value)
    hit = re.search(rf"plant 0: joint 1: torque (\S+) N m at t = \S+ s exceeds its limit {limit[0]:.4g} N m by "
                    rf"(\S+) N m", msg)
    assert hit, msg
    assert float(hit[1]) == pytest.approx(peaks[0, 0], rel=1e-3)
    assert float(hit[2]) == pytest.approx(peaks[0, 0] - limit[0], rel=1e-3)
    assert len(err.value.violations) == 1 and err.value.violations[0].startswith("plant 0: joint 1: torque ")
    assert "plant 1" not in msg and not out.exists()
    exp = export.export_c(str(path), str(tmp_path / "forced"), limits=dict(torque=limit), force=True)
    assert exp.violations == err.value.violations
    assert exp.margins["joint 1"]["torque"] == pytest.approx(nominal_peak[0], rel=1e-12)
    assert exp.robust["plants"] == plants and exp.robust["seed"] == seed
    assert sorted(exp.robust["worst"]) == ["joint 1", "joint 2"]
    for j in (0, 1):
        worst = exp.robust["worst"][f"joint {j + 1}"]
        # The batch against each plant alone: rounding (measured: 4e-14 of each
        # joint's peak torque, at any sample).
        assert worst["torque"] == pytest.approx(peaks[:, j].max(), rel=1e-12)
        assert worst["torque_rate"] == pytest.approx(rates[:, j].max(), rel=1e-12)
    assert json.loads(Path(exp.manifest).read_text())["robust_margins"] == exp.robust


def forced(paper, folder, **limits) -> Controller:
    """The paper's 2 s controller exported with ``limits`` and force=True."""
    exp = export.export_c(u.paper_scenario(t_final=QUICK_T), str(folder), limits=limits, force=True)
    assert exp.violations
    return Controller(exp)


def test_the_c_clips_at_the_torque_limit(paper, tmp_path):
    """With each joint's limit at 80 % of the lesser of its peak push and
    pull (so that it clips both ways), the C commands exactly ±limit on the
    samples where the recorded τ exceeds it, and the recorded τ elsewhere;
    TORQUE_LIMITED exactly on those samples."""
    tau_jax = np.asarray(paper.traj.tau)
    limit = 0.8 * np.minimum(tau_jax.max(axis=0), -tau_jax.min(axis=0))
    ctl = forced(paper, tmp_path, torque=tuple(limit))
    F, tau, status = ctl.drive(paper.traj)
    over = np.abs(tau_jax) > limit
    for j in (0, 1):
        assert (tau_jax[:, j] > limit[j]).any() and (tau_jax[:, j] < -limit[j]).any()
    assert not over.all()
    assert relative(F, paper.traj.F) <= EXACT  # the limit acts on τ alone
    assert np.array_equal(tau[over], (np.sign(tau_jax) * limit)[over])  # exactly the limit
    assert relative(np.where(over, tau_jax, tau), tau_jax) <= EXACT
    assert np.array_equal(status, np.where(over.any(axis=1), TORQUE_LIMITED, OK))


def expected_rate_limited(tau_jax, step):
    """The command sequence that a rate limit of ``step`` [N m] a sample
    gives for the unlimited commands ``tau_jax`` (N, n), from the second
    sample on; and where it acted (N, n)."""
    out, acted, prev = np.empty_like(tau_jax), np.zeros(tau_jax.shape, bool), np.zeros(tau_jax.shape[1])
    for k, acc in enumerate(tau_jax):
        acc = acc.copy()
        if k >= 1:
            acted[k] = np.abs(acc - prev) > step
            acc = np.clip(acc, prev - step, prev + step)
        out[k] = prev = acc
    return out, acted


def test_the_c_holds_the_torque_rate_limit(paper, tmp_path):
    """At 1000 N m/s (1 N m a sample at 1 kHz) on both joints: the first
    sample's command is not limited (joint 2 starts at ~38 N m), every later
    step is at most 1 N m, and the commands and RATE_LIMITED flags are those
    of the limit applied to the recorded commands."""
    tau_jax = np.asarray(paper.traj.tau)
    ctl = forced(paper, tmp_path, torque_rate=1000.0)
    F, tau, status = ctl.drive(paper.traj)
    step = 1000.0 / paper.rate
    want, acted = expected_rate_limited(tau_jax, step)
    assert abs(tau_jax[0, 1]) > 10 * step and relative(tau[:1], tau_jax[:1]) <= EXACT
    assert acted[:, 0].any() and acted[:, 1].any() and not acted[1:].all()
    assert np.abs(np.diff(tau, axis=0)).max() <= step * (1 + 1e-12)
    assert relative(F, paper.traj.F) <= EXACT
    assert relative(tau, want) <= EXACT
    assert np.array_equal(status, np.where(acted.any(axis=1), RATE_LIMITED, OK))


def test_a_known_starting_torque_rate_limits_the_first_command_too(paper, tmp_path):
    """``<name>_set_torque`` with the robot's torque before the first
    sample: the first command is then held within one rate step of it,
    where without it the first command is free (joint 2 jumps to ~38 N m)."""
    ctl = forced(paper, tmp_path, torque_rate=1000.0)
    ctl.init()
    ctl.set_torque(np.zeros(2))
    traj = paper.traj
    F, tau, status = ctl.step(*(np.asarray(getattr(traj, k))[0] for k in ("q", "x", "xdot", "f")))
    step = 1000.0 / paper.rate
    assert status == RATE_LIMITED and np.abs(tau).max() == pytest.approx(step)
    assert abs(float(traj.tau[0, 1])) > 10.0  # what the free first command would have been
    # Each joint's command: the free one, held within one step of the torque given (zero).
    np.testing.assert_allclose(tau, np.clip(np.asarray(traj.tau[0]), -step, step), rtol=1e-12, atol=0)


def test_a_non_finite_input_gives_bad_input_and_holds_the_last_force(paper):
    """NaN or inf in x, ẋ (full feedback reads it) or f: BAD_INPUT, the last
    force and the filter state hold, and the sample count still advances; a
    non-finite J keeps the last command."""
    ctl = paper.controller
    q, x, xdot, f = (np.asarray(getattr(paper.traj, k)) for k in ("q", "x", "xdot", "f"))
    ctl.init()
    for k in range(50):
        last_F, _, _ = ctl.step(q[k], x[k], xdot[k], f[k])
    last_F = last_F.copy()
    held = (np.ctypeslib.as_array(ctl.state.z).copy(), np.ctypeslib.as_array(ctl.state.tau_prev).copy())
    assert np.abs(held[0]).max() > 0 and np.abs(held[1]).max() > 0
    bad = [(0, math.nan), (0, math.inf), (1, -math.inf), (2, math.nan)]  # (which input, value)
    for which, value in bad:
        for axis in (0, 1):
            inputs = [x[50].copy(), xdot[50].copy(), f[50].copy()]
            inputs[which][axis] = value
            k = ctl.state.k
            F, status = ctl.force(*inputs)
            assert status == BAD_INPUT, (which, axis, value)
            np.testing.assert_array_equal(F, last_F)  # the last force holds
            assert ctl.state.k == k + 1  # and the clock still advances: t stays real time
            assert np.array_equal(np.ctypeslib.as_array(ctl.state.z), held[0])
            F, tau, status = ctl.step(q[50], *inputs)
            assert status & BAD_INPUT and np.array_equal(F, last_F)
            assert np.array_equal(np.ctypeslib.as_array(ctl.state.z), held[0])
            ctl.state.tau_prev[:] = held[1]
    tau, status = ctl.torque(np.full(4, math.nan), np.ones(2))
    assert status == BAD_INPUT and np.array_equal(tau, held[1])


@pytest.mark.parametrize("change, field", [
    (dict(controller="computed_torque"), "Scenario.controller"),
    (dict(Kd=S.from_function(lambda t: 20.0 + 0.0 * t)), "Scenario.Kd"),
    (dict(name="1abc"), "name"),
    (dict(rate=3000.0), "rate"),
], ids=["computed_torque", "from_function", "name", "rate"])
def test_an_unsupported_scenario_is_refused_by_name(tmp_path, change, field):
    """Refused before any rollout, and nothing written."""
    change = dict(change)
    kw = {k: change.pop(k) for k in ("name", "rate") if k in change}
    out = tmp_path / "out"
    with pytest.raises(export.ExportError, match=re.escape(field)) as err:
        export.export_c(u.paper_scenario(t_final=QUICK_T, **change), str(out), **kw)
    if "rate" in kw:  # 1/3000 s is not a whole number of the 1e-4 s steps
        assert "dt" in str(err.value)
    assert not out.exists()


# ------------------------------------------------------------ 4. the files


def strings(obj):
    """Every string in a JSON value, keys included."""
    if isinstance(obj, str):
        yield obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from strings(k)
            yield from strings(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from strings(v)


def check_manifest(b: Built, tmp_root: str):
    m = b.manifest
    assert m["udejax"] == u.__version__
    assert m["rate_hz"] == b.rate and m["period_s"] == 1.0 / b.rate
    # No limit is null: strict JSON has no Infinity, and the file parses strictly.
    assert m["limits"] == dict(preset=None, torque=[None] * 2, torque_rate=[None] * 2)
    json.loads(Path(b.export.manifest).read_text(), parse_constant=lambda name: pytest.fail(f"{name} in JSON"))
    tau, t = np.abs(np.asarray(b.traj.tau)), np.asarray(b.traj.t)
    peak, at = peak_rate(b.traj, b.rate)
    for j in (0, 1):
        mj = m["margins"][f"joint {j + 1}"]
        assert mj["torque"] == pytest.approx(tau[:, j].max(), rel=1e-12)
        assert mj["torque_at"] == pytest.approx(t[tau[:, j].argmax()])
        assert mj["torque_rate"] == pytest.approx(peak[j], rel=1e-9)
        assert mj["torque_rate_at"] == pytest.approx(at[j])
    assert m["violations"] == [] and m["forced"] is False
    assert m["certificate"] == json.loads(json.dumps(b.export.certificate).replace("Infinity", "null"))
    for s in strings(m):
        assert not s.startswith("/") and tmp_root not in s, s
    readme = Path(b.export.readme).read_text()
    assert f"{b.rate:g} Hz" in readme
    return m


def test_the_manifest_of_a_scenario(paper, tmp_path_factory):
    m = check_manifest(paper, str(tmp_path_factory.getbasetemp()))
    assert m["origin"] == dict(kind="scenario")
    assert m["certificate"]["theorem1"]["feasible"] is True
    floquet = m["certificate"]["floquet"]  # the paper's schedules share the period 4 s
    assert floquet["feasible"] is True and floquet["period"] == pytest.approx(4.0)
    assert "1000 Hz" in Path(paper.export.readme).read_text()
    assert {p.name for p in Path(paper.export.manifest).parent.iterdir()} >= {
        "ude_controller.h", "ude_controller.c", "ude_controller.json", "README.md"}


# About 2.5 s: the spline's rollout is a structure of its own.
@pytest.mark.slow
def test_the_manifest_of_a_spline_result(build, tmp_path_factory):
    b = build("spline_result")
    m = check_manifest(b, str(tmp_path_factory.getbasetemp()))
    assert m["origin"]["kind"] == "tuning result" and m["origin"]["target"] == "Kd"
    assert "skipped" in m["certificate"]["floquet"]  # a spline is not periodic
    assert m["scenario"]["Kd"]["type"] == "Sampled"
    assert m["scenario"]["Kd"]["values"] == [20.0, 26.0, 17.0, 23.0, 21.0]
    assert "does not apply" in Path(b.export.readme).read_text()


def test_a_named_export(paper, tmp_path):
    """``name`` prefixes every file and symbol; the C under it is the same controller."""
    exp = export.export_c(u.paper_scenario(t_final=QUICK_T), str(tmp_path), name="arm_ctl")
    assert {p.name for p in tmp_path.iterdir()} == {"arm_ctl.h", "arm_ctl.c", "arm_ctl.json", "README.md"}
    assert "ARM_CTL_H" in Path(exp.header).read_text()
    F, tau, status = Controller(exp).drive(paper.traj)
    assert relative(tau, paper.traj.tau) <= EXACT and not status.any()
