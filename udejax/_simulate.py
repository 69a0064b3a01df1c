"""``simulate``: one rollout as a user calls it, checked and compiled.

The rollout itself is the engine's (``_engine``): this module checks the
scenario and its step, compiles ``rollout`` once per structure, and warns
if the rollout diverged.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from ._engine import Trajectory, check_step_size, rollout
from ._pytree import is_concrete
from ._scenario import Scenario, check_scenario

compiled_rollout = jax.jit(rollout)


def simulate(scenario: Scenario, check: bool = True) -> Trajectory:
    """Roll out ``scenario`` and return its Trajectory.

    jit-compiled; a second call with a scenario of the same structure does
    not recompile. Works under ``jax.vmap``, ``jax.grad``, ``jax.jacfwd``
    and their compositions. Under ``jax.vmap`` the members run as one
    batch through the same path as ``simulate_batch``. Under ``jax.grad``
    and ``jax.jacfwd``, for up to FORWARD_COLUMNS (16) perturbed scalars,
    the rollout's Jacobian is built in forward mode, one batch member per
    scalar; beyond that, reverse mode through the checkpointed scan.

    With concrete inputs and ``check=True`` it first validates the scenario
    (``check_scenario``, ``check_step_size``), raising ValueError naming the
    field, and warns if the rollout diverged. Under a transformation the
    value checks are skipped and ``Trajectory.diverged`` reports failure.
    """
    check_scenario(scenario, numeric=check)
    if check and is_concrete(scenario):
        # The step-size check compiles a linearisation of its own: about
        # 5 s for an MJCF arm, against 8 s for its rollout. The two are
        # traced, compiled and run side by side (XLA compiles without
        # Python's lock), and the check's verdict is awaited before the
        # trajectory is returned.
        with ThreadPoolExecutor(max_workers=1) as pool:
            verdict = pool.submit(check_step_size, scenario)
            traj = compiled_rollout(scenario)
            verdict.result()  # its ValueError, if the step is too large
    else:
        traj = compiled_rollout(scenario)
    # A concrete scenario inside someone's jit (closed over, not an argument)
    # still gives a traced trajectory: warn only on a value.
    if is_concrete(traj.diverged) and bool(traj.diverged):
        t = np.asarray(traj.t)[np.isnan(np.asarray(traj.x[:, 0]))]
        when = f" by t = {t[0]:.4g} s" if t.size else ""
        warnings.warn(
            f"udejax.simulate: the rollout diverged{when}; samples from then on are NaN "
            "(Trajectory.diverged is True)",
            RuntimeWarning,
            stacklevel=2,
        )
    return traj
