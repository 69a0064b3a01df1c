"""The tuning variants: spline schedules (``schedule="spline:K"``), a tuned
filter T under a contact-damping margin (``tune_filter=True``), and the
Floquet penalty (``certificate="floquet"``), each held to an independent
computation: the spline through ``udejax.schedules.sampled``, the penalty
through ``udejax.analysis.stability_penalty`` / ``contact_stability`` /
``check_floquet``, the gradient through central differences, and a constant
impedance's decay rate through its eigenvalues; then a tiny run of each that
saves, reloads and resumes, and the command line's new flags.

Rollouts are 1.8 s (the first contact is at 1.59 s, so the force term is
live) with one start; the contact-damping checks, which need no rollout, use
2.5 s so that the contact instants span the whole first pass, [1.591, 2.409]
s; the Floquet checks against the paper's schedules use 4 s, their period.
"""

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

HORIZON = 1.8
K = 6
SPLINE = u.tune.TuningProblem(target="Kd", horizon=HORIZON, schedule=f"spline:{K}")
FILTER = u.tune.TuningProblem(target="Kd", horizon=HORIZON, tune_filter=True)
FLOQUET = u.tune.TuningProblem(target="Kd", horizon=HORIZON, certificate="floquet")
# No rollout on these: the whole first contact pass, and the paper's period.
FILTER_LONG = u.tune.TuningProblem(target="Kd", horizon=2.5, tune_filter=True)
PERIOD = 4.0


def _values(schedule, ts):
    return np.asarray(jax.vmap(schedule)(jnp.asarray(ts, float)))


# ------------------------------------------------------------ the layouts


def test_spline_knots_parses_the_form_and_refuses_others():
    assert u.tune.spline_knots("sinusoid") == 0
    assert u.tune.spline_knots("spline:4") == 4 and u.tune.spline_knots("spline:12") == 12
    for bad in ("spline:3", "spline:0", "spline:x", "spline:", "spline:-5", "spline:4.5", "cubic:8", "spline",
                "Sinusoid"):
        with pytest.raises(ValueError, match=r"^schedule:"):
            u.tune.spline_knots(bad)
        with pytest.raises(ValueError, match=r"^schedule:"):
            u.tune.TuningProblem(schedule=bad)


@pytest.mark.parametrize("kwargs, field", [
    (dict(schedule="spline:6", tune=("amplitude", "frequency", "phase")), "tune"),
    (dict(schedule="spline:6", tune=("amplitude",)), "tune"),
    (dict(tune_filter=True, arm="panda"), "tune_filter"),
    (dict(tune_filter="yes"), "tune_filter"),
    (dict(tune_filter=True, zeta_margin=1.2), "zeta_margin"),
    (dict(tune_filter=True, zeta_margin=1.0), "zeta_margin"),
    (dict(tune_filter=True, zeta_margin=-0.1), "zeta_margin"),
    (dict(zeta_margin=float("nan")), "zeta_margin"),
    (dict(certificate="nope"), "certificate"),
    (dict(certificate="Floquet"), "certificate"),
    (dict(certificate="floquet", min_decay_rate=0.0), "min_decay_rate"),
    (dict(certificate="floquet", min_decay_rate=-1.0), "min_decay_rate"),
    (dict(certificate="floquet", min_decay_rate=float("inf")), "min_decay_rate"),
    (dict(certificate="floquet", min_decay_rate=float("nan")), "min_decay_rate"),
    (dict(certificate="floquet", min_decay_rate="1"), "min_decay_rate"),
])
def test_a_bad_variant_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        u.tune.TuningProblem(horizon=HORIZON, **kwargs)


def test_theta_layout_of_each_variant():
    # One spline: K log-knots, then log α.
    assert SPLINE.block == K and SPLINE.alpha_index == K and SPLINE.filter_index is None
    assert SPLINE.tuned_index == tuple(range(K))
    assert SPLINE.labels() == tuple(f"Kd.knot{j}" for j in range(K))
    np.testing.assert_allclose(SPLINE.knot_times(), np.linspace(0.0, HORIZON, K), rtol=0, atol=0)
    assert H.initial_theta(SPLINE).shape == (K + 1,)
    # Two splines and the filter: K_d's knots, C_d's, log T, log α.
    both = u.tune.TuningProblem(target="Kd+Cd", horizon=HORIZON, schedule="spline:5", tune_filter=True)
    assert both.block == 5 and both.filter_index == 10 and both.alpha_index == 11
    assert both.tuned_index == tuple(range(11))
    assert both.labels() == tuple(f"Kd.knot{j}" for j in range(5)) + tuple(f"Cd.knot{j}" for j in range(5)) + ("T",)
    assert H.initial_theta(both).shape == (12,)
    # A sinusoid with the filter: (s, log ω, log b, φ), log T, log α.
    assert FILTER.block == 4 and FILTER.filter_index == 4 and FILTER.alpha_index == 5
    assert FILTER.tuned_index == (0, 1, 4) and FILTER.labels() == ("amplitude", "frequency", "T")
    theta = H.initial_theta(FILTER)
    assert theta.shape == (6,) and float(theta[4]) == pytest.approx(math.log(0.01), rel=1e-14)
    # The Floquet certificate leaves the layout alone.
    assert FLOQUET.alpha_index == 4 and FLOQUET.tuned_index == (0, 1)
    # Each variant is hashable (a jit static argument) and tells the others apart.
    assert hash(SPLINE) == hash(u.tune.TuningProblem(target="Kd", horizon=HORIZON, schedule=f"spline:{K}"))
    assert len({SPLINE, FILTER, FLOQUET, u.tune.TuningProblem(target="Kd", horizon=HORIZON)}) == 4


def test_spline_encode_decode_round_trip():
    base = SPLINE.base()
    ts = SPLINE.knot_times()
    theta = H.encode_theta(SPLINE, [base.Kd], 3.0)
    # θ's block is the log of the encoded schedule at the knots; α last.
    np.testing.assert_allclose(np.exp(np.asarray(theta[:K])), _values(base.Kd, ts), rtol=1e-12)
    assert float(theta[-1]) == pytest.approx(math.log(3.0), rel=1e-14)
    (kd,), filt, alpha = H.decode_theta(theta, SPLINE)
    assert filt is None and float(alpha) == pytest.approx(3.0, rel=1e-12)
    assert isinstance(kd, u.schedules.Sampled)
    np.testing.assert_allclose(np.asarray(kd.times), ts, rtol=1e-15)
    # Through the encoded values at the knots, and exp(θ) there.
    np.testing.assert_allclose(_values(kd, ts), _values(base.Kd, ts), rtol=1e-12)
    np.testing.assert_allclose(_values(kd, ts), np.exp(np.asarray(theta[:K])), rtol=1e-12)
    # Between the knots it is the natural spline that ``sampled`` builds.
    want = u.schedules.sampled(ts, _values(base.Kd, ts))
    mid = np.linspace(0.0, HORIZON, 37)
    np.testing.assert_allclose(_values(kd, mid), _values(want, mid), rtol=1e-12)
    # ... which is not the sinusoid (a spline, not the schedule itself).
    assert np.max(np.abs(_values(kd, mid) - _values(base.Kd, mid))) > 1e-3
    # Encoding the decoded spline gives θ back.
    np.testing.assert_allclose(np.asarray(H.encode_theta(SPLINE, [kd], float(alpha))), np.asarray(theta),
                               rtol=1e-12, atol=1e-14)
    # Any θ decodes to a spline through exp(θ) at its knots, so positive
    # there. (Evaluated at a knot, the spline's formula cancels its
    # curvature terms, m h²/6: rounding of the largest value's size.)
    rng = np.random.default_rng(0)
    for _ in range(20):
        th = jnp.asarray(rng.normal(scale=5.0, size=K + 1))
        (s,), _, a = H.decode_theta(th, SPLINE)
        want = np.exp(np.asarray(th[:K]))
        np.testing.assert_allclose(np.asarray(s.values), want, rtol=1e-15)
        np.testing.assert_allclose(_values(s, ts), want, rtol=1e-12, atol=1e-13 * want.max())
        assert float(a) > 0
    # The filter's entry: T = exp(θ[filter_index]).
    th = H.encode_theta(FILTER, [base.Kd], 2.0, 0.023)
    (kd2,), filt2, a2 = H.decode_theta(th, FILTER)
    assert float(filt2) == pytest.approx(0.023, rel=1e-12) and float(a2) == pytest.approx(2.0, rel=1e-12)
    for name in ("amplitude", "frequency", "offset", "phase"):
        assert float(getattr(kd2, name)) == pytest.approx(float(getattr(base.Kd, name)), rel=1e-12, abs=1e-12)


def test_encode_theta_refuses_what_it_cannot_encode():
    base = SPLINE.base()
    with pytest.raises(ValueError, match=r"encode: Kd must be scalar and > 0"):
        H.encode_theta(SPLINE, [u.constant(0.0)], 1.0)
    # Positive at most knots, negative at one (t = 0.72 s): refused.
    ts = SPLINE.knot_times()
    vals = np.full(K, 5.0)
    vals[2] = -1.0
    with pytest.raises(ValueError, match=r"encode: Kd must be scalar and > 0"):
        H.encode_theta(SPLINE, [u.schedules.sampled(ts, vals)], 1.0)
    with pytest.raises(ValueError, match=r"encode: Kd must be scalar"):
        H.encode_theta(SPLINE, [u.constant([1.0, 2.0])], 1.0)
    for bad in (None, 0.0, -0.01):
        with pytest.raises(ValueError, match=r"encode: the problem tunes the filter; T must be > 0"):
            H.encode_theta(FILTER, [base.Kd], 1.0, bad)
    with pytest.raises(ValueError, match=r"decode: θ of this problem has 7 entries"):
        H.decode_theta(jnp.zeros(5), SPLINE)


def test_spline_schedule_params_round_trip():
    ts = np.linspace(0.0, 2.0, 5)
    s = u.schedules.sampled(ts, [20.0, 14.0, 25.0, 30.0, 18.0])
    p = H.schedule_params(s)
    assert set(p) == {"times", "values"} and isinstance(p["values"], list)
    assert p["times"] == ts.tolist() and p["values"] == [20.0, 14.0, 25.0, 30.0, 18.0]
    back = H.schedule_of(p)
    assert isinstance(back, u.schedules.Sampled)
    np.testing.assert_array_equal(np.asarray(back.curvature), np.asarray(s.curvature))
    t = np.linspace(-0.5, 2.5, 31)
    np.testing.assert_array_equal(_values(back, t), _values(s, t))
    # A sinusoid still round-trips through its four numbers.
    q = H.schedule_params(u.sinusoid(10.0, 1.5, 20.0, 0.3))
    assert q == {"amplitude": 10.0, "frequency": 1.5, "offset": 20.0, "phase": 0.3}
    assert isinstance(H.schedule_of(q), u.schedules.Sinusoid)


def test_grid_search_refuses_a_spline():
    with pytest.raises(ValueError, match=r"grid: .*schedule='spline:6'"):
        H.grid_axes(SPLINE, 3)
    with pytest.raises(ValueError, match=r"grid: .*spline"):
        u.tune.grid_search(SPLINE, 3, progress=False)
    # The filter's T is a grid axis: T0 · [1/2, 4], log-spaced.
    axes = H.grid_axes(FILTER, 3)
    assert list(axes) == ["amplitude", "frequency", "T"]
    np.testing.assert_allclose(np.exp(axes["T"]), 0.01 * np.array([0.5, math.sqrt(2.0), 4.0]), rtol=1e-12)


def test_a_start_of_another_form_is_refused():
    fake = u.tune.TuningResult(
        target="Kd", tune=u.tune.DEFAULT_TUNE, horizon=HORIZON, weights={}, initial_params={}, initial_cost=1.0,
        initial_terms={}, params=H.schedule_params(u.sinusoid(10.0, 1.5, 20.0)), final_cost=1.0, cost_terms={},
        alpha=1.0, iterations=1, rollouts=1, starts=1, stability={}, gradient_mode="forward", seconds=0.0,
        history={})
    with pytest.raises(ValueError, match=r"^start: .*schedule 'sinusoid'"):
        H.theta_of(SPLINE, fake)
    with pytest.raises(ValueError, match=r"^start: .*filter tuned False"):
        H.theta_of(FILTER, fake)


# ----------------------------------------------------------- the penalties


def test_the_spline_penalty_is_theorem1_on_the_spline():
    base = SPLINE.base()
    ts = SPLINE.knot_times()
    # Knots moved off the paper's, and α = 0.2 1/s (below the paper's
    # alpha_min), so that the penalty is > 0.
    values = _values(base.Kd, ts) * np.array([1.0, 1.4, 0.6, 1.2, 0.8, 1.1])
    theta = H.encode_theta(SPLINE, [u.schedules.sampled(ts, values)], 0.2)
    got = float(H.penalty_term(theta, SPLINE))
    spline = u.schedules.sampled(ts, values)
    want = float(u.analysis.stability_penalty(base.Md, base.Cd, spline, 0.2, jnp.linspace(0.0, HORIZON, 4001),
                                              margin=SPLINE.margin))
    assert want > 0
    assert got == pytest.approx(want, rel=1e-12)
    # Not the sinusoid's penalty at that α (the spline is what is held).
    sin = float(u.analysis.stability_penalty(base.Md, base.Cd, base.Kd, 0.2, jnp.linspace(0.0, HORIZON, 4001),
                                             margin=SPLINE.margin))
    assert abs(sin - want) > 1e-3 * want
    # The paper's schedule sampled at the knots, at α = alpha_best: 0 (certified).
    assert float(H.penalty_term(H.initial_theta(SPLINE), SPLINE)) == 0.0


def test_contact_damping_at_the_paper_filter_and_slower():
    p = FILTER_LONG
    base = p.base()
    times = u.analysis.contact_times(base)
    assert times[0] == pytest.approx(1.591, abs=2e-3) and times[-1] == pytest.approx(2.409, abs=2e-3)
    zeta = float(u.tune.contact_damping(p, base))
    assert zeta == pytest.approx(float(u.analysis.contact_stability(base, times).damping), rel=1e-12)
    assert 0.10 < zeta < 0.12, zeta
    # T = 0.02 s: the slow side of the chatter band, better damped.
    zeta2 = float(u.tune.contact_damping(p, base.replace(filter=u.first_order(0.02))))
    assert zeta2 > zeta + 0.01, (zeta, zeta2)


def test_the_filter_penalty_adds_the_damping_margin():
    p = FILTER_LONG
    base = p.base()
    zeta = float(u.tune.contact_damping(p, base))
    theta = H.initial_theta(p)
    # Theorem 1's part is 0 at the paper's schedules and alpha_best ...
    plain = u.tune.TuningProblem(target="Kd", horizon=p.horizon)
    assert float(H.penalty_term(H.initial_theta(plain), plain)) == 0.0
    # ... so the penalty is the damping's ((0.15 - ζ) / 0.15)² alone.
    want = ((0.15 - zeta) / 0.15) ** 2
    assert want > 0.01
    assert float(H.penalty_term(theta, p)) == pytest.approx(want, abs=1e-9, rel=1e-9)
    # With a margin of 0.05 the paper's ζ clears it: no penalty.
    low = u.tune.TuningProblem(target="Kd", horizon=p.horizon, tune_filter=True, zeta_margin=0.05)
    assert float(H.penalty_term(H.initial_theta(low), low)) == 0.0
    # θ's T is the one the damping is taken at.
    zeta2 = float(u.tune.contact_damping(p, base.replace(filter=u.first_order(0.02))))
    th2 = theta.at[p.filter_index].set(math.log(0.02))
    want2 = ((0.15 - zeta2) / 0.15) ** 2 if zeta2 < 0.15 else 0.0
    assert float(H.penalty_term(th2, p)) == pytest.approx(want2, abs=1e-9, rel=1e-9)
    # Both parts at once: α = 0.2 1/s adds Theorem 1's penalty on top.
    th3 = theta.at[p.alpha_index].set(math.log(0.2))
    theorem1 = float(H.penalty_term(H.initial_theta(plain).at[plain.alpha_index].set(math.log(0.2)), plain))
    assert theorem1 > 0
    assert float(H.penalty_term(th3, p)) == pytest.approx(want + theorem1, rel=1e-9)
    # The certificate reports it.
    cert = H.certificate(p, {"Kd": base.Kd, "filter": u.first_order(0.01)})
    assert cert["contact_damping"] == pytest.approx(zeta, rel=1e-12) and cert["contact_damping_ok"] is False
    assert cert["feasible"] is True and cert["certificate"] == "theorem1"
    cert = H.certificate(low, {"Kd": base.Kd, "filter": u.first_order(0.01)})
    assert cert["contact_damping_ok"] is True
    assert "contact_damping" not in H.certificate(plain, {"Kd": base.Kd})


def test_a_zero_zeta_margin_is_refused():
    # The damping term is relative to the margin, ((ζm - ζ)/ζm)²: a margin of
    # 0 would make it 0/0 (a NaN J, its gradient zeroed), so it is refused.
    with pytest.raises(ValueError, match="^zeta_margin:"):
        u.tune.TuningProblem(target="Kd", horizon=2.5, tune_filter=True, zeta_margin=0.0)


@pytest.mark.parametrize("M, C, Kd", [(0.001, 1.0, 20.0), (1.0, 0.5, 20.0), (0.002, 0.3, 30.0)])
def test_horizon_log_multiplier_of_a_constant_impedance_is_exact(M, C, Kd):
    p = u.tune.TuningProblem(target="Kd", horizon=PERIOD, certificate="floquet")
    got = float(u.tune.horizon_log_multiplier(p, u.constant(M), u.constant(C), u.constant(Kd)))
    lam = np.linalg.eigvals(np.array([[0.0, 1.0], [-Kd / M, -C / M]]))
    assert got == pytest.approx(float(np.max(lam.real)) * PERIOD, rel=1e-6)


def test_horizon_log_multiplier_is_check_floquet_on_the_paper_schedules():
    p = u.tune.TuningProblem(target="Kd", horizon=PERIOD, certificate="floquet")
    base = p.base()
    got = float(u.tune.horizon_log_multiplier(p, base.Md, base.Cd, base.Kd))
    report = u.analysis.check_floquet(base.Md, base.Cd, base.Kd)
    assert report.period == pytest.approx(PERIOD, rel=1e-12)
    assert got == pytest.approx(report.log_max_multiplier, rel=1e-6)
    assert -got / PERIOD == pytest.approx(20.4, abs=0.1)
    # Traceable: under jit it gives the same.
    jitted = jax.jit(lambda kd: u.tune.horizon_log_multiplier(p, base.Md, base.Cd, kd))
    assert float(jitted(base.Kd)) == pytest.approx(got, rel=1e-12)


def test_the_floquet_penalty_and_certificate():
    base = u.paper_scenario(t_final=PERIOD)
    ok = u.tune.TuningProblem(target="Kd", horizon=PERIOD, certificate="floquet", min_decay_rate=1.0)
    theta = H.initial_theta(ok)
    assert float(H.penalty_term(theta, ok)) == 0.0
    fast = u.tune.TuningProblem(target="Kd", horizon=PERIOD, certificate="floquet", min_decay_rate=1e3)
    rate = -float(u.tune.horizon_log_multiplier(fast, base.Md, base.Cd, base.Kd)) / PERIOD
    assert rate == pytest.approx(20.4, abs=0.1)
    want = ((1e3 - rate) / 1e3) ** 2
    assert float(H.penalty_term(theta, fast)) == pytest.approx(want, rel=1e-9)
    # α plays no part: the same at α = 0.2 1/s (where Theorem 1's penalty is > 0), and no gradient in α.
    low = theta.at[fast.alpha_index].set(math.log(0.2))
    assert float(H.penalty_term(low, fast)) == pytest.approx(want, rel=1e-12)
    g = np.asarray(jax.grad(H.penalty_term)(low, fast))
    assert g[fast.alpha_index] == 0.0 and abs(g[1]) > 0  # ... but it does move with log ω
    # The certificate: Theorem 1's verdict in feasible, the Floquet test beside it.
    cert = H.certificate(fast, {"Kd": base.Kd})
    report = u.analysis.check_floquet(base.Md, base.Cd, base.Kd)
    th1 = u.check_stability(base.Md, base.Cd, base.Kd, PERIOD)
    assert cert["certificate"] == "floquet"
    assert cert["feasible"] is bool(th1.feasible) is True
    assert cert["floquet_stable"] is True
    assert cert["floquet_log_mu"] == pytest.approx(report.log_max_multiplier, rel=1e-6)
    assert cert["floquet_decay_rate"] == pytest.approx(rate, rel=1e-9)
    assert cert["floquet_rate_ok"] is False
    assert H.certificate(ok, {"Kd": base.Kd})["floquet_rate_ok"] is True
    # A K_d that Theorem 1 cannot certify but that is exponentially stable:
    # feasible stays Theorem 1's (False), the Floquet test says stable.
    # (K_d between 0.1 and 39.9 N/m at 100 rad/s: no α fits, decay rate ≈ 24 1/s.)
    kd = u.sinusoid(19.9, 100.0, 20.0)
    th1 = u.check_stability(base.Md, base.Cd, kd, PERIOD)
    cert = H.certificate(ok, {"Kd": kd})
    assert bool(th1.feasible) is False and cert["feasible"] is False
    fl = u.analysis.check_floquet(base.Md, base.Cd, kd, period=PERIOD)
    assert cert["floquet_stable"] is bool(fl.feasible) is True
    assert cert["floquet_decay_rate"] == pytest.approx(fl.decay_rate, rel=1e-3)
    assert float(H.penalty_term(H.encode_theta(ok, [kd], 1.0), ok)) == 0.0
    # Theorem 1 alone does not carry Floquet fields.
    assert "floquet_stable" not in H.certificate(u.tune.TuningProblem(horizon=PERIOD), {"Kd": base.Kd})


# ------------------------------------------------------------- gradients


def _check_gradient(problem, theta, entries, h=1e-5, grad_mode=True):
    j, g, terms = H.batched_cost_and_grad(theta[None], problem, "forward")
    j, g = float(j[0]), np.asarray(g[0])
    assert not bool(terms["bad"][0]) and float(terms["force"][0]) > 0 and float(terms["stab"][0]) > 0
    assert j == pytest.approx(H.cost(theta, problem), rel=1e-9)
    for i in entries:
        fd = (H.cost(theta.at[i].add(h), problem) - H.cost(theta.at[i].add(-h), problem)) / (2 * h)
        assert abs(fd) > 1e-6, (i, fd)
        assert g[i] == pytest.approx(fd, rel=3e-3, abs=1e-7), (i, g[i], fd)
    if grad_mode:
        jg, gg, _ = H.batched_cost_and_grad(theta[None], problem, "grad")
        assert float(jg[0]) == pytest.approx(j, rel=1e-9)
        np.testing.assert_allclose(np.asarray(gg[0]), g, rtol=1e-6, atol=1e-10)
    return g


@pytest.mark.slow
def test_the_spline_gradient_matches_central_differences():
    theta = H.initial_theta(SPLINE)
    theta = theta.at[jnp.arange(K)].add(jnp.asarray([0.0, 0.2, -0.3, 0.1, -0.1, 0.05]))
    theta = theta.at[SPLINE.alpha_index].set(math.log(0.2))
    g = _check_gradient(SPLINE, theta, (2, 4, SPLINE.alpha_index))
    # Every knot moves the cost.
    assert np.all(g[:K] != 0.0)


@pytest.mark.slow
def test_the_filter_gradient_matches_central_differences():
    theta = H.initial_theta(FILTER).at[FILTER.alpha_index].set(math.log(0.2))
    # ζ(0.01) < 0.15 here too (the contact instants [1.591, 1.8] s), so the damping term is live.
    assert float(u.tune.contact_damping(FILTER, FILTER.base())) < 0.15
    g = _check_gradient(FILTER, theta, (FILTER.filter_index, 1, FILTER.alpha_index))
    # Untuned (offset, phase): no gradient.
    assert g[2] == 0.0 and g[3] == 0.0


# ------------------------------------------------------------------ runs


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two iterations, one start, of the spline, the filter and the Floquet problem."""
    out = {}
    for name, problem in (("spline", SPLINE), ("filter", FILTER), ("floquet", FLOQUET)):
        folder = str(tmp_path_factory.mktemp(name))
        r = u.tune.tune_schedule(problem, steps=2, starts=1, out=folder, progress=False)
        out[name] = dict(result=r, dir=folder, problem=problem)
    return out


def _best_theta(folder):
    with np.load(os.path.join(folder, "state.npz")) as z:
        return jnp.asarray(z["best_theta"])


@pytest.mark.slow
def test_a_spline_run_saves_and_reloads_its_spline(runs):
    run = runs["spline"]
    r, folder = run["result"], run["dir"]
    assert r.schedule_form == f"spline:{K}" and r.filter_T is None and r.initial_filter_T is None
    assert r.iterations == 2 and r.rollouts == 2
    assert set(r.params) == {"times", "values"} and len(r.params["values"]) == K
    np.testing.assert_allclose(r.params["times"], SPLINE.knot_times(), rtol=1e-15)
    # The paper's sinusoid is the starting point.
    assert r.initial_params == pytest.approx({"amplitude": 10.0, "frequency": np.pi / 2, "offset": 20.0,
                                              "phase": 0.0})
    loaded = u.tune.TuningResult.load(os.path.join(folder, "result.json"))
    assert loaded == r and loaded.schedule_form == f"spline:{K}"
    # The saved spline is the best iterate's: decode θ and compare.
    (want,), _, alpha = H.decode_theta(_best_theta(folder), SPLINE)
    assert loaded.alpha == pytest.approx(float(alpha), rel=1e-12)
    t = np.array([0.0, 0.25, 0.9, 1.33, 1.8])
    for s in (loaded.schedule(), loaded.schedules()["Kd"], loaded.replacements()["Kd"], loaded.scenario().Kd):
        np.testing.assert_allclose(_values(s, t), _values(want, t), rtol=1e-12)
    assert set(loaded.replacements()) == {"Kd"}
    # The reported cost is that of the reported schedule.
    theta = H.encode_theta(SPLINE, [loaded.schedule()], loaded.alpha)
    assert H.cost(theta, SPLINE) == pytest.approx(r.final_cost, rel=1e-9)
    # Certified afresh on the spline.
    base = SPLINE.base()
    fresh = u.check_stability(base.Md, base.Cd, loaded.schedule(), HORIZON)
    assert r.stability["feasible"] is bool(fresh.feasible)
    assert r.stability["margin"] == pytest.approx(fresh.margin, rel=1e-9)


@pytest.mark.slow
def test_a_filter_run_saves_and_reloads_its_filter(runs):
    run = runs["filter"]
    r, folder = run["result"], run["dir"]
    assert r.schedule_form == "sinusoid" and r.initial_filter_T == pytest.approx(0.01, rel=1e-14)
    loaded = u.tune.TuningResult.load(os.path.join(folder, "result.json"))
    assert loaded == r
    (kd,), filt, alpha = H.decode_theta(_best_theta(folder), FILTER)
    assert loaded.filter_T == pytest.approx(float(filt), rel=1e-12)
    rep = loaded.replacements()
    assert set(rep) == {"Kd", "filter"}
    s = loaded.scenario()
    for f in (rep["filter"], s.filter):
        np.testing.assert_allclose(np.asarray(f.den), [loaded.filter_T, 1.0], rtol=1e-12)
        np.testing.assert_allclose(np.asarray(f.num), [1.0])
    t = np.array([0.0, 0.4, 1.7])
    np.testing.assert_allclose(_values(s.Kd, t), _values(kd, t), rtol=1e-12)
    theta = H.encode_theta(FILTER, [loaded.schedule()], loaded.alpha, loaded.filter_T)
    assert H.cost(theta, FILTER) == pytest.approx(r.final_cost, rel=1e-9)
    # The certificate's damping is of the tuned scenario.
    assert r.stability["contact_damping"] == pytest.approx(float(u.tune.contact_damping(FILTER, s)), rel=1e-12)
    assert r.stability["contact_damping_ok"] is (r.stability["contact_damping"] >= 0.15)


@pytest.mark.slow
def test_a_floquet_run_reports_both_tests(runs):
    r = runs["floquet"]["result"]
    st = r.stability
    base = FLOQUET.base()
    kd = r.schedule()
    th1 = u.check_stability(base.Md, base.Cd, kd, HORIZON)
    assert st["certificate"] == "floquet" and st["feasible"] is bool(th1.feasible)
    want = float(u.tune.horizon_log_multiplier(FLOQUET, base.Md, base.Cd, kd))
    assert st["floquet_log_mu"] == pytest.approx(want, rel=1e-9)
    assert st["floquet_decay_rate"] == pytest.approx(-want / HORIZON, rel=1e-9)
    assert st["floquet_stable"] is (want < 0)
    assert u.tune.TuningResult.load(os.path.join(runs["floquet"]["dir"], "result.json")) == r


@pytest.mark.slow
def test_plots_and_parameter_lines_of_the_variants(runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from udejax.plotting import parameter_lines, plot_before_after

    r = runs["spline"]["result"]
    lines = parameter_lines(r)
    v = np.asarray(r.params["values"])
    assert any(f"spline, {K} knots" in x and f"{v.min():.4g}" in x and f"{v.max():.4g}" in x for x in lines), lines
    assert not any("filter T" in x for x in lines)
    f = runs["filter"]["result"]
    lines = parameter_lines(f)
    assert f"filter T [s]: paper 0.01 -> tuned {f.filter_T:.4g}" in lines, lines
    assert any(x.startswith("amplitude [N/m]: paper 10") for x in lines), lines
    for res in (r, f):
        fig = plot_before_after(res)
        assert len(fig.axes) >= 6
        plt.close(fig)


@pytest.mark.slow
def test_a_resume_of_another_variant_is_refused(runs):
    plain = u.tune.TuningProblem(target="Kd", horizon=HORIZON)
    for name, key in (("spline", "schedule"), ("filter", "tune_filter"), ("floquet", "certificate")):
        with pytest.raises(ValueError, match=rf"resume: .*differs in \['{key}'\]"):
            u.tune.tune_schedule(plain, steps=2, starts=1, resume=runs[name]["dir"], progress=False)
    # Another K, or another margin, is another run too.
    with pytest.raises(ValueError, match=r"differs in \['schedule'\]"):
        u.tune.tune_schedule(u.tune.TuningProblem(target="Kd", horizon=HORIZON, schedule="spline:7"), steps=2,
                             starts=1, resume=runs["spline"]["dir"], progress=False)
    with pytest.raises(ValueError, match=r"differs in \['zeta_margin'\]"):
        u.tune.tune_schedule(u.tune.TuningProblem(target="Kd", horizon=HORIZON, tune_filter=True, zeta_margin=0.2),
                             steps=2, starts=1, resume=runs["filter"]["dir"], progress=False)


# -------------------------------------------------------- command line


@pytest.mark.parametrize("argv, flag", [
    (["--schedule", "spline:8", "--tune", "phase"], "--schedule"),
    (["--schedule", "spline:8", "--grid", "3"], "--schedule"),
    (["--schedule", "spline:3"], "--schedule"),
    (["--schedule", "cubic:8"], "--schedule"),
    (["--tune-filter", "--arm", "panda"], "--tune-filter"),
    (["--zeta-margin", "1.5"], "--zeta-margin"),
    (["--zeta-margin", "1"], "--zeta-margin"),
    (["--zeta-margin", "-0.1"], "--zeta-margin"),
    (["--zeta-margin", "0"], "--zeta-margin"),
    (["--certificate", "nope"], "--certificate"),
    (["--min-decay-rate", "0"], "--min-decay-rate"),
    (["--min-decay-rate", "nan"], "--min-decay-rate"),
])
def test_the_command_line_refuses_variant_flags_that_do_not_fit(argv, flag, monkeypatch, capsys):
    called = []
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: called.append(kw))
    with pytest.raises(SystemExit) as e:
        _cli.run_script("Kd", argv + ["--no-progress"])
    assert e.value.code == 2 and not called
    assert f"argument {flag}" in capsys.readouterr().err


def test_the_command_line_passes_the_variant_flags_on(monkeypatch):
    seen = {}
    monkeypatch.setattr(_cli, "script_main", lambda target, **kw: seen.update(kw, target=target))
    _cli.run_script("Kd", ["--no-progress"])
    assert (seen["schedule"], seen["tune_filter"], seen["zeta_margin"], seen["certificate"],
            seen["min_decay_rate"]) == ("sinusoid", False, 0.15, "theorem1", 1.0)
    assert seen["out"] == _cli.OUT["Kd"]
    seen.clear()
    _cli.run_script("Kd+Cd", ["--schedule", "spline:8", "--tune-filter", "--zeta-margin", "0.2",
                              "--certificate", "floquet", "--min-decay-rate", "2.5", "--no-progress"])
    assert (seen["target"], seen["schedule"], seen["tune_filter"], seen["zeta_margin"], seen["certificate"],
            seen["min_decay_rate"]) == ("Kd+Cd", "spline:8", True, 0.2, "floquet", 2.5)
    assert seen["tune"] == u.tune.DEFAULT_TUNE
    assert seen["out"] == _cli.OUT["Kd+Cd"] + "_spline8_filter_floquet"
    seen.clear()
    _cli.run_script("Kd", ["--certificate", "floquet", "--no-progress"])
    assert seen["out"] == _cli.OUT["Kd"] + "_floquet" and seen["certificate"] == "floquet"
    seen.clear()
    _cli.run_script("Cd", ["--tune-filter", "--no-progress"])
    assert seen["out"] == _cli.OUT["Cd"] + "_filter" and seen["schedule"] == "sinusoid"
    seen.clear()
    _cli.run_script("Kd", ["--schedule", "spline:5", "--out", "elsewhere", "--no-progress"])
    assert seen["out"] == "elsewhere" and seen["schedule"] == "spline:5"


def test_script_main_builds_the_variant_problem(monkeypatch):
    """script_main hands the new settings to the problem it tunes (the run
    itself stubbed out: the problem is what is checked)."""
    seen = []

    class Stop(Exception):
        pass

    def fake(problem, **kw):
        seen.append(problem)
        raise Stop

    monkeypatch.setattr(_cli.tuning, "tune_schedule", fake)
    with pytest.raises(Stop):
        _cli.script_main("Kd", horizon=HORIZON, schedule="spline:5", tune_filter=True, zeta_margin=0.2,
                         certificate="floquet", min_decay_rate=3.0, progress=False)
    p = seen[0]
    assert (p.schedule, p.tune_filter, p.zeta_margin, p.certificate, p.min_decay_rate, p.horizon) == \
        ("spline:5", True, 0.2, "floquet", 3.0, HORIZON)
