"""The Kronander–Billard and Floquet tests of the target impedance (4)
(udejax/_certificates.py), against closed forms, the Mathieu equation's
first instability tongue, a SciPy integration, and Theorem 1."""

import math

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import scipy.integrate  # noqa: E402
import scipy.linalg  # noqa: E402

import udejax as u  # noqa: E402
from udejax.analysis import (  # noqa: E402
    check_floquet,
    check_kronander_billard,
    check_stability,
    common_period,
)

W = np.pi / 2  # the paper's frequency [rad/s]


def paper():
    s = u.paper_scenario()
    return s.Md, s.Cd, s.Kd


# -- Floquet ---------------------------------------------------------------


def test_constant_coefficients_give_exp_lambda_T():
    """For constant M, C, K the multipliers are exp(λT), λ the roots of
    M λ² + C λ + K, over the default period 2π s."""
    for m, c, k in ((1.0, 0.4, 4.0), (0.001, 1.0, 20.0), (2.0, 5.0, 1.0)):
        r = check_floquet(u.constant(m), u.constant(c), u.constant(k))
        lam = np.roots([m, c, k])
        assert r.period == pytest.approx(2 * np.pi)
        assert r.log_max_multiplier == pytest.approx(float(np.max(lam.real)) * r.period, rel=1e-9)
        assert r.decay_rate == pytest.approx(-float(np.max(lam.real)), rel=1e-9) and r.feasible
    # A negative stiffness has a real root above 0: unstable.
    r = check_floquet(u.constant(1.0), u.constant(1.0), u.constant(-2.0))
    assert not r.feasible and r.log_max_multiplier == pytest.approx(1.0 * 2 * np.pi, rel=1e-9)


def test_per_axis_and_full_matrix_constant_cases_match_the_matrix_exponential():
    M, C, K = np.array([1.0, 2.0]), np.array([0.3, 0.1]), np.array([2.0, 8.0])
    r = check_floquet(u.constant(M), u.constant(C), u.constant(K))
    rates = [max(np.roots([m, c, k]).real) for m, c, k in zip(M, C, K)]
    assert r.axis == int(np.argmax(rates))
    assert r.log_max_multiplier == pytest.approx(max(rates) * r.period, rel=1e-9)
    # Full, coupled matrices: against SciPy's expm of the constant A over T.
    Mm = np.array([[1.0, 0.2], [0.2, 0.8]])
    Cm = np.array([[0.5, 0.1], [0.1, 0.3]])
    Km = np.array([[4.0, -1.0], [-1.0, 3.0]])
    r = check_floquet(u.constant(Mm), u.constant(Cm), u.constant(Km))
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(Mm, Km), -np.linalg.solve(Mm, Cm)]])
    want = np.log(np.max(np.abs(np.linalg.eigvals(scipy.linalg.expm(A * r.period)))))
    assert r.axis is None and r.log_max_multiplier == pytest.approx(want, rel=1e-9)


def _mathieu(delta, eps, damping=0.0):
    """ẍ + c ẋ + (δ + ε cos t) x = 0 as a target impedance (M = 1)."""
    return check_floquet(u.constant(1.0), u.constant(damping), u.sinusoid(eps, 1.0, delta, np.pi / 2))


def _edge(inside, outside, eps):
    """The δ between ``inside`` and ``outside`` where the undamped Mathieu
    equation stops growing, by bisection."""
    for _ in range(40):
        mid = 0.5 * (inside + outside)
        if _mathieu(mid, eps).log_max_multiplier > 1e-7:
            inside = mid
        else:
            outside = mid
    return 0.5 * (inside + outside)


def test_mathieu_first_tongue_edges_match_the_perturbation_series():
    """The first tongue of ẍ + (δ + ε cos t) x = 0 sits at
    4δ = 1 ± 2ε − ε²/2 + O(ε³) (Mathieu's a = 1 ± q − q²/8 with a = 4δ,
    q = 2ε); for ε = 0.1 the next term moves δ by about ε³/32 = 3e-5."""
    eps = 0.1
    assert _mathieu(0.25, eps).log_max_multiplier > 0.1  # the tongue's centre grows
    assert _mathieu(0.25, eps).period == pytest.approx(2 * np.pi)
    low, high = _edge(0.25, 0.15, eps), _edge(0.25, 0.35, eps)
    assert low == pytest.approx((1 - 2 * eps - eps**2 / 2) / 4, abs=1e-4)
    assert high == pytest.approx((1 + 2 * eps - eps**2 / 2) / 4, abs=1e-4)


def test_the_magnus_steps_converge_at_fourth_order():
    """Halving the step of a damped Mathieu equation's monodromy shrinks the
    change in ln |μ| 16-fold (measured: order 3.997 and 3.999)."""
    def log_mu(steps):
        return check_floquet(u.constant(1.0), u.constant(0.05), u.sinusoid(0.3, 1.0, 0.25, np.pi / 2),
                             steps=steps).log_max_multiplier

    change = np.abs(np.diff([log_mu(n) for n in (16, 32, 64, 128)]))
    order = np.log2(change[:-1] / change[1:])
    assert np.all((order > 3.8) & (order < 4.2)), order


def test_damping_scales_every_mathieu_multiplier_by_exp_minus_c_pi():
    """x = e^{-ct/2} y turns ẍ + c ẋ + (δ + ε cos t) x = 0 into
    ÿ + (δ − c²/4 + ε cos t) y = 0, so over T = 2π the damped multipliers
    are the undamped ones (at δ − c²/4) times e^{−cπ}."""
    eps, c = 0.1, 0.05
    for delta in (0.22, 0.25, 0.4):
        damped = _mathieu(delta, eps, c).log_max_multiplier
        assert damped == pytest.approx(_mathieu(delta - c * c / 4, eps).log_max_multiplier - c * np.pi, abs=1e-9)
    # Damping c = 0.05 (decay cπ = 0.157 per period) does not quench the
    # tongue's centre, whose growth is about 0.31 per period.
    assert not _mathieu(0.25, eps, c).feasible and _mathieu(0.4, eps, c).feasible


def test_the_paper_schedules_decay_as_a_scipy_integration_of_the_target_impedance():
    """Integrate (4) with f = 0 and the paper's (29)-(31) period after
    period (SciPy's Radau): the state shrinks as the largest multiplier says."""
    Md, Cd, Kd = paper()
    r = check_floquet(Md, Cd, Kd)
    assert r.period == pytest.approx(4.0) and r.feasible

    def rhs(t, x):
        s = np.sin(W * t)
        m, c, k = 0.0005 * s + 0.001, 0.5 * s + 1.0, 10.0 * s + 20.0
        return [x[1], -(c * x[1] + k * x[0]) / m]

    # Power iteration on the period map, renormalised every 1/8 period
    # (e^-10 apart) so that the solver's absolute tolerance stays far below
    # the state: over a whole period it shrinks by e^-80. The fast mode
    # (e^-4000 a period) is gone after the first.
    x, growth = np.array([1.0, 0.0]), []
    for _ in range(2):
        total = 0.0
        for k in range(8):
            sol = scipy.integrate.solve_ivp(rhs, (k / 2, (k + 1) / 2), x, method="Radau", rtol=1e-11, atol=1e-16)
            size = np.linalg.norm(sol.y[:, -1])
            total, x = total + math.log(size), sol.y[:, -1] / size
        growth.append(total)
    assert growth[-1] == pytest.approx(r.log_max_multiplier, rel=1e-6)


def test_common_period_and_its_refusals():
    assert common_period(*paper()) == pytest.approx(4.0)
    assert common_period(u.constant(1.0), u.sinusoid(1.0, 2.0, 3.0), u.sinusoid(1.0, 3.0, 5.0)) == \
        pytest.approx(2 * np.pi)
    assert common_period(u.constant(1.0), u.sinusoid(0.1, W, 1.0), u.sinusoid(1.0, 1.5 * W, 20.0)) == \
        pytest.approx(8.0)
    with pytest.raises(ValueError, match=r"Cd's frequency 1\.5707963\d* rad/s and Kd's 1 rad/s are incommensurate"):
        common_period(u.constant(1.0), u.sinusoid(0.1, W, 1.0), u.sinusoid(1.0, 1.0, 20.0))
    spline = u.sampled([0.0, 1.0, 2.0], [20.0, 25.0, 20.0])
    with pytest.raises(ValueError, match="Kd: check_floquet needs periodic schedules"):
        check_floquet(u.constant(1.0), u.constant(1.0), spline)
    # A caller who vouches for the period may pass it.
    assert check_floquet(u.constant(1.0), u.constant(1.0), u.constant(2.0), period=3.0).period == 3.0


# -- Kronander–Billard against Theorem 1 -----------------------------------


@pytest.mark.parametrize("kd, cd", [
    (u.sinusoid(10.0, W, 20.0), u.sinusoid(0.5, W, 1.0)),   # the paper's K_d and C_d
    (u.sinusoid(15.0, 2 * W, 20.0), u.constant(1.0)),
    (u.sinusoid(5.0, 8.0, 20.0), u.sinusoid(0.8, 3.0, 1.0, 0.7)),
    (u.sinusoid(19.0, 320 * W, 20.0), u.sinusoid(0.5, W, 1.0)),  # too fast for either
])
def test_with_a_constant_inertia_kronander_billard_is_theorem_1(kd, cd):
    """For constant M_d, Theorem 1's P1 and P2 are the Kronander–Billard
    conditions and β is implied: the same α interval and verdict."""
    md = u.constant(0.001)
    kb, t1 = check_kronander_billard(md, cd, kd, 16.0), check_stability(md, cd, kd, 16.0)
    assert kb.feasible == t1.feasible == (kd.frequency < 100)
    if t1.feasible:
        assert kb.alpha_min == pytest.approx(t1.alpha_min, rel=1e-7, abs=1e-12)
        assert kb.alpha_max == pytest.approx(t1.alpha_max, rel=1e-7)


def test_kronander_billard_refuses_a_varying_inertia_and_full_matrices():
    Md, Cd, Kd = paper()
    with pytest.raises(ValueError, match=r"Md: varies in time .* assume a constant inertia"):
        check_kronander_billard(Md, Cd, Kd, 16.0)
    eye = np.eye(2)
    with pytest.raises(ValueError, match="not full matrices"):
        check_kronander_billard(u.constant(eye), u.constant(eye), u.constant(20 * eye), 16.0)


def test_kronander_billard_needs_a_positive_stiffness():
    """A stiffness that dips below 0 fails, whatever α, and says where."""
    r = check_kronander_billard(u.constant(0.001), u.constant(1.0), u.sinusoid(25.0, W, 20.0), 16.0)
    assert not r.feasible and r.min_stiffness == pytest.approx(-5.0, abs=1e-9)
    assert r.min_stiffness_time == pytest.approx(3.0, abs=1e-6)


def test_floquet_finds_stable_schedules_that_both_sufficient_conditions_reject():
    """Two schedules with no certificate whose target impedance still decays."""
    md = u.constant(0.001)
    # A stiffness that varies faster than P2 allows (α ≥ K̇/2K beyond P1's C/M).
    fast = u.sinusoid(19.0, 320 * W, 20.0)
    assert not check_stability(md, u.sinusoid(0.5, W, 1.0), fast, 16.0).feasible
    assert not check_kronander_billard(md, u.sinusoid(0.5, W, 1.0), fast, 16.0).feasible
    assert check_floquet(md, u.sinusoid(0.5, W, 1.0), fast).decay_rate > 15.0
    # A stiffness negative for part of each period. Theorem 1 assumes K_d ≻ 0
    # and refuses it; the heavily damped impedance averages it out: its slow
    # mode ė ≈ -(K/C) e decays at the mean of K/C, 20 1/s.
    cd, kd = u.constant(1.0), u.sinusoid(25.0, W, 20.0)
    with pytest.raises(ValueError, match="Kd must be positive definite"):
        check_stability(md, cd, kd, 16.0)
    assert not check_kronander_billard(md, cd, kd, 16.0).feasible
    r = check_floquet(md, cd, kd)
    assert r.feasible and r.decay_rate == pytest.approx(20.7125, rel=1e-2)


# -- the map ---------------------------------------------------------------


def test_the_map_never_certifies_an_unstable_cell_and_reloads(tmp_path):
    """Theorem 1 is sufficient: no cell it certifies may be unstable by
    Floquet. Each cell is the single-schedule tests' answer, and the map
    reloads as saved."""
    from udejax.analysis import CertificateMap, certificate_map

    md, cd = u.constant(0.001), u.constant(0.5)
    amps, freqs = np.array([0.0, 2.0, 9.0, 15.0]), np.array([W / 4, 64 * W])
    m = certificate_map(md, cd, u.sinusoid(2.0, W, 10.0), "Kd", amps, freqs)
    assert m.theorem1.shape == m.log_multiplier.shape == (4, 2)
    np.testing.assert_allclose(m.periods, 2 * np.pi / freqs, rtol=1e-12)  # a = 0 sets no period
    assert not np.any(m.theorem1 & ~m.floquet)
    # K_d = 15 sin + 10 dips below 0: never certified, yet stable (the gap).
    assert not m.theorem1[3].any() and m.gap[3].all()
    for i, a in enumerate(amps):
        for j, w in enumerate(freqs):
            kd = u.sinusoid(a, w, 10.0)
            assert m.decay_rate[i, j] == pytest.approx(check_floquet(md, cd, kd).decay_rate, rel=1e-6)
            if a < 10:
                assert m.theorem1[i, j] == check_stability(md, cd, kd, 16 * m.periods[j]).feasible
    path = str(tmp_path / "map.npz")
    m.save(path)
    again = CertificateMap.load(path)
    assert again.target == "Kd" and np.array_equal(again.log_multiplier, m.log_multiplier)
    assert np.array_equal(again.theorem1, m.theorem1) and again.offset == 10.0
    with pytest.raises(ValueError, match="target: must be one of"):
        certificate_map(md, cd, u.sinusoid(2.0, W, 10.0), "Md", amps, freqs)
    with pytest.raises(ValueError, match="Cd: the mapped schedule must be a sinusoid"):
        certificate_map(md, cd, u.sinusoid(2.0, W, 10.0), "Cd", amps, freqs)
