"""Impedance schedules and their autodiff derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u


def test_sinusoid_value_and_derivatives_are_analytic():
    s = u.sinusoid(10.0, np.pi / 2, 20.0, phase=0.3)  # (31) with a phase
    for t in [0.0, 0.7, 3.1]:
        v, d1, d2, d3 = u.schedules.derivatives(s, t, order=3)
        a = np.pi / 2 * t + 0.3
        np.testing.assert_allclose(v, 10 * np.sin(a) + 20, rtol=1e-14)
        np.testing.assert_allclose(d1, 10 * (np.pi / 2) * np.cos(a), rtol=1e-13)
        np.testing.assert_allclose(d2, -10 * (np.pi / 2) ** 2 * np.sin(a), rtol=1e-13)
        np.testing.assert_allclose(d3, -10 * (np.pi / 2) ** 3 * np.cos(a), rtol=1e-13)


def test_per_axis_and_constant_shapes():
    s = u.sinusoid(jnp.array([1.0, 2.0]), np.pi, 5.0)
    assert s.shape == (2,)
    np.testing.assert_allclose(s(0.5), [6.0, 7.0])
    c = u.constant([1.0, 3.0])
    v, d = u.schedules.derivatives(c, 2.0)
    np.testing.assert_allclose(v, [1.0, 3.0])
    np.testing.assert_allclose(d, [0.0, 0.0])
    assert u.constant(np.eye(2)).shape == (2, 2)


@pytest.mark.slow
def test_sampled_spline_interpolates_and_is_smooth():
    ts = np.linspace(0.0, 4.0, 41)
    s = u.sampled(ts, np.sin(ts) + 2.0)
    np.testing.assert_allclose(jax.vmap(s)(jnp.asarray(ts)), np.sin(ts) + 2.0, atol=1e-14)
    # Between knots the natural spline follows sin closely, and so does its derivative.
    tm = jnp.linspace(0.5, 3.5, 31)
    np.testing.assert_allclose(jax.vmap(s)(tm), np.sin(tm) + 2.0, atol=2e-5)
    d1 = jax.vmap(lambda t: u.schedules.derivatives(s, t)[1])(tm)
    np.testing.assert_allclose(d1, np.cos(tm), atol=2e-3)
    # C²: the second derivative is continuous across a knot.
    k = float(ts[20])
    left, right = (u.schedules.derivatives(s, k + d, order=2)[2] for d in (-1e-9, 1e-9))
    np.testing.assert_allclose(left, right, atol=1e-6)


def test_sampled_is_scipys_natural_cubic_spline():
    """Value, slope and curvature between uneven knots, against SciPy's
    CubicSpline with natural ends (written independently of ours)."""
    from scipy.interpolate import CubicSpline

    ts = np.array([0.0, 0.3, 0.5, 1.2, 1.6, 2.5, 3.0])
    ys = np.array([1.0, 1.4, 1.1, 2.0, 0.7, 1.3, 1.0])
    ref = CubicSpline(ts, ys, bc_type="natural")
    s = u.sampled(ts, ys)
    tm = np.linspace(0.01, 2.99, 57)
    got = jax.jit(jax.vmap(lambda t: jnp.stack(u.schedules.derivatives(s, t, order=2))))(jnp.asarray(tm))
    for order in range(3):
        # measured: 3.3e-16 to 3.5e-16 of their size, for all three
        np.testing.assert_allclose(got[:, order], ref(tm, order), rtol=0,
                                   atol=4e-15 * np.abs(ref(tm, order)).max())


def test_sampled_derivative_is_whole_at_the_end_knots():
    s = u.sampled([0.0, 1.0], [1.0, 1.5])  # a straight line, slope 0.5
    for t in (0.0, 0.5, 1.0):
        np.testing.assert_allclose(u.schedules.derivatives(s, t)[1], 0.5, rtol=1e-14)
    np.testing.assert_allclose(u.schedules.derivatives(s, 2.0)[1], 0.0)  # held after the last knot


def test_sampled_per_axis_and_bad_input():
    ts = np.linspace(0, 1, 5)
    s = u.sampled(ts, np.stack([ts + 1, 2 * ts + 1], axis=1))
    assert s.shape == (2,)
    np.testing.assert_allclose(s(0.5), [1.5, 2.0], atol=1e-12)
    with pytest.raises(ValueError, match="increasing"):
        u.sampled([0.0, 0.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="values"):
        u.sampled([0.0, 1.0], [1.0, 2.0, 3.0])


def test_from_function_schedule():
    s = u.from_function(lambda t: 3.0 + jnp.cos(2.0 * t), period=np.pi)
    v, d = u.schedules.derivatives(s, 0.4)
    np.testing.assert_allclose(d, -2.0 * np.sin(0.8), rtol=1e-13)
    low, _ = s.minimum(10.0)
    np.testing.assert_allclose(low, 2.0, atol=1e-4)


def test_minimum_reports_the_lowest_value():
    low, t = u.sinusoid(10.0, np.pi / 2, 20.0).minimum(16.0)
    assert low == pytest.approx(10.0)
    assert np.sin(np.pi / 2 * t) == pytest.approx(-1.0)
    assert u.constant([2.0, 0.5]).minimum(1.0)[0] == 0.5


def test_schedules_vmap_over_parameters():
    amps = jnp.array([1.0, 2.0, 3.0])
    vals = jax.vmap(lambda a: u.sinusoid(a, 1.0, 10.0)(np.pi / 2))(amps)
    np.testing.assert_allclose(vals, 10.0 + amps)
