"""The certified online switch: a C² blend from one controller's schedules
to another's, certified by Theorem 1 at export and exported to C.

Cost: about 3 s (a 2 s sampled-data rollout of the switch's structure
compiled once, the paper's for the controller before it, two C builds).
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from exported import CC, Controller, relative

import udejax as u
from udejax import controller as C, export, schedules as S

T_FINAL = 2.0  # the first wall contact is at t = 1.591 s
START = 0.5


def test_a_blend_is_the_two_schedules_outside_the_switch_and_c2_through_it():
    before, after = S.sinusoid(10.0, np.pi / 2, 20.0), S.sinusoid(9.0, 3.0, 25.0)
    b = S.blend(before, after, START, 0.2)
    for t in (0.0, 0.3, START):
        assert float(b(t)) == pytest.approx(float(before(t)), abs=1e-12)
    for t in (START + 0.2, 1.0, 1.9):
        assert float(b(t)) == pytest.approx(float(after(t)), abs=1e-12)
    # Value, rate and second derivative agree with the end schedules at both
    # ends of the switch (C²), where a linear blend would jump in the rate.
    for t, other in ((START, before), (START + 0.2, after)):
        got, want = S.derivatives(b, t, 2), S.derivatives(other, t, 2)
        np.testing.assert_allclose(np.array(got, float), np.array(want, float), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match=r"^blend: duration must be > 0"):
        S.blend(before, after, START, 0.0)


def _md_switch():
    """The paper's controller, and one with a heavier constant M_d: a switch
    of M_d is what Theorem 1 constrains (Ṁ_d and M̈_d enter its conditions)."""
    base = u.paper_scenario(t_final=T_FINAL)
    return base, base.replace(Md=S.constant(0.01))


def test_the_smallest_certified_blend_time_is_found_and_a_shorter_one_refused(tmp_path):
    base, heavy = _md_switch()
    smallest, verdicts = export.smallest_certified_blend(base, heavy, START)
    assert smallest is not None and smallest > min(export.BLEND_TIMES)
    shorter = [t for t in verdicts if t < smallest]
    assert shorter and not any(verdicts[t] for t in shorter)
    s = export.blended_scenario(base, heavy, START, smallest)
    assert u.check_stability(s.Md, s.Cd, s.Kd, T_FINAL).feasible
    too_short = max(shorter)
    s = export.blended_scenario(base, heavy, START, too_short)
    assert not u.check_stability(s.Md, s.Cd, s.Kd, T_FINAL).feasible
    with pytest.raises(export.ExportError, match=rf"blend_time: {too_short:g} s is shorter than the smallest "
                                                 rf"certified blend time, {smallest:g} s"):
        export.export_c(heavy, tmp_path, blend_from=base, blend_start=START, blend_time=too_short)


def test_a_switch_needs_one_filter_and_a_start_time(tmp_path):
    base, heavy = _md_switch()
    with pytest.raises(export.ExportError, match=r"blend_from: Scenario\.filter differs"):
        export.blended_scenario(base.replace(filter=u.first_order(0.02)), heavy, START, 0.1)
    # The posture torque and the law are the controller's too.
    rest = C.posture([0.3, 1.2])
    for before, after, field in ((base.replace(posture=rest), heavy, "posture"),
                                 (base.replace(posture=rest), heavy.replace(posture=C.posture([0.3, 1.1])), "posture"),
                                 (base.replace(controller="computed_torque"), heavy, "controller")):
        with pytest.raises(export.ExportError, match=rf"blend_from: Scenario\.{field} differs"):
            export.blended_scenario(before, after, START, 0.1)
    with pytest.raises(export.ExportError, match=r"blend_from: Scenario\.controller differs"):
        export.export_c(heavy, tmp_path, blend_from=base.replace(controller="computed_torque"), blend_start=START)
    # The plant's step is not: the blended scenario is the second one's, dt included.
    s = export.blended_scenario(base.replace(dt=2e-4), heavy, START, 0.1)
    assert s.dt == heavy.dt and isinstance(s.Md, S.Blend)
    with pytest.raises(export.ExportError, match=r"blend_start: give the time"):
        export.export_c(heavy, tmp_path, blend_from=base)
    with pytest.raises(export.ExportError, match=r"blend_start: the switch \[1\.95, 2\.05\] s must lie"):
        export.blended_scenario(base, heavy, 1.95, 0.1)


def _kd_cd_switch():
    """The paper's controller, and a tuned one with other K_d and C_d
    sinusoids (M_d the same): Theorem 1 certifies the switch at START over
    5 ms and refuses 1 and 2 ms."""
    base = u.paper_scenario(t_final=T_FINAL)
    return base, base.replace(Kd=S.sinusoid(9.0306, 3.0729, 20.0), Cd=S.sinusoid(0.3, 2.0, 1.2))


# The blend time the switch is exported with: 20 controller samples, 19 of
# them strictly inside the switch, so that the C's quintic is tested through it.
T_SWITCH = 0.02


def _sampled(s):
    """``s`` sampled at 1 kHz and recorded at every sample, as the export runs it."""
    return s.replace(sampling=C.sampled_control(period=1e-3), record_every=round(1e-3 / s.dt))


@pytest.mark.skipif(CC is None, reason="no C compiler (cc) on this machine")
def test_the_exported_switch_commands_the_torques_of_the_blended_rollout(tmp_path):
    base, tuned = _kd_cd_switch()
    # By default, the smallest certified blend time.
    default = json.loads(open(export.export_c(tuned, tmp_path / "default", blend_from=base,
                                              blend_start=START).manifest).read())["switch"]
    assert default["blend_time"] == default["smallest_certified"] == 0.005
    assert default["verdicts"] == {"0.001": False, "0.002": False, "0.005": True}
    done = export.export_c(tuned, tmp_path / "out", blend_from=base, blend_start=START, blend_time=T_SWITCH)
    manifest = json.loads(open(done.manifest).read())
    switch = manifest["switch"]
    assert switch["start"] == START and switch["blend_time"] == T_SWITCH
    assert switch["smallest_certified"] == default["smallest_certified"] and switch["verdicts"] == default["verdicts"]
    assert manifest["certificate"]["theorem1"]["feasible"] is True
    assert "switch" not in manifest["certificate"] and done.switch == switch  # one record of the switch
    # The expected rollout, built here from the blends of K_d and C_d (M_d is the same).
    blended = tuned.replace(Kd=S.blend(base.Kd, tuned.Kd, START, T_SWITCH),
                            Cd=S.blend(base.Cd, tuned.Cd, START, T_SWITCH))
    traj = u.simulate(_sampled(blended))
    t = np.asarray(traj.t)
    assert ((t > START) & (t < START + T_SWITCH)).sum() >= 3
    _, got, status = Controller(done).drive(traj)
    assert not status.any()  # OK on every sample: no limit acts, no input is bad
    want = np.asarray(traj.tau)
    assert relative(got, want) <= 1e-12  # of each joint's peak torque over the run, at every sample
    # Before the switch the C commands what the controller before it commands:
    # base's schedules, each as a blend from itself to itself (exactly itself,
    # lo + b (lo - lo)), so that its rollout is the program compiled above.
    same = base.replace(Kd=S.blend(base.Kd, base.Kd, START, T_SWITCH), Cd=S.blend(base.Cd, base.Cd, START, T_SWITCH))
    before = np.asarray(u.simulate(_sampled(same)).tau)
    assert relative(got[t < START], before[t < START]) <= 1e-12
    assert np.abs(want[t > START + T_SWITCH] - before[t > START + T_SWITCH]).max() > 1.0  # and after it, not
    # The switch's torque rate, as the manifest reports it, is the rollout's.
    rate = np.abs(np.diff(want, axis=0)) * 1000.0
    inside = (t[1:] >= START) & (t[1:] <= START + T_SWITCH + 1e-3)
    assert switch["margins"]["joint 1"]["torque_rate"] == pytest.approx(rate[inside, 0].max(), rel=1e-12)


def test_an_export_that_theorem_1_does_not_certify_is_written_and_says_so(tmp_path):
    """Exported as a scenario of its own (no ``blend_from``, so no search for
    a certified blend time), the 1 ms switch of K_d and C_d that Theorem 1
    refuses: the export records the failed certificate rather than refuse it."""
    base, tuned = _kd_cd_switch()
    s = export.blended_scenario(base, tuned, START, 0.001)
    assert not u.check_stability(s.Md, s.Cd, s.Kd, T_FINAL).feasible
    done = export.export_c(s, tmp_path)
    manifest = json.loads(open(done.manifest).read())
    t1 = manifest["certificate"]["theorem1"]
    assert t1["feasible"] is False and t1["margin"] < 0 and t1["t_final"] == T_FINAL
    assert done.certificate["theorem1"]["feasible"] is False
    assert f"- **Certificate:** Theorem 1 does NOT hold over {T_FINAL:g} s" in open(done.readme).read()


def test_a_blend_runs_under_jit_and_vmap():
    base, heavy = _md_switch()
    s = export.blended_scenario(base, heavy, START, 0.05)
    values = jax.jit(jax.vmap(s.Md))(jnp.linspace(0.0, 1.0, 11))
    assert values.shape == (11,) and float(values[0]) == pytest.approx(0.001, rel=1e-9)
    assert float(values[-1]) == pytest.approx(0.01, rel=1e-12)

