"""The batch path: scenarios that differ only in numbers, stacked and rolled
out in one compile, split over the devices of a mesh when there are several.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._sweep import (
    BATCH_AXIS as BATCH_AXIS,
    default_mesh as default_mesh,
    run_batch as run_batch,
    share_scenarios as share_scenarios,
    simulate_batch as simulate_batch,
    stack_scenarios as stack_scenarios,
    unstack as unstack,
)

__all__ = [
    "simulate_batch",
    "stack_scenarios",
    "unstack",
    "share_scenarios",
    "run_batch",
    "BATCH_AXIS",
    "default_mesh",
]
