"""Property-based fuzzing of what a user can hand udejax.

Random scenarios, a few of whose values are hostile (negative, zero, NaN,
inf, 1e12, -1e-12), must each end one of three ways: a ValueError or
TypeError whose message starts with the field it is about
(``Scenario.Kd: ...``, ``first_order: T ...``); a finite Trajectory; or a
Trajectory flagged ``diverged``, with a RuntimeWarning. Nothing else: no
other exception, no unflagged NaN, no hang.

Cost: a structure (filter type, feedback, controller, schedule types,
sampling) is a compiled program, so the strategies draw one of a few fixed
structures and spend their randomness on values, which reuse the program;
every horizon is 0.05 s. The quick tier runs a fixed, derandomised budget
(about 220 examples in all, about 15 s with its compiles);
``UDEJAX_FUZZ=nightly`` runs twenty times as many, randomised
(``pytest --hypothesis-seed=N`` repeats a draw). A failing example that a run finds is
kept below as an ``@example`` of the test that found it.
"""

from __future__ import annotations

import math
import os
import re
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings, strategies as st

import udejax as u
from udejax import controller as C, schedules as S

NIGHTLY = os.environ.get("UDEJAX_FUZZ") == "nightly"


# No shrinking in the quick tier: a failure there is reported as drawn (one
# rollout shrunk can cost minutes); the nightly profile shrinks.
PHASES = tuple(Phase) if NIGHTLY else (Phase.explicit, Phase.reuse, Phase.generate)


def budget(examples: int, **kw):
    """Hypothesis settings: ``examples`` derandomised in the quick tier,
    twenty times as many, drawn afresh, in the nightly profile."""
    common = dict(deadline=None, database=None, print_blob=True, phases=PHASES,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    common.update(kw)
    if NIGHTLY:
        return settings(max_examples=20 * examples, derandomize=False, **common)
    return settings(max_examples=examples, derandomize=True, **common)


HOSTILE = (-1.0, 0.0, math.nan, math.inf, -math.inf, 1e12, -1e-12)
T_FINAL = 0.05

# What a refusal names first: a scenario field (Scenario.Kd, Scenario.wall.damping)
# or a constructor and its argument (first_order: T, sampled_control: period),
# or one of the analysis functions' arguments (Md must ..., steps: ...).
NAMED = re.compile(r"^(Scenario(\.\w+)+|scenario \d+: Scenario(\.\w+)+|[a-z_]+: \w+|(Md|Cd|Kd)\b)")


def values(low: float, high: float):
    """Floats in [low, high] (log-spaced when both are > 0), and one time in
    twenty a hostile value."""
    if low > 0:
        good = st.floats(math.log(low), math.log(high)).map(math.exp)
    else:
        good = st.floats(low, high, allow_nan=False)
    return st.integers(0, 19).flatmap(lambda k: st.sampled_from(HOSTILE) if k == 0 else good)


# ---------------------------------------------------------------- scenarios
#
# A spec is plain data (so that failing examples can be written down) and
# ``build`` turns it into a Scenario; building may itself refuse.

STRUCTURES = ("paper", "constant_kd", "output", "internal_model", "computed_torque", "sampled", "spline")


@st.composite
def specs(draw, structures=STRUCTURES, hostile: bool = True):
    v = values if hostile else (lambda lo, hi: values(lo, hi).filter(lambda x: x not in HOSTILE))
    structure = draw(st.sampled_from(structures))
    spec = dict(
        structure=structure,
        filter_T=draw(v(2e-3, 0.05) if structure != "output" else v(2e-4, 3e-3)),
        T2=draw(v(5.0, 20.0)),
        Md=(draw(v(1e-5, 4e-4)), draw(v(0.1, 5.0)), draw(v(6e-4, 3e-3))),
        Cd=(draw(v(1e-3, 0.5)), draw(v(0.1, 5.0)), draw(v(0.6, 3.0))),
        Kd=(draw(v(0.1, 10.0)), draw(v(0.1, 50.0)), draw(v(12.0, 60.0))),
        knots=(draw(v(10.0, 60.0)), draw(v(10.0, 60.0)), draw(v(10.0, 60.0))),
        wall=(draw(v(1.1, 1.3)), draw(v(100.0, 5000.0)), draw(v(1e-3, 5.0)), draw(v(1e-3, 0.3))),
        payload=draw(v(1e-3, 0.5)),
        Mx0=(draw(v(0.05, 0.5)), draw(v(0.05, 0.5))),
        x0=(draw(v(0.7, 0.95)), draw(v(0.85, 1.1))),
        tau_d=draw(v(1e-5, 1e-3)),
        noise_x=draw(v(1e-7, 1e-4)),
        torque_limit=draw(v(5.0, 500.0)),
        period=draw(st.integers(0, 19).map(lambda k: 1e-3 if k or not hostile else math.inf)),
    )
    return spec


def build(spec: dict) -> u.Scenario:
    """The scenario a spec describes (the paper's, with the spec's values)."""
    st_ = spec["structure"]
    change = dict(
        t_final=T_FINAL,
        Md=S.sinusoid(*spec["Md"]), Cd=S.sinusoid(*spec["Cd"]), Kd=S.sinusoid(*spec["Kd"]),
        filter=C.first_order(spec["filter_T"]),
        wall=u.paper_wall(position=spec["wall"][0], stiffness=spec["wall"][1],
                          damping=spec["wall"][2], friction=spec["wall"][3]),
        arm=u.table1_arm(payload=spec["payload"]),
        Mx0=spec["Mx0"], x0=spec["x0"],
    )
    if st_ == "constant_kd":
        change["Kd"] = S.constant(spec["Kd"][2])
    elif st_ == "output":
        change.update(filter=C.butterworth(spec["filter_T"]), feedback="output", tau_d=spec["tau_d"])
    elif st_ == "internal_model":
        change["filter"] = C.internal_model(spec["T2"], exact=True)
    elif st_ == "computed_torque":
        change["controller"] = "computed_torque"
    elif st_ == "sampled":
        change["sampling"] = C.sampled_control(period=spec["period"], noise_x=spec["noise_x"],
                                               torque_limit=spec["torque_limit"])
    elif st_ == "spline":
        change["Kd"] = S.sampled([0.0, 0.5 * T_FINAL, T_FINAL], list(spec["knots"]))
    return u.paper_scenario(**change)


def assert_named(err: Exception):
    assert isinstance(err, (ValueError, TypeError)), f"{type(err).__name__}: {err}"
    assert NAMED.match(str(err)), f"the error names no field: {err}"


def assert_trajectory_honest(traj, caught: list):
    """Finite unless flagged; flagged only with a warning, NaN from then on."""
    leaves = {k: np.asarray(getattr(traj, k)) for k in ("x", "xdot", "q", "qdot", "F", "tau", "f", "e")}
    if bool(traj.diverged):
        assert any(issubclass(w.category, RuntimeWarning) and "diverged" in str(w.message) for w in caught)
        bad = ~np.isfinite(leaves["x"][:, 0])
        first = int(np.argmax(bad))
        assert bad.any() and bad[first:].all(), "a diverged rollout's samples are NaN from its failure on"
    else:
        for name, arr in leaves.items():
            assert np.isfinite(arr).all(), f"Trajectory.{name} has NaN or inf, but diverged is False"


def assert_metrics_defined(traj, wall):
    """Each metric is finite, or undefined as its docstring says: NaN for a
    diverged run, ``first_contact`` inf without contact, ``rms_error`` and
    ``error_rate`` NaN if the arm is never free."""
    out = {k: np.asarray(v) for k, v in u.summary(traj, wall).items()}
    if bool(traj.diverged):
        assert all(np.isnan(v).all() for k, v in out.items() if k != "diverged")
        return
    free = ~np.any(np.asarray(traj.f) != 0, axis=-1)
    for k, v in out.items():
        if k == "first_contact" and free.all():
            assert np.isposinf(v)
        elif k in ("rms_error", "error_rate") and not free.any():
            assert np.isnan(v).all()
        else:
            assert np.isfinite(v).all(), f"summary[{k!r}] = {v} for a run that did not diverge"


def outcome(spec: dict):
    """Build and simulate ``spec``: ``(scenario, trajectory, warnings)``, or
    the exception it raised (after checking that it names its field)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            s = build(spec)
            traj = u.simulate(s)
        except Exception as err:  # noqa: BLE001 - the property is about which
            assert_named(err)
            return err
    return s, traj, caught


# The failures the first fuzzing runs found, kept as regression examples:
# a schedule frequency of inf (refused inside a linear-algebra call before)
# or of 1e12 rad/s (ran, aliased, without a word); a NaN filter constant
# (named the constructor only), a NaN start (named q0, a field not given),
# a NaN C_d (reported as "reaches nan"), an infinite sampling period
# (OverflowError).
_PAPER = dict(structure="paper", filter_T=0.01, T2=10.0, Md=(5e-4, math.pi / 2, 1e-3),
              Cd=(0.5, math.pi / 2, 1.0), Kd=(10.0, math.pi / 2, 20.0), knots=(20.0, 25.0, 20.0),
              wall=(1.16, 1000.0, 1.0, 0.0), payload=0.0, Mx0=(0.15, 0.15), x0=(0.8, 1.0),
              tau_d=1e-4, noise_x=0.0, torque_limit=math.inf, period=1e-3)


# The paper's values in each structure: benign, so each must run, and stay finite.
_PAPER_OF = {structure: {**_PAPER, "structure": structure} for structure in STRUCTURES}


def _benign(spec: dict) -> bool:
    """No value of ``spec`` is one of the HOSTILE ones: every value was drawn
    from its stated range."""
    numbers = [v for k, v in spec.items() if k != "structure"]
    flat = [x for v in numbers for x in (v if isinstance(v, tuple) else (v,))]
    return all(math.isfinite(x) and x not in HOSTILE for x in flat)


@budget(120)
@given(specs())
@example(_PAPER_OF["paper"])
@example(_PAPER_OF["constant_kd"])
@example(_PAPER_OF["output"])
@example(_PAPER_OF["internal_model"])
@example(_PAPER_OF["computed_torque"])
@example(_PAPER_OF["sampled"])
@example(_PAPER_OF["spline"])
@example({**_PAPER, "Kd": (1.0, math.inf, 20.0)})
@example({**_PAPER, "Kd": (1.0, 1e12, 20.0)})
@example({**_PAPER, "filter_T": math.nan})
@example({**_PAPER, "x0": (math.nan, 0.6)})
@example({**_PAPER, "Cd": (math.nan, 1.0, 1.0)})
@example({**_PAPER, "structure": "sampled", "period": math.inf})
@example({**_PAPER, "wall": (1.16, 1000.0, -1.0, 0.0)})
@example({**_PAPER, "wall": (1.16, 1000.0, 1.0, -0.1)})
# Found by a nightly run: an arm pressed into a stiff wall for the whole run,
# whose error_rate (over free samples: none) is NaN, undocumented then.
@example({**_PAPER, "Kd": (-1.0, -1.0, 1e12), "wall": (-1.0, 1e12, 1.0, 0.135), "payload": 1e12,
          "x0": (-1.0, -1.0)})
# Found by a nightly run: an infinite τ_d for (17) reached the filter's
# realization and failed inside a linear-algebra call (LinAlgError).
@example({**_PAPER, "structure": "output", "filter_T": 2.5e-3, "tau_d": math.inf})
def test_simulate_names_the_field_or_returns_an_honest_trajectory(spec):
    result = outcome(spec)
    # Refusing everything would name every field: what must run, runs.
    if spec in _PAPER_OF.values():
        assert not isinstance(result, Exception), f"the paper's values ({spec['structure']}) are refused: {result}"
        assert not bool(result[1].diverged), f"the paper's values ({spec['structure']}) diverge"
    elif _benign(spec):
        # Values from their ranges run and stay finite, but for output
        # feedback (17): there a short tau_d gives a mode too fast for
        # dt = 1e-4 s, which the step check names (a third of the draws), and
        # the fastest filters (T1 near 2e-4 s) are kicked off by the zero
        # start (see tests/test_simulate.py) and flagged diverged.
        if isinstance(result, Exception):
            assert spec["structure"] == "output" and re.match(
                r"^Scenario\.dt: \S+ s is too large; the fastest closed-loop mode", str(result)), result
        else:
            assert spec["structure"] == "output" or not bool(result[1].diverged), f"{spec} diverged"
    if isinstance(result, Exception):
        return
    s, traj, caught = result
    assert_trajectory_honest(traj, caught)
    assert_metrics_defined(traj, s.wall)


@pytest.mark.parametrize("spec, field", [
    ({**_PAPER, "Kd": (1.0, math.inf, 20.0)}, "sinusoid: frequency"),
    ({**_PAPER, "Kd": (1.0, 1e12, 20.0)}, "Scenario.Kd: varies with a period"),
    ({**_PAPER, "filter_T": math.nan}, "first_order: T must be finite and > 0"),
    ({**_PAPER, "x0": (math.nan, 0.6)}, "Scenario.x0: must be finite"),
    ({**_PAPER, "Cd": (math.nan, 1.0, 1.0)}, "sinusoid: amplitude must be finite"),
    ({**_PAPER, "structure": "sampled", "period": math.inf}, "sampled_control: period must be"),
    ({**_PAPER, "wall": (1.16, 1000.0, -1.0, 0.0)}, "Scenario.wall.damping"),
    ({**_PAPER, "wall": (1.16, 1000.0, 1.0, -0.1)}, "Scenario.wall.friction"),
    ({**_PAPER, "structure": "output", "filter_T": 2.5e-3, "tau_d": math.inf}, "Scenario.tau_d: must be finite"),
])
def test_the_fuzzers_findings_name_their_field(spec, field):
    result = outcome(spec)
    assert isinstance(result, ValueError) and str(result).startswith(field), result


def test_a_hostile_field_set_directly_is_named_by_the_scenario_check():
    """Past the constructors (a Sinusoid built by hand), the scenario's own
    value check names the leaf."""
    base = u.paper_scenario(t_final=T_FINAL)
    f = jnp.asarray
    for leaf, bad in (("frequency", math.inf), ("amplitude", math.nan), ("offset", -math.inf)):
        fields = dict(amplitude=f(10.0), frequency=f(1.0), offset=f(20.0), phase=f(0.0)) | {leaf: f(bad)}
        with pytest.raises(ValueError, match=rf"^Scenario\.Kd\.{leaf}: must be finite"):
            u.simulate(base.replace(Kd=S.Sinusoid(**fields)))
    with pytest.raises(ValueError, match=r"^Scenario\.reference\.radius: must be finite"):
        u.simulate(base.replace(reference=u.circle(radius=0.2).replace(radius=f(math.nan))))


def test_a_fast_schedule_below_the_record_rate_is_warned_about():
    # 5000 rad/s: a period of 1.26 ms, 12.6 steps (resolved) but under two
    # record intervals of 1 ms, so the samples alias it.
    s = u.paper_scenario(t_final=T_FINAL, Kd=S.sinusoid(1.0, 5e3, 20.0))
    with pytest.warns(RuntimeWarning, match=r"Scenario\.Kd: varies with a period of 0\.00126 s"):
        u.check_scenario(s)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # sampled every step: no warning needed, none given
        u.check_scenario(s.replace(record_every=1))
    with pytest.raises(ValueError, match=r"Scenario\.reference\.frequency: varies with a period"):
        u.check_scenario(s.replace(Kd=S.constant(20.0), reference=u.circle(frequency=3e4)))


# ------------------------------------------------------ values of the wrong kind

JUNK = (None, "text", (1.0, 2.0, 3.0), np.zeros((3, 3)), object(), True)
FIELDS = ("Md", "Cd", "Kd", "filter", "wall", "reference", "arm", "model", "Mx0", "q0", "qdot0",
          "x0", "xdot0", "tau_d", "sampling", "posture", "feedback", "controller", "start",
          "t_final", "dt", "record_every")
OPTIONAL = ("x0", "xdot0", "sampling", "posture")  # None means "not given" for these


@pytest.mark.parametrize("field", FIELDS)
def test_a_value_of_the_wrong_kind_is_refused_naming_its_field(field):
    """None, a string, a wrong shape, an object or a bool where numbers, a
    schedule, a plant or a mode belong: a ValueError or TypeError that names
    the field, raised before anything compiles."""
    for junk in JUNK:
        if junk is None and field in OPTIONAL:
            continue
        with pytest.raises((ValueError, TypeError)) as info:
            u.simulate(u.paper_scenario(**{"t_final": T_FINAL, field: junk}))
        assert_named(info.value)
        assert re.match(rf"^Scenario\.{field}\b", str(info.value)), info.value


# ----------------------------------------------------- the static settings

HORIZONS = st.sampled_from((T_FINAL, 0.6, 16.0, 1e4, 0.0, -1.0, math.nan, math.inf))
STEPS = st.sampled_from((1e-4, 2e-4, 1e-6, 1e-9, 1e-12, 0.0, -1e-4, math.nan, math.inf))
STRIDES = st.sampled_from((1, 10, 7, 0, -1, 10**9))

# The limits as docs/model.md states them ("Three limits keep a slip from
# hanging or aliasing"), written down here rather than read from udejax, so
# that the oracle below does not share a slip with the code it judges.
STEP_LIMIT = 10**9  # RK4 steps, t_final / dt
RECORD_LIMIT = 4 * 2**30  # bytes of record per rollout
# One sample of Table I's arm (n = 2 joints, m = 2 task axes) in float64: t;
# q, qdot, tau (n each); x, xdot, xd, xd_dot, e, f, F (m each).
SAMPLE_BYTES = (1 + 3 * 2 + 7 * 2) * 8  # 168
# Every schedule (29)-(31) and the circle (28) of the paper's scenario
# varies at pi/2 rad/s, a period of 4 s: it must span at least 4 steps, and
# is warned about when it spans fewer than two record intervals.
PAPER_PERIOD = 4.0
STEPS_PER_PERIOD = 4


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def static_violations(t_final, dt, record_every) -> set:
    """The fields among t_final, dt and record_every that break a rule of
    the static settings (empty: the settings are valid). A rule that cannot
    be judged (the step count of an invalid dt) is skipped.

    The rules: t_final a finite number > 0; dt a number in (0, t_final],
    t_final a whole number of steps (to rounding: 1e-9 of the count); at
    most STEP_LIMIT steps; record_every an int >= 1 that divides the step
    count; at most RECORD_LIMIT bytes of record, SAMPLE_BYTES for each
    sample, the initial one included.
    """
    bad = set()
    horizon = _is_number(t_final) and 0 < t_final < math.inf
    stride = isinstance(record_every, int) and not isinstance(record_every, bool) and record_every >= 1
    if not horizon:
        bad.add("t_final")
    if not stride:
        bad.add("record_every")
    if not (_is_number(dt) and 0 < dt and (not horizon or dt <= t_final)):
        bad.add("dt")
    if bad & {"t_final", "dt"}:
        return bad
    steps = t_final / dt
    if steps > STEP_LIMIT:
        bad.add("dt")
    if not math.isfinite(steps):
        return bad
    n = round(steps)
    if abs(steps - n) > 1e-9 * steps:
        bad.add("dt")
        return bad
    if stride and (n % record_every or (n // record_every + 1) * SAMPLE_BYTES > RECORD_LIMIT):
        bad.add("record_every")
    return bad


@budget(60, deadline=1000)
@given(HORIZONS, STEPS, STRIDES)
@example(0.6, 1e-12, 10)  # hung: 6e11 steps were neither refused nor bounded
@example(math.inf, 1e-4, 1)  # OverflowError, counting the steps of an infinite horizon
# Just inside and just past each bound.
@example(0.05, 0.05, 1)  # dt = t_final: one step
@example(0.05, 0.05 * (1 + 1e-15), 1)  # dt a rounding past t_final
@example(1e-300, 1e-300, 1)  # a tiny horizon is a horizon
@example(1e300, 1e297, 1000)  # and a huge one, in few steps
@example(0, 1e-4, 10)  # an int 0 is not > 0
@example(1, 1, 1)  # ints are numbers
@example(True, 1e-4, 10)  # a bool is not
@example(0.05, 0.02, 1)  # 2.5 steps
@example(1.0, 1e-4 * (1 + 5e-10), 1)  # 5e-10 of a step from whole: rounding
@example(1.0, 1e-4 * (1 + 2e-9), 1)  # 2e-9 of the count: not whole
@example(0.05, 1e-4, 5)  # divides the 500 steps
@example(0.05, 1e-4, 3)  # does not
@example(0.05, 1e-4, True)  # a bool is not an int here
@example(0.05, 1e-4, 10.0)  # nor a float
@example(1e9, 1.0, 100)  # exactly STEP_LIMIT steps
@example(1e9 + 1, 1.0, 77)  # one step more (77 divides it; 1.3e7 samples fit)
@example(25565280.0, 1.0, 1)  # 25565281 samples x 168 B = 4294967208 B, within 4 GiB
@example(25565281.0, 1.0, 1)  # one sample more: 4294967376 B (within at 144 B a sample)
@example(2556.5281, 1e-4, 1)  # the same count at the default step
@example(16.0, 1.0, 2)  # 4 steps a period, a record interval of half the period
@example(16.0, 16 / 15, 1)  # under 4 steps a period: refused by the value check
@example(12.0, 1.0, 3)  # 3 s between samples of a 4 s period: warned about
def test_static_settings_are_refused_or_bounded_at_once(t_final, dt, record_every):
    """Horizon, step and record stride are refused, naming a field they
    break, exactly when they break a stated rule (``static_violations``);
    and in well under a second (the deadline): nothing is traced before
    they are checked. A scenario built from them is within the stated
    limits, and the value check refuses it exactly when a period of the
    paper's schedules spans fewer than 4 steps, and warns exactly when it
    spans fewer than two record intervals."""
    bad = static_violations(t_final, dt, record_every)
    try:
        s = u.paper_scenario(t_final=t_final, dt=dt, record_every=record_every)
    except Exception as err:  # noqa: BLE001
        assert_named(err)
        assert bad, f"refused valid settings {(t_final, dt, record_every)}: {err}"
        named = re.match(r"^Scenario\.(t_final|dt|record_every)\b", str(err))
        assert named and named.group(1) in bad, f"names no field of {sorted(bad)}: {err}"
        return
    assert not bad, f"accepted settings that break the rules for {sorted(bad)}"
    # The stated limits: 1e9 steps, and 4 GiB of record at 168 bytes a sample.
    assert 1 <= s.n_steps <= STEP_LIMIT
    assert s.n_records * SAMPLE_BYTES <= RECORD_LIMIT
    assert s.n_records == s.n_steps // record_every + 1
    unresolved = PAPER_PERIOD < STEPS_PER_PERIOD * dt
    aliased = PAPER_PERIOD < 2 * record_every * dt
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            u.check_scenario(s)
        except ValueError as err:
            assert unresolved, f"refused {(t_final, dt, record_every)}: {err}"
            assert re.match(r"^Scenario\.(Md|Cd|Kd|reference\.frequency): varies with a period of 4 s", str(err)), err
            return
    assert not unresolved, f"dt = {dt} s resolves a period of 4 s in fewer than 4 steps, unrefused"
    alias = [w for w in caught if issubclass(w.category, RuntimeWarning) and "samples alias" in str(w.message)]
    assert bool(alias) == aliased, [str(w.message) for w in caught]


# Found writing the oracle above: a step so small that t_final / dt
# overflows to inf (t_final = 0.05 s, dt = 5e-324 s) was counted with
# int(round(inf)) before the step limit was checked, and raised OverflowError.
@pytest.mark.parametrize("dt", [5e-324, 1e-310])
def test_a_step_too_small_to_count_is_refused_naming_dt(dt):
    with pytest.raises(ValueError, match=r"^Scenario\.dt: "):
        u.paper_scenario(t_final=0.05, dt=dt)


def test_a_horizon_too_long_names_the_limit_and_its_memory():
    with pytest.raises(ValueError, match=r"^Scenario\.dt: .* 6e\+11 RK4 steps, beyond the limit of 1e\+09 "
                                         r"steps \(its record alone would take at least .* GB\)"):
        u.paper_scenario(dt=1e-12, t_final=0.6)
    with pytest.raises(ValueError, match=r"^Scenario\.record_every: .* beyond the limit of 4\.29 GB"):
        u.paper_scenario(dt=1e-6, t_final=600.0, record_every=1)


# ------------------------------------------------------------------ batches

BATCHED = ("paper", "output", "computed_torque")


@st.composite
def batches(draw):
    structure = draw(st.sampled_from(BATCHED))
    return [draw(specs(structures=(structure,), hostile=False)) for _ in range(3)]


def _members(specs_):
    built = []
    for spec in specs_:
        try:
            built.append(build(spec))
        except ValueError:
            return None  # a refused member is the next test's business
    return built


@budget(12)
@given(batches())
def test_batches_and_vmap_equal_member_by_member_rollouts(specs_):
    members = _members(specs_)
    if members is None:
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            alone = [u.simulate(m) for m in members]
        except ValueError as err:
            # Refused alone (the step size, say): the batch refuses it too, naming the member.
            assert_named(err)
            with pytest.raises(ValueError, match=r"^scenario \d: "):
                u.simulate_batch(members)
            return
        batch = u.simulate_batch(members)
        mapped = jax.vmap(u.simulate)(u.stack_scenarios(members))
    # Equal to rounding: a batch shares what its members share (computed
    # once, in another order), which moved F by 2e-12 of its size in one
    # drawn computed-torque batch.
    for i, one in enumerate(alone):
        for name in ("x", "xdot", "F", "f", "tau"):
            want = np.asarray(getattr(one, name))
            tol = 1e-10 * max(1.0, float(np.nanmax(np.abs(want), initial=0.0)))
            np.testing.assert_allclose(np.asarray(getattr(batch, name))[i], want, rtol=0, atol=tol,
                                       err_msg=f"simulate_batch member {i}, {name}")
            np.testing.assert_allclose(np.asarray(getattr(mapped, name))[i], want, rtol=0, atol=tol,
                                       err_msg=f"vmap(simulate) member {i}, {name}")
        assert bool(batch.diverged[i]) == bool(one.diverged)


# Three members of the paper's structure that differ.
_PAPER_BATCH = [_PAPER, {**_PAPER, "Kd": (10.0, math.pi / 2, 30.0)}, {**_PAPER, "x0": (0.85, 1.0)}]
# The Scenario field each of the next test's hostile values lands in.
BAD_FIELDS = {"Mx0": "Mx0", "payload": "arm.payload", "wall_damping": "wall.damping", "Kd": "Kd"}


@budget(12)
@given(batches(), st.integers(0, 2), st.sampled_from(tuple(BAD_FIELDS)), st.sampled_from(HOSTILE))
# A value the checks accept (a 1e12 kg payload, which the UDE carries): the batch runs.
@example(_PAPER_BATCH, 1, "payload", 1e12)
# A member past the first refused: the batch names it, and its field.
@example(_PAPER_BATCH, 2, "Mx0", -1.0)
def test_a_batch_names_its_bad_member_or_survives_it(specs_, bad, field, value):
    """One hostile member: the batch refuses it naming the member and the
    field, or (for a value the checks accept) runs and flags it alone.

    Held to the members run alone: the batch refuses exactly when one of
    them is refused, with the lowest such member's own error, prefixed
    ``scenario i: ``; and where it runs, each other member is its own
    rollout."""
    benign = dict(specs_[bad])
    specs_ = [dict(s) for s in specs_]
    if field == "Mx0":
        specs_[bad]["Mx0"] = (value, 0.15)
    elif field == "payload":
        specs_[bad]["payload"] = value
    elif field == "wall_damping":
        specs_[bad]["wall"] = specs_[bad]["wall"][:2] + (value,) + specs_[bad]["wall"][3:]
    else:
        specs_[bad]["Kd"] = specs_[bad]["Kd"][:2] + (value,)
    try:
        members = [build(s) for s in specs_]
    except ValueError as err:
        assert_named(err)
        return
    def alone(i):
        """Member i run alone: its Trajectory, or the ValueError it raises."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                return u.simulate(members[i])
            except ValueError as err:
                return err

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            batch = u.simulate_batch(members)
        except ValueError as err:
            named = re.match(r"^scenario (\d): ", str(err))
            assert named, err
            first = int(named.group(1))
            # The lowest member refused alone, with its own error: those
            # before it run alone.
            for i in range(first):
                assert not isinstance(alone(i), ValueError), f"the batch names {first}, but {i} is refused: {err}"
            assert str(err) == f"scenario {first}: {alone(first)}", err
            if first == bad and not re.match(rf"^scenario {bad}: Scenario\.{BAD_FIELDS[field]}\b", str(err)):
                # Not the hostile field, but a value the checks accept: then
                # the step check, for the step that 1e12 (a gain, a damping or
                # an inertia ratio that large) makes too large, or for a
                # member refused so without its hostile value (a short tau_d).
                assert re.match(rf"^scenario {bad}: Scenario\.dt: \S+ s is too large", str(err)), err
                if value != 1e12:
                    without = outcome(benign)
                    assert re.match(r"^Scenario\.dt: \S+ s is too large", str(without)), (err, without)
            return
    runs = [alone(i) for i in range(len(members))]
    refused = [i for i, r in enumerate(runs) if isinstance(r, ValueError)]
    assert not refused, f"the batch runs, but member {refused} alone is refused: {runs[refused[0]]}"
    assert_trajectory_honest(u.unstack(batch)[bad], caught)
    for i, one in enumerate(runs):
        if i == bad:
            continue
        # A benign member diverges alone only where its own values do (a
        # filter fast enough for the zero start to kick it off, for (17)).
        assert bool(batch.diverged[i]) == bool(one.diverged), f"member {i} beside bad member {bad}: diverged"
        # To rounding, as in the test above (F moves by 2e-12 of its size).
        for name in ("x", "xdot", "F", "f", "tau"):
            want = np.asarray(getattr(one, name))
            scale = max(1.0, float(np.abs(want).max()))
            tol = (1e-12 if name in ("x", "xdot") else 1e-10) * scale
            np.testing.assert_allclose(np.asarray(getattr(batch, name))[i], want, rtol=0, atol=tol,
                                       err_msg=f"member {i} beside bad member {bad}, {name}")


def test_a_batch_of_mixed_structure_names_the_field_and_both_types():
    a = u.paper_scenario(t_final=T_FINAL)
    with pytest.raises(ValueError, match=r"Scenario\.Kd is a Sinusoid in scenario 0 and a Constant in scenario 2"):
        u.simulate_batch([a, a, a.replace(Kd=S.constant(20.0))])
    with pytest.raises(ValueError, match=r"Scenario\.filter\.den has shape \(3,\) in scenario 1 and \(2,\)"):
        u.stack_scenarios([a, a.replace(filter=C.butterworth(1e-3))])


# ---------------------------------------------------------------- analysis

SCHEDULES = st.tuples(values(1e-5, 4e-4), values(0.1, 5.0), values(6e-4, 3e-3),
                      values(1e-3, 0.5), values(0.1, 5.0), values(0.6, 3.0),
                      values(0.1, 10.0), st.sampled_from((0.5, 1.0, 2.0, math.pi / 2)), values(12.0, 60.0))


def _schedules(p):
    f = jnp.asarray
    # Built as dataclasses, past the constructors' own checks, so that the
    # analysis functions meet the hostile values themselves.
    zero = f(0.0)
    return (S.Sinusoid(f(p[0]), f(p[1]), f(p[2]), zero), S.Sinusoid(f(p[3]), f(p[4]), f(p[5]), zero),
            S.Sinusoid(f(p[6]), f(p[7]), f(p[8]), zero))


# The paper's schedules (29)-(31), at pi/2 rad/s: one common period of 4 s,
# the horizon below, over which Theorem 1 certifies them.
PAPER_SCHEDULES = (5e-4, math.pi / 2, 1e-3, 0.5, math.pi / 2, 1.0, 10.0, math.pi / 2, 20.0)


@budget(30)
@given(SCHEDULES)
# Sized its grid by a period of 2π/inf = 0 s: ZeroDivisionError.
@example((2e-4, math.nan, 7e-4, 0.14, -math.inf, 1.0, 10.0, math.pi / 2, 13.0))
# A zero M_d: check_floquet inverted it inside eigvals (LinAlgError).
@example((0.0, 1.0, 0.0, 0.1, 1.0, 1.0, 1.0, math.pi / 2, 20.0))
# Negative C_d and K_d (a nightly run): the largest multiplier overflowed exp (OverflowError).
@example((0.0, -1.0, math.exp(-6.0), -1.0, -1.0, -1.0, -1.0, 0.5, -1.0))
# Commensurate and certified, so that the implication below is met: the
# paper's schedules, whose period is the horizon, and a constant M_d with
# C_d at 1 and K_d at 2 rad/s, whose period of 2π s outlasts it.
@example(PAPER_SCHEDULES)
@example((0.0, 1.0, 1e-3, 0.5, 1.0, 1.0, 10.0, 2.0, 20.0))
def test_the_stability_checks_name_a_hostile_schedule(p):
    """Each check names a hostile schedule or gives a finite verdict; and
    Theorem 1 being sufficient, where it certifies schedules over a horizon
    that covers their common period, their Floquet multipliers are inside
    the unit circle. (About one draw in ten meets both: frequencies drawn
    at the ends of their ranges are commensurate.)"""
    Md, Cd, Kd = _schedules(p)
    checks = (("theorem 1", lambda: u.check_stability(Md, Cd, Kd, 4.0), "margin"),
              ("floquet", lambda: u.analysis.check_floquet(Md, Cd, Kd), "log_max_multiplier"),
              # With M_d held constant, which Kronander-Billard asks.
              ("kronander-billard", lambda: u.analysis.check_kronander_billard(S.constant(Md.offset), Cd, Kd, 4.0),
               "alpha_max"))
    reports = {}
    for name, check, verdict in checks:
        try:
            report = check()
        except ValueError as err:
            assert_named(err)
            continue
        assert isinstance(report.feasible, bool)
        assert np.isfinite(getattr(report, verdict)), f"{verdict} = {getattr(report, verdict)}"
        reports[name] = report
    floquet = reports.get("floquet")
    if floquet is None:
        return
    assert floquet.feasible == (floquet.log_max_multiplier < 0)
    theorem = reports.get("theorem 1")
    if floquet.period > 4.0:  # the horizon above stops short of a period
        try:
            theorem = u.check_stability(Md, Cd, Kd, floquet.period)
        except ValueError as err:  # not positive definite over the longer horizon
            assert_named(err)
            theorem = None
    if theorem is not None and theorem.feasible:
        assert floquet.log_max_multiplier < 0, (
            f"Theorem 1 certifies {p} over {max(4.0, floquet.period):.4g} s, but its largest Floquet "
            f"multiplier over the period {floquet.period:.4g} s is e^{floquet.log_max_multiplier:.4g}")


# Found by a nightly run: C_d = 1 - sin t touches 0 at t = π/2, between the
# grid's samples, so it passed the positive-definiteness check on the grid,
# and then alpha_max = 0 made the margin 0/0 = nan. The refined times see it.
def test_a_damping_that_touches_zero_between_samples_is_refused():
    Md, Cd, Kd = _schedules((0.0, 0.0, 1.0, -1.0, 1.0, 1.0, -1.0, 0.5, 20.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division warning on the way to the refusal
        with pytest.raises(ValueError, match=r"^Cd must be positive definite on \[0, t_final\]: its smallest "
                                             r"value is 0 at t = 1\.571 s"):
            u.check_stability(Md, Cd, Kd, 4.0)


def test_an_unstable_schedule_is_neither_certified_nor_stable_by_floquet():
    """The control for the implication above: a schedule it would catch.
    M_d = 1 kg, C_d = 0.02 N s/m and K_d = 1 + 0.6 sin 2t N/m pump (4) at
    twice its natural frequency of 1 rad/s (a Mathieu equation, in its first
    resonance tongue): its multipliers leave the unit circle, and Theorem 1
    does not certify it."""
    Md, Cd, Kd = _schedules((1e-3, 2.0, 1.0, 0.0, 2.0, 0.02, 0.6, 2.0, 1.0))
    floquet = u.analysis.check_floquet(Md, Cd, Kd)
    assert floquet.period == pytest.approx(math.pi)
    assert not floquet.feasible and floquet.log_max_multiplier > 0.3  # measured: 0.434
    assert not u.check_stability(Md, Cd, Kd, floquet.period).feasible
