"""Section IV's case table (``section_iv_cases``) against the paper's numbers.

No rollout: each member's filter, schedules, start and feedback law are
compared with the values the paper gives for its case (Section IV-B to
IV-E, as docs/reproduction.md lists them), written out here as numbers.
The slow tier's tests/test_reproduction.py runs the cases themselves.
"""

import numpy as np
import pytest

import udejax as u

W = np.pi / 2  # rad/s: sin(πt/2)
# (amplitude, frequency [rad/s], offset) of (29), (30), (31).
MD_29, CD_30, KD_31 = (0.0005, W, 0.001), (0.5, W, 1.0), (10.0, W, 20.0)
FIRST_ORDER = ([1.0], [0.01, 1.0])  # 1/(0.01 s + 1), Section IV-B


def butterworth(T1):  # (32): 1/((T1 s)² + √2 T1 s + 1)
    return [1.0], [T1**2, np.sqrt(2.0) * T1, 1.0]


def internal_model(T2):  # (33) as printed: (T2 s + 2.5)/(s² + T2 s + 0.25π²)
    return [T2, 2.5], [1.0, T2, 0.25 * np.pi**2]


def member(Md=MD_29, Cd=CD_30, Kd=KD_31, filt=FIRST_ORDER, x0=(0.8, 1.0), feedback="full", start="zero"):
    return dict(Md=Md, Cd=Cd, Kd=Kd, filter=filt, x0=x0, feedback=feedback, start=start)


# Per case: its figure, then each member's expected values, in order.
PAPER = {
    "B1": (3, [member(Kd=KD_31), member(Kd=(0.0, W, 10.0)), member(Kd=(0.0, W, 30.0))]),
    "B2": (4, [member(Cd=CD_30), member(Cd=(0.0, W, 0.5)), member(Cd=(0.0, W, 1.5))]),
    # C1-C4: M_d = 0.001 and the schedule that is not varied held constant.
    "C1": (5, [member(Md=(0.0, W, 0.001), Cd=(0.0, W, 0.5), Kd=(2.0, W, b)) for b in (5.0, 10.0, 30.0)]),
    "C2": (6, [member(Md=(0.0, W, 0.001), Cd=(0.0, W, 0.5), Kd=(2.0, w, 10.0))
               for w in (np.pi / 2, 5 * np.pi, 15 * np.pi)]),
    "C3": (7, [member(Md=(0.0, W, 0.001), Kd=(0.0, W, 10.0), Cd=(0.1, W, c)) for c in (0.5, 1.0, 2.0)]),
    "C4": (8, [member(Md=(0.0, W, 0.001), Kd=(0.0, W, 10.0), Cd=(0.1, w, 0.5))
               for w in (np.pi / 2, 5 * np.pi, 15 * np.pi)]),
    # D: both second-order filters from x(0) = (0.9, 0.6), the paper's schedules.
    "D": (9, [member(filt=butterworth(T), x0=(0.9, 0.6)) for T in (10.0, 0.1, 0.001)]
          + [member(filt=internal_model(T), x0=(0.9, 0.6)) for T in (0.1, 10.0, 1000.0)]),
    # E: output feedback (17), Butterworth T1 = 0.001, from rest (see _cases.py).
    "E": (11, [member(filt=butterworth(0.001), feedback="output", start="rest")]),
}


@pytest.fixture(scope="module")
def cases():
    return u.section_iv_cases(t_final=0.1)


def test_every_case_and_no_other_is_in_the_table(cases):
    assert list(cases) == list(PAPER)
    for name, (figure, members) in PAPER.items():
        assert cases[name].figure == figure, name
        assert len(cases[name].members) == len(members), name


@pytest.mark.parametrize("name", list(PAPER))
def test_each_member_has_the_papers_filter_schedules_and_start(name, cases):
    for (label, s), want in zip(cases[name].members, PAPER[name][1]):
        where = f"{name}, {label}"
        for field in ("Md", "Cd", "Kd"):
            sched = getattr(s, field)
            got = (float(sched.amplitude), float(sched.frequency), float(sched.offset), float(sched.phase))
            assert got == pytest.approx((*want[field], 0.0), rel=1e-15, abs=0.0), f"{where}: {field}"
        num, den = want["filter"]
        np.testing.assert_allclose(s.filter.num, num, rtol=1e-15, err_msg=f"{where}: filter numerator")
        np.testing.assert_allclose(s.filter.den, den, rtol=1e-15, err_msg=f"{where}: filter denominator")
        np.testing.assert_allclose(s.x0, want["x0"], atol=1e-12, err_msg=f"{where}: x(0)")
        assert (s.feedback, s.start) == (want["feedback"], want["start"]), where
        # Each case as Section IV gives it otherwise: the paper's arm, wall,
        # circle and nominal inertia, at rest.
        assert float(s.wall.position) == 1.16 and float(s.wall.stiffness) == 1000.0, where
        np.testing.assert_allclose(s.Mx0, [0.15, 0.15], err_msg=where)
        np.testing.assert_array_equal(s.qdot0, [0.0, 0.0], err_msg=where)
        assert s.t_final == 0.1 and s.dt == 1e-4, where
