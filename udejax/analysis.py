"""Analysis beside a rollout: the closed loop in contact, linearised (its modes
and largest stable RK4 step), stability and chatter maps over two parameters
(``filter_map``, with ``AXES`` the parameters it can vary), and Theorem 1 as
an offline certificate and a penalty.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._contact_model import ContactStability as ContactStability
from ._contact_model import contact_matrix as contact_matrix
from ._contact_model import contact_modes as contact_modes
from ._contact_model import contact_pose as contact_pose
from ._contact_model import contact_times as contact_times
from ._contact_model import contact_stability as contact_stability
from ._contact_model import first_order_band as first_order_band
from ._contact_model import normal_inertia as normal_inertia
from ._contact_model import rk4_max_step as rk4_max_step
from ._filter_maps import FilterMap as FilterMap
from ._filter_maps import filter_map as filter_map
from ._filter_maps import map_scenarios as map_scenarios
from ._filter_maps import AXES as AXES
from ._stability import check_stability as check_stability
from ._stability import stability_penalty as stability_penalty
from ._stability import StabilityReport as StabilityReport
from ._stability import WorstPoint as WorstPoint
from ._stability import alpha_interval as alpha_interval
from ._stability import stability_times as stability_times

__all__ = [
    "ContactStability",
    "contact_matrix",
    "contact_modes",
    "contact_pose",
    "contact_times",
    "contact_stability",
    "first_order_band",
    "normal_inertia",
    "rk4_max_step",
    "FilterMap",
    "filter_map",
    "map_scenarios",
    "AXES",
    "check_stability",
    "stability_penalty",
    "StabilityReport",
    "WorstPoint",
    "alpha_interval",
    "stability_times",
]
