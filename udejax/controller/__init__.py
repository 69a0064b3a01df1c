"""The controller's building blocks: the UDE filter G_f(s) and its state-space
realization, the UDE law (16)/(17) and the target impedance, the
computed-torque baseline, the closed loop and its state, sampled-data
(zero-order-hold) control, and a redundant arm's posture in the null space
of its Jacobian.

The names here are re-exported from private modules; this module holds no logic.
The closed loop's right-hand side and state (``closed_loop``, ``State``,
``initial_state``, ``controller_blocks``, ``MAX_JOINT_RATE``) are the
engine's, re-exported on first use: the engine imports this package, so
this package does not import the engine.
"""

from .._lazy import exports as _exports
from ._baseline import computed_torque as computed_torque, impedance_acceleration as impedance_acceleration
from ._filters import (
    Filter as Filter,
    StateSpace as StateSpace,
    butterworth as butterworth,
    check_filter as check_filter,
    first_order as first_order,
    internal_model as internal_model,
    rational as rational,
    realize as realize,
    ude_blocks as ude_blocks,
)
from ._law import (
    CONTROLLERS as CONTROLLERS,
    Posture as Posture,
    control as control,
    control_inputs as control_inputs,
    impedance as impedance,
    law_inputs as law_inputs,
    law_output as law_output,
    null_space_torque as null_space_torque,
    posture as posture,
)
from ._sampling import (
    Sampling as Sampling,
    filter_bandwidth as filter_bandwidth,
    sampled_control as sampled_control,
)

_ENGINE = ("MAX_JOINT_RATE", "State", "closed_loop", "controller_blocks", "initial_state")
__getattr__, __dir__ = _exports(__name__, {".._engine": _ENGINE})


__all__ = [
    "Posture",
    "posture",
    "null_space_torque",
    "Filter",
    "StateSpace",
    "realize",
    "ude_blocks",
    "first_order",
    "butterworth",
    "internal_model",
    "rational",
    "check_filter",
    "control",
    "control_inputs",
    "impedance",
    "law_inputs",
    "law_output",
    "computed_torque",
    "impedance_acceleration",
    "controller_blocks",
    "closed_loop",
    "initial_state",
    "State",
    "MAX_JOINT_RATE",
    "CONTROLLERS",
    "Sampling",
    "sampled_control",
    "filter_bandwidth",
]
