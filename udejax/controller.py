"""The controller's building blocks: the UDE filter G_f(s) and its state-space
realization, the UDE law (16)/(17) and the target impedance, the
computed-torque baseline, the closed loop and its state, and sampled-data
(zero-order-hold) control.

The names here are re-exported from private modules; this module holds no logic.
"""

from ._filters import Filter as Filter
from ._filters import StateSpace as StateSpace
from ._filters import realize as realize
from ._filters import ude_blocks as ude_blocks
from ._filters import first_order as first_order
from ._filters import butterworth as butterworth
from ._filters import internal_model as internal_model
from ._filters import rational as rational
from ._controller import control as control
from ._controller import control_inputs as control_inputs
from ._controller import impedance as impedance
from ._baseline import computed_torque as computed_torque
from ._baseline import impedance_acceleration as impedance_acceleration
from ._simulate import controller_blocks as controller_blocks
from ._simulate import closed_loop as closed_loop
from ._simulate import initial_state as initial_state
from ._simulate import State as State
from ._simulate import MAX_JOINT_RATE as MAX_JOINT_RATE
from ._scenario import CONTROLLERS as CONTROLLERS
from ._sampled import Sampling as Sampling
from ._sampled import sampled_control as sampled_control
from ._sampled import filter_bandwidth as filter_bandwidth

__all__ = [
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
