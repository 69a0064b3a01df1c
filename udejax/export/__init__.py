"""Export a scenario's or a tuning run's UDE controller as real-time C, with
its limits checked and, optionally, a certified switch from another one.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._codegen import (
    BLEND_TIMES as BLEND_TIMES,
    PRESETS as PRESETS,
    Export as Export,
    ExportError as ExportError,
    blended_scenario as blended_scenario,
    export_c as export_c,
    sampled_scenario as sampled_scenario,
    smallest_certified_blend as smallest_certified_blend,
)

__all__ = ["export_c", "Export", "ExportError", "PRESETS", "sampled_scenario", "BLEND_TIMES",
           "blended_scenario", "smallest_certified_blend"]
