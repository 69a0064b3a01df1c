"""forward_gradient (directions as batch members) against jax.jacfwd and FD."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u

BASE = u.paper_scenario(t_final=2.0)  # through first contact at t = 1.59 s


def make(p):
    return BASE.replace(Kd=u.sinusoid(p[0], p[1], 20.0), Cd=u.sinusoid(p[2], p[3], 1.0))


def cost(traj):
    return 1.5e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2) + 1.5 * u.peak_contact_force(traj) ** 2


def test_forward_gradient_matches_jacfwd_and_finite_differences():
    p = jnp.array([10.0, np.pi / 2, 0.5, np.pi / 2])
    value, grad = jax.jit(lambda q: u.forward_gradient(make, cost, q))(p)
    direct = jax.jit(lambda q: cost(u.simulate(make(q))))
    ref = jax.jit(jax.jacfwd(lambda q: cost(u.simulate(make(q)))))(p)
    np.testing.assert_allclose(value, direct(p), rtol=1e-12)
    np.testing.assert_allclose(grad, ref, rtol=1e-9, atol=1e-12)
    h = 1e-5
    fd = np.array([(direct(p + h * e) - direct(p - h * e)) / (2 * h) for e in np.eye(4)])
    assert np.all(np.abs(fd) > 1e-4)  # every parameter matters
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


def test_forward_gradient_wants_a_vector():
    with pytest.raises(ValueError, match="vector"):
        u.forward_gradient(make, cost, jnp.ones((2, 2)))
