"""The two process settings udejax makes at import, before any other module.

The package's first import, so that every module (and every array it makes
at import) already sees them. Each leaves a choice the user has made alone.

- **Float64.** ``jax_enable_x64`` is switched on, unless ``JAX_ENABLE_X64``
  is set in the environment (then JAX's own setting stands;
  ``JAX_ENABLE_X64=0`` gives float32). Where JAX is not imported yet, this
  is done by setting ``JAX_ENABLE_X64=1`` in the environment, which JAX
  reads at import, so that ``import udejax`` need not import JAX itself;
  processes started from this one inherit it.
- **XLA's classic CPU loop emitters.** ``--xla_cpu_use_fusion_emitters=false``
  is added to ``XLA_FLAGS``, unless ``XLA_FLAGS`` already names that flag.
  Measured on a 2-core x86-64 CPU (``benchmarks/run.py``), XLA's newer
  fusion emitters compile the rollouts 1.2-2x slower and run the batch path
  about 1.7x slower, while a single rollout runs as fast with either; the
  results agree to rounding (2e-15 m over the paper's 16 s). XLA reads
  ``XLA_FLAGS`` when its CPU backend starts, so this holds only if udejax is
  imported before JAX first computes anything; otherwise the process keeps
  the emitters it started with (same results, slower batches).
"""

import os
import sys

if "JAX_ENABLE_X64" not in os.environ:
    if "jax" in sys.modules:  # imported before udejax: its flags are read, so set this one
        sys.modules["jax"].config.update("jax_enable_x64", True)
    else:  # read by JAX when it is first imported (udejax imports it only when first used)
        os.environ["JAX_ENABLE_X64"] = "1"

_EMITTERS = "--xla_cpu_use_fusion_emitters"
if _EMITTERS.lstrip("-") not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_EMITTERS}=false".strip()
