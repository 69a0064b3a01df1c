"""The names a tuning problem is built from: what it can tune, on which
arm, with which cost, gradient and stability test, and its default weights.

Plain Python, no JAX: ``tuning/``'s command line builds its parser from
these without importing JAX (``udejax.tune`` re-exports them).
"""

from __future__ import annotations

import dataclasses

PARAMETERS = ("amplitude", "frequency", "offset", "phase")
"""The sinusoid parameters a problem can tune (``TuningProblem.tune``), a
tuple of str, in θ's order: amplitude and offset in the schedule's unit
(N/m for K_d, N s/m for C_d), frequency [rad/s], phase [rad]."""
TARGETS = ("Kd", "Cd")
JOINT = "Kd+Cd"
"""The ``TuningProblem.target`` that tunes both schedules at once, a str;
K_d's entries come first in θ."""
FORCE_METRICS = ("force", "deformation")
"""The values of ``TuningProblem.force_metric``, a tuple of str: "force",
the peak normal contact force [N]; "deformation", the deepest wall
penetration [m]."""
GRADIENT_MODES = ("forward", "grad")
"""How ``tune_schedule`` takes ∂J/∂θ (``gradient_mode``), a tuple of str:
"forward", forward mode with the tuned directions as members of one batch
(``udejax.forward_gradient``); "grad", reverse mode (``jax.value_and_grad``)."""
ARMS = ("table1", "panda")
"""The scenarios a problem can tune on (``TuningProblem.arm``), a tuple of
str: "table1", the paper's (Table I's analytic arm, the fast path);
"panda", the 7-DOF panda's (``udejax.plant.models.scenario``)."""
DEFAULT_TUNE = ("amplitude", "frequency")
"""The parameters tuned by default (``TuningProblem.tune``), a tuple of str
from ``PARAMETERS``."""
CERTIFICATES = ("theorem1", "floquet")
"""The stability tests the penalty can hold the schedules to
(``TuningProblem.certificate``), a tuple of str: "theorem1", Theorem 1's
sufficient conditions; "floquet", the exact test of the homogeneous target
impedance (4) over the horizon."""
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
