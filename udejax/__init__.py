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
- ``udejax.export``: the UDE controller as real-time C.
- ``udejax.batch``: the batch path, on one device or a mesh.
- ``udejax.plotting``: matplotlib figures.

Float64 is switched on at import, unless the environment variable
``JAX_ENABLE_X64`` is set, in which case JAX's own setting is left alone
(``JAX_ENABLE_X64=0`` gives float32). ``Scenario.astype(jnp.float32)`` gives
a float32 rollout in a float64 session.

Every name and submodule is imported on first use, so that ``import udejax``
imports neither JAX (about 0.7 s) nor matplotlib (a dependency a headless
sweep does not need): a script answers ``--help`` without them.

The flat names of earlier releases (``udejax.run_batch``, ...) still resolve,
with a DeprecationWarning naming the new spelling; they go in the next release.
"""

import warnings as _warnings

from . import _config  # noqa: F401 (first: float64 and XLA's flags, before JAX starts)
from ._lazy import exports as _exports

# Every name below, and the public submodules, imported on first use
# (``_lazy``): ``import udejax`` itself imports no JAX.
_lazy_getattr, _lazy_dir = _exports(__name__, {
    "._cache": ("enable_compilation_cache",),
    "._cases": ("Case", "section_iv_cases"),
    "._engine": ("Trajectory", "check_step_size"),
    "._filters": ("Filter", "butterworth", "first_order", "internal_model", "rational"),
    "._gradient": ("forward_gradient",),
    "._metrics": ("noncontact_rms_error", "peak_contact_force", "summary"),
    "._mjcf": ("mjcf_arm",),
    "._plant": ("Arm", "table1_arm"),
    "._reference": ("Circle", "circle"),
    "._sampling": ("Sampling",),
    "._scenario": ("Scenario", "check_scenario", "paper_scenario"),
    "._schedules": ("Schedule", "constant", "from_function", "sampled", "sinusoid"),
    "._simulate": ("simulate",),
    "._stability": ("StabilityReport", "check_stability", "stability_penalty"),
    "._sweep": ("simulate_batch", "stack_scenarios", "unstack"),
    "._wall": ("Wall", "paper_wall"),
}, submodules=("analysis", "batch", "controller", "export", "metrics", "models", "plant", "schedules", "tune",
               "plotting"))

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
    "analysis", "batch", "controller", "export", "metrics", "models", "plant", "schedules", "tune",
]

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
    if name in _DEPRECATED:
        sub, new = _DEPRECATED[name]
        _warnings.warn(f"{__name__}.{name} is now {__name__}.{sub}.{new}; the old name will be "
                      "removed in the next release", DeprecationWarning, stacklevel=2)
        return getattr(_lazy_getattr(sub), new)
    return _lazy_getattr(name)


def __dir__():
    return sorted(set(__all__) | {"plotting", "__version__"})
