"""Theorem 1 certificate and penalty (udejax/_stability.py).

Expected verdicts are derived by hand from the three conditions of
docs/stability.md (with C_o = Ṁ_d/2):

    P1 = C − α M − Ṁ/2 ⪰ 0,   P2 = α K − K̇/2 − α Ċ/2 + α M̈/2 ⪰ 0,
    β = K + α C − α² M − α Ṁ ≻ 0,

or, where no closed form exists, computed by an independent numpy
reference with hand-written derivatives on a dense grid.
"""

import dataclasses
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from jax.test_util import check_grads  # noqa: E402

from udejax import _testing as H  # noqa: E402
from udejax.analysis import (  # noqa: E402
    StabilityReport,
    alpha_interval,
    check_stability,
    stability_penalty,
    stability_times,
)
from udejax.schedules import Schedule, constant, from_function, sinusoid  # noqa: E402

W = np.pi / 2  # the paper's frequency, rad/s
T_FINAL = 16.0  # the paper's horizon, s
RTOL = 1e-7  # interval ends after refinement between grid points


def paper_schedules():
    """(29)–(31)."""
    return sinusoid(0.0005, W, 0.001), sinusoid(0.5, W, 1.0), sinusoid(10.0, W, 20.0)


# ---------------------------------------------------------------------------
# An independent reference: sinusoid schedules s = a sin(w t) + b, with the
# derivatives written out by hand, on a dense grid, no autodiff.
# ---------------------------------------------------------------------------


def _sin(a, w, b, t):
    s, c = np.sin(w * t), np.cos(w * t)
    return a * s + b, a * w * c, -a * w * w * s


def _reference_grid(M, C, K, t_final, n):
    t = np.linspace(0.0, t_final, n)
    return (*_sin(*M, t), *_sin(*C, t)[:2], *_sin(*K, t)[:2])


def reference_interval(M, C, K, t_final=T_FINAL, n=400_001):
    """(alpha_min, alpha_max) from the scalar inequalities; each of M, C, K is (a, w, b)."""
    m, dm, ddm, c, dc, k, dk = _reference_grid(M, C, K, t_final, n)
    g = k - dc / 2 + ddm / 2  # P2 = α g − K̇/2
    assert np.all(g > 0)
    lower = max(0.0, np.max(dk / 2 / g))
    upper_p1 = np.min((c - dm / 2) / m)
    b = c - dm  # β = K + b α − M α²: larger root
    upper_beta = np.min((b + np.sqrt(b * b + 4 * m * k)) / (2 * m))
    return lower, min(upper_p1, upper_beta)


def reference_margin(M, C, K, alpha, t_final=T_FINAL, n=400_001):
    """Worst relative margin: min over t of P1/C, P2 M/(K C), β/K."""
    m, dm, ddm, c, dc, k, dk = _reference_grid(M, C, K, t_final, n)
    p1 = c - alpha * m - dm / 2
    p2 = alpha * k - dk / 2 - alpha * dc / 2 + alpha * ddm / 2
    beta = k + alpha * c - alpha**2 * m - alpha * dm
    return min(np.min(p1 / c), np.min(p2 * m / (k * c)), np.min(beta / k))


def const(v):
    return (0.0, 0.0, v)


def _phase_distance(x, y):
    """Distance between two angles [rad] on the circle."""
    d = (x - y) % (2 * np.pi)
    return min(d, 2 * np.pi - d)


# ---------------------------------------------------------------------------
# Hand-derived intervals
# ---------------------------------------------------------------------------


def test_constant_schedule_interval_by_hand():
    M, C, K = 0.002, 0.8, 15.0
    # P1: C − αM ≥ 0 ⇔ α ≤ C/M = 400. P2: αK ≥ 0 ⇔ α ≥ 0 (nothing beyond α > 0).
    # β: K + αC − α²M > 0 ⇔ α < (C + √(C² + 4MK))/(2M) = 418.0, above C/M since
    # √(C² + 4MK) > C. So the feasible set is (0, C/M].
    beta_root = (C + math.sqrt(C * C + 4 * M * K)) / (2 * M)
    assert beta_root > C / M
    # Relative margins: P1/C = 1 − αM/C, P2 M/(K C) = αM/C, β/K = 1 + α(C − αM)/K.
    # The worst of the first two is largest at α = C/(2M), where both are 1/2
    # and β/K = 1 + C²/(4MK) > 1/2.
    r = check_stability(constant(M), constant(C), constant(K), T_FINAL)
    assert r.feasible
    assert r.alpha_min == 0.0 and r.alpha_min_by == "alpha > 0"
    assert r.alpha_max == pytest.approx(C / M, rel=1e-12) and r.alpha_max_by == "P1"
    assert r.alpha_best == pytest.approx(C / (2 * M), rel=1e-9)
    assert r.margin == pytest.approx(0.5, rel=1e-9)
    assert r.p1.value == pytest.approx(C - r.alpha_best * M, rel=1e-9)
    assert r.p2.value == pytest.approx(r.alpha_best * K, rel=1e-9)
    assert r.beta.relative == pytest.approx(1 + C * C / (4 * M * K), rel=1e-9)

    # Every α in (0, C/M] satisfies all three conditions, and none above it.
    schedules = constant(M), constant(C), constant(K)
    ts = stability_times(*schedules, T_FINAL)
    for alpha in np.linspace(1e-6, C / M, 9):
        assert stability_penalty(*schedules, alpha, ts, margin=0.0) == 0.0
    assert stability_penalty(*schedules, 1.01 * C / M, ts, margin=0.0) > 0.0


def test_per_axis_constant_schedule():
    # Axis 0: M/C = 0.002, axis 1: M/C = 0.004 [s]. Interval: (0, min C/M] = (0, 250].
    # Worst margin min(1 − α·0.004, α·0.002) is largest at α = 1/0.006, value 1/3.
    M, C, K = constant([0.001, 0.002]), constant([0.5, 0.5]), constant([10.0, 30.0])
    r = check_stability(M, C, K, T_FINAL)
    assert r.feasible
    assert r.alpha_max == pytest.approx(250.0, rel=1e-12) and r.alpha_max_by == "P1"
    assert r.alpha_best == pytest.approx(1 / 0.006, rel=1e-9)
    assert r.margin == pytest.approx(1 / 3, rel=1e-9)
    assert (r.p1.axis, r.p2.axis) == (1, 0)


def test_paper_schedules_feasible():
    r = check_stability(*paper_schedules(), T_FINAL)
    assert isinstance(r, StabilityReport) and r.feasible
    lo, hi = reference_interval((0.0005, W, 0.001), (0.5, W, 1.0), (10.0, W, 20.0))
    assert r.alpha_min == pytest.approx(lo, rel=RTOL) and r.alpha_min_by == "P2"
    assert r.alpha_max == pytest.approx(hi, rel=RTOL) and r.alpha_max_by == "P1"
    assert r.alpha_min < r.alpha_best < r.alpha_max and r.margin > 0.4
    # alpha_best maximizes the worst relative margin, by the reference too.
    args = (0.0005, W, 0.001), (0.5, W, 1.0), (10.0, W, 20.0)
    assert reference_margin(*args, r.alpha_best) == pytest.approx(r.margin, rel=1e-6)
    for step in (1 - 1e-3, 1 + 1e-3):
        assert reference_margin(*args, r.alpha_best * step) < r.margin
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.feasible = False


def test_paper_scenario_schedules_pass_straight_in():
    from udejax import paper_scenario

    s = paper_scenario()
    r = check_stability(s.Md, s.Cd, s.Kd, T_FINAL)
    assert r.feasible
    assert r.alpha_max == pytest.approx(check_stability(*paper_schedules(), T_FINAL).alpha_max)


# Section IV-B: (29)–(31) with one schedule made constant. M_d (29) keeps
# Ṁ/2 ≤ 4e-4 and M̈ tiny, so P2's g = K − Ċ/2 + M̈/2 ≥ 10 − 0.4 > 0 and P1
# allows α up to about min C/M (≈ 333 for C = 0.5, ≈ 999.5 for C (30)).
# All are feasible; the ends come from the reference.
M29, C30, K31 = (0.0005, W, 0.001), (0.5, W, 1.0), (10.0, W, 20.0)
CASES_B = {
    "B1 variable K": (M29, C30, K31),
    "B1 K=10": (M29, C30, const(10.0)),
    "B1 K=30": (M29, C30, const(30.0)),
    "B2 variable C": (M29, C30, K31),
    "B2 C=0.5": (M29, const(0.5), K31),
    "B2 C=1.5": (M29, const(1.5), K31),
}


@pytest.mark.parametrize("name", CASES_B)
def test_section_IVB_cases(name):
    M, C, K = CASES_B[name]
    r = check_stability(*(sinusoid(*p) for p in (M, C, K)), T_FINAL)
    lo, hi = reference_interval(M, C, K)
    assert r.feasible and lo < hi
    assert r.alpha_min == pytest.approx(lo, rel=RTOL, abs=1e-12)
    assert r.alpha_max == pytest.approx(hi, rel=RTOL)


# Section IV-C, M = 0.001 constant.
# C1, C2: C = 0.5, K = a sin(w t) + b with a = 2. P1: α ≤ C/M = 500. β's root
# (C + √(C² + 4MK))/(2M) > C/M never binds. P2: α K ≥ K̇/2 = (a w/2) cos(wt),
# and max_θ cos θ/(a sin θ + b) = 1/√(b² − a²) at sin θ = −a/b, cos θ > 0, so
# α ≥ (a w/2)/√(b² − a²): 0.343, 0.160, 0.0524 (C1, b = 5, 10, 30) and
# 0.160, 1.60, 4.81 (C2, w = π/2, 5π, 15π). All far below 500: all feasible,
# fast K_d of C2 included.
CASES_C12 = [("C1", 5.0, W), ("C1", 10.0, W), ("C1", 30.0, W),
             ("C2", 10.0, W), ("C2", 10.0, 5 * np.pi), ("C2", 10.0, 15 * np.pi)]


@pytest.mark.parametrize("case,b,w", CASES_C12)
def test_section_IVC_stiffness_cases(case, b, w):
    a = 2.0
    r = check_stability(constant(0.001), constant(0.5), sinusoid(a, w, b), T_FINAL)
    assert r.feasible
    assert r.alpha_min == pytest.approx(a * w / 2 / math.sqrt(b * b - a * a), rel=RTOL)
    assert r.alpha_min_by == "P2"
    assert r.alpha_max == pytest.approx(500.0, rel=1e-12) and r.alpha_max_by == "P1"
    # The lower end is set where w t = 2π − arcsin(a/b) (mod 2π).
    assert _phase_distance(w * r.alpha_min_time, 2 * np.pi - math.asin(a / b)) < 1e-4


# C3, C4: K = 10, C = 0.1 sin(w t) + c0. P2 = α(K − Ċ/2) with K − Ċ/2 ≥
# 10 − 0.05·15π > 0, so only α > 0. P1: α ≤ min C/M = (c0 − 0.1)/0.001 =
# 400, 900, 1900 (at sin = −1). β's root at C = c0 − 0.1: 423.6, 911, 1905,
# above P1's bound. All feasible.
CASES_C34 = [("C3", 0.5, W), ("C3", 1.0, W), ("C3", 2.0, W),
             ("C4", 0.5, W), ("C4", 0.5, 5 * np.pi), ("C4", 0.5, 15 * np.pi)]


@pytest.mark.parametrize("case,c0,w", CASES_C34)
def test_section_IVC_damping_cases(case, c0, w):
    M, K = 0.001, 10.0
    cmin = c0 - 0.1
    assert (cmin + math.sqrt(cmin**2 + 4 * M * K)) / (2 * M) > cmin / M  # β does not bind
    r = check_stability(constant(M), sinusoid(0.1, w, c0), constant(K), T_FINAL)
    assert r.feasible
    assert r.alpha_min == 0.0 and r.alpha_min_by == "alpha > 0"
    assert r.alpha_max == pytest.approx(cmin / M, rel=RTOL) and r.alpha_max_by == "P1"
    assert _phase_distance(w * r.alpha_max_time, 1.5 * np.pi) < 1e-4


def test_beta_binds_for_a_rising_inertia():
    # M = 1 + s t on [0, 1] s (Ṁ = s = 0.5, M̈ = 0), C = 1, K = 0.1.
    # P1: α ≤ (C − s/2)/M, smallest at t = 1: 0.75/1.5 = 0.5.  P2: αK ≥ 0.
    # β = K + α(C − s) − α² M > 0: α below (b + √(b² + 4MK))/(2M), b = C − s,
    # which decreases with M: at t = 1, (0.5 + √0.85)/3 = 0.474 < 0.5. β binds.
    s_, C, K = 0.5, 1.0, 0.1
    Md = from_function(lambda t: 1.0 + s_ * t, period=1.0)
    r = check_stability(Md, constant(C), constant(K), 1.0)
    b, M1 = C - s_, 1.0 + s_
    assert r.feasible and r.alpha_min == 0.0
    assert r.alpha_max == pytest.approx((b + math.sqrt(b * b + 4 * M1 * K)) / (2 * M1), rel=1e-12)
    assert r.alpha_max < (C - s_ / 2) / M1
    assert r.alpha_max_by == "beta" and r.alpha_max_time == 1.0


# ---------------------------------------------------------------------------
# Failing schedules
# ---------------------------------------------------------------------------


def test_fast_inertia_fails_P1_for_every_alpha():
    # M = 0.5 sin(2t) + 1, C = 0.4, K = 10: at t = 0, C − Ṁ/2 = 0.4 − 0.5 = −0.1,
    # so P1 = −0.1 − α M < 0 there for every α ≥ 0.
    r = check_stability(sinusoid(0.5, 2.0, 1.0), constant(0.4), constant(10.0), T_FINAL)
    assert not r.feasible
    assert r.alpha_max_by == "P1" and r.alpha_max <= -0.1
    assert r.worst.condition == "P1" and r.p1.value <= -0.1 + 1e-9
    text = str(r)
    assert "NOT COVERED" in text and "P1 fails for every alpha > 0" in text


def test_stiffness_faster_than_the_theorem_allows_fails():
    # C1/C2 family: P2 needs α ≥ w/√96 (a = 2, b = 10), P1 needs α ≤ 500, so the
    # interval closes at w = 500 √96 ≈ 4899 rad/s.
    w_c = 500 * math.sqrt(96)
    ok = check_stability(constant(0.001), constant(0.5), sinusoid(2.0, 0.98 * w_c, 10.0), 1.0)
    bad = check_stability(constant(0.001), constant(0.5), sinusoid(2.0, 1.02 * w_c, 10.0), 1.0)
    assert ok.feasible and not bad.feasible
    assert bad.alpha_min == pytest.approx(1.02 * w_c / math.sqrt(96), rel=RTOL)
    assert (bad.alpha_min_by, bad.alpha_max_by) == ("P2", "P1")
    assert bad.alpha_max == pytest.approx(500.0)
    assert bad.margin < 0
    text = str(bad)
    assert "P2 needs alpha >=" in text and "P1 needs alpha <=" in text and "fails at t =" in text


def test_short_violation_between_coarse_samples_is_found():
    # M rises by A = 3.6 g over w = 1 ms (logistic), C = 0.4: Ṁ/2 peaks at
    # A/(8w) = 0.45 > C, so P1 fails for every α during ~1 ms around t0. t0
    # sits halfway between samples of a 2001-point grid on [0, 4] s, where
    # Ṁ/2 ≤ 0.197·A/(2w) = 0.355 < C: sampling there sees nothing. K = 200 keeps
    # P2's g = K + M̈/2 ≥ 200 − 0.0962·A/(2w²) = 27 > 0, so only P1 can fail.
    A, w, t0, t_final = 0.0036, 1e-3, 2.001, 4.0
    Md = from_function(lambda t: 0.001 + A * jax.nn.sigmoid((t - t0) / w), period=w)
    Cd, Kd = constant(0.4), constant(200.0)
    coarse = np.linspace(0.0, t_final, 2001)
    lo, hi = alpha_interval(Md, Cd, Kd, coarse)
    assert lo == 0.0 and hi > 0.0  # the coarse grid wrongly certifies (0, hi]
    r = check_stability(Md, Cd, Kd, t_final)
    assert r.dt <= w / 32
    assert not r.feasible and r.alpha_max_by == "P1" and r.alpha_max < 0
    assert abs(r.alpha_max_time - t0) < w and abs(r.p1.time - t0) < w
    p1_at_t0 = 0.4 - r.alpha_best * (0.001 + A / 2) - A / (8 * w)
    assert p1_at_t0 - 1e-3 < r.p1.value <= p1_at_t0 + 1e-12


# ---------------------------------------------------------------------------
# Full matrices
# ---------------------------------------------------------------------------


def _rotated(schedule, angle=0.6):
    """R diag(s(t)) Rᵀ for a per-axis schedule s: same eigenvalues, not diagonal."""
    c, s = math.cos(angle), math.sin(angle)
    R = jnp.array([[c, -s], [s, c]])
    return from_function(lambda t: R @ jnp.diag(schedule(t)) @ R.T,
                         period=schedule.fastest_period())


def test_full_matrices_match_diagonal_interval():
    # Commuting matrices with the same eigenvectors: the eigenvalue conditions
    # are the per-axis ones, so bisection on λ_min must give the closed form.
    M = sinusoid([0.0005, 0.0002], W, [0.001, 0.0012])
    C = sinusoid([0.5, 0.2], [W, 2 * W], [1.0, 0.9])
    K = sinusoid([10.0, 4.0], [W, 5 * np.pi], [20.0, 12.0])
    diag = check_stability(M, C, K, T_FINAL)
    full = check_stability(_rotated(M), _rotated(C), _rotated(K), T_FINAL)
    assert diag.feasible and full.feasible
    assert full.alpha_min == pytest.approx(diag.alpha_min, rel=1e-6)
    assert full.alpha_max == pytest.approx(diag.alpha_max, rel=1e-6)
    assert (full.alpha_min_by, full.alpha_max_by) == (diag.alpha_min_by, diag.alpha_max_by)
    assert full.p1.axis is None


def test_full_matrix_interval_ends_are_tight():
    # Non-commuting constant M, C and a time-varying K: no closed form; the
    # conditions must hold just inside the reported interval and fail just outside.
    Md = constant([[0.0015, 0.0004], [0.0004, 0.001]])
    Cd = constant([[0.6, -0.1], [-0.1, 0.5]])
    Kd = from_function(lambda t: jnp.array([[10.0, 3.0], [3.0, 8.0]]) * (1 + 0.5 * jnp.sin(4 * t)),
                       period=2 * np.pi / 4)
    r = check_stability(Md, Cd, Kd, T_FINAL)
    assert r.feasible and r.alpha_min > 0
    ts = stability_times(Md, Cd, Kd, T_FINAL)
    inside = [r.alpha_min * (1 + 1e-6), r.alpha_best, r.alpha_max * (1 - 1e-6)]
    outside = [r.alpha_min * (1 - 1e-3), r.alpha_max * (1 + 1e-3)]
    for alpha in inside:
        assert stability_penalty(Md, Cd, Kd, alpha, ts, margin=0.0) == 0.0
    for alpha in outside:
        assert stability_penalty(Md, Cd, Kd, alpha, ts, margin=0.0) > 0.0


def test_full_matrix_failure_is_reported():
    bad = check_stability(_rotated(sinusoid([0.5, 0.1], 2.0, [1.0, 1.0])),
                          constant(0.4 * np.eye(2)), constant(10.0 * np.eye(2)), T_FINAL)
    assert not bad.feasible and math.isnan(bad.alpha_min) and math.isnan(bad.alpha_max)
    assert bad.worst.condition == "P1" and bad.p1.value <= -0.1 + 1e-9
    assert "P1 fails at t =" in str(bad)


# ---------------------------------------------------------------------------
# Grid rule
# ---------------------------------------------------------------------------


def test_grid_resolves_the_fastest_schedule():
    w = 15 * np.pi
    ts = stability_times(constant(0.001), sinusoid(0.1, W, 0.5), sinusoid(2.0, w, 10.0), T_FINAL)
    assert ts[0] == 0.0 and ts[-1] == T_FINAL
    assert np.diff(ts).max() <= (2 * np.pi / w) / 32 * (1 + 1e-12)
    assert ts.size == math.ceil(32 * T_FINAL / (2 * np.pi / w)) + 1
    assert stability_times(constant(1.0), constant(1.0), constant(1.0), T_FINAL).size == 2001
    with pytest.raises(ValueError, match="points_per_period"):
        stability_times(constant(1.0), constant(1.0), sinusoid(1.0, 1e6, 2.0), T_FINAL)


# ---------------------------------------------------------------------------
# Penalty
# ---------------------------------------------------------------------------


def test_penalty_zero_on_feasible_positive_on_failing():
    for schedules in (paper_schedules(),
                      (constant(0.001), constant(0.5), sinusoid(2.0, 15 * np.pi, 10.0))):
        r = check_stability(*schedules, T_FINAL)
        ts = stability_times(*schedules, T_FINAL)
        assert r.margin > 0.01
        assert stability_penalty(*schedules, r.alpha_best, ts) == 0.0
    failing = (sinusoid(0.5, 2.0, 1.0), constant(0.4), constant(10.0))
    ts = stability_times(*failing, T_FINAL)
    for alpha in (1e-3, 1.0, 100.0):
        assert stability_penalty(*failing, alpha, ts) > 0.0
    # Deeper violations cost more: a faster M_d raises Ṁ_d/2 further above C_d.
    faster = (sinusoid(0.5, 4.0, 1.0), constant(0.4), constant(10.0))
    assert stability_penalty(*faster, 1.0, ts) > stability_penalty(*failing, 1.0, ts)


def _stiffness_penalty(amplitude, frequency, alpha=20.0):
    # P2 needs α ≥ (a w/2)/√(b² − a²) ≈ 30.6 > 20: a violation for part of each period.
    ts = jnp.linspace(0.0, 1.0, 2001)
    return stability_penalty(constant(0.001), constant(0.5), sinusoid(amplitude, frequency, 10.0),
                             alpha, ts)


def test_penalty_gradient_matches_finite_differences():
    a, w = 2.0, 300.0
    assert _stiffness_penalty(a, w) > 0
    check_grads(_stiffness_penalty, (a, w), order=1, modes=("rev",), eps=1e-5, atol=1e-7,
                rtol=1e-5)
    da, dw = jax.grad(_stiffness_penalty, argnums=(0, 1))(a, w)
    h = 1e-6
    fd_a = (_stiffness_penalty(a + h, w) - _stiffness_penalty(a - h, w)) / (2 * h)
    fd_w = (_stiffness_penalty(a, w + h) - _stiffness_penalty(a, w - h)) / (2 * h)
    assert da > 0 and dw > 0  # larger or faster stiffness swings violate P2 more
    assert float(da) == pytest.approx(float(fd_a), rel=1e-5)
    assert float(dw) == pytest.approx(float(fd_w), rel=1e-5)


@H.pytree_dataclass
class _TimesIdentity(Schedule):
    """s(t) I for a scalar schedule s: a full matrix with a repeated eigenvalue."""

    base: Schedule

    def __call__(self, t):
        return self.base(t) * jnp.eye(2)


def test_penalty_jit_vmap_and_matrix_gradients():
    ws = jnp.array([100.0, 300.0, 600.0])
    batched = jax.vmap(_stiffness_penalty, in_axes=(None, 0))(2.0, ws)
    looped = jnp.array([_stiffness_penalty(2.0, w) for w in ws])
    np.testing.assert_allclose(batched, looped, rtol=1e-12)
    np.testing.assert_allclose(jax.jit(_stiffness_penalty)(2.0, 300.0), looped[1], rtol=1e-12)

    # Matrix schedules s·I have repeated eigenvalues; the penalty stays differentiable.
    def matrix_penalty(amplitude):
        M = _TimesIdentity(sinusoid(amplitude, 2.0, 1.0))
        return stability_penalty(M, constant(0.4 * np.eye(2)), constant(10.0 * np.eye(2)), 1.0,
                                 jnp.linspace(0.0, 4.0, 801))

    diagonal = stability_penalty(sinusoid(0.5, 2.0, 1.0), constant(0.4), constant(10.0), 1.0,
                                 jnp.linspace(0.0, 4.0, 801))
    assert float(matrix_penalty(0.5)) == pytest.approx(2 * float(diagonal), rel=1e-12)  # 2 axes
    g = jax.grad(matrix_penalty)(0.5)
    assert jnp.isfinite(g) and g > 0


def test_alpha_interval_vmapped_over_frequency():
    # One period of K_d per frequency resolves the whole (periodic) horizon.
    tau = jnp.linspace(0.0, 1.0, 1025)

    def interval(w):
        return alpha_interval(constant(0.001), constant(0.5), sinusoid(2.0, w, 10.0),
                              tau * 2 * jnp.pi / w)

    ws = jnp.array([W, 5 * np.pi, 15 * np.pi, 1000.0, 6000.0])
    lo, hi = jax.jit(jax.vmap(interval))(ws)
    np.testing.assert_allclose(lo, ws / np.sqrt(96), rtol=1e-5)
    np.testing.assert_allclose(hi, 500.0, rtol=1e-12)


# ---------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------


def test_bad_input_raises_value_error_naming_the_argument():
    M, C, K = paper_schedules()
    ts = jnp.linspace(0.0, 1.0, 11)
    for t_final in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="t_final"):
            check_stability(M, C, K, t_final)
    with pytest.raises(ValueError, match="Kd must be positive definite"):
        check_stability(M, C, sinusoid(10.0, 1.0, 5.0), 16.0)
    with pytest.raises(ValueError, match="Md must be positive definite"):
        check_stability(constant(0.0), C, K, 16.0)
    with pytest.raises(ValueError, match="Cd"):
        check_stability(constant([1.0, 1.0]), constant([1.0, 1.0, 1.0]), K, 16.0)
    with pytest.raises(ValueError, match="Kd must be a Schedule"):
        check_stability(M, C, lambda t: 10.0 + t, 16.0)
    with pytest.raises(ValueError, match="Md"):
        check_stability(constant(np.ones((2, 3))), C, K, 16.0)
    with pytest.raises(ValueError, match="Kd.*symmetric"):
        check_stability(constant(np.eye(2)), constant(np.eye(2)),
                        constant([[2.0, 1.0], [0.0, 2.0]]), 16.0)
    with pytest.raises(ValueError, match="concrete"):
        jax.jit(lambda a: check_stability(sinusoid(a, W, 0.001), C, K, 16.0).margin)(0.0005)
    with pytest.raises(ValueError, match="alpha"):
        stability_penalty(M, C, K, 0.0, ts)
    with pytest.raises(ValueError, match="alpha must be a scalar"):
        stability_penalty(M, C, K, jnp.ones(2), ts)
    with pytest.raises(ValueError, match="ts"):
        stability_penalty(M, C, K, 1.0, jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="full matrices"):
        alpha_interval(constant(np.eye(2)), C, K, ts)
