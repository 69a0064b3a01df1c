"""Arms from MJCF models: the Plant interface on a compiled MuJoCo model.

``mjcf_arm`` compiles an MJCF model once with MuJoCo and gives a ``Plant``
whose kinematics and joint-space dynamics are the model's: the end-effector
site's position and Jacobian, M(q) from the composite rigid bodies, and the
bias torque from recursive Newton–Euler (Coriolis, centrifugal and gravity)
less the passive forces (joint damping and springs). Two backends compute
them, both JAX, so both stay inside jit, vmap and grad:

- "tree" (the default): udejax's own passes in scalar form (``_tree``),
  unrolled over the bodies at trace time;
- "mjx": MuJoCo MJX's pipeline stages.

The tests hold both to MuJoCo's C library at random states. On the 7-DOF
panda the "tree" backend compiled a batch of 256 rollouts 3.6× sooner and
ran it 6.7× faster than "mjx" on a 2-core CPU (docs/performance.md); "mjx"
is there for devices where MJX's generic stages may serve better (a GPU,
untried here), and as a second implementation to check against.

MuJoCo's contact solver, actuators and constraints are not used: the arm is
driven by the joint torque the rollout gives it, and the wall stays the
project's own compliant surface, applied as Jᵀ f. So a model is refused if
it has joints that are not hinges or slides, equality constraints, joint
friction loss (a constraint in MuJoCo), gravity compensation or fluid
forces: neither backend would model them.

The compiled model is static structure of the pytree, held by identity: it
is baked into each compiled program as constants, and ``mjcf_arm`` gives
the same compiled model for the same source and site, so that building the
arm again does not compile the rollout again. Its one leaf is ``payload``,
a point mass at the site, so that a plant and its nominal model can differ:
``mjcf_arm`` welds a body with no inertia of its own at the site, and both
backends give it that mass at each call.

MuJoCo is an optional extra (``pip install "udejax[mjx]"``), imported on
first use.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import ldl_solve
from .._pytree import as_float, pytree_dataclass, static_field
from . import _tree
from ._arm import Plant

# An installed package takes the extra by name; a clone of the repository
# (where most users start) only as an editable install of itself.
INSTALL_HINT = ('pip install "udejax[mjx]", or from a clone of the repository '
                'pip install -e ".[mjx]" (or: pip install "mujoco-mjx>=3.3")')


def _mujoco():
    """``(mujoco, mujoco.mjx)``, imported on first use."""
    try:
        import mujoco

        # mujoco.mjx prints a line when its optional Warp backend is missing;
        # udejax uses the JAX backend only.
        with contextlib.redirect_stdout(io.StringIO()):
            from mujoco import mjx
    except ImportError as err:
        raise ImportError(f"udejax.mjcf_arm needs MuJoCo MJX, which is not installed: {INSTALL_HINT}") from err
    return mujoco, mjx


# The body that carries the payload, welded at the site.
PAYLOAD_BODY = "udejax_payload"


class CompiledModel:
    """An MJCF model compiled for MuJoCo (``mj``) and for MJX (``mjx``), with
    the end-effector site and a massless payload body welded at it.
    Compared and hashed by identity, as static structure of ``MjcfArm``."""

    def __init__(self, xml: str, site: str, path: str | None):
        mujoco, mjx = _mujoco()
        try:
            # From its path if it has one, so that relative asset paths resolve.
            spec = mujoco.MjSpec.from_string(xml) if path is None else mujoco.MjSpec.from_file(path)
            bare = spec.compile()
            site_id = mujoco.mj_name2id(bare, mujoco.mjtObj.mjOBJ_SITE, site)
            if site_id < 0:
                names = [mujoco.mj_id2name(bare, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(bare.nsite)]
                raise ValueError(f"mjcf_arm: no site named {site!r}; the model's sites: {names}")
            # At the site as compiled (in its body's frame, whatever frames
            # the MJCF nests it in), its centre of mass at its origin, no
            # inertia of its own.
            parent = next(b for b in spec.bodies if b.id == int(bare.site_bodyid[site_id]))
            body = parent.add_body(name=PAYLOAD_BODY, pos=[float(v) for v in bare.site_pos[site_id]])
            body.ipos, body.mass, body.inertia, body.explicitinertial = [0.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.0], True
            mj = spec.compile()
        except ValueError as err:
            if str(err).startswith("mjcf_arm"):
                raise
            raise ValueError(f"mjcf_arm: MuJoCo could not compile the model: {err}") from err
        hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
        for j in range(mj.njnt):
            if int(mj.jnt_type[j]) not in (hinge, slide):
                name = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j)
                raise ValueError(f"mjcf_arm: joint {name!r} is not a hinge or a slide; an arm here is a tree of "
                                 f"hinge and slide joints (no free or ball joints)")
        if mj.neq:
            raise ValueError(f"mjcf_arm: the model has {mj.neq} equality constraint(s); udejax does not "
                             f"use MuJoCo's constraint solver")
        if mj.nv == 0:
            raise ValueError("mjcf_arm: the model has no joints")
        unmodelled = {"dof_frictionloss": mj.dof_frictionloss, "body_gravcomp": mj.body_gravcomp,
                      "opt.density": mj.opt.density, "opt.viscosity": mj.opt.viscosity}
        for field, value in unmodelled.items():
            if (abs(np.asarray(value)) > 0).any():
                raise ValueError(f"mjcf_arm: the model sets {field} (nonzero); udejax models neither joint "
                                 f"friction loss, gravity compensation nor fluid forces, so set it to 0")
        self.mj = mj
        self.mjx = mjx.put_model(mj)
        self.data = mjx.make_data(self.mjx)
        self.site = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, site)
        self.site_body = int(mj.site_bodyid[self.site])
        self.payload_body = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
        self.tree = _tree.Tree(mj, self.site, self.payload_body)
        self.name = spec.modelname

    @property
    def nv(self) -> int:
        return int(self.mj.nv)

    def __repr__(self) -> str:
        return f"CompiledModel({self.name!r}, nv={self.nv}, site={self.site})"


@functools.lru_cache(maxsize=32)
def _compiled(xml: str, site: str, path: str | None) -> CompiledModel:
    return CompiledModel(xml, site, path)


BACKENDS = ("tree", "mjx")


@pytree_dataclass
class MjcfArm(Plant):
    """An arm from an MJCF model (``mjcf_arm``), a ``Plant`` with n = the
    model's degrees of freedom and m = ``len(task_axes)``.

    payload [kg]: a point mass at the site, scalar; the leaf that vmap and
    grad reach. model: the compiled model (static). task_axes: the world
    axes (0 = x, 1 = y, 2 = z) of the site's position that make the task
    space x, in that order (static). backend: "tree", udejax's scalar
    passes (``_tree``), or "mjx", MJX's pipeline stages (static); the two
    agree to rounding.
    """

    payload: jax.Array
    model: CompiledModel = static_field()
    task_axes: tuple = static_field()
    backend: str = static_field(default="tree")

    @property
    def n_joints(self) -> int:
        return self.model.nv

    @property
    def task_dim(self) -> int:
        return len(self.task_axes)

    # -- the "tree" backend: one kinematics pass, then the site or the dynamics.
    def _frames(self, q):
        return _tree.kinematics(self.model.tree, q)

    def _tree_site(self, q):
        p, Jp = _tree.site(self.model.tree, self._frames(q))
        dtype = jnp.result_type(q)
        return _tree.as_array(p, dtype), _tree.as_array(Jp, dtype)

    # -- the "mjx" backend: MJX's pipeline stages, as far as each quantity
    # needs them: the positions (kinematics, then the bodies' centres of
    # mass and motion axes), the inertia (composite rigid bodies), the
    # velocities and the bias (Newton-Euler), the passive forces.
    def _mjx(self):
        """The MJX model with the payload body's mass set to ``payload``."""
        m = self.model.mjx
        return m.replace(body_mass=m.body_mass.at[self.model.payload_body].set(self.payload))

    def _positions(self, m, q):
        _, mjx = _mujoco()
        return mjx.com_pos(m, mjx.kinematics(m, self.model.data.replace(qpos=q)))

    def _mjx_site(self, q):
        _, mjx = _mujoco()
        m = self._mjx()
        d = self._positions(m, q)
        p = d.site_xpos[self.model.site]
        jacp, _ = mjx.jac(m, d, p, self.model.site_body)
        return p, jacp.T

    def site_jacobian(self, q):
        """The site's world position ``p: (3,)`` [m] and translational
        Jacobian ``Jp: (3, n)`` [m/rad], ṗ = Jp q̇, at ``q: (n,)``."""
        return self._tree_site(q) if self.backend == "tree" else self._mjx_site(q)

    def forward_kinematics(self, q) -> jax.Array:
        """End-effector position ``x: (m,)`` [m]: the site's position on the task axes."""
        return self.site_jacobian(q)[0][jnp.array(self.task_axes)]

    def jacobian(self, q) -> jax.Array:
        """Jacobian ``J: (m, n)`` [m/rad] of the site's position on the task axes."""
        return self.site_jacobian(q)[1][jnp.array(self.task_axes)]

    def end_effector(self, q, qdot) -> tuple:
        """``(x, ẋ, J)`` from one kinematics pass."""
        p, Jp = self.site_jacobian(q)
        axes = jnp.array(self.task_axes)
        return p[axes], Jp[axes] @ qdot, Jp[axes]

    def dynamics(self, q, qdot) -> tuple:
        """``(M, b)`` of (1): M from the composite rigid bodies (armature
        included), b the Newton–Euler bias (Coriolis, centrifugal, gravity)
        less the passive forces (joint damping and springs). The payload
        enters both as a body of the model's."""
        if self.backend == "tree":
            M, b = _tree.dynamics(self.model.tree, self._frames(q), q, qdot, self.payload)
            dtype = jnp.result_type(q)
            return _tree.as_array(M, dtype), _tree.as_array(b, dtype)
        _, mjx = _mujoco()
        m = self._mjx()
        d = self._positions(m, q)
        M = mjx.full_m(m, mjx.crb(m, d))
        d = mjx.passive(m, mjx.rne(m, mjx.com_vel(m, d.replace(qvel=qdot))))
        return M, d.qfrc_bias - d.qfrc_passive

    def forward_dynamics(self, q, qdot, tau) -> jax.Array:
        """Joint acceleration ``q̈: (n,)`` [rad/s²] from (1); on the "tree"
        backend by an unrolled LDLᵀ solve, without forming M as an array."""
        if self.backend != "tree":
            return super().forward_dynamics(q, qdot, tau)
        tree = self.model.tree
        M, b = _tree.dynamics(tree, self._frames(q), q, qdot, self.payload)
        return _tree.as_array(ldl_solve(M, [tau[i] - b[i] for i in range(tree.n)]), jnp.result_type(q))

    def mass_matrix(self, q) -> jax.Array:
        """``M(q): (n, n)`` [kg m²] of (1), payload included."""
        return self.dynamics(q, jnp.zeros_like(q))[0]

    def bias_torque(self, q, qdot) -> jax.Array:
        """``b(q, q̇): (n,)`` [N m] of (1), payload included (see ``dynamics``)."""
        return self.dynamics(q, qdot)[1]


def mjcf_arm(source, site: str = "ee", task_axes=(0, 1, 2), payload=0.0, backend: str = "tree") -> MjcfArm:
    """An arm from an MJCF model, as a ``Plant`` that ``Scenario`` accepts.

    Args:
      source: a path to an MJCF file (``udejax.plant.models.path("panda")``, say),
        or the MJCF text itself (a string that starts with ``<``).
      site: the name of the end-effector site.
      task_axes: the world axes (0 = x, 1 = y, 2 = z) of the site's position
        that the controller and the wall see, in order: (0, 2) for an arm
        that moves in the x-z plane, as the Table I model does.
      payload: a point mass [kg] at the site, beyond the model's own.
      backend: "tree" (the default), udejax's own rigid-body passes in
        scalar form, which compile several times sooner and run several
        times faster under vmap on a CPU; or "mjx", MJX's pipeline stages.
        Both are held to MuJoCo's C library by the tests.
    """
    if backend not in BACKENDS:
        raise ValueError(f"mjcf_arm: backend must be one of {BACKENDS}, got {backend!r}")
    text = str(source)
    if text.lstrip().startswith("<"):
        xml, path = text, None
    else:
        if not os.path.isfile(text):
            raise FileNotFoundError(f"mjcf_arm: no MJCF file at {text!r}")
        with open(text) as fh:
            xml = fh.read()
        path = os.path.abspath(text)
    axes = tuple(int(a) for a in task_axes)
    if not axes or len(set(axes)) != len(axes) or not set(axes) <= {0, 1, 2}:
        raise ValueError(f"mjcf_arm: task_axes must be distinct world axes among 0, 1, 2, got {task_axes!r}")
    return MjcfArm(payload=as_float(payload), model=_compiled(xml, site, path), task_axes=axes, backend=backend)
