"""JAX's persistent compilation cache, in a folder per user and per machine.

A new Python process compiles every program again: XLA's compiled code
lives in the process. JAX can keep it on disk instead, keyed by the
program, its compile options, the XLA flags and the JAX version, so that a
second process reads back what a first one compiled. ``import udejax``
does not turn this on, since the setting is the whole process's (every JAX
program the user runs would be written to udejax's folder);
``enable_compilation_cache()`` does, in one line, and udejax's scripts and
examples call it first.

The folder is per machine as well as per user. XLA compiles for the CPU it
runs on (its features, as ``-march=native`` would), and JAX's key does not
name them: a home directory shared between machines of different CPUs
would otherwise hand one machine code built for another. The machine's
subfolder is named by a digest of the CPU's model and feature flags, the
JAX and jaxlib versions and the built native kernel, whose FFI handlers the
cached programs call by name.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import sys

import jax
import jaxlib

from ._engine import built_library_path

# The environment variable that moves the cache (a folder) or turns it off
# (one of OFF).
ENV = "UDEJAX_CACHE_DIR"
OFF = ("0", "off", "none", "false")
# Programs that compile faster than this are not kept [s]: reading one back
# costs about as much. JAX's default, 1 s, would keep almost none of
# udejax's, which with the native kernel compile in 0.1-0.3 s.
MIN_COMPILE_TIME_S = 0.05
# The cache's size limit [bytes]: JAX then drops the least recently used
# programs beyond it, and locks the folder around each read and write
# (with the ``filelock`` package, where it is installed).
MAX_SIZE_BYTES = 2**30


def default_folder() -> str:
    """The per-user cache folder: ``$XDG_CACHE_HOME/udejax`` (else
    ``~/.cache/udejax``) on Linux, ``~/Library/Caches/udejax`` on macOS,
    ``%LOCALAPPDATA%\\udejax`` on Windows."""
    if sys.platform == "darwin":
        return os.path.join(os.path.expanduser("~"), "Library", "Caches", "udejax")
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return os.path.join(os.environ["LOCALAPPDATA"], "udejax")
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "udejax")


def _cpu_description() -> str:
    """The CPU's model and feature flags as the OS reports them (Linux:
    ``/proc/cpuinfo``'s first processor), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo") as fh:
            lines = fh.read().split("\n\n")[0].splitlines()
        keep = ("vendor_id", "cpu family", "model", "model name", "flags", "Features", "CPU implementer",
                "CPU part")
        return "\n".join(ln for ln in lines if ln.split(":")[0].strip() in keep)
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _native_digest() -> str:
    """A digest of the built native kernel's file, or "none"."""
    lib = built_library_path()
    if lib is None:
        return "none"
    with open(lib, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def machine_key(cpu: str | None = None) -> str:
    """16 hex digits naming this machine's cache subfolder: a digest of the
    CPU description (``cpu``, by default this machine's), the JAX and
    jaxlib versions and the native kernel."""
    parts = (_cpu_description() if cpu is None else cpu, platform.machine(), jax.__version__, jaxlib.__version__,
             _native_digest())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def enable_compilation_cache(folder: str | None = None) -> str | None:
    """Turns on JAX's persistent compilation cache for this process; returns
    the folder it writes to, or None where it stays off.

    Precedence, first match wins:

    1. a cache folder JAX already has (``JAX_COMPILATION_CACHE_DIR``, or
       ``jax.config.update("jax_compilation_cache_dir", ...)``): left as
       it is, with JAX's other cache settings;
    2. ``UDEJAX_CACHE_DIR`` set to 0, off, none or false: off;
    3. ``folder``, else ``UDEJAX_CACHE_DIR``, else ``default_folder()``,
       with a subfolder for this machine (``machine_key``).

    Call it before the first compile: programs compiled earlier in the
    process are not written. In the folder it chooses, programs that
    compiled in ``MIN_COMPILE_TIME_S`` or more are kept, to ``MAX_SIZE_BYTES``
    (each unless the environment variable JAX reads for it is set).
    """
    existing = jax.config.jax_compilation_cache_dir
    if existing:
        return existing
    env = os.environ.get(ENV)
    if folder is None and env is not None and env.strip().lower() in OFF + ("",):
        return None
    base = folder if folder is not None else (env or default_folder())
    path = os.path.join(os.path.abspath(os.path.expanduser(base)), machine_key())
    os.makedirs(path, exist_ok=True)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    if "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ and importlib.util.find_spec("filelock"):
        jax.config.update("jax_compilation_cache_max_size", MAX_SIZE_BYTES)
    jax.config.update("jax_compilation_cache_dir", path)
    return path
