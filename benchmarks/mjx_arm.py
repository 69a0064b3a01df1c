"""The MJCF path's speed on the 7-DOF panda, through both backends, beside
what a user would otherwise write: a Python loop over ``mujoco.mj_step``
with the same UDE controller in NumPy.

    python benchmarks/mjx_arm.py [--horizon 0.05] [--batches 64 256] [--repeats 3] [--backends tree mjx] [--json PATH]

The scenario is ``udejax.plant.models.scenario("panda")``: its ready pose, the
paper's circle (radius 0.15 m) in the x-z plane, a half-space that the
circle passes by 4 cm, the paper's schedules and first-order filter, a
null-space posture. Rows,
each timed after a first call that compiles (the compile is its own
column), medians of ``--repeats``:

- ``<backend> single``: ``simulate`` of one scenario (the matrix-form path,
  the backend's passes in every RK4 stage), for ``mjcf_arm``'s backends
  "tree" (udejax's scalar passes, the default) and "mjx" (MJX's stages);
- ``<backend> batch B``: ``jax.vmap(simulate)`` over B stiffness offsets;
- ``table1 fast path B``: the same batch of the paper scenario on Table I's
  analytic arm (the scalar kernel), for scale;
- ``mj_step loop B``: B members one after another, each a Python loop of
  ``mujoco.mj_step`` (MuJoCo's RK4 at the same dt) with the UDE law (16),
  the half-space's force and the posture torque computed in NumPy once
  per step and held over it (applied as ``qfrc_applied``), the controller
  state stepped by explicit Euler.

Throughput is env-steps/s: members × steps / seconds. Results go to
``out/benchmarks/mjx_arm.json`` (or ``--json``). Several minutes on a
2-core CPU, most of it compiling.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import time
from typing import TYPE_CHECKING

# JAX, MuJoCo and NumPy are imported in the functions that use them, after
# the arguments are parsed, so that --help answers at once.
import udejax as u  # imports JAX and MuJoCo only when first used

if TYPE_CHECKING:
    import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_JSON = os.path.join(os.path.dirname(HERE), "out", "benchmarks", "mjx_arm.json")  # ignored by git


def panda_scenario(horizon: float, offset: float = 20.0, backend: str = "tree") -> u.Scenario:
    import numpy as np

    return u.plant.models.scenario("panda", backend=backend, t_final=horizon, Kd=u.sinusoid(10.0, np.pi / 2, offset))


def _timed(fn, repeats: int) -> tuple[float, float]:
    """``(first call [s], median of the later calls [s])``."""
    import jax

    t = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t)
    return first, statistics.median(runs)


def mj_step_loop(s: u.Scenario, offsets) -> np.ndarray:
    """The loop a user would write: final positions ``(B, 3)`` of the
    members, one after another."""
    import mujoco
    import numpy as np

    model = copy.copy(s.arm.model.mj)  # the compiled arm's own MjModel is shared; set dt on a copy
    model.opt.timestep = s.dt
    site = s.arm.model.site
    blocks = u.controller.ude_blocks(s.filter, "full", s.tau_d)
    A, B, C, D = (np.asarray(m) for m in (blocks.A, blocks.B, blocks.C, blocks.D))
    ref, wall, pose = s.reference, s.wall, s.posture
    c, r, w, e1, e2 = (np.asarray(v) for v in (ref.center, ref.radius, ref.frequency, ref.u, ref.v))
    n, offset_w = np.asarray(wall.normal), float(wall.offset)
    kw, bw = float(wall.stiffness), float(wall.damping)
    rest, kn, dn = np.asarray(pose.rest), float(pose.stiffness), float(pose.damping)
    mx0, dt, steps = float(s.Mx0), s.dt, s.n_steps
    jacp = np.zeros((3, model.nv))
    out = []
    for k_offset in offsets:
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(s.q0)
        z = np.zeros((3, A.shape[0]))
        for i in range(steps):
            t = i * dt
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            x = data.site_xpos[site].copy()
            mujoco.mj_jacSite(model, data, jacp, None, site)
            xdot = jacp @ data.qvel
            wt = w * t
            xd = c + r * (-np.cos(wt) * e1 + np.sin(wt) * e2)
            vd = r * w * (np.sin(wt) * e1 + np.cos(wt) * e2)
            ad = r * w * w * (np.cos(wt) * e1 - np.sin(wt) * e2)
            depth = n @ x - offset_w
            push = kw * depth + bw * (n @ xdot)
            f = -(push if depth > 0 and push > 0 else 0.0) * n
            sw = np.sin(np.pi / 2 * t)
            md, cd, kd = 0.0005 * sw + 0.001, 0.5 * sw + 1.0, 10.0 * sw + k_offset  # (29)-(31)
            e, edot = x - xd, xdot - vd
            inputs = np.stack([f + md * ad - cd * edot - kd * e, md * xdot], axis=-1)  # (16), (3, 2)
            F = mx0 / md * (z @ C + inputs @ D)
            z = z + dt * (z @ A.T + inputs @ B.T)
            null = np.eye(model.nv) - jacp.T @ np.linalg.solve(jacp @ jacp.T, jacp)
            data.qfrc_applied[:] = jacp.T @ (F + f) + null @ (-kn * (data.qpos - rest) - dn * data.qvel)
            mujoco.mj_step(model, data)
        out.append(data.site_xpos[site].copy())
    return np.array(out)


def main(horizon: float = 0.05, batches=(64, 256), repeats: int = 3, backends=("tree", "mjx"),
         json_path: str = DEFAULT_JSON) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    scenarios = {b: panda_scenario(horizon, backend=b) for b in backends}
    s = next(iter(scenarios.values()))
    steps = s.n_steps
    rows = []

    def row(name, members, first, median):
        rows.append(dict(path=name, members=members, steps=steps, first_call_s=first, seconds=median,
                         env_steps_per_s=members * steps / median))
        print(f"{name:>24}: first call {first:7.2f} s, then {median:8.3f} s, "
              f"{members * steps / median:12.0f} env-steps/s", flush=True)
        return rows[-1]

    def swept(scenario):
        """Final positions of ``scenario`` over stiffness offsets, as one jitted vmap."""
        return jax.jit(jax.vmap(lambda k: u.simulate(scenario.replace(Kd=u.sinusoid(10.0, np.pi / 2, k)),
                                                     check=False).x[-1]))

    for backend, sc in scenarios.items():
        single = jax.jit(lambda sc=sc: u.simulate(sc, check=False).x)
        row(f"{backend} single", 1, *_timed(single, repeats))
    batched = {backend: swept(sc) for backend, sc in scenarios.items()}
    fast_batch = swept(u.paper_scenario(t_final=horizon))
    for b in batches:
        offsets = jnp.linspace(15.0, 25.0, b)
        timed = {backend: row(f"{backend} batch {b}", b, *_timed(lambda o=offsets, f=f: f(o), repeats))
                 for backend, f in batched.items()}
        row(f"table1 fast path {b}", b, *_timed(lambda o=offsets: fast_batch(o), repeats))
        t = time.perf_counter()
        mj_step_loop(s, np.asarray(offsets))
        loop = time.perf_counter() - t
        loop_row = row(f"mj_step loop {b}", b, loop, loop)  # no compile: one timed pass
        for backend, r in timed.items():
            loop_row[f"{backend}_batch_vs_loop"] = loop / r["seconds"]
            print(f"{'':>24}  {backend} batch {b} is {loop / r['seconds']:.2f}x the mj_step loop", flush=True)
    result = dict(horizon_s=horizon, dt=s.dt, repeats=repeats, jax=jax.__version__, mujoco=mujoco.__version__,
                  rows=rows)
    os.makedirs(os.path.dirname(json_path), exist_ok=True)
    with open(json_path, "w") as fh:
        json.dump(result, fh, indent=2)
    print(f"wrote {json_path}")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=0.05,
                        help="seconds simulated per member (default: %(default)s)")
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 256],
                        help="batch sizes B to time (default: 64 256)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of each (default: %(default)s)")
    parser.add_argument("--backends", nargs="+", default=["tree", "mjx"], choices=["tree", "mjx"],
                        help="mjcf_arm backends to time: tree (udejax's scalar passes), mjx (default: both)")
    parser.add_argument("--json", default=DEFAULT_JSON,
                        help="where to write the results (default: the repository's out/benchmarks/mjx_arm.json)")
    args = parser.parse_args()
    main(args.horizon, tuple(args.batches), args.repeats, tuple(args.backends), args.json)
