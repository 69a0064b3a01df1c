"""udejax against an independent NumPy/SciPy reference (tests/reference_model.py).

The reference is built from the paper and docs/model.md alone, from its own
constants; udejax is used only through its public API (paper_scenario,
simulate, the filter and schedule constructors). The scenario's fields are
checked against the reference's constants, so both sides simulate the same
closed loop, and the trajectories are compared sample by sample.

The reference integrates with tight tolerances and locates every contact
switch (event on min(delta, k_w delta + b_w x1')), so it is not limited by the
wall law's kinks. udejax steps RK4 at a fixed dt and splits each step at the
switches it locates inside it.

The chattering contact phase of Butterworth T1 = 1e-3 checks that the
switches are located: there a step through the kink would cost 1e-4 m.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_model as R

import udejax as u
from udejax import _testing as H

T_SHORT = 3.0  # one horizon for all short runs, so that udejax compiles once per structure


def _check_scenario_matches_reference(s, loop):
    """The udejax scenario is the closed loop the reference simulates."""
    for k, v in loop.arm.items():
        assert float(getattr(s.arm, k)) == pytest.approx(v, rel=1e-15), k
    for k, v in loop.wall.items():
        assert float(getattr(s.wall, k)) == pytest.approx(v, rel=1e-15), k
    np.testing.assert_allclose(np.asarray(s.reference.center), loop.circle["center"], rtol=1e-15)
    assert float(s.reference.radius) == pytest.approx(loop.circle["radius"], rel=1e-15)
    assert float(s.reference.frequency) == pytest.approx(loop.circle["frequency"], rel=1e-15)
    np.testing.assert_allclose(np.asarray(s.Mx0), loop.Mx0, rtol=1e-15)
    num, den = loop.filter
    np.testing.assert_allclose(np.asarray(s.filter.num), num, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(s.filter.den), den, rtol=1e-15)
    for name in ("Md", "Cd", "Kd"):
        for t in (0.0, 0.37, 1.6, 2.9, 11.3):
            np.testing.assert_allclose(
                np.broadcast_to(np.asarray(getattr(s, name)(t)), (2,)), getattr(loop, name)(t), rtol=1e-13
            )
    np.testing.assert_allclose(np.asarray(s.q0), loop.q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s.qdot0), loop.qdot0, rtol=0, atol=0)
    assert s.feedback == loop.feedback
    if loop.feedback == "output":
        assert float(s.tau_d) == pytest.approx(loop.tau_d, rel=1e-15)


def _run(s, loop, t_max=None, rollout=u.simulate, **ivp):
    """udejax trajectory (as numpy) and the reference at udejax's sample times up to t_max."""
    _check_scenario_matches_reference(s, loop)
    tr = rollout(s)
    assert not bool(tr.diverged)
    ud = {k: np.asarray(getattr(tr, k)) for k in ("t", "q", "qdot", "x", "xdot", "xd", "e", "f", "F", "tau")}
    n = s.record_every * s.dt
    np.testing.assert_allclose(ud["t"], np.arange(ud["t"].size) * n, rtol=0, atol=1e-12)
    assert ud["t"][-1] == pytest.approx(s.t_final, abs=1e-12)
    keep = ud["t"] <= (t_max if t_max is not None else np.inf) + 1e-12
    ud = {k: v[keep] for k, v in ud.items()}
    ref = loop.simulate(ud["t"], **ivp)
    return ud, ref


def _maxdiff(ud, ref, key, mask=None):
    d = np.abs(ud[key] - ref[key])
    if mask is not None:
        d = d[mask]
    return float(d.max()) if d.size else 0.0


def _check_recorded_consistency(ud, loop):
    """udejax's recorded x, xdot, f, tau are the model's functions of its q, qdot, F."""
    for i in range(0, ud["t"].size, 7):
        q, qdot = ud["q"][i], ud["qdot"][i]
        x = R.forward_kinematics(q, loop.arm)
        J = R.jacobian(q, loop.arm)
        np.testing.assert_allclose(ud["x"][i], x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ud["xdot"][i], J @ qdot, rtol=0, atol=1e-11)
        np.testing.assert_allclose(ud["f"][i], loop.wall_force_switch_free(x, J @ qdot), rtol=0, atol=1e-9)
        np.testing.assert_allclose(ud["tau"][i], J.T @ ud["F"][i], rtol=1e-12, atol=1e-9)
        xd, _, _ = loop.reference(ud["t"][i])
        np.testing.assert_allclose(ud["xd"][i], xd, rtol=0, atol=1e-14)


def _report(name, ud, ref):
    print(
        f"\n[{name}] samples={ud['t'].size} switches={len(ref['switches'])} nfev={ref['nfev']}"
        f"\n  max|dx|={_maxdiff(ud, ref, 'x'):.3e} m  max|dxdot|={_maxdiff(ud, ref, 'xdot'):.3e} m/s"
        f"\n  max|df|={_maxdiff(ud, ref, 'f'):.3e} N  max|dF|={_maxdiff(ud, ref, 'F'):.3e} N"
        f" (max|F|={np.abs(ref['F']).max():.3e} N)"
        f"\n  before first contact: max|dx|={_maxdiff(ud, ref, 'x', _before_contact(ud, ref)):.3e}"
        f" max|dF|={_maxdiff(ud, ref, 'F', _before_contact(ud, ref)):.3e}"
    )


def _before_contact(ud, ref):
    """Samples before the first contact switch (all of them if there is none)."""
    if not ref["switches"]:
        return np.ones(ud["t"].size, dtype=bool)
    return ud["t"] < ref["switches"][0][0]


def _assert_agreement(ud, ref, x, f, F_rel, pre_x=None, pre_F_rel=None):
    """max |Δx| < x [m], max |Δf| < f [N] and max |ΔF| < F_rel max|F| over
    the run; before the first contact switch, where the loop is smooth,
    |Δx| < pre_x and |ΔF| < pre_F_rel max|F| (where given).

    Each test sets these to about 10× what it measured, so that an error in
    the physics shows: both sides locate every switch (udejax inside its
    step, on RK4's dense output; _engine/events.py), and what is left is
    RK4's own error at dt = 1e-4 s.
    """
    pre = _before_contact(ud, ref)
    Fmax = np.abs(ref["F"]).max()
    assert _maxdiff(ud, ref, "x") < x, _maxdiff(ud, ref, "x")
    assert _maxdiff(ud, ref, "f") < f, _maxdiff(ud, ref, "f")
    assert _maxdiff(ud, ref, "F") < F_rel * Fmax, _maxdiff(ud, ref, "F") / Fmax
    if pre_x is not None:
        assert _maxdiff(ud, ref, "x", pre) < pre_x, _maxdiff(ud, ref, "x", pre)
    if pre_F_rel is not None:
        assert _maxdiff(ud, ref, "F", pre) < pre_F_rel * Fmax, _maxdiff(ud, ref, "F", pre) / Fmax


def _first_contact(t, x, x_w):
    inside = x[:, 0] > x_w
    assert inside.any()
    return float(t[np.argmax(inside)])


def _first_contacts(ud, ref, loop):
    """First sample inside the wall [s]: (udejax, reference)."""
    return tuple(_first_contact(d["t"], d["x"], loop.wall["position"]) for d in (ud, ref))


def _from_iv_d_start(filt, ref_filter, **overrides):
    """A 3 s udejax scenario and the reference loop, both from Section IV-D's
    x(0) = (0.9, 0.6) on the elbow branch of the paper's q(0)."""
    x0 = (0.9, 0.6)
    s = u.paper_scenario(t_final=T_SHORT, filter=filt, x0=x0, **overrides)
    q0 = R.inverse_kinematics(x0, elbow_sign=-1.0)
    return s, R.ReferenceLoop(filter=ref_filter, q0=tuple(q0))


# --------------------------------------------------------------------------


def test_reference_model_self_checks():
    """The reference's own blocks and plant behave as derived by hand."""
    # first order: H1 = 1 + 1/(Ts), H2 = 1/T (a pure gain) after cancelling s
    b = R.ude_blocks(*R.first_order(0.01))
    assert b["H1"].order == 1 and b["H1"].D == 1.0
    assert b["H2"].order == 0 and b["H2"].D == pytest.approx(100.0)
    # Butterworth: H2 = 1/(T1^2 s + sqrt2 T1); H4 = s/(T1^2 s + sqrt2 T1) has direct term 1/T1^2;
    # H3r = D/((T1^2 s + sqrt2 T1)(tau_d s + 1)) has direct term 1/tau_d
    T1, tau_d = 0.01, 1e-4
    b = R.ude_blocks(*R.butterworth(T1), tau_d=tau_d)
    assert [b[k].order for k in ("H1", "H2", "H3r", "H4")] == [2, 1, 2, 1]
    assert b["H4"].D == pytest.approx(1 / T1**2) and b["H3r"].D == pytest.approx(1 / tau_d)
    for k, blk in b.items():  # frequency responses of the realizations match the rational functions
        for w in (0.3, 10.0, 700.0):
            sj = 1j * w
            G = 1.0 / ((T1 * sj) ** 2 + math.sqrt(2) * T1 * sj + 1.0)
            want = {"H1": 1 / (1 - G), "H2": sj * G / (1 - G),
                    "H3r": sj / (1 - G) / (tau_d * sj + 1), "H4": sj**2 * G / (1 - G)}[k]
            got = blk.C @ np.linalg.solve(sj * np.eye(blk.order) - blk.A, blk.B) + blk.D
            assert got == pytest.approx(want, rel=1e-10), k
    # paper pose, and the fast right-hand side equals the plain one
    np.testing.assert_allclose(R.forward_kinematics(R.Q0), [0.8, 1.0], atol=1e-15)
    rng = np.random.default_rng(0)
    # (33) as printed: D - N = s^2 - 0.033, no power of s to cancel, order 2 each
    b = R.ude_blocks(*R.internal_model(10.0))
    assert b["H1"].order == 2 and b["H2"].order == 2
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(b["H1"].A).real), [-0.18055, 0.18055], atol=1e-5)
    for w in (0.3, 10.0, 700.0):
        sj = 1j * w
        G = (10.0 * sj + 2.5) / (sj**2 + 10.0 * sj + 0.25 * math.pi**2)
        for k, want in (("H1", 1 / (1 - G)), ("H2", sj * G / (1 - G))):
            blk = b[k]
            got = blk.C @ np.linalg.solve(sj * np.eye(blk.order) - blk.A, blk.B) + blk.D
            assert got == pytest.approx(want, rel=1e-10), k
    for loop in (R.ReferenceLoop(), R.ReferenceLoop(filter=R.butterworth(0.01), feedback="output")):
        for mode in (False, True):
            st = rng.normal(size=loop.initial_state().size)
            a, b_ = loop.rhs(0.7, st, mode), loop.rhs_slow(0.7, st, mode)
            np.testing.assert_allclose(a, b_, rtol=1e-11, atol=1e-9 * np.abs(b_).max())


def _random_states(rng, n):
    """n joint states (q, q̇) spread over the workspace, about half of them
    past a wall at x1 = 1.0 (the paper's arm reaches x1 = 1.8)."""
    q = np.stack([rng.uniform(-0.5, 1.5, n), rng.uniform(-2.5, -0.3, n)], axis=1)
    return q, rng.normal(scale=0.5, size=(n, 2))


@pytest.mark.parametrize("feedback", ["full", "output"])
def test_matrix_closed_loop_matches_the_reference_at_random_states(feedback):
    """The matrix path's closed_loop, which the trajectory tests reach only
    through the fast path, against the reference's right-hand side.

    With the controller's state at z = 0 the output y = D u and so q̈, F, f
    and τ do not depend on how either side realizes its blocks, so the two
    can be compared at any (t, q, q̇), in contact and out of it.
    """
    wall = dict(R.WALL, position=1.0, friction=0.2)
    if feedback == "full":
        s = u.paper_scenario(wall=u.paper_wall(position=1.0, friction=0.2))
        loop = R.ReferenceLoop(wall=wall)
    else:
        s = u.paper_scenario(wall=u.paper_wall(position=1.0, friction=0.2), feedback="output",
                             filter=u.butterworth(0.01))
        loop = R.ReferenceLoop(wall=wall, filter=R.butterworth(0.01), feedback="output")
    _check_scenario_matches_reference(s.replace(q0=jnp.asarray(loop.q0)), loop)
    blocks = u.controller.controller_blocks(s)
    rng = np.random.default_rng(3)
    q, qdot = _random_states(rng, 40)
    ts = rng.uniform(0.0, 16.0, 40)
    z = jnp.zeros((40, 2, blocks.A.shape[0]))

    @jax.jit
    @jax.vmap
    def matrix_form(t, q, qdot, z):
        ydot, out = u.controller.closed_loop(s, blocks, t, u.controller.State(q, qdot, z))
        return ydot.qdot, out

    qdd, out = matrix_form(ts, q, qdot, z)
    modes = []
    for i in range(40):
        x = R.forward_kinematics(q[i], loop.arm)
        J = R.jacobian(q[i], loop.arm)
        contact = loop.contact_switch(x[0], (J @ qdot[i])[0]) > 0
        modes.append(contact)
        state = np.concatenate([q[i], qdot[i], np.zeros(2 * loop.nz)])
        want_qdd = loop.rhs(ts[i], state, contact)[2:4]
        _, xdot, _, _, f, F, _, _ = loop.signals(ts[i], q[i], qdot[i], np.zeros((loop.nz, 2)), contact)
        np.testing.assert_allclose(np.asarray(out["x"][i]), x, rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(out["xdot"][i]), xdot, rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(out["f"][i]), f, rtol=1e-13, atol=1e-12)
        # F and q̈ reach 2e5 (full) and 5e6 (output feedback) at these
        # states, far from the reference; measured within 1.4e-15 (F) and
        # 2.1e-15 (q̈) of their size, f within 3.4e-13 N.
        np.testing.assert_allclose(np.asarray(out["F"][i]), F, rtol=0, atol=2e-14 * max(1.0, np.abs(F).max()))
        np.testing.assert_allclose(np.asarray(out["tau"][i]), J.T @ F, rtol=0,
                                   atol=2e-14 * max(1.0, np.abs(F).max()))
        np.testing.assert_allclose(np.asarray(qdd[i]), want_qdd, rtol=0,
                                   atol=2e-14 * max(1.0, np.abs(want_qdd).max()))
    assert 5 < sum(modes) < 35  # both contact modes are compared


def test_plant_functions_match_the_reference_at_random_states():
    """The arm's plant interface against the reference's kinematics and
    joint-space dynamics (1): M, and q̈ = M⁻¹ (τ - C q̇ - G)."""
    arm = u.table1_arm()
    rng = np.random.default_rng(4)
    q, qdot = _random_states(rng, 20)
    tau = rng.normal(scale=10.0, size=(20, 2))
    fk, jac, mass = jax.jit(jax.vmap(arm.forward_kinematics)), jax.jit(jax.vmap(arm.jacobian)), \
        jax.jit(jax.vmap(arm.mass_matrix))
    fd = jax.jit(jax.vmap(arm.forward_dynamics))
    got = [np.asarray(v) for v in (fk(q), jac(q), mass(q), fd(q, qdot, tau))]
    # measured: x and J equal to the bit, M within 4.0e-16 relative, q̈
    # within 6.5e-16 of its size
    for i in range(20):
        np.testing.assert_allclose(got[0][i], R.forward_kinematics(q[i]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(got[1][i], R.jacobian(q[i]), rtol=0, atol=1e-15)
        M = R.mass_matrix(q[i])
        np.testing.assert_allclose(got[2][i], M, rtol=4e-15, atol=0)
        _, _, _, cq1, cq2, g1, g2 = R._plant_terms(*q[i], *qdot[i], R.TABLE1)
        want = np.linalg.solve(M, tau[i] - np.array([cq1 + g1, cq2 + g2]))
        np.testing.assert_allclose(got[3][i], want, rtol=0, atol=7e-15 * max(1.0, np.abs(want).max()))


@pytest.mark.slow
def test_paper_scenario_matches_reference():
    """Section IV-B: first-order T = 0.01, schedules (29)-(31), 16 s, default start."""
    s = u.paper_scenario()
    loop = R.ReferenceLoop()  # the reference's own paper constants
    ud, ref = _run(s, loop)
    _report("paper 16 s", ud, ref)
    _check_recorded_consistency(ud, loop)

    # measured: dx 6.8e-12 m (2.0e-12 before contact), df 6.8e-9 N,
    # dF 9.0e-7 N = 9.9e-9 max|F| (4.2e-10 before contact)
    _assert_agreement(ud, ref, x=7e-11, f=7e-8, F_rel=1e-7, pre_x=2e-11, pre_F_rel=5e-9)
    # first contact near 1.6 s (x_d1 reaches 1.16 at t = 1.590 s), the same sample in both
    tc_u, tc_r = _first_contacts(ud, ref, loop)
    assert abs(tc_r - 1.6) < 0.02 and abs(tc_u - tc_r) <= 1.5e-3
    assert ref["switches"][0][0] == pytest.approx(1.5903, abs=1e-3)


@pytest.mark.parametrize("path", ["native", "jax_path"])
def test_butterworth_zero_start_matches_reference(path):
    """Butterworth (32), T1 = 0.01, zero start, from Section IV-D's x(0) = (0.9, 0.6),
    on both fast paths: the native kernel and the JAX path accelerators take."""
    s, loop = _from_iv_d_start(u.butterworth(0.01), R.butterworth(0.01), start="zero")
    ud, ref = _run(s, loop, rollout=u.simulate if path == "native" else jax.jit(H.jax_path_rollout))
    _report("butterworth T1=0.01, x0=(0.9,0.6), 3 s", ud, ref)
    _check_recorded_consistency(ud, loop)
    # F starts at ~1.2 kN: e(0) = (0.1, -0.4) enters H1's direct term.
    # measured: dx 7.8e-11 m, df 4.3e-9 N, dF 4.4e-6 N = 3.5e-9 max|F|
    _assert_agreement(ud, ref, x=8e-10, f=5e-8, F_rel=4e-8)


@pytest.mark.slow
def test_internal_model_filter_default_start_matches_reference():
    """Internal-model filter (33) as printed, T2 = 10, from Section IV-D's
    x(0) = (0.9, 0.6), with the default start: all controller states zero,
    as the reference starts every block. D - N = s^2 - 0.033 has a root at
    +0.18 1/s and none at 0, so the reference's blocks keep their full order;
    over 3 s that mode grows by e^0.54 and is harmless from zero. (A rest
    start would solve for its equilibrium and throw the arm into the wall
    within 11 ms; udejax refuses it.) 3 s covers first contact at ~1.59 s."""
    s, loop = _from_iv_d_start(u.internal_model(10.0), R.internal_model(10.0))
    assert s.start == "zero"
    assert loop.blocks["H1"].order == 2 and loop.blocks["H2"].order == 2  # nothing cancelled
    ud, ref = _run(s, loop)
    _report("internal model T2=10, x0=(0.9,0.6), 3 s", ud, ref)
    _check_recorded_consistency(ud, loop)
    # measured: dx 7.0e-11 m, df 1.8e-9 N, dF 3.2e-6 N = 2.6e-9 max|F|
    _assert_agreement(ud, ref, x=7e-10, f=2e-8, F_rel=3e-8)
    tc_u, tc_r = _first_contacts(ud, ref, loop)
    assert abs(tc_u - tc_r) <= 1.5e-3 and 1.55 < tc_r < 1.65
    peak_u, peak_r = np.abs(ud["f"][:, 0]).max(), np.abs(ref["f"][:, 0]).max()
    print(f"  first contact {tc_u:.4g} s (reference {tc_r:.4g} s, switch at "
          f"{ref['switches'][0][0]:.5g} s), peak |f1| {peak_u:.4g} N (reference {peak_r:.4g} N)")
    assert 0.5 < peak_r < 2.0 and abs(peak_u - peak_r) < 2e-3


def test_butterworth_fast_filter_noncontact_matches_reference():
    """Butterworth T1 = 1e-3 (Section IV-E's filter), zero start, up to just before contact.

    In contact this filter makes the arm chatter on the wall (dozens of
    switches in a second, x1' up to ~8 m/s; see the convergence test below).
    Before contact the loop is smooth and the two agree to round-off.
    """
    s = u.paper_scenario(t_final=T_SHORT, filter=u.butterworth(0.001), start="zero")
    loop = R.ReferenceLoop(filter=R.butterworth(0.001))
    ud, ref = _run(s, loop, t_max=1.55)
    _report("butterworth T1=0.001, 0-1.55 s", ud, ref)
    assert not ref["switches"]
    # measured: dx 3.4e-11 m, dF 3.0e-5 N = 6.4e-7 max|F| (F's direct term
    # 1/T1² amplifies the state's error)
    _assert_agreement(ud, ref, x=4e-10, f=1e-12, F_rel=7e-6)


@pytest.mark.slow
def test_output_feedback_matches_reference():
    """Output feedback (17) with H3/(tau_d s + 1), Butterworth T1 = 0.01, zero start.

    From the paper's x(0) = x_d(0), e(0) = 0, so H3r's direct term 1/tau_d sees
    nothing at t = 0, but H4's direct term 1/T1^2 on M_d x jumps: F(0) is about
    -(1.2, 1.5) kN, a transient that dies within ~10 ms. It is integrable (LSODA).
    """
    s = u.paper_scenario(t_final=T_SHORT, filter=u.butterworth(0.01), start="zero", feedback="output")
    loop = R.ReferenceLoop(filter=R.butterworth(0.01), feedback="output", tau_d=float(s.tau_d))
    ud, ref = _run(s, loop, t_max=2.0, method="LSODA", rtol=1e-9, atol=1e-11, max_step=2e-3)
    _report("output feedback T1=0.01, 0-2 s", ud, ref)
    _check_recorded_consistency(ud, loop)
    # the zero-start transient, in both
    Md0, T1 = loop.Md(0.0), 0.01
    F0 = -np.asarray(loop.Mx0) / Md0 * (Md0 * np.array([0.8, 1.0]) / T1**2)
    np.testing.assert_allclose(ref["F"][0], F0, rtol=1e-3)
    np.testing.assert_allclose(ud["F"][0], ref["F"][0], rtol=1e-9)
    # measured: dx 2.8e-10 m, df 1.1e-8 N, dF 8.6e-3 N = 5.7e-6 max|F| (the
    # zero-start transient of 1.5 kN, through H3r's direct term 1/tau_d)
    _assert_agreement(ud, ref, x=3e-9, f=1.1e-7, F_rel=6e-5)
    tc_u, tc_r = _first_contacts(ud, ref, loop)
    assert abs(tc_u - tc_r) <= 1.5e-3


@pytest.mark.slow
def test_butterworth_fast_filter_contact_converges_in_dt():
    """The chattering contact phase of T1 = 1e-3 (dozens of switches in 3 s).

    Stepping RK4 through the wall's kink left udejax 2.6e-4 m from the
    reference at dt = 1e-4 and 1.6e-4 m at 5e-5 (below first order). Split
    at each located switch (_events.py), the step keeps its order: measured
    2.4e-9 m and 1.7e-10 m.
    """
    loop = R.ReferenceLoop(filter=R.butterworth(0.001))
    s = u.paper_scenario(t_final=T_SHORT, filter=u.butterworth(0.001), start="zero")
    ud, ref = _run(s, loop)
    assert len(ref["switches"]) > 40
    errs = [_maxdiff(ud, ref, "x")]
    s = u.paper_scenario(t_final=T_SHORT, filter=u.butterworth(0.001), start="zero", dt=5e-5,
                         record_every=20)
    tr = u.simulate(s)
    np.testing.assert_allclose(np.asarray(tr.t), ref["t"], rtol=0, atol=1e-12)
    errs.append(float(np.abs(np.asarray(tr.x) - ref["x"]).max()))
    print(f"\n[T1=1e-3 contact] max|dx| at dt=1e-4: {errs[0]:.3e}, at dt=5e-5: {errs[1]:.3e}")
    assert errs[0] < 2e-8 and errs[1] < 1e-9
    assert errs[1] < errs[0] / 4  # at least second order between the two
