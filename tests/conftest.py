"""Test configuration: float64 everywhere, as a README user gets it, and
XLA's compiled programs kept on disk between runs.

Most of the suite's time is tracing and compiling rollouts, and both are
single-threaded, so the README runs the suite in one pytest-xdist worker
per core (``-n auto --dist loadfile``: each file's tests stay in one
worker, so a module's fixtures are built once). JAX's persistent
compilation cache keeps each compiled program under ``out/xla-cache`` (git
ignores ``out/``), keyed by the program itself, the compile options, the
XLA flags and the JAX version, so a later run compiles only what changed.
A run from a clean checkout, as CI's, compiles everything.

The workers share that folder. A size limit makes JAX take a file lock
(``filelock``) around each read and write of it, so that no process reads
a program that another is still writing; it also drops the least recently
used programs beyond 1 GiB. The limit is set through the environment, so
that a test's subprocess that is pointed at the same folder locks it too.
Delete the folder to time a cold run. Set ``JAX_COMPILATION_CACHE_DIR`` to
keep the cache elsewhere. (``out/jax-cache``, the folder of earlier
versions of this file, was written without the lock's access-time files,
which the size limit's scan needs; it is no longer read and can be deleted.)
"""

import os
from pathlib import Path

os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2**30))
# The scripts a test runs in a subprocess turn on udejax's cache
# (``enable_compilation_cache``): into the suite's folder, not the user's.
os.environ.setdefault("UDEJAX_CACHE_DIR", str(Path(__file__).resolve().parents[1] / "out" / "xla-cache"))

import jax  # noqa: E402  (reads the environment above at import)

jax.config.update("jax_enable_x64", True)

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    jax.config.update("jax_compilation_cache_dir", str(Path(__file__).resolve().parents[1] / "out" / "xla-cache"))
# Every rollout, batch and gradient program, not JAX's eager single operations
# (each compiles in milliseconds; reading them back would cost about as much).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.05)


# ------------------------------------------------ what each test compiles
#
# With UDEJAX_TEST_COSTS set to a folder, each worker writes there, per
# test, the JAX programs it compiled or read back and the seconds spent
# tracing, lowering and compiling them (JAX's monitoring events), as
# costs-<worker>.json; benchmarks/test_costs.py runs the suite so and
# tabulates them per file (docs/architecture.md, "Running the tests").

_COSTS_DIR = os.environ.get("UDEJAX_TEST_COSTS")
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
           "/jax/core/compile/backend_compile_duration": "compile_s"}
_costs: dict = {}
_current = [None]

if _COSTS_DIR:
    import json

    import pytest

    def _listen(event, seconds, **kwargs):
        field = _EVENTS.get(event)
        if field is None or _current[0] is None:
            return
        row = _costs.setdefault(_current[0], dict(programs=0, trace_s=0.0, lower_s=0.0, compile_s=0.0))
        row[field] += seconds
        if field == "compile_s":
            row["programs"] += 1

    jax.monitoring.register_event_duration_secs_listener(_listen)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        # Setup included: a module's fixtures compile in its first test's.
        _current[0] = item.nodeid
        yield
        _current[0] = None

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        os.makedirs(_COSTS_DIR, exist_ok=True)
        with open(os.path.join(_COSTS_DIR, f"costs-{worker}.json"), "w") as fh:
            json.dump(_costs, fh)
