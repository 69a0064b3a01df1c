"""The rollout engine: every way udejax steps the closed loop in time.

Private, like every module whose name starts with an underscore; the rest
of udejax imports the names below from here and nothing from the modules
inside. Bottom-up:

- ``events``: contact switches inside one RK4 step (the control flow of
  the search; each path brings its own stages and probe).
- ``kernel``: the closed loop in scalars, batch last (the fast path's
  right-hand side, RK4 step and split step).
- ``loop``: the closed loop in vectors and matrices, as the paper writes
  it, and what every path shares: ``State``, ``Trajectory``, the health
  test, the controller's start, the records.
- ``sampled``: the sampled-data rollout (zero-order hold, noise, delay,
  saturation).
- ``fast``: RK4 of the kernel in ``lax.scan``, one rollout or a batch.
- ``rules``: ``rollout``, one rollout with its own vmap and jvp rules.
- ``reference``: the matrix form stepped, which the tests hold the fast
  path to.
- ``rk4_region``: where on a ray of the complex plane RK4 stays stable.
- ``step_size``: is dt small enough for RK4 to stay stable.
- ``native``: the C kernel of the fast path, where it was built.
"""

from .fast import BATCH_CHUNK as BATCH_CHUNK, rollout_batch as rollout_batch, rollout_single as rollout_single
from .loop import (
    MAX_JOINT_RATE as MAX_JOINT_RATE,
    State as State,
    Trajectory as Trajectory,
    closed_loop as closed_loop,
    controller_blocks as controller_blocks,
    initial_state as initial_state,
)
from .native import built_library_path as built_library_path
from .reference import reference_rollout as reference_rollout
from .rk4_region import ray_limits as ray_limits
from .rules import FORWARD_COLUMNS as FORWARD_COLUMNS, rollout as rollout, rollout_members as rollout_members
from .sampled import zoh as zoh
from .step_size import (
    check_step_size as check_step_size,
    first_step_size_failure as first_step_size_failure,
)
