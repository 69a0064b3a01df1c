"""Float64 for udejax's rollouts, switched on before any other udejax module.

The package's first import, so that every module (and every array it makes
at import) already sees the setting. ``JAX_ENABLE_X64`` in the environment
means the user has chosen, and JAX's own setting is left alone.
"""

import os

import jax

if "JAX_ENABLE_X64" not in os.environ:
    jax.config.update("jax_enable_x64", True)
