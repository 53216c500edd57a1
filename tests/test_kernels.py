"""The C kernels' sources: real files in csglab/kernels, clean under -Wall -Wextra, not strings in Python; and
every csglab module within the house limit of 600 lines."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "csglab"
KERNELS = sorted((PACKAGE / "kernels").glob("*.c"))


def test_kernel_sources_are_files_built_by_setup_py():
    from csglab import ckernels

    assert {p.stem for p in KERNELS} == set(ckernels.KERNELS) == {"scan", "metrics", "trace"}
    for source in KERNELS:  # each says what it computes and its reference
        assert source.read_text().startswith(f"/* csglab/kernels/{source.name}:")
    for py in [*PACKAGE.glob("*.py"), PACKAGE.parent / "setup.py"]:
        assert "#include <" not in py.read_text(), f"{py.name} holds C source"


NO_COMPILER = (shutil.which("cc") is None and shutil.which("gcc") is None) or os.environ.get("CC") == "false"


@pytest.mark.skipif(NO_COMPILER, reason="no C compiler (or CC=false): the kit runs its torch path")
def test_pip_install_built_every_kernel_for_this_cpu():
    from csglab import ckernels

    for name in ckernels.KERNELS:
        path = ckernels.library_path(name)
        assert path is not None and path.parent == PACKAGE, f"{name} was not built by pip install -e ."
        assert ckernels.load(name) is not None


def test_a_library_built_for_another_cpu_is_not_loaded(monkeypatch):
    from csglab import ckernels

    if ckernels.library_path("scan") is None:
        pytest.skip("the kernels were not built")
    monkeypatch.setattr(ckernels, "cpu_tag", lambda: "another-cpu")
    monkeypatch.setattr(ckernels, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="was built for another CPU"):
        assert ckernels.load("scan") is None
    monkeypatch.setattr(ckernels, "library_path", lambda name: None)
    with pytest.warns(RuntimeWarning, match="was not built"):
        assert ckernels.load("metrics") is None
    monkeypatch.setenv("CSGLAB_NO_CKERNEL", "1")
    assert ckernels.load("trace") is None


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
@pytest.mark.parametrize("source", KERNELS, ids=lambda p: p.name)
def test_kernels_compile_without_warnings(source, tmp_path):
    from csglab import ckernels

    cc = shutil.which("cc") or shutil.which("gcc")
    cmd = [cc, *ckernels.compile_flags(), "-fPIC", "-c", str(source), "-o", str(tmp_path / "k.o")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "warning" not in out.stderr, out.stderr


def test_every_module_is_under_600_lines():
    long = {p.name: n for p in PACKAGE.glob("*.py") if (n := len(p.read_text().splitlines())) > 600}
    assert not long, long
