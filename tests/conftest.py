"""Test configuration: float64 everywhere, as a README user gets it; and the
tests' subprocesses started as soon as the tests are collected, to run
beside the rest of the suite (background.py)."""

import background
import jax

jax.config.update("jax_enable_x64", True)


def pytest_collection_finish(session):
    background.start(item.nodeid for item in session.items)


def pytest_sessionfinish(session, exitstatus):
    background.stop()
