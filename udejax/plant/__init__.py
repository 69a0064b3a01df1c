"""The arm and the wall: the ``Plant`` interface a rollout's arm implements,
Table I's 2-link planar arm (kinematics, joint-space dynamics (1), Cartesian
dynamics (2), energies) and the compliant, push-only Kelvin–Voigt wall with
its contact force and the pieces of its law (``surface``, ``penetration``,
``contact_mode``, ``switching_value``, which the rollout's contact events
use); random plants around Table I (``draw_plants``).
``mjcf_arm`` builds an arm from an MJCF model, through MuJoCo MJX (the
optional extra ``udejax[mjx]``).

The names here are re-exported from private modules; this module holds no logic.
``udejax.plant.models``, the MJCF models shipped with udejax, is imported on
first use: it builds whole scenarios, so it sits above the core.
"""

from .._lazy import exports as _exports
from ._arm import (
    Arm as Arm,
    Plant as Plant,
    cartesian_dynamics as cartesian_dynamics,
    coriolis_matrix as coriolis_matrix,
    forward_dynamics as forward_dynamics,
    forward_kinematics as forward_kinematics,
    friction_torque as friction_torque,
    gravity as gravity,
    inverse_kinematics as inverse_kinematics,
    jacobian as jacobian,
    jacobian_dot as jacobian_dot,
    kinetic_energy as kinetic_energy,
    link2_moments as link2_moments,
    mass_matrix as mass_matrix,
    potential_energy as potential_energy,
    reach as reach,
    table1_arm as table1_arm,
)
from ._mjcf import MjcfArm as MjcfArm, mjcf_arm as mjcf_arm
from ._uncertainty import PLANT_RANGES as PLANT_RANGES, draw_plants as draw_plants, plant_batch as plant_batch
from ._wall import (
    HalfSpace as HalfSpace,
    Wall as Wall,
    contact_force as contact_force,
    contact_mode as contact_mode,
    engaged_at as engaged_at,
    half_space as half_space,
    normal_force as normal_force,
    paper_wall as paper_wall,
    penetration as penetration,
    surface as surface,
    switching_value as switching_value,
)

__getattr__, __dir__ = _exports(__name__, {}, submodules=("models",))


__all__ = [
    "draw_plants",
    "plant_batch",
    "PLANT_RANGES",
    "Plant",
    "Arm",
    "table1_arm",
    "MjcfArm",
    "mjcf_arm",
    "forward_kinematics",
    "jacobian",
    "jacobian_dot",
    "mass_matrix",
    "coriolis_matrix",
    "gravity",
    "friction_torque",
    "forward_dynamics",
    "cartesian_dynamics",
    "inverse_kinematics",
    "kinetic_energy",
    "potential_energy",
    "reach",
    "link2_moments",
    "Wall",
    "paper_wall",
    "HalfSpace",
    "half_space",
    "contact_force",
    "normal_force",
    "surface",
    "penetration",
    "contact_mode",
    "switching_value",
    "engaged_at",
]
