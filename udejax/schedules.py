"""What varies in time: the impedance schedules M_d(t), C_d(t), K_d(t) and the
reference x_d(t), with their time derivatives from forward-mode autodiff.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._schedules import Schedule as Schedule
from ._schedules import Constant as Constant
from ._schedules import Sinusoid as Sinusoid
from ._schedules import Sampled as Sampled
from ._schedules import FromFunction as FromFunction
from ._schedules import constant as constant
from ._schedules import sinusoid as sinusoid
from ._schedules import sampled as sampled
from ._schedules import from_function as from_function
from ._schedules import derivatives as derivatives
from ._reference import Circle as Circle
from ._reference import FunctionReference as FunctionReference
from ._reference import circle as circle
from ._reference import reference_derivatives as reference_derivatives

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
    "derivatives",
    "Circle",
    "FunctionReference",
    "circle",
    "reference_derivatives",
]
