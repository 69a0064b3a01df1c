"""Gradient-based tuning of sinusoidal impedance schedules, K_d, C_d or both
(optax, several starts), on the nominal plant or robustly over random ones
(mean or CVaR), a grid search over the same problem, a held-out evaluation,
and the problem, weights and results they take and give.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._tuning import (
    GridResult as GridResult,
    TuningResult as TuningResult,
    grid_search as grid_search,
    measure_gradient_modes as measure_gradient_modes,
    tune_schedule as tune_schedule,
)
from ._tuning_cost import (
    contact_damping as contact_damping,
    evaluate_held_out as evaluate_held_out,
    held_out_seed as held_out_seed,
    horizon_log_multiplier as horizon_log_multiplier,
    risk_weights as risk_weights,
    rollout_cost as rollout_cost,
)
from ._tuning_problem import (
    ARMS as ARMS,
    CERTIFICATES as CERTIFICATES,
    DEFAULT_TUNE as DEFAULT_TUNE,
    FORCE_METRICS as FORCE_METRICS,
    GRADIENT_MODES as GRADIENT_MODES,
    JOINT as JOINT,
    PARAMETERS as PARAMETERS,
    TuningProblem as TuningProblem,
    TuningWeights as TuningWeights,
    spline_knots as spline_knots,
)

__all__ = [
    "tune_schedule",
    "grid_search",
    "TuningProblem",
    "TuningWeights",
    "TuningResult",
    "GridResult",
    "ARMS",
    "CERTIFICATES",
    "DEFAULT_TUNE",
    "FORCE_METRICS",
    "GRADIENT_MODES",
    "JOINT",
    "PARAMETERS",
    "measure_gradient_modes",
    "evaluate_held_out",
    "held_out_seed",
    "contact_damping",
    "horizon_log_multiplier",
    "risk_weights",
    "rollout_cost",
    "spline_knots",
]
