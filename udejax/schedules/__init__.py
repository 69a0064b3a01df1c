"""What varies in time: the impedance schedules M_d(t), C_d(t), K_d(t) and the
reference x_d(t), with their time derivatives from forward-mode autodiff.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._reference import (
    Circle as Circle,
    FunctionReference as FunctionReference,
    PlaneCircle as PlaneCircle,
    circle as circle,
    circle_in_plane as circle_in_plane,
    reference_derivatives as reference_derivatives,
)
from ._schedules import (
    Blend as Blend,
    Constant as Constant,
    FromFunction as FromFunction,
    Sampled as Sampled,
    Schedule as Schedule,
    Sinusoid as Sinusoid,
    blend as blend,
    constant as constant,
    derivatives as derivatives,
    from_function as from_function,
    sampled as sampled,
    sinusoid as sinusoid,
)

__all__ = [
    "Schedule",
    "Constant",
    "Sinusoid",
    "Sampled",
    "FromFunction",
    "constant",
    "sinusoid",
    "sampled",
    "from_function",
    "Blend",
    "blend",
    "derivatives",
    "Circle",
    "FunctionReference",
    "circle",
    "PlaneCircle",
    "circle_in_plane",
    "reference_derivatives",
]
