"""Gradient-based tuning of sinusoidal impedance schedules, K_d, C_d or both
(optax, several starts), a grid search over the same problem, and the problem, weights and
results they take and give.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._tuning import (
    ARMS as ARMS,
    DEFAULT_TUNE as DEFAULT_TUNE,
    FORCE_METRICS as FORCE_METRICS,
    GRADIENT_MODES as GRADIENT_MODES,
    JOINT as JOINT,
    PARAMETERS as PARAMETERS,
    GridResult as GridResult,
    TuningProblem as TuningProblem,
    TuningResult as TuningResult,
    TuningWeights as TuningWeights,
    grid_search as grid_search,
    measure_gradient_modes as measure_gradient_modes,
    tune_schedule as tune_schedule,
)

__all__ = [
    "tune_schedule",
    "grid_search",
    "TuningProblem",
    "TuningWeights",
    "TuningResult",
    "GridResult",
    "ARMS",
    "DEFAULT_TUNE",
    "FORCE_METRICS",
    "GRADIENT_MODES",
    "JOINT",
    "PARAMETERS",
    "measure_gradient_modes",
]
