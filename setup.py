"""Build of the optional compiled kernels (the rest of the package is in pyproject.toml).

The plant kernel (controller/sim/kernel.py) and the muscle paths (controller/model/
geometry_kernel.py) are plain Python that Cython compiles, in its pure-Python mode with the
``.pxd`` files beside them, into C extensions when Cython and a C compiler are there. If either is
missing or the build fails, the install goes on without them and the same ``.py`` files run as
Python: the same results, slower (docs/simulator.md). ``AIRGAIT_PURE_PYTHON=1`` skips the build.

Floating point stays as the Python version computes it: no -ffast-math, and -ffp-contract=off so
that the compiler fuses no multiply-add (which would round differently). -O3 (inlining, no
reordering of floating point without -ffast-math) and libm linked by name (-lm: exp and sincos
bound to glibc's current versions rather than the compatibility wrappers of unversioned
symbols; the same functions Python's math module calls) are for speed only: the same bits.
"""

from __future__ import annotations

import os
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext

KERNELS = ["controller/model/geometry_kernel.py", "controller/model/pam_kernel.py", "controller/sim/kernel.py"]
C_FLAGS = ["-O3", "-ffp-contract=off", "-fno-fast-math"]


class OptionalBuildExt(build_ext):
    """build_ext that warns and carries on when a kernel cannot be compiled."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as error:  # no compiler, no Python headers ...
            self._skip(error)
        if self.inplace or getattr(self, "editable_mode", False):
            _compile_bytecode()

    def build_extension(self, ext) -> None:
        try:
            super().build_extension(ext)
        except Exception as error:
            self._skip(error, ext.name)

    @staticmethod
    def _skip(error: Exception, name: str = "kernels") -> None:
        print(f"airgait: not compiling {name} ({error}); the pure-Python kernel will run (slower, same results)",
              file=sys.stderr)


def _compile_bytecode() -> None:
    """Write the package's bytecode next to the sources of an editable install: where bytecode
    writing is off (PYTHONDONTWRITEBYTECODE), Python would otherwise compile every module of
    the project on every run (~0.15 s); it still reads the cached files, and ignores stale ones."""
    import compileall

    root = os.path.dirname(os.path.abspath(__file__))
    for package in ("controller", "app"):
        compileall.compile_dir(os.path.join(root, package), quiet=1)


def extensions() -> list:
    if os.environ.get("AIRGAIT_PURE_PYTHON"):
        return []
    try:
        from Cython.Build import cythonize
        from setuptools import Extension
    except ImportError:
        print("airgait: Cython not available; the pure-Python kernel will run (slower, same results)",
              file=sys.stderr)
        return []
    modules = [Extension(path[:-3].replace("/", "."), [path], extra_compile_args=C_FLAGS, libraries=["m"]) for path in KERNELS]
    try:
        return cythonize(modules, language_level=3, quiet=True, compiler_directives={
            "boundscheck": False, "wraparound": False, "initializedcheck": False, "cdivision": True,
            "binding": True, "embedsignature": True,
        })
    except Exception as error:
        print(f"airgait: Cython could not translate the kernels ({error}); the pure-Python kernel will run",
              file=sys.stderr)
        return []


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
