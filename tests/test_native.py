"""The native kernel (C++ through XLA's FFI) against the JAX path it copies.

``udejax/_engine/native/rollout.cc`` is a second copy of the fast path's
closed loop (``kernel``, ``events``, ``fast.integrate``); these tests tie
the two together field by field, through contact, and under vmap and jvp.
The reference-path tests (test_kernel.py, test_reference.py) hold both to
the independent closed loop, since ``simulate`` takes the native kernel
wherever it is built.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

pytestmark = pytest.mark.skipif(not H.native_available(), reason="the native kernel is not built")

jax_path = jax.jit(H.jax_path_rollout)
native_path = jax.jit(H.fast_rollout)

SPLINE = u.sampled(jnp.linspace(0.0, 2.0, 9), 20.0 + 5.0 * jnp.sin(jnp.linspace(0.0, 2.0, 9)))
CASES = {
    # Through first contact (t = 1.59 s) and 0.4 s on the wall.
    "paper": dict(t_final=2.0),
    # A spline K_d and per-axis sinusoidal C_d, in contact from t ≈ 0.46 s.
    "spline_and_per_axis": dict(Kd=SPLINE, Cd=u.sinusoid(jnp.array([2.0, 1.0]), 3.0, jnp.array([12.0, 9.0])),
                                wall=u.paper_wall(position=0.85), t_final=0.8),
    # C_d shares the circle's sine (same ω, no phase), K_d has a phase and
    # must compute its own.
    "shared_and_phased_sines": dict(Kd=u.sinusoid(10.0, np.pi / 2, 20.0, phase=0.3),
                                    Cd=u.sinusoid(0.5, np.pi / 2, 1.0), wall=u.paper_wall(position=0.85),
                                    t_final=0.8),
    "butterworth_output_rest": dict(filter=u.butterworth(0.01), feedback="output", start="rest",
                                    wall=u.paper_wall(position=0.85), t_final=0.8),
    "wall_friction_and_axis_inertias": dict(wall=u.paper_wall(position=0.85, friction=0.3), Mx0=[0.15, 0.4],
                                            t_final=0.8),
    "computed_torque_wrong_model": dict(controller="computed_torque",
                                        arm=u.table1_arm(payload=0.8, friction=(0.3, 0.15)),
                                        wall=u.paper_wall(position=0.85), t_final=0.8),
}
FIELDS = ("q", "qdot", "x", "xdot", "xd", "xd_dot", "e", "f", "F", "tau", "z")


def assert_same(a, b, tol=3e-11):
    """Every field to ``tol`` relative to its size (or absolute below 1).
    Differences of 1e-15 m in x are rounding; the wall's 1000 N/m and the
    filter's 1/T make them 1e-12 to 1e-11 of the forces."""
    for name in FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, name
        if not x.size:  # z of the computed-torque baseline, which has no filter
            continue
        assert np.abs(x - y).max() <= tol * max(1.0, np.abs(y).max()), name
    assert np.array_equal(np.asarray(a.diverged), np.asarray(b.diverged))
    np.testing.assert_allclose(np.asarray(a.t), np.asarray(b.t), rtol=0, atol=1e-15)


QUICK = ("paper", "spline_and_per_axis", "shared_and_phased_sines")


@pytest.mark.parametrize("name", [n if n in QUICK else pytest.param(n, marks=pytest.mark.slow) for n in CASES])
def test_native_matches_the_jax_path(name):
    s = u.paper_scenario(**CASES[name])
    assert H.native_supports(s)
    nat, ref = native_path(s), jax_path(s)
    assert_same(nat, ref)
    assert np.abs(np.asarray(nat.x - ref.x)).max() < 1e-13
    assert np.abs(np.asarray(ref.f)).max() > 0.1  # the comparison includes contact


def test_a_native_batch_equals_its_members_and_survives_a_diverged_one():
    # Member 1's stiffness is far beyond what dt = 1e-4 s resolves: it
    # diverges, is flagged and NaN from there, and the others are untouched.
    offsets = jnp.array([15.0, 4e7, 30.0])
    make = lambda b: u.paper_scenario(Kd=u.sinusoid(10.0, np.pi / 2, b), t_final=0.3)  # noqa: E731
    batch = jax.vmap(lambda b: u.simulate(make(b), check=False))(offsets)
    assert np.asarray(batch.diverged).tolist() == [False, True, False]
    assert np.isnan(np.asarray(batch.x[1, -1])).all()
    for i in (0, 2):
        one = native_path(make(offsets[i]))
        # A member steps in a vector here and alone there: the last digits
        # may differ.
        np.testing.assert_allclose(np.asarray(batch.x[i]), np.asarray(one.x), rtol=0, atol=1e-14)
    members = jax.vmap(make)(offsets)
    flags = jax.tree_util.tree_map(lambda _: True, members)
    on_jax = jax.jit(lambda m: H.jax_path_batch(m, flags))(members)
    np.testing.assert_array_equal(np.asarray(on_jax.diverged), np.asarray(batch.diverged))


def test_the_dual_kernel_matches_the_jax_paths_jvp_through_contact():
    # One tangent per member, through the first contact at t ≈ 1.59 s: the
    # switching time's derivative is the implicit one on both paths.
    s = u.paper_scenario(t_final=2.0)
    ds = jax.tree_util.tree_map(jnp.zeros_like, s)
    ds = ds.replace(Kd=ds.Kd.replace(offset=jnp.ones_like(ds.Kd.offset)), q0=jnp.array([1e-2, -2e-2]))
    (_, d_nat), (_, d_jax) = (jax.jit(lambda s, ds, f=f: jax.jvp(f, (s,), (ds,)))(s, ds)
                              for f in (H.fast_rollout, H.jax_path_rollout))
    for name in ("x", "f", "z"):
        a, b = np.asarray(getattr(d_nat, name)), np.asarray(getattr(d_jax, name))
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), name
    assert np.abs(np.asarray(d_jax.f)).max() > 1e-3  # the force's tangent is in the comparison


def test_reverse_and_forward_gradients_through_simulate_agree_with_finite_differences():
    def cost(a):
        traj = u.simulate(u.paper_scenario(Kd=u.sinusoid(a, np.pi / 2, 20.0), t_final=2.0))
        return u.peak_contact_force(traj) ** 2 + 1e6 * jnp.sum(u.noncontact_rms_error(traj) ** 2)

    g = float(jax.grad(cost)(10.0))
    h = 1e-4
    fd = (cost(10.0 + h) - cost(10.0 - h)) / (2 * h)
    assert abs(g - fd) <= 1e-6 * abs(fd)
    assert abs(float(jax.jacfwd(cost)(10.0)) - g) <= 1e-12 * abs(g)


def test_supports_only_what_the_kernel_models():
    s = u.paper_scenario(t_final=0.1)
    assert H.native_supports(s)
    assert not H.native_supports(s.astype(jnp.float32))
    assert not H.native_supports(s.replace(Kd=u.schedules.from_function(lambda t: 20.0 + 0.0 * t)))
    assert not H.native_supports(u.paper_scenario(t_final=0.1, sampling=u.controller.sampled_control(period=1e-3)))


def test_without_the_library_rollouts_say_so_once(tmp_path):
    with pytest.warns(RuntimeWarning, match="not built") as seen:
        assert H.native_library(str(tmp_path)) is None
        assert H.native_library(str(tmp_path)) is None  # cached: no second warning
    assert len(seen) == 1


def test_turned_off_rollouts_take_the_jax_path_to_rounding(tmp_path):
    # A fresh process with UDEJAX_NATIVE=0: no warning, the JAX path, the
    # native kernel's trajectory to rounding.
    code = textwrap.dedent(f"""
        import warnings
        import numpy as np
        import udejax as u
        from udejax import _testing as H
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            x = u.simulate(u.paper_scenario(t_final=0.3)).x
        assert not H.native_available()
        np.save({str(tmp_path / "x.npy")!r}, np.asarray(x))
    """)
    env = dict(os.environ, JAX_PLATFORMS="cpu", UDEJAX_NATIVE="0")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300)
    ref = np.asarray(native_path(u.paper_scenario(t_final=0.3)).x)
    np.testing.assert_allclose(np.load(tmp_path / "x.npy"), ref, rtol=0, atol=1e-13)


def test_the_peak_force_derivative_is_the_same_on_both_paths_where_periodic_peaks_tie():
    # Over 16 s the arm hits the wall four times and the impact spikes repeat
    # to 1e-13 N, so which one is the largest is decided by rounding, and the
    # two paths round differently. The peak's derivative must not be.
    P = u.tune.TuningProblem(target="Kd+Cd")
    s = H.scenario_of(H.initial_theta(P).at[4].add(0.2), P)
    ds = jax.tree_util.tree_map(jnp.zeros_like, s)
    ds = ds.replace(Kd=ds.Kd.replace(frequency=jnp.ones_like(ds.Kd.frequency)))
    peaks = {}
    for name, f in (("native", H.fast_rollout), ("jax", H.jax_path_rollout)):
        def force_and_peak(v, f=f):
            traj = f(v)
            return traj.f[:, 0], u.peak_contact_force(traj)

        (force, _), (_, d_peak) = jax.jit(lambda s, ds, g=force_and_peak: jax.jvp(g, (s,), (ds,)))(s, ds)
        peaks[name] = (np.sort(np.abs(np.asarray(force)))[-2:], float(d_peak))
    (top, d_native), (_, d_jax) = peaks["native"], peaks["jax"]
    assert top[1] - top[0] < 1e-12 * top[1]  # the case this is about: a tie to rounding
    assert abs(d_native - d_jax) <= 1e-9 * abs(d_jax)
