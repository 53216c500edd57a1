"""The C kernels' sources: real files in csglab/kernels, clean under -Wall -Wextra, not strings in Python; and
every csglab module within the house limit of 600 lines."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "csglab"
KERNELS = sorted((PACKAGE / "kernels").glob("*.c"))


def test_kernel_sources_are_files_read_by_their_bindings():
    from csglab import _cmetrics, _cscan, _ctrace

    assert {p.name for p in KERNELS} == {"scan.c", "metrics.c", "trace.c"}
    for mod, name in ((_cscan, "scan.c"), (_cmetrics, "metrics.c"), (_ctrace, "trace.c")):
        assert mod.SOURCE == (PACKAGE / "kernels" / name).read_text()
        assert mod.SOURCE.startswith(f"/* csglab/kernels/{name}:")  # says what it computes and its reference
    for py in PACKAGE.glob("*.py"):
        assert "#include <" not in py.read_text(), f"{py.name} holds C source"


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
@pytest.mark.parametrize("source", KERNELS, ids=lambda p: p.name)
def test_kernels_compile_without_warnings(source, tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    out = subprocess.run([cc, "-O3", "-march=native", "-ffast-math", "-fopenmp", "-Wall", "-Wextra", "-fPIC",
                          "-c", str(source), "-o", str(tmp_path / "k.o")], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "warning" not in out.stderr, out.stderr


def test_every_module_is_under_600_lines():
    long = {p.name: n for p in PACKAGE.glob("*.py") if (n := len(p.read_text().splitlines())) > 600}
    assert not long, long
