"""Arms from MJCF models (udejax.plant.mjcf_arm) against MuJoCo's C library,
and the shipped Table I model against the analytic arm.

MuJoCo's C library is the oracle, as MJX's own tests use it: at random
joint states, the site's position (``mj_forward``), its Jacobian
(``mj_jacSite``), the inertia (``mj_fullM``), the bias less the passive
forces, and the joint acceleration under an applied torque, on the shipped
models, on a variant with joint damping and a payload body, and on a
branched tree that exercises what the panda does not (slides, hinges off
the body's origin, two joints in one body, tilted axes, armature, springs),
each through both backends ("tree" and "mjx").
"""

import subprocess
import sys

import jax
import jax.flatten_util
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import udejax as u

TABLE1 = u.plant.mjcf_arm(u.plant.models.path("table1"), task_axes=(0, 2))
PANDA = u.plant.mjcf_arm(u.plant.models.path("panda"))
# The 7-DOF model with damped joints, and a payload as the arm's leaf. C
# MuJoCo sees the same payload as a body of that mass with no inertia,
# welded at the site.
PAYLOAD = 0.7
_PANDA_XML = open(u.plant.models.path("panda")).read()
_DAMPED = _PANDA_XML.replace('damping="0"', 'damping="0.3"')
DAMPED_PANDA = u.plant.mjcf_arm(_DAMPED, payload=PAYLOAD)
DAMPED_PANDA_C = mujoco.MjModel.from_xml_string(_DAMPED.replace(
    '<site name="ee" pos="0 0 0.107"/>',
    '<site name="ee" pos="0 0 0.107"/>'
    f'<body pos="0 0 0.107"><inertial pos="0 0 0" mass="{PAYLOAD}" diaginertia="0 0 0"/></body>'))


# A branched tree with what the panda lacks: a slide, a hinge whose anchor
# is off its body's origin, two joints in one body, tilted axes, armature,
# damping and springs away from q = 0; the site sits on one branch, and the
# other branch's mass moves with the root joints only.
BRANCHED_XML = """
<mujoco model="branched">
  <option gravity="0.3 -0.2 -9.81"/>
  <worldbody>
    <body name="base" pos="0.1 0 0.2" quat="0.9 0.1 0.3 0.2">
      <joint name="slide" type="slide" axis="0.6 0 0.8" armature="0.05" damping="0.4"/>
      <inertial mass="1.3" pos="0.02 0.01 -0.03" fullinertia="0.02 0.03 0.025 0.001 -0.002 0.0015"/>
      <body name="upper" pos="0 0.05 0.3" quat="0.7 0 0.7 0.1">
        <joint name="hip" type="hinge" axis="0 1 0" pos="0.03 0 -0.02" stiffness="2.0" springref="0.3"/>
        <joint name="twist" type="hinge" axis="0.3 0.4 0.866" armature="0.01"/>
        <inertial mass="0.8" pos="0.1 0 0.01" diaginertia="0.004 0.01 0.012"/>
        <body name="lower" pos="0.25 0 0">
          <joint name="knee" type="hinge" axis="0 0 1" damping="0.2"/>
          <inertial mass="0.5" pos="0.12 0.01 0" quat="0.9 0.3 0.1 0.2" diaginertia="0.002 0.006 0.007"/>
          <site name="ee" pos="0.24 0.01 -0.02"/>
        </body>
      </body>
      <body name="side" pos="0 -0.1 0.1">
        <joint name="side" type="hinge" axis="1 0 0"/>
        <inertial mass="0.4" pos="0 -0.08 0" diaginertia="0.003 0.001 0.003"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
BRANCHED = u.plant.mjcf_arm(BRANCHED_XML, payload=PAYLOAD)
BRANCHED_C = mujoco.MjModel.from_xml_string(BRANCHED_XML.replace(
    '<site name="ee" pos="0.24 0.01 -0.02"/>',
    '<site name="ee" pos="0.24 0.01 -0.02"/>'
    f'<body pos="0.24 0.01 -0.02"><inertial pos="0 0 0" mass="{PAYLOAD}" diaginertia="0 0 0"/></body>'))

ORACLE_CASES = [(TABLE1, TABLE1.model.mj), (PANDA, PANDA.model.mj), (DAMPED_PANDA, DAMPED_PANDA_C),
                (BRANCHED, BRANCHED_C)]
ORACLE_IDS = ["table1", "panda", "panda_damped_payload", "branched"]


@jax.jit
def _quantities(arm, q, qdot, tau):
    """What the Plant interface gives at one state, for any arm."""
    x, xdot, J = arm.end_effector(q, qdot)
    return dict(x=x, xdot=xdot, J=J, M=u.plant.mass_matrix(arm, q), b=arm.bias_torque(q, qdot),
                qddot=u.plant.forward_dynamics(arm, q, qdot, tau),
                x_alone=u.plant.forward_kinematics(arm, q), J_alone=u.plant.jacobian(arm, q))


@jax.jit
def _site(arm, q):
    p, Jp = arm.site_jacobian(q)
    return dict(p=p, Jp=Jp)


def _oracle(model, q, qdot, tau):
    """The same quantities from MuJoCo's C library."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, qdot, tau
    mujoco.mj_forward(model, d)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ee")
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    Jp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, d, Jp, None, site)
    return dict(p=d.site_xpos[site].copy(), Jp=Jp, M=M, b=d.qfrc_bias - d.qfrc_passive, qddot=d.qacc.copy())


def _states(n, count, seed):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-2.5, 2.5, n), rng.normal(0.0, 1.5, n), rng.normal(0.0, 5.0, n)) for _ in range(count)]


# Every model through the default tree backend; MJX's stages, which take
# about 10 s each to compile here, on the two models that hold the most.
ORACLE_PARAMS = ([pytest.param(arm, model, "tree", id=f"{name}-tree") for (arm, model), name in
                  zip(ORACLE_CASES, ORACLE_IDS)]
                 + [pytest.param(arm, model, "mjx", id=f"{name}-mjx") for (arm, model), name in
                    zip(ORACLE_CASES, ORACLE_IDS) if name in ("panda_damped_payload", "branched")])


@pytest.mark.parametrize("arm, model, backend", ORACLE_PARAMS)
def test_plant_functions_match_mujoco_c_at_random_states(arm, model, backend):
    arm = arm.replace(backend=backend)
    for q, qdot, tau in _states(arm.n_joints, 5, seed=arm.n_joints):
        got = _quantities(arm, jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(tau)) | _site(arm, jnp.asarray(q))
        want = _oracle(model, q, qdot, tau)
        for name, ref in want.items():
            err = np.abs(np.asarray(got[name]) - ref).max() / max(np.abs(ref).max(), 1e-300)
            assert err <= 1e-9, (name, err)
        axes = list(arm.task_axes)
        np.testing.assert_allclose(got["x"], want["p"][axes], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["J"], want["Jp"][axes], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["xdot"], want["Jp"][axes] @ qdot, rtol=0, atol=1e-12)
        # The interface's separate calls give what the shared pass gives.
        np.testing.assert_allclose(got["x_alone"], got["x"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(got["J_alone"], got["J"], rtol=0, atol=1e-15)


def test_the_branched_tree_exercises_its_features():
    """The branched model's oracle case could pass with a feature's terms
    wrong only if the feature did nothing there; each does something."""
    mj = BRANCHED_C
    assert {int(t) for t in mj.jnt_type} == {int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)}
    assert np.abs(mj.jnt_pos).max() > 0 and mj.dof_armature.max() > 0 and mj.jnt_stiffness.max() > 0
    assert max(int(n) for n in mj.body_jntnum) == 2
    q, qdot, tau = (jnp.asarray(v) for v in _states(5, 1, seed=3)[0])
    base = _quantities(BRANCHED, q, qdot, tau)
    # The side branch's joint moves neither the site nor, at q̇ = 0 on it,
    # anything on the other branch's Jacobian; its mass still enters M.
    np.testing.assert_array_equal(np.asarray(base["J"])[:, 4], 0.0)
    heavier = BRANCHED_XML.replace('mass="0.4"', 'mass="1.4"')
    M_heavier = u.plant.mass_matrix(u.plant.mjcf_arm(heavier, payload=PAYLOAD), q)
    assert np.abs(np.asarray(M_heavier) - np.asarray(base["M"])).max() > 1e-3


def test_the_payload_is_felt_by_the_plant():
    """The oracle test above would pass with the payload's terms wrong only
    if C MuJoCo's payload body changed nothing; it does change M and b."""
    q, qdot, tau = _states(7, 1, seed=11)[0]
    bare = _quantities(DAMPED_PANDA.replace(payload=0.0), jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(tau))
    loaded = _oracle(DAMPED_PANDA_C, q, qdot, tau)
    assert np.abs(np.asarray(bare["M"]) - loaded["M"]).max() > 1e-3
    assert np.abs(np.asarray(bare["b"]) - loaded["b"]).max() > 1e-1


def test_table1_model_is_the_analytic_arm():
    arm = u.table1_arm()
    assert (TABLE1.n_joints, TABLE1.task_dim) == (2, 2)
    for q, qdot, tau in _states(2, 6, seed=5):
        got = _quantities(TABLE1, jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(tau))
        want = _quantities(arm, jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(tau))
        for name in got:
            np.testing.assert_allclose(got[name], want[name], rtol=0, atol=1e-12, err_msg=name)


# About 8 s from an empty cache; the quick tier keeps the oracle tests.
@pytest.mark.slow
def test_the_plant_traces_differentiates_and_vmaps():
    """On the Table I model, in one compiled program (eagerly, MJX's stages
    run op by op: tens of seconds)."""
    q = jnp.asarray(_states(2, 1, seed=2)[0][0])
    qdot, tau, masses = jnp.array([0.3, -0.2]), jnp.array([2.0, -1.0]), jnp.array([0.0, 0.5, 1.0])
    h = 1e-5

    def accel(m):
        return u.plant.forward_dynamics(TABLE1.replace(payload=m), q, qdot, tau)

    @jax.jit
    def run():
        return dict(
            fk_jacobian=jax.jacfwd(TABLE1.forward_kinematics)(q), J=TABLE1.jacobian(q), Jp=TABLE1.site_jacobian(q)[1],
            Ms=jax.vmap(lambda m: u.plant.mass_matrix(TABLE1.replace(payload=m), q))(masses),
            daccel=jax.jacfwd(accel)(0.4), fd=(accel(0.4 + h) - accel(0.4 - h)) / (2 * h))

    r = run()
    # jax's derivative of the site's position through MJX's kinematics is
    # MJX's own Jacobian.
    np.testing.assert_allclose(r["fk_jacobian"], r["J"], rtol=0, atol=1e-12)
    # A batch of payloads: the inertia grows as m_p Jpᵀ Jp.
    JtJ = r["Jp"].T @ r["Jp"]
    np.testing.assert_allclose(r["Ms"][2] - r["Ms"][0], JtJ, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["Ms"][1] - r["Ms"][0], 0.5 * JtJ, rtol=0, atol=1e-12)
    # The gradient reaches the payload: d(q̈)/d(m_p) against a central difference.
    assert np.abs(r["daccel"]).max() > 1e-2
    np.testing.assert_allclose(r["daccel"], r["fd"], rtol=1e-6, atol=1e-8)


def test_building_the_same_arm_again_shares_its_compiled_model():
    again = u.plant.mjcf_arm(u.plant.models.path("table1"), task_axes=(0, 2))
    assert again.model is TABLE1.model
    assert jax.tree_util.tree_structure(again) == jax.tree_util.tree_structure(TABLE1)


def test_bad_models_and_arguments_name_what_is_wrong():
    with pytest.raises(ValueError, match="no site named 'tip'.*'ee'"):
        u.plant.mjcf_arm(u.plant.models.path("table1"), site="tip")
    with pytest.raises(ValueError, match="task_axes"):
        u.plant.mjcf_arm(u.plant.models.path("table1"), task_axes=(0, 0))
    with pytest.raises(FileNotFoundError, match="no MJCF file"):
        u.plant.mjcf_arm("no/such/arm.xml")
    with pytest.raises(ValueError, match="no model named 'ur5'"):
        u.plant.models.path("ur5")
    ball = ('<mujoco><worldbody><body><joint type="ball"/><geom size="0.1"/>'
            '<site name="ee"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="not a hinge or a slide"):
        u.plant.mjcf_arm(ball)
    with pytest.raises(ValueError, match="could not compile"):
        u.plant.mjcf_arm("<mujoco><worldbody><body><joint/></body></worldbody>")


def test_without_mujoco_the_error_says_what_to_install():
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "import udejax as u\n"
            "try:\n"
            "    u.plant.mjcf_arm(u.plant.models.path('table1'))\n"
            "except ImportError as err:\n"
            "    print(err)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert 'pip install "udejax[mjx]"' in r.stdout
    assert 'pip install -e ".[mjx]"' in r.stdout  # what works from a clone


# About 40 s, nearly all compiling MJX's stages into the matrix-form rollout.
@pytest.mark.slow
def test_table1_model_in_the_paper_scenario_rolls_out_as_the_analytic_arm():
    """The paper's scenario through the first contact (at 1.59 s): the MJCF
    arm takes the matrix-form path, the analytic arm the fast path."""
    s = u.paper_scenario(t_final=2.0)
    want, got = u.simulate(s), u.simulate(s.replace(arm=TABLE1))
    assert not bool(got.diverged) and float(jnp.abs(want.f).max()) > 0.5  # in contact
    np.testing.assert_allclose(got.x, want.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(got.f, want.f, rtol=0, atol=1e-8)


# About 15 s, compiling the sampled-data path with the plant in matrix form;
# in the quick tier, as the mutation suite's check of that plant step.
def test_table1_model_under_sampled_control_is_the_analytic_arm_in_the_kernel():
    """The sampled-data path steps an MJCF arm's plant in matrix form
    (RK4 on ``forward_dynamics`` under the held torque) and Table I's
    analytic arm in the fast path's kernel: with delay, noise and a torque
    limit that binds, through the first contact, the same rollout."""
    smp = u.controller.sampled_control(period=1e-3, delay=2e-3, noise_x=1e-5, noise_f=0.05,
                                       torque_limit=(40.0, 12.0), key=3)
    s = u.paper_scenario(wall=u.paper_wall(position=0.85), t_final=0.6, sampling=smp)
    want, got = u.simulate(s), u.simulate(s.replace(arm=TABLE1))
    assert not bool(got.diverged) and float(jnp.abs(want.f).max()) > 0.5  # in contact
    assert float(jnp.abs(want.tau[:, 1]).max()) == 12.0  # the limit binds
    np.testing.assert_allclose(got.x, want.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.tau, want.tau, rtol=0, atol=1e-6)
