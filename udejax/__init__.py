"""udejax: a differentiable JAX simulator of UDE-based variable impedance control.

``import udejax as u`` gives what a user needs to build, run, batch,
differentiate and certify a scenario (``u.Scenario``, ``u.simulate``,
``u.simulate_batch``, ``u.forward_gradient``, ``u.check_stability``, ...).
The rest lives in public submodules, by purpose:

- ``udejax.plant``: the arm and the wall; arms from MJCF models (MuJoCo MJX),
  and (``udejax.plant.models``) the MJCF models shipped with udejax.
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
"""

from . import _config  # noqa: F401 (first: float64 and XLA's flags, before JAX starts)
from ._lazy import exports as _exports

# Every name below, and the public submodules, imported on first use
# (``_lazy``): ``import udejax`` itself imports no JAX.
__getattr__ = _exports(__name__, {
    "._cache": ("enable_compilation_cache",),
    "._cases": ("Case", "section_iv_cases"),
    "._engine": ("Trajectory", "check_step_size"),
    "._gradient": ("forward_gradient",),
    "._scenario": ("Scenario", "check_scenario", "paper_scenario"),
    "._simulate": ("simulate",),
    ".analysis": ("StabilityReport", "check_stability", "stability_penalty"),
    ".batch": ("simulate_batch", "stack_scenarios", "unstack"),
    ".controller": ("Filter", "Sampling", "butterworth", "first_order", "internal_model", "rational"),
    ".metrics": ("noncontact_rms_error", "peak_contact_force", "summary"),
    ".plant": ("Arm", "Wall", "mjcf_arm", "paper_wall", "table1_arm"),
    ".schedules": ("Circle", "Schedule", "circle", "constant", "from_function", "sampled", "sinusoid"),
}, submodules=("analysis", "batch", "controller", "export", "metrics", "plant", "schedules", "tune", "plotting"))[0]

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
    "analysis", "batch", "controller", "export", "metrics", "plant", "schedules", "tune",
]


def __dir__():
    return sorted(set(__all__) | {"plotting", "__version__"})
