"""Subprocesses that tests start early, so that they run beside the suite.

Some tests run Python in a subprocess: the README's blocks in a fresh
interpreter, a sweep on four forced host devices, the settings made at
import. While one runs, the suite's own process waits on it, and one of the
machine's two cores has little to do. So such a test registers its command
when its module is imported (``spawn``); when collection ends, conftest.py
starts the commands of the tests that were selected (``start``), one at a
time in a background thread and in collection order, and the test reads its
result with ``result``, waiting for it if need be. A command that no one
started (a test called outside pytest) runs when its result is asked for.

Each command is run as ``subprocess.run(args, capture_output=True,
text=True, **kwargs)`` would run it, timeout included.
"""

from __future__ import annotations

import subprocess
import threading
from concurrent.futures import Future

# test id ("test_package.py::test_name[param]") -> {key: (args, kwargs)}
_COMMANDS: dict[str, dict[str, tuple]] = {}
_FUTURES: dict[tuple[str, str], Future] = {}
_RUNNING: list[subprocess.Popen] = []
_STOPPED = threading.Event()
# Held while a command starts and while ``stop`` kills: none starts after it.
_LOCK = threading.Lock()


def spawn(test: str, key: str, args, **kwargs) -> None:
    """Register ``args`` as the command ``key`` of the test ``test``, given as
    its file's name and its name, e.g. ``"test_kernel.py::test_sweep"``."""
    _COMMANDS.setdefault(test, {})[key] = (args, kwargs)


def _run(args, timeout=None, **kwargs) -> subprocess.CompletedProcess:
    with _LOCK:
        if _STOPPED.is_set():
            raise RuntimeError("background: the session is over")
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)
        _RUNNING.append(proc)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    finally:
        _RUNNING.remove(proc)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def start(test_ids) -> None:
    """Start, in one background thread, the commands of the tests ``test_ids``
    (pytest node ids), in their order."""
    jobs = []
    for node in test_ids:
        test = node.rsplit("/", 1)[-1]
        for key, command in _COMMANDS.get(test, {}).items():
            future = Future()
            _FUTURES[test, key] = future
            jobs.append((future, command))
    if not jobs:
        return

    def work():
        for future, (args, kwargs) in jobs:
            try:
                future.set_result(_run(args, **kwargs))
            except BaseException as err:  # handed to the test that reads it
                future.set_exception(err)

    # A daemon thread: a session that ends early does not wait for the rest.
    threading.Thread(target=work, name="background-subprocesses", daemon=True).start()


def stop() -> None:
    """Kill the command that is running, if any, and start no other (the
    session is over)."""
    with _LOCK:
        _STOPPED.set()
        for proc in _RUNNING:
            proc.kill()


def result(test: str, key: str) -> subprocess.CompletedProcess:
    """The finished command ``key`` of ``test``, as ``subprocess.run`` returns it."""
    future = _FUTURES.get((test, key))
    if future is None:
        args, kwargs = _COMMANDS[test][key]
        return _run(args, **kwargs)
    return future.result()
