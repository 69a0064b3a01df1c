"""UDE filters and the realization of the blocks H1...H4."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

FREQS = [0.05j, 0.7j, 3.0 + 4.0j, 40.0j, 900.0j, 2e4j]
TAU_D = 1e-3

FILTERS = {
    "first_order": u.first_order(0.01),
    "butterworth": u.butterworth(0.001),
    "butterworth_slow": u.butterworth(0.1),
    "internal_model": u.internal_model(10.0),
    "internal_model_exact": u.internal_model(1000.0, exact=True),
    "third_order": u.rational([2.0, 3.0], [1.0, 4.0, 5.0, 3.0]),
    "third_order_rd3": u.rational([6.0], [1.0, 6.0, 11.0, 6.0]),
    # (33)'s denominator with another numerator: D - N = s² + 5s + 0.467, two
    # stable real modes and no integrator (DC gain 0.81).
    "no_integrator": u.rational([5.0, 2.0], [1.0, 10.0, 0.25 * np.pi**2]),
}


def _expected(G, s, feedback):
    H1 = 1 / (1 - G)
    if feedback == "full":
        return [H1, -s * G / (1 - G)]
    return [H1, -s / (1 - G) / (TAU_D * s + 1), -(s**2) * G / (1 - G)]


# (17) needs relative degree >= 2; its error for the others is tested in test_scenario.
CASES = [(n, "full") for n in FILTERS] + [
    (n, "output") for n, f in FILTERS.items() if f.relative_degree >= 2
]


@pytest.mark.parametrize("name, feedback", CASES)
def test_block_frequency_response_matches_transfer_function(name, feedback):
    filt = FILTERS[name]
    blocks = u.controller.ude_blocks(filt, feedback, TAU_D)
    for s in FREQS:
        G = complex(np.polyval(np.asarray(filt.num), s) / np.polyval(np.asarray(filt.den), s))
        want = np.array(_expected(G, s, feedback))
        got = np.asarray(blocks.frequency_response(s))
        np.testing.assert_allclose(got, want, rtol=1e-8)


def test_first_order_blocks_are_integral_plus_gain():
    """G_f = 1/(Ts+1): H1 = 1 + 1/(Ts) and H2 = 1/T, a pure gain."""
    T = 0.01
    b = u.controller.ude_blocks(u.first_order(T), "full")
    assert b.A.shape == (1, 1) and b.n_integrators == 1
    np.testing.assert_allclose(b.A, [[0.0]])
    np.testing.assert_allclose(b.D, [1.0, -1.0 / T])  # direct terms of H1, -H2
    np.testing.assert_allclose(b.C * b.B[:, 0], [1.0 / T])  # integral gain of H1
    np.testing.assert_allclose(b.C * b.B[:, 1], [0.0])  # H2 has no dynamics


def test_integrator_counts():
    assert u.first_order(0.1).integrators == 1
    assert u.butterworth(0.1).integrators == 1
    assert u.internal_model(10.0).integrators == 0  # literal (33): D - N = s² - 0.033
    assert u.internal_model(10.0, exact=True).integrators == 2
    assert u.rational([1.0], [1.0, 2.0, 1.0]).integrators == 1
    assert u.rational([3.0, 1.0], [1.0, 3.0, 1.0]).integrators == 2


@pytest.mark.parametrize("T", [1e-3, 1e-2])
def test_butterworth_is_maximally_flat_and_first_order_is_a_lag(T):
    """(32) is Butterworth: |G(jω)|² = 1/(1 + (ωT1)⁴), -3 dB at ω = 1/T1 with
    a phase of -90°; the first-order filter is the lag 1/(1 + jωT)."""
    # measured: within 2.2e-16 relative (Butterworth), exact (first order, phase)
    for wt in (0.1, 0.5, 1.0, 2.0, 10.0):
        w = wt / T
        g = complex(u.butterworth(T)(1j * w))
        assert abs(g) ** 2 == pytest.approx(1.0 / (1.0 + wt**4), rel=2e-15)
        assert complex(u.first_order(T)(1j * w)) == pytest.approx(1.0 / (1.0 + 1j * wt), rel=2e-15)
    assert np.angle(complex(u.butterworth(T)(1j / T))) == pytest.approx(-np.pi / 2, rel=2e-15)


def test_internal_model_literal_dc_gain_and_exact_variant():
    lit, exact = u.internal_model(0.1), u.internal_model(0.1, exact=True)
    np.testing.assert_allclose(complex(lit(0.0)).real, 2.5 / (0.25 * np.pi**2), rtol=1e-14)
    np.testing.assert_allclose(complex(exact(0.0)).real, 1.0, rtol=1e-14)
    # Literal (33): D - N = s² + (0.25π² - 2.5) = s² - 0.0326, roots ±0.18: the
    # controller holds one unstable mode, and no integrator.
    roots = np.roots(np.asarray(lit.den) - np.concatenate([[0.0], np.asarray(lit.num)]))
    np.testing.assert_allclose(np.sort(roots.real), [-0.1805, 0.1805], atol=1e-4)
    np.testing.assert_allclose(roots.imag, 0.0)


@pytest.mark.parametrize("name", ["butterworth", "no_integrator", "third_order"])
def test_rest_state_is_an_equilibrium_of_non_integrating_modes(name):
    b = u.controller.ude_blocks(FILTERS[name], "full")
    u0 = jnp.array([[0.7, -1.3], [2.0, 0.4]])
    z0 = b.rest_state(u0)
    zdot = z0 @ b.A.T + u0 @ b.B.T
    m = b.A.shape[0] - b.n_integrators
    np.testing.assert_allclose(zdot[:, :m], 0.0, atol=1e-9 * np.abs(z0).max())
    np.testing.assert_allclose(z0[:, m:], 0.0)
    assert np.abs(z0).max() > 0


def test_rest_state_of_an_unstable_controller_mode_is_nan_even_under_vmap():
    """Literal (33): D - N = s² - 0.033 has a mode at +0.18 1/s, so there is no
    rest to start from; the state comes back NaN, traced or not, per member."""
    u0 = jnp.array([[0.7, -1.3], [2.0, 0.4]])
    lit = u.controller.ude_blocks(FILTERS["internal_model"], "full")
    np.testing.assert_allclose(np.sort(lit.non_integrating_modes().real), [-0.1806, 0.1806], atol=1e-4)
    assert np.isnan(np.asarray(lit.rest_state(u0))).all()
    den = FILTERS["internal_model"].den
    nums = jnp.array([[10.0, 2.5], [5.0, 2.0]])  # literal (33); "no_integrator"

    def rest(num):
        return u.controller.ude_blocks(u.Filter(num, den, 0), "full").rest_state(u0)

    z = jax.jit(jax.vmap(rest))(nums)
    assert np.isnan(np.asarray(z[0])).all()
    np.testing.assert_allclose(z[1], u.controller.ude_blocks(FILTERS["no_integrator"]).rest_state(u0), rtol=1e-12)


def _random_polynomial(rng, n):
    """Real monic polynomial of degree n from random real roots and conjugate pairs."""
    pairs = rng.normal(size=n // 3) + 1j * rng.normal(size=n // 3)
    roots = np.concatenate([rng.normal(size=n - 2 * pairs.size), pairs, pairs.conj()])
    return np.real(np.poly(roots * rng.choice([0.1, 1.0, 100.0])))


def test_routh_hurwitz_agrees_with_the_roots():

    rng = np.random.default_rng(0)
    seen = set()
    for n in range(1, 6):
        for _ in range(60):
            p = _random_polynomial(rng, n)
            want = bool(np.roots(p).real.max() < 0)
            seen.add(want)
            assert bool(jax.jit(H.is_hurwitz)(jnp.asarray(p))) == want, p
    assert seen == {True, False}
    # Marginal: roots on the imaginary axis are not Hurwitz.
    assert not bool(H.is_hurwitz(jnp.array([1.0, 0.0, 1.0])))
    assert not bool(H.is_hurwitz(jnp.array([1.0, 1.0, 4.0, 4.0])))  # (s + 1)(s² + 4)
    A = rng.normal(size=(4, 4))
    np.testing.assert_allclose(H.characteristic_polynomial(jnp.asarray(A)), np.poly(A), rtol=1e-12)


def test_realization_vmaps_and_differentiates_over_filter_constant():
    Ts = jnp.array([0.001, 0.01, 0.1])

    def response(T):
        return u.controller.ude_blocks(u.butterworth(T), "full").frequency_response(10.0j)

    D = jax.jit(jax.vmap(response))(Ts)
    for T, row in zip(Ts, D):
        np.testing.assert_allclose(row, u.controller.ude_blocks(u.butterworth(float(T))).frequency_response(10.0j))

    def h1_magnitude(T):
        return jnp.abs(u.controller.ude_blocks(u.butterworth(T)).frequency_response(10.0j)[0])

    g = jax.jit(jax.grad(h1_magnitude))(0.01)
    h = 1e-7
    fd = (h1_magnitude(0.01 + h) - h1_magnitude(0.01 - h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.mark.parametrize(
    "num, den, message",
    [
        ([1.0], [1.0, -1.0], "stable"),
        ([1.0], [1.0, 0.0, 1.0], "stable"),  # marginal: poles on the imaginary axis
        ([1.0, 1.0], [1.0, 2.0], "strictly proper"),
        ([1.0], [0.0, 1.0], "leading coefficient"),
        ([np.nan], [1.0, 1.0], "finite"),
        ([[1.0]], [1.0, 1.0], "1-D"),
    ],
)
def test_bad_filters_are_rejected(num, den, message):
    with pytest.raises(ValueError, match=message):
        u.rational(num, den)


def test_bad_filter_constants_are_rejected():
    with pytest.raises(ValueError, match="first_order"):
        u.first_order(-0.01)
    with pytest.raises(ValueError, match="butterworth"):
        u.butterworth(0.0)


def test_rational_under_vmap_needs_integrator_count():
    with pytest.raises(ValueError, match="integrators"):
        jax.vmap(lambda a: u.rational(jnp.ones(1), jnp.stack([a, 1.0])))(jnp.ones(2))
    out = jax.vmap(lambda a: u.rational(jnp.ones(1), jnp.stack([a, 1.0]), integrators=1).den)(
        jnp.ones(2)
    )
    assert out.shape == (2, 2)
