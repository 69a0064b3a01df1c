"""The certified online switch: a C² blend from one controller's schedules
to another's, certified by Theorem 1 at export and exported to C.

Cost: about 3 s (a 2 s sampled-data rollout compiled once, one C build).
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


@pytest.mark.skipif(CC is None, reason="no C compiler (cc) on this machine")
def test_the_exported_switch_commands_the_torques_of_the_blended_rollout(tmp_path):
    base = u.paper_scenario(t_final=T_FINAL)
    tuned = base.replace(Kd=S.sinusoid(9.0306, 3.0729, 20.0), Cd=S.sinusoid(0.3, 2.0, 1.2))
    done = export.export_c(tuned, tmp_path, blend_from=base, blend_start=START)
    manifest = json.loads(open(done.manifest).read())
    switch = manifest["switch"]
    assert switch["start"] == START and switch["blend_time"] == switch["smallest_certified"]
    assert manifest["certificate"]["theorem1"]["feasible"]
    blended = export.blended_scenario(base, tuned, START, switch["blend_time"])
    traj = u.simulate(export.sampled_scenario(blended, 1000.0))
    _, got, status = Controller(done).drive(traj)
    assert not status.any()  # OK on every sample: no limit acts, no input is bad
    want = np.asarray(traj.tau)
    assert relative(got, want) <= 1e-12  # of each joint's peak torque over the run, at every sample
    # The switch's torque rate, as the manifest reports it, is the rollout's.
    rate = np.abs(np.diff(want, axis=0)) * 1000.0
    t = np.asarray(traj.t)[1:]
    inside = (t >= START) & (t <= START + switch["blend_time"] + 1e-3)
    assert switch["margins"]["joint 1"]["torque_rate"] == pytest.approx(rate[inside, 0].max(), rel=1e-12)


def test_a_blend_runs_under_jit_and_vmap():
    base, heavy = _md_switch()
    s = export.blended_scenario(base, heavy, START, 0.05)
    values = jax.jit(jax.vmap(s.Md))(jnp.linspace(0.0, 1.0, 11))
    assert values.shape == (11,) and float(values[0]) == pytest.approx(0.001, rel=1e-9)
    assert float(values[-1]) == pytest.approx(0.01, rel=1e-12)


# About 15 s: the panda's sampled-data rollout compiles the MJCF path.
@pytest.mark.slow
@pytest.mark.skipif(CC is None, reason="no C compiler (cc) on this machine")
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
