"""The controller's building blocks: the UDE filter G_f(s) and its state-space
realization, the UDE law (16)/(17) and the target impedance, the
computed-torque baseline, the closed loop and its state, sampled-data
(zero-order-hold) control, and a redundant arm's posture in the null space
of its Jacobian.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._baseline import computed_torque as computed_torque, impedance_acceleration as impedance_acceleration
from ._controller import (
    Posture as Posture,
    control as control,
    control_inputs as control_inputs,
    impedance as impedance,
    null_space_torque as null_space_torque,
    posture as posture,
)
from ._engine import (
    MAX_JOINT_RATE as MAX_JOINT_RATE,
    State as State,
    closed_loop as closed_loop,
    controller_blocks as controller_blocks,
    initial_state as initial_state,
)
from ._filters import (
    Filter as Filter,
    StateSpace as StateSpace,
    butterworth as butterworth,
    first_order as first_order,
    internal_model as internal_model,
    rational as rational,
    realize as realize,
    ude_blocks as ude_blocks,
)
from ._sampling import (
    Sampling as Sampling,
    filter_bandwidth as filter_bandwidth,
    sampled_control as sampled_control,
)
from ._scenario import CONTROLLERS as CONTROLLERS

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
    "control",
    "control_inputs",
    "impedance",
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
