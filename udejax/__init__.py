"""udejax: a differentiable JAX simulator of UDE-based variable impedance control.

Float64 is switched on at import, unless the environment variable
``JAX_ENABLE_X64`` is set, in which case JAX's own setting is left alone
(``JAX_ENABLE_X64=0`` gives float32). ``Scenario.astype(jnp.float32)`` gives
a float32 rollout in a float64 session.

``udejax.plotting`` is imported on first use, so that ``import udejax`` does
not import matplotlib (about a second, and a dependency a headless sweep
does not need).
"""

import os as _os

import jax as _jax

if "JAX_ENABLE_X64" not in _os.environ:
    _jax.config.update("jax_enable_x64", True)

from ._cases import Case as Case, section_iv_cases as section_iv_cases  # noqa: E402
from ._baseline import computed_torque as computed_torque  # noqa: E402
from ._baseline import impedance_acceleration as impedance_acceleration  # noqa: E402
from ._controller import control as control, control_inputs as control_inputs  # noqa: E402
from ._controller import impedance as impedance  # noqa: E402
from ._contact_model import ContactStability as ContactStability  # noqa: E402
from ._contact_model import contact_matrix as contact_matrix, contact_modes as contact_modes  # noqa: E402
from ._contact_model import contact_pose as contact_pose, contact_times as contact_times  # noqa: E402
from ._contact_model import contact_stability as contact_stability  # noqa: E402
from ._contact_model import first_order_band as first_order_band  # noqa: E402
from ._contact_model import normal_inertia as normal_inertia, rk4_max_step as rk4_max_step  # noqa: E402
from ._filters import Filter as Filter, StateSpace as StateSpace  # noqa: E402
from ._gradient import forward_gradient as forward_gradient  # noqa: E402
from ._filters import butterworth as butterworth, first_order as first_order  # noqa: E402
from ._filters import internal_model as internal_model, rational as rational  # noqa: E402
from ._filters import realize as realize, ude_blocks as ude_blocks  # noqa: E402
from ._filter_maps import AXES as MAP_AXES, FilterMap as FilterMap  # noqa: E402
from ._filter_maps import filter_map as filter_map, map_scenarios as map_scenarios  # noqa: E402
from ._metrics import contact_events as contact_events, control_peak as control_peak  # noqa: E402
from ._metrics import contact_impacts as contact_impacts  # noqa: E402
from ._metrics import ContactChatter as ContactChatter, contact_chatter as contact_chatter  # noqa: E402
from ._metrics import contact_phase as contact_phase, strikes as strikes  # noqa: E402
from ._metrics import free_rms_error as free_rms_error, MIN_STEADY_TIME as MIN_STEADY_TIME  # noqa: E402
from ._metrics import impacts_per_contact as impacts_per_contact  # noqa: E402
from ._metrics import control_rms as control_rms, first_contact_time as first_contact_time  # noqa: E402
from ._metrics import error_rate as error_rate, force_variation as force_variation  # noqa: E402
from ._metrics import in_contact as in_contact, max_wall_deformation as max_wall_deformation  # noqa: E402
from ._metrics import noncontact_rms_error as noncontact_rms_error  # noqa: E402
from ._metrics import SUMMARY_KEYS as SUMMARY_KEYS, summary as summary  # noqa: E402
from ._metrics import peak_contact_force as peak_contact_force  # noqa: E402
from ._metrics import velocity_overshoot as velocity_overshoot  # noqa: E402
from ._metrics import velocity_target as velocity_target  # noqa: E402
from ._plant import Arm as Arm, table1_arm as table1_arm  # noqa: E402
from ._plant import cartesian_dynamics as cartesian_dynamics  # noqa: E402
from ._plant import coriolis_matrix as coriolis_matrix  # noqa: E402
from ._plant import forward_dynamics as forward_dynamics, friction_torque as friction_torque  # noqa: E402
from ._plant import link2_moments as link2_moments  # noqa: E402
from ._plant import forward_kinematics as forward_kinematics  # noqa: E402
from ._plant import gravity as gravity, inverse_kinematics as inverse_kinematics  # noqa: E402
from ._plant import jacobian as jacobian, jacobian_dot as jacobian_dot  # noqa: E402
from ._plant import kinetic_energy as kinetic_energy, mass_matrix as mass_matrix  # noqa: E402
from ._plant import potential_energy as potential_energy, reach as reach  # noqa: E402
from ._reference import Circle as Circle, FunctionReference as FunctionReference  # noqa: E402
from ._reference import circle as circle  # noqa: E402
from ._reference import reference_derivatives as reference_derivatives  # noqa: E402
from ._scenario import Scenario as Scenario, check_scenario as check_scenario  # noqa: E402
from ._scenario import paper_scenario as paper_scenario  # noqa: E402
from ._scenario import CONTROLLERS as CONTROLLERS  # noqa: E402
from ._sampled import Sampling as Sampling, sampled_control as sampled_control  # noqa: E402
from ._sampled import filter_bandwidth as filter_bandwidth  # noqa: E402
from ._schedules import Constant as Constant, FromFunction as FromFunction  # noqa: E402
from ._schedules import Sampled as Sampled, Schedule as Schedule  # noqa: E402
from ._schedules import Sinusoid as Sinusoid, constant as constant  # noqa: E402
from ._schedules import derivatives as derivatives, from_function as from_function  # noqa: E402
from ._schedules import sampled as sampled, sinusoid as sinusoid  # noqa: E402
from ._simulate import MAX_JOINT_RATE as MAX_JOINT_RATE, State as State  # noqa: E402
from ._simulate import Trajectory as Trajectory, check_step_size as check_step_size  # noqa: E402
from ._simulate import closed_loop as closed_loop, controller_blocks as controller_blocks  # noqa: E402
from ._simulate import initial_state as initial_state, simulate as simulate  # noqa: E402
from ._stability import StabilityReport as StabilityReport, WorstPoint as WorstPoint  # noqa: E402
from ._stability import alpha_interval as alpha_interval  # noqa: E402
from ._stability import check_stability as check_stability  # noqa: E402
from ._stability import stability_penalty as stability_penalty  # noqa: E402
from ._stability import stability_times as stability_times  # noqa: E402
from ._sweep import simulate_batch as simulate_batch, stack_scenarios as stack_scenarios  # noqa: E402
from ._sweep import unstack as unstack  # noqa: E402
from ._sweep import BATCH_AXIS as BATCH_AXIS, default_mesh as default_mesh  # noqa: E402
from ._sweep import run_batch as run_batch, share_scenarios as share_scenarios  # noqa: E402
from ._tuning import DEFAULT_TUNE as DEFAULT_TUNE, FORCE_METRICS as FORCE_METRICS  # noqa: E402
from ._tuning import GRADIENT_MODES as GRADIENT_MODES, PARAMETERS as PARAMETERS  # noqa: E402
from ._tuning import GridResult as GridResult, TuningResult as TuningResult  # noqa: E402
from ._tuning import TuningProblem as TuningProblem, TuningWeights as TuningWeights  # noqa: E402
from ._tuning import grid_search as grid_search, tune_schedule as tune_schedule  # noqa: E402
from ._tuning import measure_gradient_modes as measure_gradient_modes  # noqa: E402
from ._wall import Wall as Wall, contact_force as contact_force  # noqa: E402
from ._wall import normal_force as normal_force, paper_wall as paper_wall  # noqa: E402

__version__ = "0.1.0"

# Public submodules, imported when first used (``udejax.plotting``).
_LAZY_SUBMODULES = ("plotting",)


def __getattr__(name):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY_SUBMODULES))
