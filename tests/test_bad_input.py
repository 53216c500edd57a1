"""Bad input on the command line, case by case: one line on stderr naming the option or file, exit status 2,
no traceback, no output folder left behind (issue: "bad input gets one line").

`CASES` is the table: (case, argv, fragment of the message, exit status). ``{name}`` in an argv is a file the
test makes (`make_files`). ``python tests/test_bad_input.py`` prints the table with each message as Markdown.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

FRAME = ["--rgb", "{rgb}", "--depth", "{depth}", "--camera", "{camera}"]
SMALL = ["--steps", "1", "--size", "12x16", "--n-free", "500", "--quiet", "--out", "{out}"]
FIT = ["fit", *FRAME, "--k-total", "4", "--k-neg", "1", "--mesh-resolution", "8", *SMALL]
ENSEMBLE = ["ensemble", *FRAME, "--configs", "4:0", "--zoo", "none", "--mesh-resolution", "8", *SMALL]
SWEEP = ["sweep", *FRAME, "--k-total", "8", *SMALL]
TRAIN = ["train", "--k-total", "4", "--scenes", "2", "--val-scenes", "1", "--size", "32x32", "--steps", "1",
         "--batch", "2", "--quiet", "--out", "{out}"]
ZOO = ["train-zoo", "--configs", "4:0", "--scenes", "2", "--size", "32x32", "--steps", "1", "--batch", "2",
       "--quiet", "--out", "{out}"]
EVALUATE = ["evaluate", "--frames", "{frames}", "--configs", "4:0", "--zoo", "none", *SMALL]

CASES: list[tuple[str, list[str], str, int]] = [
    # options of fit
    ("k_neg = k_total", [*FIT, "--k-neg", "4"], "k_neg", 2),
    ("k_neg < 0", [*FIT, "--k-neg", "-1"], "--k-neg", 2),
    ("k_total 0", [*FIT, "--k-total", "0"], "--k-total", 2),
    ("k_total 4.5", [*FIT, "--k-total", "4.5"], "--k-total", 2),
    ("k_total 10**9", [*FIT, "--k-total", str(10 ** 9)], "k_total must be an integer in 1..1024", 2),
    ("faces 3", [*FIT, "--faces", "3"], "faces must be an integer in 4..256", 2),
    ("faces 10**9", [*FIT, "--faces", str(10 ** 9)], "faces must be an integer in 4..256", 2),
    ("steps 0", [*FIT, "--steps", "0"], "--steps", 2),
    ("steps abc", [*FIT, "--steps", "abc"], "--steps", 2),
    ("seed -1", [*FIT, "--seed", "-1"], "--seed", 2),
    ("seed 2**64", [*FIT, "--seed", str(2 ** 64)], "--seed", 2),
    ("seed abc", [*FIT, "--seed", "abc"], "--seed", 2),
    ("n_free 10**12", [*FIT, "--n-free", str(10 ** 12)], "n_free (--n-free) must be in 0..50,000,000", 2),
    ("n_free -5", [*FIT, "--n-free", "-5"], "--n-free", 2),
    ("size 100000x100000", [*FIT, "--size", "100000x100000"], "at most 8192 pixels a side", 2),
    ("size 0x16", [*FIT, "--size", "0x16"], "--size", 2),
    ("size 12by16", [*FIT, "--size", "12by16"], "--size", 2),
    ("mesh resolution 1", [*FIT, "--mesh-resolution", "1"], "must be an integer in 8..512", 2),
    ("mesh resolution 3000", [*FIT, "--mesh-resolution", "3000"], "must be an integer in 8..512", 2),
    ("device cuda without a GPU", [*FIT, "--device", "cuda:7"], "--device", 2),
    ("device mistyped", [*FIT, "--device", "gpu"], "--device", 2),
    ("unknown option", [*FIT, "--bogus"], "unrecognized arguments: --bogus", 2),
    ("unknown command", ["frobnicate"], "invalid choice: 'frobnicate'", 2),
    # the input frame
    ("no input frame", ["fit", "--k-total", "4", "--k-neg", "0", *SMALL], "an input frame is needed", 2),
    ("sample and files", [*FIT, "--sample", "room_000"], "either --sample or --rgb", 2),
    ("unknown sample", ["fit", "--sample", "no_such_room", "--k-total", "4", "--k-neg", "0", *SMALL],
     "unknown sample", 2),
    ("missing rgb", [*FIT, "--rgb", "{missing}"], "missing file", 2),
    ("rgb is a folder", [*FIT, "--rgb", "{folder}"], "is a folder, not a file", 2),
    ("truncated rgb", [*FIT, "--rgb", "{truncated}"], "is not an image that can be read", 2),
    ("rgb not an image", [*FIT, "--rgb", "{text}"], "is not an image that can be read", 2),
    ("truncated depth", [*FIT, "--depth", "{truncated_depth}"], "is not an image that can be read", 2),
    ("depth all zero", [*FIT, "--depth", "{zero_depth}"], "no valid pixel", 2),
    ("depth .npy in millimetres", [*FIT, "--depth", "{mm_npy}"], "median depth 1500 m is outside", 2),
    ("depth size ≠ rgb size", [*FIT, "--depth", "{small_depth}"], "size", 2),
    ("camera fx 0", [*FIT, "--camera", "{camera_fx0}"], "fx", 2),
    ("camera width 1e999", [*FIT, "--camera", "{camera_inf}"], "width", 2),
    ("camera binary file", [*FIT, "--camera", "{binary}"], "is not valid JSON", 2),
    ("camera not JSON", [*FIT, "--camera", "{text}"], "is not valid JSON", 2),
    ("camera missing fy", [*FIT, "--camera", "{camera_no_fy}"], "fy", 2),
    ("camera a list", [*FIT, "--camera", "{camera_list}"], "camera", 2),
    ("checkpoint missing", [*FIT, "--checkpoint", "{missing}"], "checkpoint ", 2),
    ("checkpoint not a checkpoint", [*FIT, "--checkpoint", "{text}"], "checkpoint ", 2),
    ("checkpoint with NaN weights", [*FIT, "--size", "32x32", "--checkpoint", "{nan_checkpoint}"],
     "non-finite", 2),
    # the output folder
    ("out empty", [*FIT, "--out", ""], "--out", 2),
    ("out is a file", [*FIT, "--out", "{text}"], "is not a folder", 2),
    ("out under a file", [*FIT, "--out", "{text}/run"], "--out", 2),
    ("out would overwrite an input", [*FIT, "--rgb", "{inputs}/render.png", "--depth", "{inputs}/depth.png",
                                      "--camera", "{inputs}/camera.json", "--out", "{inputs}"],
     "overwrite an input file", 2),
    ("out read-only", [*FIT, "--out", "{read_only}/run"], "--out", 2),
    # ensemble, sweep
    ("ensemble configs bogus", [*ENSEMBLE, "--configs", "12:99"], "--configs", 2),
    ("ensemble configs empty", [*ENSEMBLE, "--configs", ""], "--configs", 2),
    ("ensemble strategy bogus", [*ENSEMBLE, "--strategy", "best"], "--strategy", 2),
    ("ensemble zoo missing", [*ENSEMBLE, "--zoo", "{missing}"], "--zoo", 2),
    ("ensemble zoo not a zoo", [*ENSEMBLE, "--zoo", "{text}"], "corrupt or truncated", 2),
    ("ensemble seed -1", [*ENSEMBLE, "--seed", "-1"], "--seed", 2),
    ("ensemble truncated rgb", [*ENSEMBLE, "--rgb", "{truncated}"], "is not an image that can be read", 2),
    ("sweep k_total 0", [*SWEEP, "--k-total", "0"], "--k-total", 2),
    ("sweep k_neg_step 0", [*SWEEP, "--k-neg-step", "0"], "--k-neg-step", 2),
    ("sweep faces 10**9", [*SWEEP, "--faces", str(10 ** 9)], "faces must be an integer in 4..256", 2),
    # train, train-zoo
    ("train lr inf", [*TRAIN, "--lr", "inf"], "--lr", 2),
    ("train lr nan", [*TRAIN, "--lr", "nan"], "--lr", 2),
    ("train lr 0", [*TRAIN, "--lr", "0"], "--lr", 2),
    ("train batch 0", [*TRAIN, "--batch", "0"], "--batch", 2),
    ("train batch 1", [*TRAIN, "--batch", "1"], "batch must be at least 2", 2),
    ("train steps -3", [*TRAIN, "--steps", "-3"], "--steps", 2),
    ("train scenes 10**9", [*TRAIN, "--scenes", str(10 ** 9)], "scenes must be at most", 2),
    ("train threads 0", [*TRAIN, "--threads", "0"], "--threads", 2),
    ("train minutes -1", [*TRAIN, "--minutes", "-1"], "--minutes", 2),
    ("train seed -1", [*TRAIN, "--seed", "-1"], "--seed", 2),
    ("train size bogus", [*TRAIN, "--size", "12by16"], "--size", 2),
    ("train out is a file", [*TRAIN, "--out", "{text}"], "is not a folder", 2),
    ("train nyu-mat missing", [*TRAIN, "--nyu-mat", "{missing}"], "--nyu-mat", 2),
    ("train nyu-mat not a .mat", [*TRAIN, "--nyu-mat", "{text}"], "is not an NYU Depth v2 labelled .mat", 2),
    ("train resume, corrupt checkpoint", [*TRAIN, "--resume", "--out", "{corrupt_train}"],
     "checkpoint.pt is corrupt or truncated", 2),
    ("train-zoo, corrupt train.json", [*ZOO, "--out", "{corrupt_zoo}"], "train.json is not valid JSON", 2),
    ("train-zoo configs bogus", [*ZOO, "--configs", "4:7"], "--configs", 2),
    ("train-zoo out is a file", [*ZOO, "--out", "{text}"], "is not a folder", 2),
    ("train-zoo seed -1", [*ZOO, "--seed", "-1"], "--seed", 2),
    # evaluate
    ("evaluate frames missing", [*EVALUATE, "--frames", "{missing}"], "--frames", 2),
    ("evaluate frames a file", [*EVALUATE, "--frames", "{text}"], "--frames", 2),
    ("evaluate frames empty", [*EVALUATE, "--frames", "{folder}"], "holds no frame folders", 2),
    ("evaluate out is a file", [*EVALUATE, "--out", "{text}"], "is not a folder", 2),
    ("evaluate rows without --resume", [*EVALUATE, "--out", "{evaluated}"], "--resume", 2),
    ("evaluate seed -1", [*EVALUATE, "--seed", "-1"], "--seed", 2),
]


def _png(path: Path, array: np.ndarray) -> str:
    Image.fromarray(array).save(path)
    return str(path)


def _json(path: Path, obj) -> str:
    path.write_text(json.dumps(obj))
    return str(path)


def make_files(root: Path) -> dict[str, str]:
    """The files the cases name: a good 24×32 frame and damaged variants of each of its parts."""
    from csglab.data import load_sample, save_frame

    root.mkdir(parents=True, exist_ok=True)
    frames = root / "frames"
    save_frame(load_sample("room_000").resized(24, 32), frames / "a", normals=False)
    a = frames / "a"
    inputs = root / "inputs"  # an RGB image named render.png: --out INPUTS would replace it
    save_frame(load_sample("room_000").resized(24, 32), inputs, normals=False)
    (inputs / "rgb.png").rename(inputs / "render.png")
    camera = json.loads((a / "camera.json").read_text())
    f: dict[str, str] = {"frames": str(frames), "rgb": str(a / "rgb.png"), "depth": str(a / "depth.png"),
                         "camera": str(a / "camera.json"), "inputs": str(inputs)}
    f["missing"] = str(root / "no_such_file.png")
    (root / "folder").mkdir()
    f["folder"] = str(root / "folder")
    data = (a / "rgb.png").read_bytes()
    (root / "truncated.png").write_bytes(data[: len(data) // 2])
    f["truncated"] = str(root / "truncated.png")
    data = (a / "depth.png").read_bytes()
    (root / "truncated_depth.png").write_bytes(data[: len(data) // 2])
    f["truncated_depth"] = str(root / "truncated_depth.png")
    (root / "text.txt").write_text("this is no image, JSON or checkpoint\n")
    f["text"] = str(root / "text.txt")
    (root / "binary.bin").write_bytes(bytes(range(256)))
    f["binary"] = str(root / "binary.bin")
    f["zero_depth"] = _png(root / "zero_depth.png", np.zeros((24, 32), np.uint16))
    np.save(root / "mm.npy", np.full((24, 32), 1500.0, np.float32))
    f["mm_npy"] = str(root / "mm.npy")
    f["small_depth"] = _png(root / "small_depth.png", np.full((12, 16), 2000, np.uint16))
    f["camera_fx0"] = _json(root / "camera_fx0.json", {**camera, "fx": 0})
    (root / "camera_inf.json").write_text(json.dumps(camera).replace(f'"width": {camera["width"]}',
                                                                     '"width": 1e999'))
    f["camera_inf"] = str(root / "camera_inf.json")
    f["camera_no_fy"] = _json(root / "camera_no_fy.json", {k: v for k, v in camera.items() if k != "fy"})
    f["camera_list"] = _json(root / "camera_list.json", [1, 2, 3])
    f["nan_checkpoint"] = _nan_checkpoint(root / "nan.pt")
    (root / "read_only").mkdir()
    (root / "read_only").chmod(0o555)
    f["read_only"] = str(root / "read_only")
    (root / "corrupt_train").mkdir()
    (root / "corrupt_train" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    f["corrupt_train"] = str(root / "corrupt_train")
    (root / "corrupt_zoo" / "k4_n0_f6").mkdir(parents=True)
    (root / "corrupt_zoo" / "k4_n0_f6" / "train.json").write_text("{ not json")
    f["corrupt_zoo"] = str(root / "corrupt_zoo")
    (root / "evaluated").mkdir()
    (root / "evaluated" / "rows.jsonl").write_text(json.dumps({"frame": "a", "status": "failed",
                                                               "reason": "x"}) + "\n")
    f["evaluated"] = str(root / "evaluated")
    f["out"] = str(root / "out")
    return f


def _nan_checkpoint(path: Path) -> str:
    from csglab.net import PrimitiveNet, save_checkpoint

    net = PrimitiveNet(4, 1, 6)
    save_checkpoint(path, net)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"] = {k: v.fill_(float("nan")) if v.is_floating_point() else v
                             for k, v in payload["state_dict"].items()}
    torch.save(payload, path)
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return make_files(tmp_path_factory.mktemp("bad_input"))


def run_case(argv: list[str], files: dict[str, str], capsys) -> tuple[int, str]:
    from csglab.cli import main

    try:
        code = main([a.format(**files) for a in argv])
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("case, argv, fragment, status", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_the_problem(case, argv, fragment, status, files, capsys):
    if case == "out read-only" and os.geteuid() == 0:
        pytest.skip("root writes into a read-only folder")
    out = Path(files["out"])
    code, err = run_case(argv, files, capsys)
    assert code == status, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert fragment in err, err
    assert not out.exists(), "a refused run left its --out folder"


@pytest.mark.parametrize("existing", [False, True])
def test_an_out_folder_that_cannot_be_written_is_refused_before_any_work(files, capsys, monkeypatch, tmp_path,
                                                                         existing):
    """The read-only case for root too (root may write anywhere): os.access says no for one folder."""
    read_only = tmp_path / "shared"
    out = read_only / "results" if existing else read_only / "new" / "run"
    out.mkdir(parents=True) if existing else read_only.mkdir()
    denied = out if existing else read_only
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: Path(p) != denied and real(p, mode))
    code, err = run_case([*FIT, "--out", str(out)], files, capsys)
    assert code == 2 and f"{denied} is not writable" in err and err.count("\n") == 1
    assert sorted(p.name for p in read_only.rglob("*")) == (["results"] if existing else [])


if __name__ == "__main__":  # the table of cases for a note: case | exit status | message
    import contextlib
    import io
    import tempfile

    from csglab.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        made = make_files(Path(tmp))
        print("| case | exit | message |\n|---|---|---|")
        for case, argv, _, _ in CASES:
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                try:
                    code = main([a.format(**made) for a in argv])
                except SystemExit as e:
                    code = e.code
            message = err.getvalue().strip().replace("|", "\\|").replace(tmp, "…")
            print(f"| {case} | {code} | {message} |")
            sys.stdout.flush()
