"""Metrics of a rollout: tracking error, contact force and wall deformation,
contact events and chatter, control effort, and ``summary`` of them all.
Each takes a ``Trajectory`` (with leading batch axes, one value per member).

The names here are re-exported from private modules; this module holds no logic.
"""

from ._metrics import noncontact_rms_error as noncontact_rms_error
from ._metrics import free_rms_error as free_rms_error
from ._metrics import peak_contact_force as peak_contact_force
from ._metrics import max_wall_deformation as max_wall_deformation
from ._metrics import force_variation as force_variation
from ._metrics import in_contact as in_contact
from ._metrics import first_contact_time as first_contact_time
from ._metrics import contact_phase as contact_phase
from ._metrics import contact_events as contact_events
from ._metrics import contact_impacts as contact_impacts
from ._metrics import impacts_per_contact as impacts_per_contact
from ._metrics import strikes as strikes
from ._metrics import contact_chatter as contact_chatter
from ._metrics import ContactChatter as ContactChatter
from ._metrics import control_peak as control_peak
from ._metrics import control_rms as control_rms
from ._metrics import error_rate as error_rate
from ._metrics import velocity_overshoot as velocity_overshoot
from ._metrics import velocity_target as velocity_target
from ._metrics import summary as summary
from ._metrics import SUMMARY_KEYS as SUMMARY_KEYS
from ._metrics import MIN_STEADY_TIME as MIN_STEADY_TIME

__all__ = [
    "noncontact_rms_error",
    "free_rms_error",
    "peak_contact_force",
    "max_wall_deformation",
    "force_variation",
    "in_contact",
    "first_contact_time",
    "contact_phase",
    "contact_events",
    "contact_impacts",
    "impacts_per_contact",
    "strikes",
    "contact_chatter",
    "ContactChatter",
    "control_peak",
    "control_rms",
    "error_rate",
    "velocity_overshoot",
    "velocity_target",
    "summary",
    "SUMMARY_KEYS",
    "MIN_STEADY_TIME",
]
