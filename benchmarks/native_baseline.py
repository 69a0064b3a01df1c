"""The plain C baseline (``native_baseline.c``): build, load and call it.

The C file is ``baselines.rk4_batch``'s algorithm (paper scenario, B rollouts
that differ in a stiffness offset dK, RK4 at a fixed step, the whole
trajectory recorded every ``record_every`` steps) written the way udejax's
kernel is fast: structure of arrays over chunks of 64 members, time terms
once per stage time, one range reduction for sin and cos and a series shift
between RK4 stages. It evaluates the wall law as written at every stage (no
contact switches located), so it is the limit udejax's engine is measured
against, and it matches udejax to rounding only before the first contact.

It is compiled at first use with the system's C compiler (``$CC``, else
``cc``, ``gcc`` or ``clang``) into ``out/benchmarks/`` (ignored by git), under
a name that hashes the source, the compiler and the flags, so that a change
to any of them builds anew.

- ``rk4_batch(dk, t_final, dt, record_every) -> (t, records)``;
- ``field(records, name)``: one recorded quantity, e.g. ``"x"``;
- ``compiler_info()`` and ``cpu_model()``: what the ratios to it depend on.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SOURCE = os.path.join(HERE, "native_baseline.c")
BUILD_DIR = os.path.join(ROOT, "out", "benchmarks")  # ignored by git
BASE_FLAGS = ("-O3", "-std=c99", "-shared", "-fPIC")
NATIVE_FLAG = "-march=native"
DT = 1e-4

# The 20 doubles of a record, in the C file's order: each quantity a pair,
# with the name udejax's Trajectory gives it.
FIELDS = ("q", "qdot", "x", "xdot", "xd", "xd_dot", "f", "F", "tau", "z")
N_FIELDS = 2 * len(FIELDS)


def field(records: np.ndarray, name: str) -> np.ndarray:
    """One recorded quantity, ``(..., 2)``, from ``records: (..., 20)``.

    ``name``: one of FIELDS (units: q [rad], qdot [rad/s], x [m], xdot [m/s],
    xd [m], xd_dot [m/s], f [N], F [N], tau [N m], z [N]).
    """
    i = FIELDS.index(name)
    return records[..., 2 * i:2 * i + 2]


def _compiler():
    """The C compiler's command: ``$CC``, else the first of cc, gcc, clang on PATH."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise RuntimeError(f"no C compiler found (tried {', '.join(candidates)}; set CC to one) "
                       "to build the native baseline")


def _run(cmd):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@functools.lru_cache(maxsize=None)
def _build():
    """``(path, flags)`` of the shared library, built if not already there.

    ``-march=native`` is dropped if the compiler refuses it (the library is
    then built for the compiler's default target, and is slower).
    """
    cc = _compiler()
    with open(SOURCE, "rb") as fh:
        source = fh.read()
    os.makedirs(BUILD_DIR, exist_ok=True)
    target = str(_march_native(cc)).encode()
    errors = []
    for flags in ((NATIVE_FLAG, *BASE_FLAGS), BASE_FLAGS):
        # The target of -march=native is part of the key: a build directory
        # shared between machines must not hand one CPU another's library.
        key = hashlib.sha256(b"\0".join([source, cc.encode(), " ".join(flags).encode(),
                                         target])).hexdigest()[:16]
        lib = os.path.join(BUILD_DIR, f"native_baseline-{key}.so")
        if os.path.exists(lib):
            return lib, flags
        # Build under a temporary name and rename: two processes building at
        # once (the benchmark's children) never load a half-written file.
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=BUILD_DIR)
        os.close(fd)
        res = _run([cc, *flags, SOURCE, "-o", tmp, "-lm"])
        if res.returncode == 0:
            os.replace(tmp, lib)
            return lib, flags
        os.unlink(tmp)
        errors.append(f"{cc} {' '.join(flags)}: {res.stderr.strip()}")
    raise RuntimeError("could not build the native baseline:\n" + "\n".join(errors))


@functools.lru_cache(maxsize=None)
def _library():
    lib = ctypes.CDLL(_build()[0])
    f = lib.udejax_baseline_rk4
    f.restype = ctypes.c_int
    vec = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    f.argtypes = [vec, ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.c_long, vec]
    lib.udejax_baseline_chunk.restype = ctypes.c_int
    lib.udejax_baseline_chunk.argtypes = []
    return lib


def rk4_batch(dk, t_final: float, dt: float = DT, record_every: int = 10):
    """B rollouts of the paper scenario in C, one thread.

    ``dk: (B,)`` stiffness offsets [N/m] (K_d(t) = 10 sin(πt/2) + 20 + dK);
    horizon ``t_final`` [s], step ``dt`` [s]. Like udejax, it runs
    ``n_steps // record_every`` blocks of ``record_every`` steps, n_steps =
    round(t_final / dt).

    Returns ``(t, records)``: sample times ``t: (N,)`` [s], N = n_steps //
    record_every + 1 (the initial state first), and ``records: (B, N, 20)``,
    per member and sample the pairs of FIELDS (see ``field``): q, qdot, x,
    xdot, xd, xd_dot, f, F, tau (the control torque Jᵀ F), z.
    """
    dk = np.ascontiguousarray(np.atleast_1d(np.asarray(dk, dtype=np.float64)))
    if dk.ndim != 1:
        raise ValueError(f"dk must be (B,), got shape {dk.shape}")
    record_every = int(record_every)
    n_steps = int(round(t_final / dt))
    n_rec = n_steps // record_every + 1
    out = np.empty((dk.shape[0], n_rec, N_FIELDS))
    rc = _library().udejax_baseline_rk4(dk, dk.shape[0], n_steps, float(dt), record_every, out)
    if rc != 0:
        raise ValueError(f"udejax_baseline_rk4 refused its arguments (rc={rc}): dt={dt}, "
                         f"record_every={record_every}, t_final={t_final}")
    # The sample times as udejax forms them: (sample index · record_every) · dt.
    t = (np.arange(n_rec) * record_every) * dt
    return t, out


def chunk() -> int:
    """Members the C code processes at once (the length of its inner loops)."""
    return int(_library().udejax_baseline_chunk())


def _march_native(cc):
    """What ``-march=native`` resolves to for ``cc`` (gcc's ``-Q --help=target``), or None."""
    try:
        res = _run([cc, NATIVE_FLAG, "-Q", "--help=target"])
    except (OSError, subprocess.SubprocessError):
        return None
    for line in res.stdout.splitlines():
        parts = line.split()
        # The line "  -march=   znver3"; later lines list the valid values.
        if len(parts) == 2 and parts[0] == "-march=":
            return parts[1]
    return None


def compiler_info() -> dict:
    """The compiler command and version, the flags of the build in use, and
    what ``-march=native`` resolves to (None where the compiler does not say,
    e.g. clang)."""
    cc = _compiler()
    lib, flags = _build()
    try:
        version = _run([cc, "--version"]).stdout.strip().splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        version = None
    return dict(command=cc, version=version, flags=" ".join(flags), march_native=_march_native(cc),
                library=os.path.relpath(lib, ROOT), chunk=chunk())


def cpu_model() -> dict:
    """The CPU: ``model_name``, ``family`` and ``model`` from /proc/cpuinfo
    (Linux), else what ``platform`` says (``model_name`` only)."""
    info = dict(model_name=None, family=None, model=None)
    keys = {"model name": "model_name", "cpu family": "family", "model": "model"}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                name, _, value = line.partition(":")
                key = keys.get(name.strip())
                if key and info[key] is None:
                    info[key] = value.strip()
                if not line.strip() and info["model_name"]:
                    break  # the first processor's block is enough
    except OSError:
        pass
    if info["model_name"] is None:
        info["model_name"] = platform.processor() or platform.machine() or None
    return info
