"""Test configuration: float64 everywhere, as a README user gets it."""

import jax

jax.config.update("jax_enable_x64", True)
