"""The exported C controller, compiled and driven through ctypes: what the
export tests share (``test_export.py``, ``test_export_blend.py``)."""

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from udejax import export

CC = shutil.which("cc")
# Warnings are errors: the export promises C99 that builds cleanly with them on.
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2"]

OK, TORQUE_LIMITED, RATE_LIMITED, BAD_INPUT = 0, 1, 2, 4


# ------------------------------------------------------------ the C, loaded


def compile_shared(export_: export.Export) -> Path:
    """The export's .c built as a shared library beside it."""
    src = Path(export_.source)
    lib = src.with_suffix(".so")
    subprocess.run([CC, *CFLAGS, "-shared", "-fPIC", str(src), "-o", str(lib), "-lm"],
                   check=True, capture_output=True, text=True)
    return lib


class Controller:
    """An exported controller, compiled and loaded: its C API through ctypes.

    Arrays are float64 NumPy; x [m], ẋ [m/s], f and F [N], q [rad],
    τ [N m], J [m/rad] (m × n, row-major).
    """

    def __init__(self, export_: export.Export):
        self.export = export_
        self.name = Path(export_.header).stem
        header = Path(export_.header).read_text()
        N = self.name.upper()

        def define(key):
            return int(re.search(rf"#define {N}_{key} (\d+)", header)[1])

        self.m, self.n, nz = define("AXES"), define("JOINTS"), define("STATES")
        assert f"{N}_OK = {OK}, {N}_TORQUE_LIMITED = {TORQUE_LIMITED}, {N}_RATE_LIMITED = {RATE_LIMITED}, " \
               f"{N}_BAD_INPUT = {BAD_INPUT}" in header  # the codes these tests read

        class State(ctypes.Structure):  # the header's <name>_state, field for field
            _fields_ = [("z", ctypes.c_double * max(nz, 1) * self.m),
                        ("tau_prev", ctypes.c_double * self.n),
                        ("k", ctypes.c_long), ("started", ctypes.c_int),
                        ("F_prev", ctypes.c_double * self.m), ("tau_known", ctypes.c_int)]

        # Backed by a generous buffer, so that a struct grown in the C cannot
        # overrun what Python allocated.
        self._buffer = ctypes.create_string_buffer(max(4096, ctypes.sizeof(State)))
        self.state = State.from_buffer(self._buffer)
        self.lib = ctypes.CDLL(str(compile_shared(export_)))
        for fn in ("init", "set_torque", "force", "torque", "step"):
            # _step is Table I's arm's only.
            setattr(self, "_" + fn, getattr(self.lib, f"{self.name}_{fn}", None))
        self.init()

    def init(self):
        self._init(ctypes.byref(self.state))

    @staticmethod
    def _arg(a):
        """``(array, pointer)``; the pointer keeps the array alive (NumPy's
        ``data_as``), and the callers keep both until the call returns."""
        a = np.ascontiguousarray(a, dtype=np.float64)
        return a, a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _out(self, size):
        """An output array, NaN until the C writes it, so that an entry it
        leaves unwritten shows."""
        return self._arg(np.full(size, np.nan))

    def set_torque(self, tau_now):
        """``<name>_set_torque``: the robot's torque [N m] now, after ``init``."""
        arg = self._arg(tau_now)
        self._set_torque(ctypes.byref(self.state), arg[1])

    def force(self, x, xdot, f):
        """``(F, status)`` of one sample of ``<name>_force``."""
        args = [self._arg(v) for v in (x, xdot, f)]
        F, pF = self._out(self.m)
        return F, self._force(ctypes.byref(self.state), *(p for _, p in args), pF)

    def torque(self, J, F, q=None, qdot=None):
        """``(τ, status)`` of ``<name>_torque``; q [rad] and q̇ [rad/s] too
        for an arm with a posture, whose ``_torque`` takes them."""
        args = [self._arg(v) for v in ((J, q, qdot, F) if q is not None else (J, F))]
        tau, pt = self._out(self.n)
        return tau, self._torque(ctypes.byref(self.state), *(p for _, p in args), pt)

    def step(self, q, x, xdot, f):
        """``(F, τ, status)`` of one sample of ``<name>_step`` (Table I's arm)."""
        args = [self._arg(v) for v in (q, x, xdot, f)]
        (F, pF), (tau, pt) = self._out(self.m), self._out(self.n)
        return F, tau, self._step(ctypes.byref(self.state), *(p for _, p in args), pF, pt)

    def drive(self, traj):
        """From init, one ``_step`` per recorded sample of ``traj``: ``(F (N, m),
        τ (N, n), status (N,))``."""
        self.init()
        q, x, xdot, f = (np.asarray(getattr(traj, k)) for k in ("q", "x", "xdot", "f"))
        out = [self.step(q[k], x[k], xdot[k], f[k]) for k in range(q.shape[0])]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]),
                np.array([o[2] for o in out]))


def relative(c, jax_values):
    """max over samples of |C − JAX| / max(peak |JAX| of that column over the run, 1e-12)."""
    jax_values = np.asarray(jax_values)
    peak = np.maximum(np.abs(jax_values).max(axis=0), 1e-12)
    return float((np.abs(np.asarray(c) - jax_values) / peak).max())
