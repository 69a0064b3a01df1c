"""simulate_batch's checks: done for the batch at once, they must agree with
checking each member alone (bounds, the member named, its message)."""

import jax.numpy as jnp
import numpy as np
import pytest

import udejax as u
from udejax import _testing as H

T = 0.01  # horizon [s]: the checks' cost does not grow with it


def _base(**overrides):
    return u.paper_scenario(t_final=T, **overrides)


def _single_error(s) -> str | None:
    """What checking ``s`` alone raises (None if it passes)."""
    try:
        u.check_scenario(s)
        u.check_step_size(s)
    except ValueError as err:
        return str(err)
    return None


def _batch_error(members) -> str:
    with pytest.raises(ValueError) as err:
        u.simulate_batch(members)
    return str(err.value)


# ------------------------------------------------------------- RK4 limits


def test_rk4_limits_reach_the_min_radius_in_every_decaying_direction():
    theta = np.linspace(0.5 * np.pi, 1.5 * np.pi, 200_001)[1:-1]
    for scale in (1e-3, 1.0, 3e5):
        radius = scale * H.rk4_ray_limits(scale * np.exp(1j * theta))
        assert radius.min() >= H.RK4_MIN_RADIUS
        assert radius.min() < 1.01 * H.RK4_MIN_RADIUS  # and not far below
    # The real axis: RK4's interval of absolute stability, [-2.785, 0].
    np.testing.assert_allclose(H.rk4_ray_limits(np.array([-1.0 + 0j])), 2.785294, atol=1e-6)


def test_fastest_modes_drop_only_eigenvalues_that_cannot_set_the_limit():
    rng = np.random.default_rng(3)
    jacs = rng.normal(size=(10, 10, 5, 5)) * np.array([1.0, 10.0, 1e3, 1e-2] + [1.0] * 6)[:, None, None, None]
    jacs[4] = -np.eye(5)  # one eigenvalue, repeated: ties keep the first
    jacs[5] = np.eye(5)  # nothing decays
    # Nearly the same Jacobian at every instant, as over a horizon: brackets
    # overlap for many rounds.
    for b, spread in zip(range(6, 10), (1e-3, 1e-6, 1e-9, 1e-12)):
        jacs[b] = jacs[b, :1] * (1 + spread * rng.normal(size=(10, 5, 5)))
    _check_fastest_modes(jacs)
    # Modes in different directions whose limits nearly tie: which bracket
    # tops out lower in an early round says little about the final limits.
    a = rng.uniform(1.0, 1e3, size=200)
    b = a * 2.6156 / 2.7853 * (1 + rng.uniform(-1e-3, 1e-3, size=200))
    w = b * np.exp(1.318j * np.pi)
    blocks = np.zeros((200, 1, 3, 3))
    blocks[:, 0, 0, 0] = -a
    blocks[:, 0, 1, 1] = blocks[:, 0, 2, 2] = w.real
    blocks[:, 0, 1, 2], blocks[:, 0, 2, 1] = -w.imag, w.imag
    _check_fastest_modes(blocks)


def _check_fastest_modes(jacs):
    limit, lam = H.fastest_modes(jacs)
    for b in range(jacs.shape[0]):
        lams = np.linalg.eigvals(jacs[b]).reshape(-1)
        decaying = lams[lams.real < -1e-9]
        if decaying.size == 0:
            assert limit[b] == np.inf and np.isnan(lam[b])
            continue
        every = H.rk4_ray_limits(decaying)
        assert limit[b] == every.min()
        assert lam[b] == decaying[np.argmin(every)]


def test_spectral_radius_bound_holds_and_is_close():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(200, 6, 6)) * rng.uniform(1e-3, 1e4, size=(200, 6, 1))
    bound = H.spectral_radius_bound(np.abs(J))
    rho = np.abs(np.linalg.eigvals(J)).max(axis=-1)
    rho_abs = np.abs(np.linalg.eigvals(np.abs(J))).max(axis=-1)
    assert np.all(rho <= bound) and np.all(bound <= 1.2 * rho_abs)
    zero, nan = np.zeros((1, 6, 6)), np.full((1, 6, 6), np.nan)
    assert H.spectral_radius_bound(zero)[0] == 0.0
    assert np.isnan(H.spectral_radius_bound(nan)[0])


# ------------------------------------------------------------- step sizes


@pytest.mark.parametrize("kind", ["full", "output_sampled"])
def test_the_linearisation_reads_no_horizon_step_or_stride(kind):
    """The step check compiles its linearisation once per structure, with
    t_final, dt and record_every set to fixed values (``without_horizon``).
    That is right only while the closed loop reads none of them: the
    Jacobians must be the same to the bit with the real ones."""
    s = u.paper_scenario(t_final=0.5, dt=5e-5, record_every=4)
    if kind == "output_sampled":
        s = s.replace(feedback="output", filter=u.butterworth(0.01), start="rest",
                      sampling=u.controller.sampled_control(period=1e-3, delay=1e-3))
    ts = jnp.linspace(0.0, s.t_final, 3)
    real = np.asarray(H.linearised_modes(s, ts))
    assert np.abs(real).max() > 1.0  # not trivially zero
    np.testing.assert_array_equal(np.asarray(H.linearised_modes(H.without_horizon(s), ts)), real)


def test_batched_bounds_equal_each_members_check_step_size():
    base = _base()
    members = [base.replace(Kd=base.Kd.replace(offset=base.Kd.offset + dk), filter=u.first_order(t))
               for dk, t in ((0.0, 0.01), (40.0, 0.01), (0.0, 0.002), (10.0, 0.05))]
    batch, batched = u.batch.share_scenarios(members)
    bound, lam = H.step_size_bounds(batch, batched)
    single = np.array([u.check_step_size(s) for s in members])
    np.testing.assert_allclose(bound, single, rtol=1e-12)
    assert len(set(np.round(single, 12))) == len(members)  # the members do differ
    assert np.all(lam.real < 0)


def test_the_batched_step_check_fails_where_the_single_one_does():
    # Walls of very different stiffness: at these steps the batch clears the
    # soft-wall members by their spectral radius and checks the others'
    # eigenvalues; it must name the member that check_step_size refuses.
    base = _base()
    walls = (1000.0, 1e5, 1000.0, 1e6)
    bounds = [u.check_step_size(base.replace(wall=u.paper_wall(stiffness=k))) for k in walls]
    assert bounds[3] < bounds[1] < bounds[0]
    for dt, expect in ((1.001 * bounds[3], 3), (1.001 * bounds[1], 1)):
        members = [base.replace(wall=u.paper_wall(stiffness=k), dt=float(dt), t_final=10 * float(dt),
                                record_every=1) for k in walls]
        assert [_single_error(s) is not None for s in members[:expect + 1]] == [False] * expect + [True]
        batch, batched = u.batch.share_scenarios(members)
        rho = H.spectral_radius_bound(H.member_modes(batch, batched)[1])
        assert dt * rho[0] <= 0.8 * H.RK4_MIN_RADIUS < dt * rho[expect]
        found = H.first_step_size_failure(batch, batched)
        assert found[0] == expect and str(found[1]) == _single_error(members[expect])


# ------------------------------------------------------------ bad members

def _stiff(s):
    return s.replace(wall=u.paper_wall(stiffness=1e7))  # needs dt < 1e-4 s


def _fast_filter(s):
    return s.replace(filter=u.first_order(1e-5))  # likewise


BAD = {
    "negative mass": lambda s: s.replace(arm=u.table1_arm(m1=-2.0)),
    "schedule below zero": lambda s: s.replace(Kd=s.Kd.replace(offset=s.Kd.offset - 15.0)),
    "stiff wall": _stiff,
    "fast filter": _fast_filter,
    "reference out of reach": lambda s: s.replace(reference=u.circle(center=(2.0, 1.0))),
    "unstable filter": lambda s: s.replace(filter=s.filter.replace(den=s.filter.den * np.array([1.0, -1.0]))),
    "nominal inertia": lambda s: s.replace(Mx0=np.array([0.15, -0.1])),
    "wall damping below zero": lambda s: s.replace(wall=s.wall.replace(damping=-1.0)),
}


@pytest.mark.parametrize("name", list(BAD))
def test_one_bad_member_in_the_middle_is_named_with_its_own_error(name):
    base = _base()
    members = [base.replace(Kd=base.Kd.replace(offset=base.Kd.offset + k)) for k in range(5)]
    members[2] = BAD[name](members[2])
    alone = _single_error(members[2])
    assert alone is not None
    assert _batch_error(members) == f"scenario 2: {alone}"


def test_bad_sampled_data_and_computed_torque_members_are_named():
    sampled = _base(sampling=u.controller.sampled_control(period=1e-3))
    members = [sampled.replace(filter=u.first_order(t)) for t in (0.01, 0.02, 1e-4, 0.03)]
    # 2π/period is below this filter's bandwidth: the sampling check comes
    # before the step size, which the filter fails too.
    alone = _single_error(members[2])
    assert "Scenario.sampling.period" in alone
    assert _batch_error(members) == f"scenario 2: {alone}"
    noisy = [sampled.replace(sampling=u.controller.sampled_control(noise_x=v)) for v in (0.0, 1e-3, -1e-3)]
    assert _batch_error(noisy) == f"scenario 2: {_single_error(noisy[2])}"
    ct = _base(controller="computed_torque")
    members = [ct.replace(model=u.table1_arm(m2=m)) for m in (0.85, 0.9, 0.8, -0.5)]
    assert _batch_error(members) == f"scenario 3: {_single_error(members[3])}"


def test_a_bad_tau_d_in_one_member_is_named_with_its_own_error():
    """Output feedback's τ_d must be > 0. The members differ in τ_d alone, so
    the batch must check τ_d per member: checked once for all, member 0's
    good value would stand for member 2's."""
    out = _base(feedback="output", filter=u.butterworth(0.01))
    members = [out.replace(tau_d=t) for t in (1e-4, 2e-4, -1e-4, 3e-4)]
    for s in members[:2] + members[3:]:
        u.check_scenario(s)
    alone = _single_error(members[2])
    assert "Scenario.tau_d" in alone
    assert _batch_error(members) == f"scenario 2: {alone}"


@pytest.mark.slow
def test_a_rest_start_with_an_unstable_controller_mode_is_named():
    rest = _base(start="rest")
    # D - N = s² + 2 s + (2 - c): an unstable controller mode for c > 2.
    members = [rest.replace(filter=u.rational([1.0, c], [1.0, 3.0, 2.0])) for c in (1.0, 1.5, 3.0, 1.2)]
    alone = _single_error(members[2])
    assert alone.startswith("Scenario.start")
    assert _batch_error(members) == f"scenario 2: {alone}"


def test_two_bad_members_name_the_first():
    base = _base()
    members = [base.replace(Kd=base.Kd.replace(offset=base.Kd.offset + k)) for k in range(5)]
    mass, stiff = BAD["negative mass"], _stiff
    for first, second in ((mass, stiff), (stiff, mass), (mass, mass)):
        bad = list(members)
        bad[1], bad[3] = first(bad[1]), second(bad[3])
        assert _batch_error(bad) == f"scenario 1: {_single_error(bad[1])}"
    # A member that fails two checks reports the first, as alone.
    both = list(members)
    both[3] = BAD["schedule below zero"](mass(both[3]))
    assert "Scenario.arm.m1" in _single_error(both[3])
    assert _batch_error(both) == f"scenario 3: {_single_error(both[3])}"


def test_members_that_share_every_leaf_are_checked_as_one():
    bad = _stiff(_base())
    assert _batch_error([bad, bad]) == f"scenario 0: {_single_error(bad)}"
    assert _batch_error([bad]) == f"scenario 0: {_single_error(bad)}"
