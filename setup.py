"""Builds the native rollout (udejax/_engine/native/rollout.cc) as an optional extension.

The metadata lives in pyproject.toml; this file only adds the C++ kernel.
It needs XLA's FFI headers, which jaxlib ships (jax.ffi.include_dir()), so
jax is a build requirement. Where no compiler is found, or the build fails,
the install goes on without it and udejax takes the JAX path at run time.
"""

import os
import subprocess
import sys
import tempfile

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCE = "udejax/_engine/native/rollout.cc"
NAME = "udejax._engine._native_rollout"


def _accepts(compiler: str, flag: str) -> bool:
    """Whether the C++ compiler takes ``flag`` (``-march=native`` is not universal)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "probe.cc")
        with open(src, "w") as f:
            f.write("int main() { return 0; }\n")
        try:
            done = subprocess.run([compiler, flag, src, "-o", os.path.join(tmp, "probe")],
                                  capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return False
        return done.returncode == 0


class OptionalBuildExt(build_ext):
    """build_ext that warns and goes on where the native rollout cannot be built."""

    def build_extension(self, ext):
        try:
            import jax.ffi

            ext.include_dirs.append(jax.ffi.include_dir())
            cxx = self.compiler.compiler_so[0] if getattr(self.compiler, "compiler_so", None) else "c++"
            # Built for the machine it is installed on: the kernel's vectors
            # of four doubles need AVX2 to be fast. UDEJAX_MARCH overrides.
            march = "-march=" + os.environ.get("UDEJAX_MARCH", "native")
            if _accepts(cxx, march):
                ext.extra_compile_args.append(march)
            super().build_extension(ext)
        except Exception as err:  # noqa: BLE001 - any failure leaves the JAX path, which is complete
            sys.stderr.write(f"udejax: the native rollout was not built ({err}); rollouts will take the "
                             "JAX path.\n")


setup(
    ext_modules=[Extension(
        NAME,
        sources=[SOURCE],
        language="c++",
        # -ffp-contract=off: no fused multiply-adds, so the C++ kernel rounds
        # as XLA's CPU code does and the two paths agree to a few ulps.
        extra_compile_args=["-O3", "-g0", "-std=c++17", "-ffp-contract=off"],
        optional=True,
    )],
    cmdclass={"build_ext": OptionalBuildExt},
)
