"""Gradient-based tuning of sinusoidal impedance schedules, K_d, C_d or both
(optax, several starts), on the nominal plant or robustly over random ones
(mean or CVaR), a grid search over the same problem, a held-out evaluation,
and the problem, weights and results they take and give.

The names here are re-exported from private modules; this module holds no logic.
"""

# The names a command line needs, at once (no JAX); the rest, which import
# JAX, on first use (``_lazy``).
from .._lazy import exports as _exports
from ._names import (
    ARMS as ARMS,
    CERTIFICATES as CERTIFICATES,
    DEFAULT_TUNE as DEFAULT_TUNE,
    FORCE_METRICS as FORCE_METRICS,
    GRADIENT_MODES as GRADIENT_MODES,
    JOINT as JOINT,
    PARAMETERS as PARAMETERS,
    TuningWeights as TuningWeights,
    spline_knots as spline_knots,
)

_LAZY = {
    "._search": ("GridResult", "TuningResult", "grid_search", "measure_gradient_modes", "tune_schedule"),
    "._cost": ("contact_damping", "evaluate_held_out", "held_out_seed", "horizon_log_multiplier",
                      "risk_weights", "rollout_cost"),
    "._problem": ("TuningProblem",),
}
__getattr__, __dir__ = _exports(__name__, _LAZY)


__all__ = ["ARMS", "CERTIFICATES", "DEFAULT_TUNE", "FORCE_METRICS", "GRADIENT_MODES", "JOINT", "PARAMETERS",
           "TuningWeights", "spline_knots", *(name for names in _LAZY.values() for name in names)]
