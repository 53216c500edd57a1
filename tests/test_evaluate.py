"""Tests for csglab.evaluate: the zoo over a folder of frames, failed rows for bad frames, resume after a
kill, and Table nyu_full's layout beside the paper's numbers."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from csglab import evaluate as ev
from csglab.cli import main
from csglab.data import samples_dir

ARGS = ["--configs", "4:0,4:1", "--steps", "3", "--size", "36x48", "--n-free", "3000", "--zoo", "none",
        "--quiet"]


@pytest.fixture
def dataset(tmp_path):
    """Two good frames (a synthetic room, the shipped TUM desk) and three bad ones."""
    root = tmp_path / "frames"
    for name in ("room_001", "tum_fr2_desk"):
        shutil.copytree(samples_dir() / name, root / name)
    zero = shutil.copytree(samples_dir() / "room_002", root / "zero_depth")
    depth = np.asarray(Image.open(zero / "depth.png"))
    Image.fromarray(np.zeros_like(depth)).save(zero / "depth.png")
    trunc = shutil.copytree(samples_dir() / "room_003", root / "truncated_png")
    (trunc / "depth.png").write_bytes((trunc / "depth.png").read_bytes()[:500])
    bad_cam = shutil.copytree(samples_dir() / "room_004", root / "camera_fx_0")
    cam = json.loads((bad_cam / "camera.json").read_text()) | {"fx": 0}
    (bad_cam / "camera.json").write_text(json.dumps(cam))
    return root


def test_evaluate_records_failures_and_resumes(dataset, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["evaluate", "--frames", str(dataset), *ARGS, "--out", str(out)]) == 0
    rows = ev.read_rows(out / "rows.jsonl")
    failed = {r["frame"]: r["reason"] for r in rows if r["status"] == "failed"}
    assert set(failed) == {"zero_depth", "truncated_png", "camera_fx_0"}
    assert "no valid pixel" in failed["zero_depth"] and "not an image" in failed["truncated_png"]
    assert "fx" in failed["camera_fx_0"]
    models = [r for r in rows if r["status"] == "model"]
    assert len(models) == 4 and {r["frame"] for r in models} == {"room_001", "tum_fr2_desk"}
    assert sum(r["r2s"] for r in models) == 2 and sum(r["s2r"] for r in models) == 2
    table = ev.summary_table(rows)
    assert list(table.index) == ["4:0", "4:1", "pos S→R", "pos+neg S→R", "pos R→S", "pos+neg R→S"]
    assert table.loc["pos+neg R→S", "paper_absrel"] == 0.0417
    assert table.loc["pos+neg R→S", "absrel"] <= table.loc[["4:0", "4:1"], "absrel"].min() + 1e-12
    assert (out / "table.md").read_text().startswith("| method |")
    # a rerun without --resume refuses; with it, nothing is done twice
    assert main(["evaluate", "--frames", str(dataset), *ARGS, "--out", str(out)]) == 2
    assert main(["evaluate", "--frames", str(dataset), *ARGS, "--resume", "--out", str(out)]) == 0
    assert ev.read_rows(out / "rows.jsonl") == rows


def test_evaluate_killed_and_resumed_has_every_frame_once(dataset, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "eval"
    argv = [sys.executable, "-m", "csglab", "evaluate", "--frames", str(dataset), *ARGS, "--out", str(out)]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not ev.read_rows(out / "rows.jsonl"):
        time.sleep(0.2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert main(["evaluate", "--frames", str(dataset), *ARGS, "--resume", "--out", str(out)]) == 0
    rows = ev.read_rows(out / "rows.jsonl")  # whole lines only, each (frame, model) once
    keys = [(r["frame"], r.get("config")) for r in rows]
    assert len(keys) == len(set(keys)) == 3 + 2 * 2


def test_bad_dataset_folders_are_one_line(tmp_path, capsys):
    assert main(["evaluate", "--frames", str(tmp_path / "absent"), *ARGS, "--out", str(tmp_path / "o")]) == 2
    assert "is not a folder of frame folders" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["evaluate", "--frames", str(tmp_path / "empty"), *ARGS, "--out", str(tmp_path / "o")]) == 2
    assert "holds no frame folders" in capsys.readouterr().err
