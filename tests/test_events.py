"""The contact-switch logic of _events.py on curves whose switches are known.

The rollouts that use it are checked end to end against the event-located
SciPy reference (tests/test_reference.py) and the matrix path
(tests/test_kernel.py); these tests pin the pieces: the suspicion test, the
search for the first switch, and the switching time's derivative.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udejax import _testing as H


def _stages(depth, v, push):
    """Four (δ, δ̇, push) stage triples from per-stage lists."""
    return tuple((jnp.asarray(d), jnp.asarray(s), jnp.asarray(p)) for d, s, p in zip(depth, v, push))


def test_suspect_sees_a_stage_across_and_a_graze_between_stages():
    h = 1e-4
    # Out of contact throughout, all stages at δ < 0: not suspect.
    far = _stages([-1e-3] * 4, [0.1, 0.1, 0.1, 0.1], [-1.0] * 4)
    assert not bool(H.suspect(jnp.asarray(False), far, h))
    # The last stage has entered: suspect.
    enter = _stages([-1e-6, -5e-7, -5e-7, 1e-6], [0.02] * 4, [1.0] * 4)
    assert bool(H.suspect(jnp.asarray(False), enter, h))
    # A graze: δ < 0 at both ends, but it rises at 0.1 m/s and falls at
    # 0.1 m/s, so its cubic peaks at +2e-6 m inside the step; only the
    # Hermite hull can see it.
    graze = _stages([-1e-7, -1e-7, -1e-7, -1e-7], [0.1, 0.0, 0.0, -0.1], [-1.0] * 4)
    assert bool(H.suspect(jnp.asarray(False), graze, h))
    # The same shape turned over, in contact: a dip to δ < 0.
    dip = _stages([1e-7] * 4, [-0.1, 0.0, 0.0, 0.1], [1.0] * 4)
    assert bool(H.suspect(jnp.asarray(True), dip, h))


def _line_probe(root, slope, th):
    """(δ, push) of a straight crossing at θ = root: δ = slope (θ - root)."""
    depth = slope * (th - root)
    return depth, 1e3 * depth + 1.0  # push > 0 near the root: δ decides


@pytest.mark.parametrize("root", [0.03, 0.37, 0.5, 0.999])
def test_locate_finds_the_first_switch_to_rounding(root):
    g0 = jnp.asarray(-root * 1e-3)
    theta, found = H.locate(_line_probe, jnp.asarray(False), g0, (jnp.asarray(root), 1e-3))
    assert bool(found)
    assert abs(float(theta) - root) < 1e-12


def test_locate_picks_the_first_of_two_switches_and_reports_none_when_none():
    def two(a, th):  # δ > 0 on (0.2, 0.6) only: a graze entered and left
        depth = -(th - 0.2) * (th - 0.6) * a
        return depth, depth + 1.0
    g0 = jnp.asarray(-0.12)
    theta, found = H.locate(two, jnp.asarray(False), g0, (jnp.asarray(1.0),))
    assert bool(found) and abs(float(theta) - 0.2) < 1e-9
    theta, found = H.locate(_line_probe, jnp.asarray(False), jnp.asarray(-1.0),
                            (jnp.asarray(2.0), 1.0))  # root beyond the step
    assert not bool(found) and float(theta) == 1.0


def test_switching_time_derivative_is_the_implicit_one():
    """dθ/droot = 1 for δ = slope (θ - root), in both modes of differentiation."""
    def theta_of(root):
        g0 = -root * 1e-3
        return H.locate(_line_probe, jnp.asarray(False), g0, (root, 1e-3))[0]

    for d in (jax.grad(theta_of)(0.37), jax.jacfwd(theta_of)(0.37)):
        assert float(d) == pytest.approx(1.0, rel=1e-9)
    # and against a central difference of the search itself
    fd = (theta_of(0.37 + 1e-6) - theta_of(0.37 - 1e-6)) / 2e-6
    assert float(fd) == pytest.approx(1.0, rel=1e-6)


def test_dense_weights_are_rk4s_at_the_step_end_and_zero_at_its_start():
    np.testing.assert_allclose(H.dense_weights(1.0), (1 / 6, 1 / 3, 1 / 3, 1 / 6), rtol=1e-15)
    np.testing.assert_allclose(H.dense_weights(0.0), (0, 0, 0, 0), atol=0)
    # For y' = 1 (every stage 1) the extension is exact: Σ b_i(θ) = θ.
    for th in (0.1, 0.5, 0.9):
        assert sum(H.dense_weights(th)) == pytest.approx(th, rel=1e-14)


@pytest.mark.parametrize("nesting", [1, 2, 3])
def test_the_skip_predicate_stays_unbatched_under_nested_vmaps(nesting):
    """``batch_any`` keeps a ``lax.cond`` a cond (its branch skipped for
    every member at once) under any number of vmaps: a predicate batched
    along any axis would turn it into a select that runs both branches."""
    def f(x):
        return jax.lax.cond(H.batch_any(x > 0), lambda: jnp.sin(x), lambda: x)

    g = f
    for _ in range(nesting):
        g = jax.vmap(g)
    x = jnp.full((2,) * nesting, -1.0).at[(0,) * nesting].set(0.5)
    jaxpr = str(jax.make_jaxpr(g)(x))
    assert " cond[" in jaxpr and "select_n" not in jaxpr
    # Any member's flag takes the branch for all of them.
    np.testing.assert_allclose(g(x), jnp.sin(x))
    np.testing.assert_allclose(g(-jnp.abs(x)), -jnp.abs(x))


def test_vary_with_changes_no_value_and_batches_the_carry():
    """A loop's starting carry seeded by ``vary_with`` keeps its values to
    the bit (an inf in the reference adds no NaN), is batched under vmap
    wherever the reference is, and has tangents under jvp."""
    carry = (jnp.array([1.5, -0.0]), jnp.array([3, 4], jnp.int32), jnp.array([True, False]))
    ref = {"a": jnp.array([jnp.inf, 2.0]), "n": jnp.int32(7)}
    out = H.vary_with(carry, ref)
    for got, want in zip(out, carry):
        assert got.dtype == want.dtype and np.array_equal(np.asarray(got), np.asarray(want))
    # Unseeded, a constant carry is unbatched (out_axes=None accepts it); seeded it is batched.
    jax.vmap(lambda r: carry[0], out_axes=None)(jnp.ones(4))
    for i in range(3):
        with pytest.raises(ValueError):
            jax.vmap(lambda r, i=i: H.vary_with(carry, r)[i], out_axes=None)(jnp.ones(4))
    # Under jvp the seeded carry's tangent is computed from the reference's
    # (0 times it: a NaN tangent shows it), not a symbolic zero.
    nan = jnp.float64(np.nan)
    assert np.all(np.asarray(jax.jvp(lambda v: carry[0] + 0.0, (1.0,), (nan,))[1]) == 0)
    assert np.all(np.isnan(np.asarray(jax.jvp(lambda v: H.vary_with(carry[0], v), (1.0,), (nan,))[1])))
