"""Metrics of a rollout: tracking error, contact force and wall deformation,
contact events and chatter, control effort, and ``summary`` of them all.
Each takes a ``Trajectory`` (with leading batch axes, one value per member).

The names here are re-exported from private modules; this module holds no logic.
"""

from ._metrics import (
    MIN_STEADY_TIME as MIN_STEADY_TIME,
    SUMMARY_KEYS as SUMMARY_KEYS,
    ContactChatter as ContactChatter,
    contact_chatter as contact_chatter,
    contact_events as contact_events,
    contact_impacts as contact_impacts,
    contact_phase as contact_phase,
    control_peak as control_peak,
    control_rms as control_rms,
    error_rate as error_rate,
    first_contact_time as first_contact_time,
    force_variation as force_variation,
    free_rms_error as free_rms_error,
    impacts_per_contact as impacts_per_contact,
    in_contact as in_contact,
    max_wall_deformation as max_wall_deformation,
    noncontact_rms_error as noncontact_rms_error,
    peak_contact_force as peak_contact_force,
    strikes as strikes,
    summary as summary,
    velocity_overshoot as velocity_overshoot,
    velocity_target as velocity_target,
)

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
