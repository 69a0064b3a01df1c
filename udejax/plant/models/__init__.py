"""MJCF models shipped with udejax, for ``udejax.plant.mjcf_arm``.

- ``table1``: the two-link planar arm of Table I, moving in the x-z plane
  (task axes (0, 2)), site ``ee`` at the tip.
- ``panda``: a 7-DOF arm with the Franka Emika Panda's published
  kinematics and identified inertial parameters, site ``ee`` at the flange
  (each number's source is in the file).

Primitive geoms only: nothing is loaded from elsewhere. ``scenario(name)``
gives a ready scenario on each model: the paper's on ``table1``, a circle in
a vertical plane against a compliant half-space on ``panda``. The names here
are re-exported from a private module; this module holds no logic.
"""

from ._models import NAMES as NAMES, PANDA_HOME as PANDA_HOME, path as path, scenario as scenario

__all__ = ["path", "scenario", "NAMES", "PANDA_HOME"]
