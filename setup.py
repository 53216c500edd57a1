"""Builds the C kernels of ``csglab/kernels/`` as optional setuptools extensions: plain shared libraries that
`csglab.ckernels` loads with ctypes (no Python module inside, so nothing to export). Where the build fails —
no C compiler, ``CC=false`` — the install goes on and csglab uses its torch path. The rest of the project's
metadata is in pyproject.toml."""

import importlib.util
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).parent
_spec = importlib.util.spec_from_file_location("csglab_ckernels", HERE / "csglab" / "ckernels.py")
ckernels = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ckernels)


class BuildKernels(build_ext):
    """build_ext for ctypes libraries: no ``PyInit_`` symbol to export, and none of Python's own CFLAGS that
    change the code (``-g``, ``-fwrapv``: signed overflow defined, which blocks some vectorisation), so the
    kernels compile exactly as ``cc`` with `csglab.ckernels.compile_flags` and ``-fPIC``."""

    def get_export_symbols(self, ext):
        return []

    def build_extensions(self):
        for attr in ("compiler_so", "compiler"):
            if hasattr(self.compiler, attr):
                flags = [f for f in getattr(self.compiler, attr) if f not in ("-g", "-fwrapv")]
                setattr(self.compiler, attr, flags)
        super().build_extensions()


# -ffast-math only when compiling (vectorised logf from glibc's libmvec; the sources use FLT_MAX, never inf,
# and clamp exp's argument, so finite-math is safe); linking without it keeps crtfastmath (which would flush
# denormals process-wide) out of the libraries.
FLAGS = ckernels.compile_flags()
KERNELS = [Extension(f"csglab._kernel_{name}", [f"csglab/kernels/{name}.c"],
                     depends=["csglab/kernels/build_cpu.h"],
                     define_macros=[("CSG_BUILD_CPU", f'"{ckernels.cpu_tag()}"')], extra_compile_args=FLAGS,
                     extra_link_args=["-fopenmp"], libraries=["m"], optional=True)
           for name in ckernels.KERNELS]

setup(ext_modules=KERNELS, cmdclass={"build_ext": BuildKernels})
