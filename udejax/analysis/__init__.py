"""Analysis beside a rollout: the closed loop in contact, linearised (its modes
and largest stable RK4 step), stability and chatter maps over two parameters
(``filter_map``, with ``AXES`` the parameters it can vary), Theorem 1 as
an offline certificate and a penalty, and two more tests of the target
impedance beside it (Kronander–Billard for a constant inertia, and the
exact Floquet test for periodic schedules, with its largest multiplier as
a traceable number, ``floquet_log_multiplier``, for a cost to use).

The names here are re-exported from private modules; this module holds no logic.
"""

from ._certificates import (
    CertificateMap as CertificateMap,
    FloquetReport as FloquetReport,
    KronanderBillardReport as KronanderBillardReport,
    certificate_map as certificate_map,
    check_floquet as check_floquet,
    check_kronander_billard as check_kronander_billard,
    common_period as common_period,
    floquet_log_multiplier as floquet_log_multiplier,
    floquet_steps as floquet_steps,
    monodromy as monodromy,
)
from ._contact_model import (
    ContactStability as ContactStability,
    contact_matrix as contact_matrix,
    contact_modes as contact_modes,
    contact_pose as contact_pose,
    contact_stability as contact_stability,
    contact_times as contact_times,
    first_order_band as first_order_band,
    normal_inertia as normal_inertia,
    rk4_max_step as rk4_max_step,
)
from ._filter_maps import (
    AXES as AXES,
    FilterMap as FilterMap,
    filter_map as filter_map,
    map_scenarios as map_scenarios,
)
from ._stability import (
    StabilityReport as StabilityReport,
    WorstPoint as WorstPoint,
    alpha_interval as alpha_interval,
    check_stability as check_stability,
    stability_penalty as stability_penalty,
    stability_times as stability_times,
)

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
    "check_floquet",
    "check_kronander_billard",
    "FloquetReport",
    "KronanderBillardReport",
    "common_period",
    "monodromy",
    "floquet_steps",
    "floquet_log_multiplier",
    "CertificateMap",
    "certificate_map",
]
