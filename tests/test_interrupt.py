"""Interruptions and concurrency on the command line: Ctrl-C (SIGINT) and SIGKILL at several moments of a
`fit` and a `train`, and two fits into one folder at once. Every time the folder holds one whole result (the
old or the new), never a mix, never a temporary file; Ctrl-C prints one line and exits 130."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from csglab.cli import FIT_FILES, load_primitives, main


def _fit_argv(out: Path, steps: int, seed: int = 0) -> list[str]:
    return ["fit", "--sample", "room_000", "--size", "36x48", "--k-total", "4", "--k-neg", "1", "--steps",
            str(steps), "--seed", str(seed), "--n-free", "3000", "--mesh-resolution", "16", "--quiet",
            "--out", str(out)]


def _start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "csglab", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _no_temporary_files(folder: Path) -> None:
    left = [p.name for p in folder.parent.iterdir()
            if p.name.startswith(".") and not p.name.endswith(".lock")]
    left += [p.name for p in folder.iterdir() if p.name.startswith(".") or p.name.endswith(".tmp")]
    assert not left, f"temporary files left: {left}"


def _consistent(out: Path) -> dict:
    """The folder's four files are one fit's: metrics.json scores what primitives.json holds."""
    from csglab.data import load_sample
    from csglab.metrics import score

    assert sorted(p.name for p in out.iterdir()) == sorted(FIT_FILES)
    metrics = json.loads((out / "metrics.json").read_text())
    prims, norm, _ = load_primitives(out / "primitives.json")
    again, _ = score(prims, load_sample("room_000").resized(36, 48), norm)
    assert again["absrel"] == pytest.approx(metrics["absrel"], abs=1e-5), "metrics of another fit"
    return metrics


def test_fit_interrupted_by_ctrl_c_keeps_the_old_result_and_says_so_in_one_line(tmp_path):
    out = tmp_path / "run"
    assert main(_fit_argv(out, 5)) == 0
    before = {n: (out / n).read_bytes() for n in FIT_FILES}
    for delay in (1.0, 4.0, 8.0):
        p = _start(_fit_argv(out, 600, seed=1))
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        assert p.returncode in (0, 130), err
        if p.returncode == 130:
            assert err == "csglab fit: interrupted\n", err
            assert {n: (out / n).read_bytes() for n in FIT_FILES} == before
        _consistent(out)
        _no_temporary_files(out)


def test_train_killed_or_interrupted_leaves_a_loadable_checkpoint_and_resumes(tmp_path):
    from csglab.net import load_checkpoint

    out = tmp_path / "train"
    argv = ["train", "--k-total", "4", "--scenes", "4", "--val-scenes", "1", "--size", "32x32", "--steps",
            "12", "--batch", "2", "--checkpoint-every", "1", "--quiet", "--resume", "--out", str(out)]
    for sig, delay in ((signal.SIGKILL, 9.0), (signal.SIGINT, 12.0), (signal.SIGKILL, 15.0)):
        p = _start(argv)
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        if sig == signal.SIGINT and p.returncode == 130:
            assert err == "csglab train: interrupted\n", err
        if out.is_dir():
            if (out / "checkpoint.pt").exists():
                load_checkpoint(out / "checkpoint.pt", 4, 0, 6)  # whole, not torn
    p = _start(argv)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert json.loads((out / "train.json").read_text())["steps"] == 12
    _no_temporary_files(out)  # what a SIGKILL left, the next write of that file cleared


@pytest.mark.parametrize("stagger", [0.0, 1.5])
def test_two_fits_into_one_folder_leave_one_whole_result(tmp_path, stagger):
    out = tmp_path / "run"
    first = _start(_fit_argv(out, 150, seed=1))
    time.sleep(stagger)
    second = _start(_fit_argv(out, 150, seed=2))
    results = [(p.wait(timeout=300), p.stderr.read()) for p in (first, second)]
    for code, err in results:
        assert code == 0 or (code == 2 and "another csglab run is writing" in err), err
    assert any(code == 0 for code, _ in results)
    assert _consistent(out)["seed"] in (1, 2)
    _no_temporary_files(out)
