"""The C kernels, built by the standard mechanism and loaded with ctypes.

``pip install`` (``make lab`` / ``make test`` run it) builds each source of ``csglab/kernels/`` — ``scan.c``
(`csglab._cscan`), ``metrics.c`` (`csglab._cmetrics`), ``trace.c`` (`csglab._ctrace`) — as an optional
setuptools ``Extension`` (``setup.py``, with `compile_flags`) into a
plain shared library beside the package, ``csglab/_kernel_<name>.<EXT_SUFFIX>``. Each library says which
CPU it was built for (``csg_build_cpu()``, `cpu_tag`). `load` returns None, and the caller uses its torch
path, when the library is missing (no compiler at install time), was built on another CPU (a
``-march=native`` binary may hold instructions this one lacks), or ``CSGLAB_NO_CKERNEL=1``; the first two
say so once in a warning. Rebuild after moving the kit to another machine: ``pip install -e .``.

Only the standard library is imported here: ``setup.py`` reads `cpu_tag` from this file.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.machinery
import os
import platform
import warnings
from pathlib import Path

__all__ = ["KERNELS", "compile_flags", "cpu_tag", "library_path", "load"]

KERNELS: dict[str, tuple[str, ...]] = {
    "scan": ("csg_scan", "csg_epoch"),
    "metrics": ("csg_sdf", "tree_build", "grid_build", "mesh_distance", "kluger"),
    "trace": ("csg_trace",),
}
"""Each kernel source (``csglab/kernels/<name>.c``) and the functions its library exports (all return int)."""

_WARNED: set[str] = set()


def compile_flags() -> list[str]:
    """The kernels' compiler flags (``setup.py``): ``-O3 -march=native -ffast-math -fopenmp -Wall -Wextra``,
    and on x86-64 ``-mprefer-vector-width=512`` (GCC and Clang otherwise keep AVX-512 CPUs to 256-bit vectors;
    the scan measured 1.16x faster with 512)."""
    flags = ["-O3", "-march=native", "-ffast-math", "-fopenmp", "-Wall", "-Wextra"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        flags.append("-mprefer-vector-width=512")
    return flags


def cpu_tag() -> str:
    """A short hash of this machine's architecture, CPU model and instruction-set flags (Linux
    ``/proc/cpuinfo``; the architecture and processor name elsewhere)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
        keep = [line for line in info.splitlines() if line.startswith(("model name", "flags", "Features"))]
        text = "\n".join(dict.fromkeys(keep))
    except OSError:
        text = platform.processor()
    return hashlib.sha1((platform.machine() + "\n" + text).encode()).hexdigest()[:16]


def library_path(name: str) -> Path | None:
    """Where ``pip install`` put the library of kernel ``name`` (None when it was not built)."""
    here = Path(__file__).parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = here / f"_kernel_{name}{suffix}"
        if path.is_file():
            return path
    return None


def _warn(name: str, why: str) -> None:
    if name not in _WARNED:
        _WARNED.add(name)
        warnings.warn(f"csglab: the C kernel '{name}' {why}; using the slower torch path "
                      "(pip install -e . rebuilds it)", RuntimeWarning, stacklevel=3)


def load(name: str) -> ctypes.CDLL | None:
    """Kernel ``name``'s library (`KERNELS`), each function's result typed int; None (with one warning)
    when it was not built or was built for another CPU, and None with ``CSGLAB_NO_CKERNEL=1``."""
    if os.environ.get("CSGLAB_NO_CKERNEL") == "1":
        return None
    path = library_path(name)
    if path is None:
        _warn(name, "was not built when csglab was installed (no C compiler?)")
        return None
    try:
        lib = ctypes.CDLL(str(path))
        lib.csg_build_cpu.restype = ctypes.c_char_p
        built_for = lib.csg_build_cpu().decode()
    except (OSError, AttributeError) as e:
        _warn(name, f"could not be loaded from {path} ({e})")
        return None
    if built_for != cpu_tag():
        _warn(name, f"in {path.name} was built for another CPU ({built_for or 'unknown'}, this one is "
                    f"{cpu_tag()})")
        return None
    for fn in KERNELS[name]:
        getattr(lib, fn).restype = ctypes.c_int
    return lib
