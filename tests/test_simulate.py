"""The closed-loop rollout: accuracy, the impedance model, transforms, failure."""

import subprocess
import sys

import jax
import jax.extend.core as jex
import jax.numpy as jnp
import numpy as np
import pytest
from impedance import impedance_residual

import udejax as u
from udejax import _testing as H


@pytest.fixture(scope="module")
def paper():
    s = u.paper_scenario()
    return s, u.simulate(s)


def test_paper_rollout_shapes_and_first_contact(paper):
    s, tr = paper
    n = s.n_records
    assert n == 16001
    np.testing.assert_allclose(tr.t, np.linspace(0.0, 16.0, n), atol=1e-12)
    for name in ("q", "qdot", "x", "xdot", "xd", "e", "f", "F", "tau"):
        assert getattr(tr, name).shape == (n, 2), name
    assert not bool(tr.diverged)
    assert all(np.isfinite(np.asarray(getattr(tr, k))).all() for k in ("x", "F", "tau"))
    # First contact near t = 1.6 s (x_d1 = 1.16 at t = 1.59 s), and the wall is
    # only slightly deformed: K_d e = k_w δ gives δ ≈ 20 · 0.04 / 1000 = 0.8 mm.
    assert 1.55 < float(u.metrics.first_contact_time(tr)) < 1.65
    depth = np.asarray(tr.x[:, 0]) - 1.16
    assert 0.5e-3 < depth.max() < 1.2e-3
    np.testing.assert_allclose(tr.x[0], [0.8, 1.0], atol=1e-12)
    np.testing.assert_allclose(tr.e, np.asarray(tr.x) - np.asarray(tr.xd), atol=1e-15)


def test_tau_is_jacobian_transpose_of_F(paper):
    s, tr = paper
    tau = jax.vmap(lambda q, F: u.plant.jacobian(s.arm, q).T @ F)(tr.q[::500], tr.F[::500])
    np.testing.assert_allclose(tau, tr.tau[::500], atol=1e-10)


@pytest.mark.slow
def test_halving_the_default_step_moves_x_by_less_than_a_micron(paper):
    s, tr = paper
    fine = u.simulate(s.replace(dt=s.dt / 2, record_every=2 * s.record_every))
    diff = np.abs(np.asarray(fine.x) - np.asarray(tr.x)).max()
    assert diff < 1e-6  # the contact switches set it; the order is checked below


@pytest.mark.parametrize("path", ["native", "jax_path"])
def test_rk4_converges_at_fourth_order_in_free_motion(path):
    """Before the first contact (1.59 s) the loop is smooth, so halving the
    step must divide the error by 2⁴ = 16: a second-order method gives 4,
    wrong stage weights less. The error of step h is estimated as the
    change from h to h/2 (Richardson), so three rollouts give the ratio.
    Measured: changes 1.4e-8 and 8.0e-10 m, ratio 17.7. On both fast paths:
    the native kernel, and the JAX path that accelerators take."""
    rollout = u.simulate if path == "native" else jax.jit(H.jax_path_rollout)
    s = u.paper_scenario(t_final=1.5)
    x = [np.asarray(rollout(s.replace(dt=h, record_every=round(0.01 / h))).x)
         for h in (1e-3, 5e-4, 2.5e-4)]
    change = [np.abs(coarse - fine).max() for coarse, fine in zip(x, x[1:])]
    assert change[1] > 1e-11, change  # well above rounding
    assert 14 < change[0] / change[1] < 21, change


@pytest.mark.slow
def test_impedance_model_holds_with_true_inertia_and_wide_filter():
    """(4) along the trajectory when M_x0 = M_x(q0) and G_f → 1 (docs/model.md).

    The residual is measured away from the first 20 ms (the UDE starts with a
    zero estimate of gravity) and 20 ms after each contact make or break (the
    wall's damper makes f jump there). M_d is constant, since with a varying
    M_d, (16) leaves a residual of about Ṁ_d ẋ at any bandwidth.
    """
    arm = u.table1_arm()
    Mx, _, _ = u.plant.cartesian_dynamics(arm, jnp.array([np.pi / 2, -np.pi / 2]), jnp.zeros(2))
    worst = {}
    for T in (1e-3, 1e-4):
        s = u.paper_scenario(
            filter=u.first_order(T), Mx0=jnp.diag(Mx), Md=u.constant(0.001),
            t_final=3.0, dt=2e-5, record_every=10,
        )
        tr = u.simulate(s)
        r = impedance_residual(s, tr)
        t = np.asarray(tr.t)
        touching = np.asarray(tr.f[:, 0]) != 0
        events = t[1:][touching[1:] != touching[:-1]]
        assert len(events) == 2  # the run makes and breaks contact
        keep = t > 0.02
        for ev in events:
            keep &= ~((t >= ev) & (t < ev + 0.02))
        worst[T] = r[keep].max()
    # The terms of (4) are of order 1 N here (K_d e ≈ 0.8 N in contact).
    assert worst[1e-4] < 5e-6
    assert worst[1e-3] > 3 * worst[1e-4]  # and it approaches (4) as the band widens


@pytest.mark.slow
def test_output_feedback_approaches_full_state_as_tau_d_shrinks():
    """(17) with H3/(τ_d s + 1) tends to (16) as τ_d → 0.

    The two laws agree only for constant M_d and C_d ((17) filters d/dt(C_d e)
    and d/dt(M_d x), (16) filters C_d ė and M_d ẋ), and when their controllers
    start from the same history: a reference at rest at t = 0 with e(0) = 0.
    """
    ref = u.schedules.FunctionReference(
        lambda t: jnp.stack([0.8 + 0.2 * (1 - jnp.cos(jnp.pi / 2 * t)), 1.0 + 0 * t])
    )
    base = dict(
        reference=ref, filter=u.butterworth(0.01), Md=u.constant(0.001), Cd=u.constant(1.0),
        t_final=2.5, dt=1e-5, record_every=100,
        # From rest: both controllers as if x had been constant before t = 0.
        # From zero, (17) alone would see the step of M_d x through H4.
        start="rest",
    )
    full = u.simulate(u.paper_scenario(**base))
    assert 1.55 < float(u.metrics.first_contact_time(full)) < 1.65  # the comparison covers contact
    gaps = []
    for tau_d in (1e-3, 1e-4, 1e-5):
        out = u.simulate(u.paper_scenario(feedback="output", tau_d=tau_d, **base))
        gaps.append(np.abs(np.asarray(out.x) - np.asarray(full.x)).max())
    assert gaps[0] > 5 * gaps[1] > 25 * gaps[2]
    assert gaps[2] < 3e-6


@pytest.mark.slow
def test_rest_start_avoids_the_zero_start_kick_of_output_feedback():
    """With zero initial states, H4's direct term sees M_d x jump from 0 to
    M_d x0 at t = 0: F(0) ≈ M_x0/M_d · M_d x0/T1² is huge. The rest start
    treats the measurements as constant before t = 0."""
    s = u.paper_scenario(filter=u.butterworth(0.001), feedback="output", t_final=0.2)
    rest = u.simulate(s.replace(start="rest"))
    zero = u.simulate(s)  # the default start
    assert np.abs(np.asarray(zero.F[0])).max() > 1e4
    assert np.abs(np.asarray(rest.F[0])).max() < 100.0
    assert not bool(rest.diverged)


@pytest.mark.slow
def test_vmap_matches_a_python_loop():
    base = u.paper_scenario(t_final=2.0)
    offsets = jnp.array([15.0, 20.0, 30.0])
    stiff = jnp.array([300.0, 1000.0, 5000.0])
    Ts = jnp.array([0.005, 0.01, 0.02])
    x0s = jnp.array([[0.8, 1.0], [0.85, 0.95], [0.8, 1.05]])

    def run(k, kw, T, x0):
        s = base.replace(
            Kd=u.sinusoid(10.0, np.pi / 2, k), wall=base.wall.replace(stiffness=kw),
            filter=u.first_order(T), x0=x0,
        )
        return u.simulate(s).x

    batched = jax.vmap(run)(offsets, stiff, Ts, x0s)
    for i in range(3):
        looped = run(float(offsets[i]), float(stiff[i]), float(Ts[i]), x0s[i])
        np.testing.assert_allclose(batched[i], looped, atol=1e-12)
    assert np.abs(np.asarray(batched[0] - batched[2])).max() > 1e-3  # members differ


def test_a_batch_in_chunks_of_two_reassembles_its_members_in_order():
    """Chunks of 2 for five members: three chunks, the last padded with a
    repeat of member 4, which must not show. The chunks are the JAX path's
    (the native kernel takes a batch in one call); each member is held to
    its own native rollout, to rounding (measured: 2e-16 m in x, 2e-12 N in
    F, whose 1/T gain lifts the rounding)."""
    base = u.paper_scenario(t_final=0.05, x0=(1.1, 1.0))
    scs = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, k)) for k in (12.0, 15.0, 20.0, 30.0, 40.0)]
    batch, batched = u.batch.share_scenarios(scs)
    with H.batch_chunk(2):  # read while tracing, so the jit is traced inside
        traced = jax.jit(lambda b: H.jax_path_batch(b, batched)).trace(batch)
    assert _ran_in_chunks(traced, 3, 2)
    traj = traced.lower().compile()(batch)
    assert traj.x.shape == (5, base.n_records, 2) and traj.diverged.shape == (5,)
    for i, s in enumerate(scs):
        one = u.simulate(s)
        np.testing.assert_allclose(traj.x[i], one.x, rtol=0, atol=1e-14, err_msg=f"member {i}")
        np.testing.assert_allclose(traj.F[i], one.F, rtol=0, atol=1e-10, err_msg=f"member {i}")
    assert np.abs(np.asarray(traj.x[0] - traj.x[4])).max() > 0.1  # members differ


def _scans(jaxpr):
    """Every scan of ``jaxpr``, nested ones included: ``(length, input shapes)``."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            yield eqn.params["length"], [tuple(v.aval.shape) for v in eqn.invars]
        for inner in jex.jaxprs_in_params(eqn.params):
            yield from _scans(inner)


def _ran_in_chunks(traced, chunks: int, size: int) -> bool:
    """Whether the traced program maps over ``chunks`` chunks of ``size``
    members, one after another: a scan of that length (``lax.map``) over
    inputs split ``(chunks, size, ...)``. The rollout's own scans run over
    steps, and whole batches, not split ones."""
    return any(n == chunks and any(s[:2] == (chunks, size) for s in shapes)
               for n, shapes in _scans(traced.jaxpr.jaxpr))


# A few seconds, nearly all compiling the chunked batch and the single rollout.
@pytest.mark.slow
def test_a_batch_of_several_chunks_matches_its_members():
    # Chunks of 2 for five members: three chunks, the last padded with a
    # repeat of member 4, which must not show in the result. Through
    # jax.vmap of simulate, on the JAX path: the native kernel takes the
    # batch in one call, and no chunk edge would be crossed.
    base = u.paper_scenario(t_final=0.3)
    offsets = jnp.array([12.0, 15.0, 20.0, 30.0, 40.0])
    run = lambda k: u.simulate(base.replace(Kd=u.sinusoid(10.0, np.pi / 2, k)))  # noqa: E731
    with H.batch_chunk(2), H.on_the_jax_path():
        traced = jax.jit(jax.vmap(run)).trace(offsets)
    assert _ran_in_chunks(traced, 3, 2)
    batched = traced.lower().compile()(offsets)
    assert batched.x.shape[0] == 5 and batched.diverged.shape == (5,)
    for i in range(5):
        np.testing.assert_allclose(batched.x[i], run(float(offsets[i])).x, atol=1e-12)
    assert np.abs(np.asarray(batched.x[0] - batched.x[4])).max() > 1e-4  # members differ


def _cost(p, t_final=2.5):
    """A tracking + force cost of K_d amplitude, K_d frequency, C_d amplitude."""
    s = u.paper_scenario(
        Kd=u.sinusoid(p[0], p[1], 20.0), Cd=u.sinusoid(p[2], np.pi / 2, 1.0), t_final=t_final
    )
    tr = u.simulate(s)
    return 1e4 * jnp.mean(tr.e**2) + 0.1 * jnp.mean(tr.f**2)


def test_gradients_match_central_finite_differences():
    # jax.grad goes through the rollout's jvp rule: three perturbed scalars,
    # so Jacobian columns by forward mode, transposed.
    p = jnp.array([10.0, np.pi / 2, 0.5])
    cost = jax.jit(_cost)
    h = 1e-5
    fd = np.array([(cost(p + h * e) - cost(p - h * e)) / (2 * h) for e in np.eye(3)])
    rev = np.asarray(jax.jit(jax.grad(_cost))(p))
    assert np.all(np.abs(fd) > 1e-5)  # every parameter matters to the cost
    np.testing.assert_allclose(rev, fd, rtol=1e-4)
    # Forward mode (jax.jacfwd) is checked against the same differences by
    # tests/test_gradient.py, through forward_gradient.


def _vector_leaf_cost(mx0, k, t_final=0.3):
    """A cost of the per-axis nominal inertia M_x0 (2,) and K_d's offset,
    from x(0) off the reference near the wall, so that both axes move."""
    s = u.paper_scenario(Mx0=mx0, Kd=u.sinusoid(10.0, np.pi / 2, k), t_final=t_final, x0=jnp.array([1.1, 1.0]))
    tr = u.simulate(s)
    return jnp.sum(tr.x[-1] ** 2) + 1e-2 * jnp.max(jnp.abs(tr.f[:, 0]))


def test_the_gradient_with_respect_to_a_vector_leaf_matches_central_differences():
    """jax.grad through the jvp rule with a (2,) leaf before a scalar one:
    three Jacobian columns, each seeded with its own unit direction, the
    vector's two entries first. Measured: within 3e-6 of the differences
    (h = 1e-5, relative), and the three derivatives differ by up to 80x."""
    mx0, k = jnp.array([0.15, 0.2]), 20.0
    g_mx0, g_k = jax.jit(jax.grad(_vector_leaf_cost, argnums=(0, 1)))(mx0, k)
    assert g_mx0.shape == (2,)
    cost = jax.jit(_vector_leaf_cost)
    h = 1e-5
    fd_mx0 = np.array([(cost(mx0 + h * e, k) - cost(mx0 - h * e, k)) / (2 * h) for e in np.eye(2)])
    fd_k = (cost(mx0, k + h) - cost(mx0, k - h)) / (2 * h)
    assert np.all(np.abs(fd_mx0) > 1e-5) and abs(fd_k) > 1e-5  # every entry matters
    np.testing.assert_allclose(np.asarray(g_mx0), fd_mx0, rtol=1e-4)
    np.testing.assert_allclose(float(g_k), fd_k, rtol=1e-4)


def test_beyond_its_forward_columns_the_jvp_rule_takes_the_scans_jvp():
    """The quick version of the test below: 17 perturbed scalars (the arm's
    10, the wall's 5 and M_x0's 2), one more than FORWARD_COLUMNS, over 50 ms,
    so the rule returns the JAX path's own jvp; it must match differences
    (measured: within 4e-8, relative, at h = 1e-5)."""
    base = u.paper_scenario(t_final=0.05, x0=jnp.array([1.1, 1.0]))
    leaves = (base.arm, base.wall, base.Mx0)

    def end(arm, wall, mx0):
        return u.simulate(base.replace(arm=arm, wall=wall, Mx0=mx0)).x[-1]

    assert sum(np.size(v) for v in jax.tree_util.tree_leaves(leaves)) == H.FORWARD_COLUMNS + 1
    tangent = _jvp_matches_differences(end, leaves, h=1e-5, floor=1e-3, rtol=1e-6)
    # And it is that jvp, bit for bit: the forward columns' own agrees with
    # it to rounding only (measured: 4e-18 and 7e-18 m apart, of 4e-3 m).
    np.testing.assert_array_equal(tangent, _scan_jvp(base, ("arm", "wall", "Mx0"), leaves))


def _jvp_matches_differences(end, leaves, h: float, floor: float, rtol: float):
    """``jax.jvp`` of ``end(*leaves)`` along 1 % of every leaf (zeros stay
    zero) against central differences of step ``h``; ``floor``: the least
    |difference| that makes the comparison mean something. Returns the
    tangent."""
    direction = jax.tree_util.tree_map(lambda v: 0.01 * v, leaves)
    _, tangent = jax.jit(lambda p, t: jax.jvp(end, p, t))(leaves, direction)
    shift = lambda c: jax.tree_util.tree_map(lambda v, d: v + c * d, leaves, direction)  # noqa: E731
    fd = (end(*shift(h)) - end(*shift(-h))) / (2 * h)
    assert np.abs(np.asarray(fd)).min() > floor
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(fd), rtol=rtol)
    return np.asarray(tangent)


def _scan_jvp(base, names, leaves):
    """The tangent of x[-1] by the jvp rule's fallback, built by hand:
    ``jax.jvp`` of the JAX path's scan (``H.jax_path_rollout``, without the
    rollout's rules), the fields ``names`` of ``base`` set to ``leaves`` and
    moved along 1 % of themselves, every other leaf's tangent a dense zero."""
    direction = jax.tree_util.tree_map(lambda v: 0.01 * v, leaves)

    def run(p, t):
        s = base.replace(**dict(zip(names, p)))
        ds = jax.tree_util.tree_map(jnp.zeros_like, base).replace(**dict(zip(names, t)))
        return jax.jvp(H.jax_path_rollout, (s,), (ds,))[1].x[-1]

    return np.asarray(jax.jit(run)(leaves, direction))


@pytest.mark.slow
def test_the_jvp_rule_beyond_its_forward_columns_is_the_scans_own_jvp():
    """With more than FORWARD_COLUMNS perturbed scalars (here the whole arm
    and wall, 15, and the circle's 4), the rule returns the scan's jvp,
    which jax.grad transposes into reverse mode: it must match differences."""

    base = u.paper_scenario(t_final=0.3, x0=jnp.array([1.1, 1.0]))
    leaves = (base.arm, base.wall, base.reference)

    def end(arm, wall, reference):
        return u.simulate(base.replace(arm=arm, wall=wall, reference=reference)).x[-1]

    k = sum(np.size(v) for v in jax.tree_util.tree_leaves(leaves))
    assert k > H.FORWARD_COLUMNS
    tangent = _jvp_matches_differences(end, leaves, h=1e-6, floor=1e-4, rtol=1e-5)
    np.testing.assert_array_equal(tangent, _scan_jvp(base, ("arm", "wall", "reference"), leaves))


def _end_cost(k, a, t_final=0.3):
    s = u.paper_scenario(Kd=u.sinusoid(a, np.pi / 2, k), t_final=t_final, x0=jnp.array([1.1, 1.0]))
    tr = u.simulate(s)
    return jnp.sum(tr.x[-1] ** 2) + 1e-2 * jnp.max(jnp.abs(tr.f[:, 0]))


# One compiled gradient, shared by the next two tests (a compile costs more
# than either test's arithmetic).
_end_grad = jax.jit(jax.grad(_end_cost, argnums=(0, 1)))


@pytest.mark.slow
def test_vmap_and_grad_compose_either_way_and_match_a_loop():
    ks, amps = jnp.array([15.0, 20.0, 30.0]), jnp.array([5.0, 10.0, 12.0])
    loop = np.array([_end_grad(k, a) for k, a in zip(ks, amps)])
    vmap_of_grad = np.asarray(jax.vmap(jax.grad(_end_cost, argnums=(0, 1)))(ks, amps)).T
    grad_of_vmap = np.asarray(jax.grad(lambda k, a: jnp.sum(jax.vmap(_end_cost)(k, a)),
                                       argnums=(0, 1))(ks, amps)).T
    assert np.abs(loop).min() > 1e-8 and np.ptp(loop[:, 0]) > 1e-8  # members differ
    np.testing.assert_allclose(vmap_of_grad, loop, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(grad_of_vmap, loop, rtol=1e-9, atol=1e-14)


@pytest.mark.slow  # a second-order program: about 35 s of tracing and compiling
def test_second_derivatives_match_differences_of_the_gradient():
    k, a = jnp.array([20.0, 10.0])  # typed as the loop's arguments, so no new compile
    h = 1e-4
    fd = (_end_grad(k, a + h)[1] - _end_grad(k, a - h)[1]) / (2 * h)
    assert abs(fd) > 1e-9
    # Forward over reverse, as jax.hessian composes them: the jvp of the
    # rule's transposed Jacobian columns, i.e. forward mode through the
    # columns' own batch. Taken over the compiled gradient, whose program is
    # already traced: jax.hessian of _end_cost gives the same number
    # (measured: 8e-15 apart, relative) but traces the rollout again (20 s, not 12).
    hessian = jax.jit(jax.jacfwd(lambda a_: _end_grad(k, a_)[1]))(a)
    np.testing.assert_allclose(float(hessian), float(fd), rtol=1e-4)


@pytest.mark.slow
def test_float32_rollout_and_its_error(paper):
    s, _ = paper
    short = s.replace(t_final=4.0)
    tr64 = u.simulate(short)
    tr32 = u.simulate(short.astype(jnp.float32))
    assert tr32.x.dtype == jnp.float32 and tr32.F.dtype == jnp.float32
    err = np.abs(np.asarray(tr32.x, dtype=float) - np.asarray(tr64.x)).max()
    assert not bool(tr32.diverged)
    assert err < 1e-4  # measured: see docs/performance.md, Precision


_X64_CODE = "import udejax, jax.numpy as jnp; print(jnp.zeros(1).dtype)"


def test_import_respects_jax_enable_x64_environment():
    for dtype, env in (("float32", {"JAX_ENABLE_X64": "0"}), ("float64", {})):
        out = subprocess.run([sys.executable, "-c", _X64_CODE], capture_output=True, text=True, timeout=120,
                             env=dict(env, JAX_PLATFORMS="cpu", PATH=""))
        assert out.stdout.strip() == dtype, out.stderr


def test_divergence_is_flagged_not_silent():
    s = u.paper_scenario(dt=0.04, record_every=1, t_final=2.0)  # 7x the stable step
    with pytest.warns(RuntimeWarning, match="diverged"):
        tr = u.simulate(s, check=False)
    assert bool(tr.diverged)
    x = np.asarray(tr.x)
    bad = np.isnan(x[:, 0])
    assert bad.any() and bad[-1]
    first = np.argmax(bad)
    assert np.all(bad[first:])  # NaN from the divergence on, never finite garbage
    assert np.all(np.isfinite(x[:first]))


def test_one_diverging_member_does_not_sink_a_batch():
    base = u.paper_scenario(t_final=1.0)
    Ts = jnp.array([0.01, 1e-7, 0.02])  # 1e-7 s is far too fast for dt = 1e-4 s
    trs = jax.vmap(lambda T: u.simulate(base.replace(filter=u.first_order(T))))(Ts)
    np.testing.assert_array_equal(trs.diverged, [False, True, False])
    assert np.isfinite(np.asarray(trs.x[0])).all() and np.isfinite(np.asarray(trs.x[2])).all()


def test_second_call_does_not_recompile():

    s = u.paper_scenario(t_final=0.5)
    u.simulate(s)
    size = H.compiled_rollout._cache_size()
    u.simulate(s.replace(Kd=u.sinusoid(5.0, 1.0, 12.0), wall=s.wall.replace(stiffness=500.0)))
    assert H.compiled_rollout._cache_size() == size
