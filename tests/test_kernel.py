"""The fast path (the scalar kernel, batch-last sweeps, sharding) against the reference path.

``H.reference_rollout`` integrates ``closed_loop``: the loop as
controller/_law.py and plant/_arm.py state it, in vectors and matrices. Every rollout the
user gets goes through the scalar kernel instead; these tests hold the two together.
"""

import json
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

SCENARIOS = {
    # Through first contact (t = 1.59 s) and 0.4 s of sliding on the wall.
    "paper": dict(t_final=2.0),
    "butterworth_zero_start": dict(filter=u.butterworth(0.01), start="zero", x0=(0.9, 0.6),
                                   t_final=1.0),
    # From rest, so that the comparison covers the rest start too.
    "output_feedback": dict(filter=u.butterworth(0.01), feedback="output", start="rest",
                            t_final=1.0),
    "friction_and_axis_inertias": dict(
        wall=u.paper_wall(position=1.0, friction=0.3), Mx0=[0.15, 0.4], t_final=1.0
    ),
    # Plant uncertainty: a payload and joint friction, in contact from t ≈ 0.46 s.
    "payload_and_joint_friction": dict(
        arm=u.table1_arm(payload=0.8, friction=(0.3, 0.15)), wall=u.paper_wall(position=0.85),
        t_final=1.0,
    ),
    # The computed-torque baseline with a wrong model: Table I for
    # an arm that carries a payload and has joint friction.
    "computed_torque_wrong_model": dict(
        controller="computed_torque", arm=u.table1_arm(payload=0.8, friction=(0.3, 0.15)),
        wall=u.paper_wall(position=0.85), t_final=1.0,
    ),
}


# The two fast paths: the native kernel, as ``simulate`` takes it on a CPU,
# and the JAX path it is held to (test_native.py), the accelerators' path.
FAST_PATHS = {"native": u.simulate, "jax_path": jax.jit(H.jax_path_rollout)}


# The paper's scenario in the quick tier on both fast paths, the others with
# the slow tests on the native kernel (test_native.py ties the JAX path to
# it on each of their kinds).
@pytest.mark.parametrize("name, path", [("paper", "native"), ("paper", "jax_path")] + [
    pytest.param(n, "native", marks=pytest.mark.slow) for n in sorted(SCENARIOS) if n != "paper"])
def test_fast_path_matches_reference_path(name, path):
    s = u.paper_scenario(**SCENARIOS[name])
    fast, ref = FAST_PATHS[path](s), H.compiled_reference_rollout(s)
    assert not bool(fast.diverged) and not bool(ref.diverged)
    assert np.abs(np.asarray(fast.x - ref.x)).max() < 1e-9  # the bar the fast path is held to
    for field in ("q", "qdot", "xdot", "z", "xd", "e"):
        a, b = np.asarray(getattr(fast, field)), np.asarray(getattr(ref, field))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10, err_msg=field)
    # Forces carry the filter's 1/T gain, so compare them relative to their size.
    for field in ("f", "F", "tau"):
        a, b = np.asarray(getattr(fast, field)), np.asarray(getattr(ref, field))
        assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(b).max()), field
    if name != "butterworth_zero_start" and name != "output_feedback":
        assert np.abs(np.asarray(fast.f)).max() > 0.1  # the comparison includes contact


@pytest.mark.parametrize("arm, law", [
    (u.table1_arm(), {}),
    (u.table1_arm(payload=1.2, friction=(0.5, 0.2)), {}),
    (u.table1_arm(), dict(feedback="output", filter=u.butterworth(0.01))),
], ids=["table1", "payload_friction", "output_feedback"])
def test_rhs_matches_closed_loop_at_random_states(arm, law):
    s = u.paper_scenario(wall=u.paper_wall(position=1.0, friction=0.2), Mx0=[0.2, 0.3], arm=arm, **law)
    blocks = u.controller.controller_blocks(s)
    rng = np.random.default_rng(0)
    n = blocks.A.shape[0]
    for _ in range(20):
        t = rng.uniform(0, 16)
        y = u.controller.State(jnp.asarray(rng.uniform(-2, 2, 2)), jnp.asarray(rng.normal(size=2)),
                    jnp.asarray(rng.normal(size=(2, n))))
        want, out = u.controller.closed_loop(s, blocks, t, y)
        got, (x, xdot, f, F, tau) = H.kernel_rhs(s, t, y)
        np.testing.assert_allclose(got[2:4], want.qdot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[4:], np.asarray(want.z).reshape(-1), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(F, out["F"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(f, out["f"], rtol=1e-12, atol=1e-12)


def test_computed_torque_rhs_matches_closed_loop_at_random_states():
    arm = u.table1_arm(payload=0.6, friction=(0.2, 0.1))
    model = u.table1_arm(m2=1.1, l2=0.78, I1=0.4, friction=(0.05, 0.3))  # wrong in every way
    s = u.paper_scenario(controller="computed_torque", arm=arm, model=model,
                         wall=u.paper_wall(position=1.0, friction=0.2), Mx0=[0.2, 0.3])
    blocks = u.controller.controller_blocks(s)
    assert blocks.A.shape == (0, 0)
    rng = np.random.default_rng(2)
    for _ in range(20):
        t = rng.uniform(0, 16)
        q = jnp.asarray([rng.uniform(-2, 2), rng.uniform(0.3, 2.8) * rng.choice([-1, 1])])
        y = u.controller.State(q, jnp.asarray(rng.normal(size=2)), jnp.zeros((2, 0)))
        want, out = u.controller.closed_loop(s, blocks, t, y)
        got, (x, xdot, f, F, tau) = H.kernel_rhs(s, t, y)
        scale = max(1.0, float(np.abs(np.asarray(out["F"])).max()))
        np.testing.assert_allclose(F, out["F"], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(got[2:4], want.qdot, rtol=1e-11, atol=1e-11 * scale)


def test_shifted_sincos_is_exact_to_rounding_within_the_step_limit():
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.uniform(-10, 10, (2, 1000)))
    d = jnp.asarray(rng.uniform(-1, 1, (2, 1000)) * H.MAX_STEP_ANGLE)
    trig = (jnp.sin(q[0]), jnp.cos(q[0]), jnp.sin(q[1]), jnp.cos(q[1]))
    got = H.sincos_shift(trig, d[0], d[1])
    want = (jnp.sin(q[0] + d[0]), jnp.cos(q[0] + d[0]), jnp.sin(q[1] + d[1]), jnp.cos(q[1] + d[1]))
    assert max(float(jnp.abs(g - w).max()) for g, w in zip(got, want)) < 2e-15


def test_a_step_that_turns_a_joint_too_far_is_divergence():
    y = jnp.zeros((6, 3)).at[2].set(jnp.array([1.0, 99.0, 101.0]))
    # dt = 1e-3 s: the limit is MAX_STEP_ANGLE / dt = 100 rad/s, below MAX_JOINT_RATE.
    np.testing.assert_array_equal(H.healthy(y, 1e-3), [True, True, False])
    np.testing.assert_array_equal(H.healthy(y, 1e-4), [True, True, True])


def test_sweep_shares_what_members_agree_on():
    base = u.paper_scenario(t_final=0.5)
    scs = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 20.0 + d)) for d in (0.0, 1.0, 2.0)]
    batch, batched = u.batch.share_scenarios(scs)
    assert batched.Kd.offset and not batched.Kd.amplitude and not batched.arm.m1
    assert batch.Kd.offset.shape == (3,) and batch.arm.m1.shape == ()
    # With shared time terms, the reference is one (n_t, 6) array for all.
    shared, per_member = H.time_term_arrays(batch, batched, jnp.linspace(0.0, 0.1, 5))
    assert shared.shape == (5, 12) and per_member.shape == (5, 2, 3)


def test_sweep_stacks_a_leaf_unless_every_member_agrees_on_it():
    base = u.paper_scenario(t_final=0.5)
    # Members 0 and 1 hold the same array, member 2 another: the identity
    # shortcut must not take K_d's offset for shared, and member 2 keeps its own.
    batch, batched = u.batch.share_scenarios([base, base, base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 25.0))])
    assert batched.Kd.offset and not batched.Kd.amplitude and not batched.Mx0
    np.testing.assert_array_equal(batch.Kd.offset, [20.0, 20.0, 25.0])
    # Built apart from NumPy numbers, every member holds an array of its own:
    # then values decide, those of every member.
    apart = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, np.float64(k))) for k in (20.0, 20.0, 25.0)]
    assert apart[0].Kd.offset is not apart[1].Kd.offset
    batch, batched = u.batch.share_scenarios(apart)
    assert batched.Kd.offset
    np.testing.assert_array_equal(batch.Kd.offset, [20.0, 20.0, 25.0])
    same = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, np.float64(20.0))) for _ in range(3)]
    batch, batched = u.batch.share_scenarios(same)
    assert not any(jax.tree_util.tree_leaves(batched)) and float(batch.Kd.offset) == 20.0


@pytest.mark.slow
def test_batch_members_match_single_rollouts():
    base = u.paper_scenario(t_final=2.0)
    scs = [
        base,
        base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 25.0)),
        base.replace(wall=base.wall.replace(stiffness=3000.0), filter=u.first_order(0.005)),
        base.replace(Mx0=[0.3, 0.1], x0=(0.8, 1.05)),
    ]
    traj = u.simulate_batch(scs)
    assert traj.x.shape == (4, base.n_records, 2) and traj.z.shape[:2] == (4, base.n_records)
    for i, s in enumerate(scs):
        one = u.simulate(s)
        for field in ("x", "q", "t"):
            np.testing.assert_allclose(getattr(traj, field)[i], getattr(one, field),
                                       rtol=1e-12, atol=1e-11, err_msg=f"{field}, member {i}")
        # The batch computes in another order (see the kernel's split RK4 step),
        # and the filter's 1/T gain lifts rounding in the forces to ~1e-10.
        for field in ("F", "f", "z"):
            a, b = np.asarray(getattr(traj, field)[i]), np.asarray(getattr(one, field))
            assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(b).max()), (field, i)
    assert np.abs(np.asarray(traj.x[0] - traj.x[2])).max() > 1e-3  # members differ


@pytest.mark.slow
def test_sweep_over_a_filter_batch_survives_a_diverging_member():
    base = u.paper_scenario(t_final=0.5)
    scs = [base.replace(filter=u.first_order(T)) for T in (0.01, 1e-7, 0.02)]
    with pytest.warns(RuntimeWarning, match=r"member\(s\) \[1\] diverged"):
        traj = u.simulate_batch(scs, check=False)
    np.testing.assert_array_equal(traj.diverged, [False, True, False])
    assert np.isfinite(np.asarray(traj.x)[[0, 2]]).all()
    assert np.isnan(np.asarray(traj.x[1, -1])).all()
    one = u.simulate(scs[2])
    np.testing.assert_allclose(traj.x[2], one.x, atol=1e-12)


def test_run_batch_refuses_a_batch_without_batched_leaves():
    s = u.paper_scenario(t_final=0.1)
    _, flags = u.batch.share_scenarios([s, s])
    with pytest.raises(ValueError, match="no leaf is batched"):
        u.batch.run_batch(s, flags)


def test_a_mesh_needs_the_batch_axis():
    s = u.paper_scenario(t_final=0.1)
    scs = [s, s.replace(Kd=u.sinusoid(10.0, 1.0, 25.0))]
    batch, batched = u.batch.share_scenarios(scs)
    devices = np.array(jax.local_devices() * 2)[:2]
    mesh = jax.sharding.Mesh(devices, ("members",))
    with pytest.raises(ValueError, match="'batch'"):
        u.batch.run_batch(batch, batched, mesh)


_SHARDED = textwrap.dedent(
    """
    import json, jax, jax.numpy as jnp, numpy as np
    import udejax as u
    base = u.paper_scenario(t_final=0.5, wall=u.paper_wall(position=0.85))
    scs = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 15.0 + 2 * i),
                        wall=base.wall.replace(stiffness=500.0 * (i + 1))) for i in range(8)]
    one = jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.batch.BATCH_AXIS,))
    out = dict(devices=len(jax.local_devices()))
    for n in (8, 6):  # 6 members over 4 devices are padded to 8, then trimmed
        sharded = u.simulate_batch(scs[:n])  # every local device: 4 here
        plain = u.simulate_batch(scs[:n], mesh=one)
        out[n] = dict(
            shape=list(sharded.x.shape),
            max_dx=float(jnp.abs(sharded.x - plain.x).max()),
            # Forces relative to their size: F carries the filter's 1/T gain.
            max_rel=max(float(jnp.abs(getattr(sharded, f) - getattr(plain, f)).max()
                              / max(1.0, float(jnp.abs(getattr(plain, f)).max()))) for f in ("F", "f")),
            max_f=float(jnp.abs(plain.f).max()),
            spec=str(sharded.x.sharding.spec),
        )
    print(json.dumps(out))
    """
)


@pytest.mark.slow
def test_sharded_sweep_matches_unsharded_on_four_host_devices():
    out = subprocess.run([sys.executable, "-c", _SHARDED], capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
                                  JAX_PLATFORMS="cpu"))
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 4
    assert res["8"]["spec"] == "P('batch',)"  # the result lies over 4 devices
    for n in ("8", "6"):
        assert res[n]["shape"] == [int(n), 501, 2]
        assert res[n]["max_f"] > 0.1  # members are in contact with walls of 4 stiffnesses
        # Each member computes as unsplit, to rounding: the native kernel
        # steps a member in a vector of four or alone depending on how the
        # members fall into shards, and the JAX path redoes a block that some
        # member of a shard takes across a contact switch for the whole
        # shard, both of which move the last digits only.
        assert res[n]["max_dx"] < 1e-14
        assert res[n]["max_rel"] < 1e-11


# Three members over two devices: padded to four, then trimmed back to three.
_SHARDED_QUICK = textwrap.dedent(
    """
    import json, jax, numpy as np
    import udejax as u
    u.enable_compilation_cache()  # the suite's folder (UDEJAX_CACHE_DIR, tests/conftest.py)
    base = u.paper_scenario(t_final=0.05, x0=(1.1, 1.0))
    scs = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 12.0 + 5 * i)) for i in range(3)]
    one = jax.sharding.Mesh(np.array(jax.local_devices()[:1]), (u.batch.BATCH_AXIS,))
    sharded = u.simulate_batch(scs, check=False)  # over every local device: 2 here
    plain = u.simulate_batch(scs, check=False, mesh=one)
    (sx, sF), (px, pF) = ((np.asarray(t.x), np.asarray(t.F)) for t in (sharded, plain))
    print(json.dumps(dict(
        devices=len(jax.local_devices()), shape=list(sx.shape),
        max_dx=np.abs(sx - px).max(axis=(1, 2)).tolist(), max_dF=np.abs(sF - pF).max(axis=(1, 2)).tolist(),
        spread=float(np.abs(px[0] - px[2]).max()))))
    """
)


def test_an_uneven_sharded_sweep_reassembles_its_members_in_order():
    """The quick version of the test above, in 2-3 s: each member of
    the padded, sharded batch is the unsharded batch's, to rounding."""
    out = subprocess.run([sys.executable, "-c", _SHARDED_QUICK], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                                  JAX_PLATFORMS="cpu"))
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 2 and res["shape"] == [3, 51, 2]
    assert res["spread"] > 0.01  # the members differ
    assert max(res["max_dx"]) < 1e-14 and max(res["max_dF"]) < 1e-10, res


@pytest.mark.slow
def test_stacked_batch_still_vmaps_simulate():
    base = u.paper_scenario(t_final=0.3)
    scs = [base.replace(Kd=u.sinusoid(10.0, np.pi / 2, 20.0 + d)) for d in (0.0, 3.0)]
    vm = jax.vmap(u.simulate)(u.stack_scenarios(scs))
    sw = u.simulate_batch(scs)
    np.testing.assert_allclose(vm.x, sw.x, atol=1e-12)


def test_sin_cos_matches_jax_to_rounding():
    x = jnp.concatenate([jnp.linspace(-100.0, 100.0, 200001),
                         jnp.array([0.0, np.pi / 4, np.pi / 2, np.pi, -np.pi / 2, 1e4])])
    s, c = H.sin_cos(x)
    assert float(jnp.abs(s - jnp.sin(x)).max()) < 3e-15
    assert float(jnp.abs(c - jnp.cos(x)).max()) < 3e-15
    s32, c32 = H.sin_cos(x[:2001].astype(jnp.float32))
    assert s32.dtype == jnp.float32
    assert float(jnp.abs(s32 - jnp.sin(x[:2001].astype(jnp.float32))).max()) < 1e-5
