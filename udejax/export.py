"""Export a scenario's or a tuning run's UDE controller as real-time C.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._export import (
    PRESETS as PRESETS,
    Export as Export,
    ExportError as ExportError,
    export_c as export_c,
    sampled_scenario as sampled_scenario,
)

__all__ = ["export_c", "Export", "ExportError", "PRESETS", "sampled_scenario"]
