"""The arm and the wall: Table I's 2-link planar arm (kinematics, joint-space
dynamics (1), Cartesian dynamics (2), energies) and the compliant, push-only
Kelvin–Voigt wall with its contact force.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._plant import Arm as Arm
from ._plant import table1_arm as table1_arm
from ._plant import forward_kinematics as forward_kinematics
from ._plant import jacobian as jacobian
from ._plant import jacobian_dot as jacobian_dot
from ._plant import mass_matrix as mass_matrix
from ._plant import coriolis_matrix as coriolis_matrix
from ._plant import gravity as gravity
from ._plant import friction_torque as friction_torque
from ._plant import forward_dynamics as forward_dynamics
from ._plant import cartesian_dynamics as cartesian_dynamics
from ._plant import inverse_kinematics as inverse_kinematics
from ._plant import kinetic_energy as kinetic_energy
from ._plant import potential_energy as potential_energy
from ._plant import reach as reach
from ._plant import link2_moments as link2_moments
from ._wall import Wall as Wall
from ._wall import paper_wall as paper_wall
from ._wall import contact_force as contact_force
from ._wall import normal_force as normal_force

__all__ = [
    "Arm",
    "table1_arm",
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
    "contact_force",
    "normal_force",
]
