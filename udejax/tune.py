"""Gradient-based tuning of one sinusoidal impedance schedule (optax, several
starts), a grid search over the same problem, and the problem, weights and
results they take and give.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._tuning import tune_schedule as tune_schedule
from ._tuning import grid_search as grid_search
from ._tuning import TuningProblem as TuningProblem
from ._tuning import TuningWeights as TuningWeights
from ._tuning import TuningResult as TuningResult
from ._tuning import GridResult as GridResult
from ._tuning import DEFAULT_TUNE as DEFAULT_TUNE
from ._tuning import FORCE_METRICS as FORCE_METRICS
from ._tuning import GRADIENT_MODES as GRADIENT_MODES
from ._tuning import PARAMETERS as PARAMETERS
from ._tuning import measure_gradient_modes as measure_gradient_modes

__all__ = [
    "tune_schedule",
    "grid_search",
    "TuningProblem",
    "TuningWeights",
    "TuningResult",
    "GridResult",
    "DEFAULT_TUNE",
    "FORCE_METRICS",
    "GRADIENT_MODES",
    "PARAMETERS",
    "measure_gradient_modes",
]
