"""udejax: a differentiable JAX simulator of UDE-based variable impedance control.

``import udejax as u`` gives what a user needs to build, run, batch,
differentiate and certify a scenario (``u.Scenario``, ``u.simulate``,
``u.simulate_batch``, ``u.forward_gradient``, ``u.check_stability``, ...).
The rest lives in public submodules, by purpose:

- ``udejax.plant``: the arm and the wall; arms from MJCF models (MuJoCo MJX).
- ``udejax.models``: the MJCF models shipped with udejax.
- ``udejax.controller``: the UDE filter, the control laws, the closed loop.
- ``udejax.schedules``: the impedance schedules and the reference x_d(t).
- ``udejax.metrics``: metrics of a rollout.
- ``udejax.analysis``: the linearised contact model, filter maps, Theorem 1.
- ``udejax.tune``: tuning an impedance schedule.
- ``udejax.batch``: the batch path, on one device or a mesh.
- ``udejax.plotting``: matplotlib figures.

Float64 is switched on at import, unless the environment variable
``JAX_ENABLE_X64`` is set, in which case JAX's own setting is left alone
(``JAX_ENABLE_X64=0`` gives float32). ``Scenario.astype(jnp.float32)`` gives
a float32 rollout in a float64 session.

``udejax.plotting`` is imported on first use, so that ``import udejax`` does
not import matplotlib (about a second, and a dependency a headless sweep
does not need).

The flat names of earlier releases (``udejax.run_batch``, ...) still resolve,
with a DeprecationWarning naming the new spelling; they go in the next release.
"""

import importlib as _importlib
import warnings as _warnings

from . import (
    _config,  # noqa: F401 (first: float64 and XLA's flags must be set before anything runs)
    analysis as analysis,
    batch as batch,
    controller as controller,
    metrics as metrics,
    models as models,
    plant as plant,
    schedules as schedules,
    tune as tune,
)
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._cases import Case as Case, section_iv_cases as section_iv_cases
from ._engine import Trajectory as Trajectory, check_step_size as check_step_size
from ._filters import (
    Filter as Filter,
    butterworth as butterworth,
    first_order as first_order,
    internal_model as internal_model,
    rational as rational,
)
from ._gradient import forward_gradient as forward_gradient
from ._metrics import (
    noncontact_rms_error as noncontact_rms_error,
    peak_contact_force as peak_contact_force,
    summary as summary,
)
from ._mjcf import mjcf_arm as mjcf_arm
from ._plant import Arm as Arm, table1_arm as table1_arm
from ._reference import Circle as Circle, circle as circle
from ._sampling import Sampling as Sampling
from ._scenario import (
    Scenario as Scenario,
    check_scenario as check_scenario,
    paper_scenario as paper_scenario,
)
from ._schedules import (
    Schedule as Schedule,
    constant as constant,
    from_function as from_function,
    sampled as sampled,
    sinusoid as sinusoid,
)
from ._simulate import simulate as simulate
from ._stability import (
    StabilityReport as StabilityReport,
    check_stability as check_stability,
    stability_penalty as stability_penalty,
)
from ._sweep import simulate_batch as simulate_batch, stack_scenarios as stack_scenarios, unstack as unstack
from ._wall import Wall as Wall, paper_wall as paper_wall

__version__ = "0.1.0"

__all__ = [
    # scenario
    "Scenario", "paper_scenario", "check_scenario", "Sampling",
    # rollout
    "simulate", "Trajectory", "check_step_size", "simulate_batch", "stack_scenarios", "unstack",
    "forward_gradient",
    # the parts a scenario is built from
    "Arm", "table1_arm", "mjcf_arm", "Wall", "paper_wall",
    "Filter", "first_order", "butterworth", "internal_model", "rational",
    "Schedule", "constant", "sinusoid", "sampled", "from_function", "Circle", "circle",
    # certify
    "check_stability", "stability_penalty", "StabilityReport",
    # results
    "summary", "section_iv_cases", "Case", "noncontact_rms_error", "peak_contact_force",
    # compiled programs kept between processes
    "enable_compilation_cache",
    # submodules (and ``plotting``, left out so that ``from udejax import *`` does not load matplotlib)
    "analysis", "batch", "controller", "metrics", "models", "plant", "schedules", "tune",
]

# Public submodules, imported when first used (``udejax.plotting``).
_LAZY_SUBMODULES = ("plotting",)

# Where each flat name of earlier releases lives now, as submodule: names
# (under the same name there, but ``MAP_AXES``, now ``analysis.AXES``).
_MOVED = {
    "plant": (
        "forward_kinematics", "jacobian", "jacobian_dot", "mass_matrix", "coriolis_matrix", "gravity",
        "friction_torque", "forward_dynamics", "cartesian_dynamics", "inverse_kinematics",
        "kinetic_energy", "potential_energy", "reach", "link2_moments", "contact_force", "normal_force",
    ),
    "controller": (
        "control", "StateSpace", "realize", "ude_blocks", "control_inputs", "impedance", "computed_torque",
        "impedance_acceleration", "controller_blocks", "closed_loop", "initial_state", "State",
        "CONTROLLERS", "sampled_control", "filter_bandwidth", "MAX_JOINT_RATE",
    ),
    "schedules": (
        "Constant", "Sinusoid", "Sampled", "FromFunction", "derivatives", "FunctionReference",
        "reference_derivatives",
    ),
    "metrics": (
        "free_rms_error", "max_wall_deformation", "force_variation", "in_contact",
        "first_contact_time", "contact_phase", "contact_events", "contact_impacts",
        "impacts_per_contact", "strikes", "contact_chatter", "ContactChatter", "control_peak",
        "control_rms", "error_rate", "velocity_overshoot", "velocity_target", "SUMMARY_KEYS",
        "MIN_STEADY_TIME",
    ),
    "analysis": (
        "ContactStability", "contact_matrix", "contact_modes", "contact_pose", "contact_times",
        "contact_stability", "first_order_band", "normal_inertia", "rk4_max_step", "FilterMap",
        "filter_map", "map_scenarios", "WorstPoint", "alpha_interval", "stability_times",
    ),
    "tune": (
        "tune_schedule", "grid_search", "TuningProblem", "TuningWeights", "TuningResult",
        "GridResult", "DEFAULT_TUNE", "FORCE_METRICS", "GRADIENT_MODES", "PARAMETERS",
        "measure_gradient_modes",
    ),
    "batch": ("share_scenarios", "run_batch", "BATCH_AXIS", "default_mesh"),
}
# old flat name -> (submodule, name there)
_DEPRECATED = {old: (sub, old) for sub, names in _MOVED.items() for old in names}
_DEPRECATED["MAP_AXES"] = ("analysis", "AXES")


def __getattr__(name):
    if name in _LAZY_SUBMODULES:
        return _importlib.import_module(f"{__name__}.{name}")
    if name in _DEPRECATED:
        sub, new = _DEPRECATED[name]
        _warnings.warn(f"{__name__}.{name} is now {__name__}.{sub}.{new}; the old name will be "
                      "removed in the next release", DeprecationWarning, stacklevel=2)
        return getattr(globals()[sub], new)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(__all__) | set(_LAZY_SUBMODULES) | {"__version__"})
