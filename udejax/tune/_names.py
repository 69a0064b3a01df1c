"""The names a tuning problem is built from: what it can tune, on which
arm, with which cost, gradient and stability test, and its default weights.

Plain Python, no JAX: ``tuning/``'s command line builds its parser from
these without importing JAX (``udejax.tune`` re-exports them).
"""

from __future__ import annotations

import dataclasses

PARAMETERS = ("amplitude", "frequency", "offset", "phase")
TARGETS = ("Kd", "Cd")
# Both schedules tuned at once, K_d's entries first in θ.
JOINT = "Kd+Cd"
FORCE_METRICS = ("force", "deformation")
GRADIENT_MODES = ("forward", "grad")
# The scenarios a problem can tune on: the paper's (Table I's analytic arm,
# the fast path) and the 7-DOF panda's (``udejax.plant.models.scenario``).
ARMS = ("table1", "panda")
DEFAULT_TUNE = ("amplitude", "frequency")
# The stability tests the penalty can hold the schedules to.
CERTIFICATES = ("theorem1", "floquet")
# The schedule forms a problem tunes: a sinusoid, or "spline:K" (K knots).
SINUSOID = "sinusoid"
# Index of each schedule parameter within its schedule's block of θ.
PARAMETER_INDEX = {"amplitude": 0, "frequency": 1, "offset": 2, "phase": 3}
SINUSOID_BLOCK = len(PARAMETER_INDEX)


@dataclasses.dataclass(frozen=True)
class TuningWeights:
    """Cost weights: ``w_track`` [1/m²], ``w_force`` [1/N²] (or [1/m²] for the
    deformation), ``w_stab`` (dimensionless). The defaults put the tracking
    and force terms at about 1 each for the paper's schedules."""

    track: float = 1.5e6
    force: float = 1.5
    stab: float = 10.0


def spline_knots(schedule: str) -> int:
    """K of ``schedule="spline:K"`` (K ≥ 4), 0 for "sinusoid"; ValueError otherwise."""
    if schedule == SINUSOID:
        return 0
    head, _, k = str(schedule).partition(":")
    if head != "spline" or not k.isdigit() or int(k) < 4:
        raise ValueError(f"schedule: must be {SINUSOID!r} or 'spline:K' with K >= 4 knots, got {schedule!r}")
    return int(k)
