"""Test configuration: float64 everywhere, as a README user gets it; XLA's
compiled programs kept on disk between runs; and the tests' subprocesses
started as soon as the tests are collected, to run beside the rest of the
suite (background.py).

Most of the suite's time is tracing and compiling rollouts. JAX's persistent
compilation cache keeps each compiled program under ``out/jax-cache`` (git
ignores ``out/``), keyed by the program itself, the compile options, the
XLA flags and the JAX version, so a later run compiles only what changed.
A run from a clean checkout, as CI's, compiles everything. The folder keeps
every program it was given (about 10 MB for one version of the code; a
size limit would need the ``filelock`` package): delete it to free the
space or to time a cold run. Set ``JAX_COMPILATION_CACHE_DIR`` to keep the
cache elsewhere.
"""

import os
from pathlib import Path

import background
import jax

jax.config.update("jax_enable_x64", True)

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    jax.config.update("jax_compilation_cache_dir", str(Path(__file__).resolve().parents[1] / "out" / "jax-cache"))
# Every rollout, batch and gradient program, not JAX's eager single operations
# (each compiles in milliseconds; reading them back would cost about as much).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.05)


def pytest_collection_finish(session):
    if not session.config.option.collectonly:
        background.start(item.nodeid for item in session.items)


def pytest_sessionfinish(session, exitstatus):
    background.stop()
