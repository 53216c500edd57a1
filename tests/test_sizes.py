"""Every public image-size argument in csglab is height first, as the paper writes sizes (240×320):
(height, width) tuples, ``height`` before ``width`` in signatures, ``HxW`` on the command line."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import csglab
from csglab import Primitives, data, synth
from csglab.augment import Crop, augment_frame
from csglab.cli import build_parser
from csglab.data import NYU_CAMERA, parse_size
from csglab.render import render
from csglab.train import TrainConfig

H, W = 36, 48  # not a multiple of each other's aspect: a swap changes every shape


def _public_callables():
    for info in pkgutil.iter_modules(csglab.__path__):
        if info.name.startswith("_") or info.name in ("view3d",):
            continue
        mod = importlib.import_module(f"csglab.{info.name}")
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj
            elif inspect.isclass(obj):
                for meth_name, meth in vars(obj).items():
                    if inspect.isfunction(meth) and not meth_name.startswith("_"):
                        yield f"{mod.__name__}.{name}.{meth_name}", meth


def test_height_comes_before_width_in_every_public_signature() -> None:
    """Dataclass records (Camera's fields follow the camera JSON: fx, fy, cx, cy, width, height) are
    attributes, not size arguments; every function and method taking both takes height first."""
    checked = []
    for name, fn in _public_callables():
        params = list(inspect.signature(fn).parameters)
        if "height" in params and "width" in params:
            checked.append(name)
            assert params.index("height") < params.index("width"), f"{name}{inspect.signature(fn)}"
    assert {"csglab.data.Camera.scaled", "csglab.data.RGBDFrame.resized", "csglab.render.render",
            "csglab.synth.room_scene"} <= set(checked)
    assert dataclasses.is_dataclass(data.Camera)


def test_sizes_are_height_by_width_in_every_entry_point() -> None:
    assert parse_size(f"{H}x{W}") == (H, W)
    cam = NYU_CAMERA.scaled(H, W)
    assert (cam.height, cam.width) == cam.shape == (H, W)
    frame = synth.room_scene(0, H, W)
    assert (frame.height, frame.width) == (H, W) and frame.depth.shape == (H, W)
    small = frame.resized(H // 2, W // 2)
    assert small.depth.shape == (H // 2, W // 2) and small.camera.shape == (H // 2, W // 2)
    view = augment_frame(frame, Crop.identity(H, W), size=(H // 2, W // 2))
    assert view.depth.shape == (H // 2, W // 2)
    prims = Primitives.cuboid([0, 0, 2.5], [1, 1, 1])
    assert render(prims, cam, H // 3, W // 3).depth.shape == (H // 3, W // 3)
    assert TrainConfig(k_total=2, k_neg=0, size=(H, W)).size == (H, W)
    args = build_parser().parse_args(["fit", "--sample", "room_000", "--k-total", "2", "--k-neg", "0",
                                      "--out", "o", "--size", f"{H}x{W}"])
    assert args.size == (H, W)


def test_view3d_images_are_height_by_width() -> None:
    pytest.importorskip("pyvista")
    from csglab import view3d

    pts = np.zeros((4, 3))
    assert view3d.points_image([(pts, np.zeros((4, 3), np.uint8))], size=(30, 50)).shape == (30, 50, 3)


def _resized_calls():
    """Every ``.resized(...)`` call in the notebooks and bench scripts, as (file, argument text)."""
    import json
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    files = [*root.glob("notebooks/*.ipynb"), *root.glob("bench/*.py"), *root.glob("csglab/*.py")]
    for path in sorted(files):
        text = path.read_text()
        if path.suffix == ".ipynb":
            cells = json.loads(text)["cells"]
            text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        for m in re.finditer(r"\.resized\(([^()]*)\)", text):
            yield path.name, m.group(1)


def test_every_resize_in_notebooks_and_benches_is_height_first():
    """Notebook 06 and bench_ensemble once called ``.resized(SIZE[1], SIZE[0])`` on a height-first SIZE,
    turning every 120x160 frame into a 160x120 portrait: a call spells the size as ``*SIZE``-style
    unpacking, ``height=…, width=…``, two names (h, w) or a landscape literal (height < width)."""
    import re

    calls = list(_resized_calls())
    assert len(calls) > 10
    for name, args in calls:
        args = args.strip()
        if args.startswith("*") or "height=" in args or re.fullmatch(r"[a-z_]*h\w*, [a-z_]*w\w*", args):
            continue
        literal = re.fullmatch(r"(\d+), (\d+)", args)
        assert literal and int(literal.group(1)) < int(literal.group(2)), f"{name}: .resized({args})"
