"""forward_gradient (directions as batch members) against jax.jacfwd and FD."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

BASE = u.paper_scenario(t_final=2.0)  # through first contact at t = 1.59 s


TRACES = []  # one entry per trace of make: a compile of forward_gradient traces it


def make(p):
    TRACES.append(1)
    return BASE.replace(Kd=u.sinusoid(p[0], p[1], 20.0), Cd=u.sinusoid(p[2], p[3], 1.0))


def cost(traj):
    return 1.5e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2) + 1.5 * u.peak_contact_force(traj) ** 2


@pytest.mark.slow
def test_forward_gradient_matches_jacfwd_and_finite_differences_and_compiles_once():

    p = jnp.array([10.0, np.pi / 2, 0.5, np.pi / 2])
    p2 = jnp.array([7.0, 2.0, 0.3, 1.0])
    direct = jax.jit(lambda q: cost(u.simulate(make(q))))
    ref = jax.jit(jax.jacfwd(lambda q: cost(u.simulate(make(q)))))
    value, grad = u.forward_gradient(make, cost, p)
    traced, compiled = len(TRACES), H.compiled_forward_gradient._cache_size()
    # A new point, given as a NumPy array: the same compilation, not a new one.
    value2, grad2 = u.forward_gradient(make, cost, np.asarray(p2))
    assert len(TRACES) == traced, "forward_gradient traced make_scenario again for new values"
    assert H.compiled_forward_gradient._cache_size() == compiled
    for q, v, g in ((p, value, grad), (p2, value2, grad2)):
        # forward_gradient rolls out a batch: a block that one tangent member
        # takes across a contact switch is redone for all, which moves the
        # last digits only.
        np.testing.assert_allclose(v, direct(q), rtol=1e-10)
        np.testing.assert_allclose(g, ref(q), rtol=1e-9, atol=1e-12)
    assert not np.allclose(grad, grad2, rtol=1e-3)  # the second call did not return the first's
    h = 1e-5
    fd = np.array([(direct(p + h * e) - direct(p - h * e)) / (2 * h) for e in np.eye(4)])
    assert np.all(np.abs(fd) > 1e-4)  # every parameter matters
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


def test_forward_gradient_wants_a_vector():
    with pytest.raises(ValueError, match="vector"):
        u.forward_gradient(make, cost, jnp.ones((2, 2)))
