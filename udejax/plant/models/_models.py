"""The MJCF models shipped with udejax (``udejax.plant.models``): where they lie,
and a ready scenario on each."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..._scenario import paper_scenario
from ...controller import posture
from ...schedules import circle_in_plane
from .. import half_space, mjcf_arm

# The package folder that holds the model files.
_FOLDER = Path(__file__).resolve().parent
NAMES = ("table1", "panda")
"""The names of the shipped MJCF models, a tuple of str (``path``,
``scenario``): "table1", the Table I arm as MJCF; "panda", the 7-DOF
Franka Emika Panda."""

PANDA_HOME = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
"""The panda's ready pose, joint angles ``(7,)`` [rad] as a tuple of floats:
the manufacturer's (the model's keyframe "home"), where the "panda"
scenario starts and its posture rests."""
# The panda scenario's circle: radius [m], and how far it passes the surface [m]
# (the paper's circle passes its wall by 4 cm too: radius 0.2 m about x1 = 1,
# wall at 1.16 m).
PANDA_RADIUS, PANDA_PAST = 0.15, 0.04


def path(name: str) -> str:
    """The path of the shipped MJCF model ``name`` (one of ``NAMES``)."""
    if name not in NAMES:
        raise ValueError(f"udejax.plant.models.path: no model named {name!r}; shipped: {list(NAMES)}")
    return str(_FOLDER / f"{name}.xml")


def scenario(name: str, backend: str = "tree", **overrides):
    """A ``Scenario`` on the shipped model ``name``, with any field changed.

    - "table1": the paper's scenario (``paper_scenario``) with the Table I
      arm as MJCF (task axes x, z), the matrix-form path's twin of the
      analytic arm's.
    - "panda": the 7-DOF arm from its ready pose ``PANDA_HOME`` traces the
      paper's circle (28), radius 0.15 m, in the vertical x-z plane through
      its start (the start is the circle's nearest point, as in the paper);
      a half-space of normal +x cuts the circle 4 cm before its far edge,
      as the paper's wall does; the paper's schedules (29)-(31) and
      first-order filter per axis; M_x0 = 0.15 kg per axis, the paper's
      value for Table I, not one fitted to this arm (the panda's Cartesian
      inertia at the ready pose is 1.7–3.6 kg per axis); a null-space
      posture at the ready pose (``controller.posture``).

    ``backend``: ``mjcf_arm``'s ("tree" or "mjx").
    """
    if name == "table1":
        return paper_scenario(**{"arm": mjcf_arm(path(name), task_axes=(0, 2), backend=backend), **overrides})
    if name != "panda":
        raise ValueError(f"udejax.plant.models.scenario: no model named {name!r}; shipped: {list(NAMES)}")
    arm = mjcf_arm(path(name), backend=backend)
    home = jnp.asarray(PANDA_HOME)
    x0 = arm.forward_kinematics(home)
    values = dict(arm=arm, q0=home, qdot0=jnp.zeros(7), Mx0=0.15,
                  reference=circle_in_plane(x0 + jnp.array([PANDA_RADIUS, 0.0, 0.0]), PANDA_RADIUS),
                  wall=half_space((1.0, 0.0, 0.0), float(x0[0]) + 2 * PANDA_RADIUS - PANDA_PAST),
                  posture=posture(home))
    values.update(overrides)
    return paper_scenario(**values)
