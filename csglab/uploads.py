"""Frames from uploaded bytes (the playground's "Your own frame", notebook 08): an RGB image, a 16-bit
depth PNG and a camera JSON, checked with messages fit for the user."""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from csglab.atomic import write_bytes
from csglab.data import Camera, RGBDFrame, load_rgbd

__all__ = ["frame_from_uploads", "broken_uploads"]


def _image(data: bytes, what: str) -> Image.Image:
    try:
        img = Image.open(io.BytesIO(data))
        img.load()
    except Exception:  # PIL raises many kinds for bad bytes
        raise ValueError(f"the {what} is not an image that can be read") from None
    return img


def _camera_dict(data: bytes, width: int, height: int) -> dict:
    """The uploaded camera JSON with the image's width and height where it gives none, checked by
    `csglab.data.Camera.from_dict`."""
    try:
        d = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"the camera file is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ValueError("the camera JSON must be an object with fx, fy, cx, cy")
    d = {"width": width, "height": height, **d}
    Camera.from_dict(d, what="the camera JSON")
    return d


def frame_from_uploads(rgb: bytes, depth: bytes, camera: bytes, name: str = "upload") -> RGBDFrame:
    """An `RGBDFrame` from uploaded bytes: an RGB image, a 16-bit depth PNG (``depth_scale`` units per
    metre, default 1000 = millimetres; 0 = invalid) and a camera JSON with fx, fy, cx, cy (width and
    height default to the image's). Raises ValueError with a message fit for the user. The bytes are
    loaded through `csglab.data.load_rgbd` from a private temporary folder; nothing else is written."""
    for data, what in ((rgb, "RGB image"), (depth, "depth PNG"), (camera, "camera JSON")):
        if not data:
            raise ValueError(f"no {what} was uploaded (upload an RGB image, a 16-bit depth PNG and a "
                             "camera JSON)")
    rgb_img = _image(rgb, "RGB file")
    depth_img = _image(depth, "depth file")
    if depth_img.format != "PNG":
        raise ValueError(f"the depth file must be a PNG, got {depth_img.format or 'an unknown format'}")
    mode = depth_img.mode
    sixteen = mode.startswith("I;16") or (mode == "I" and np.asarray(depth_img).max() < 65536)
    if not sixteen:
        raise ValueError(f"the depth PNG is not 16-bit (its mode is {mode}): save depth as 16-bit "
                         "grey, in millimetres (or camera.json's depth_scale units), 0 = invalid")
    if rgb_img.size != depth_img.size:
        raise ValueError(f"RGB and depth have different sizes: RGB {rgb_img.size[0]}x{rgb_img.size[1]}, "
                         f"depth {depth_img.size[0]}x{depth_img.size[1]}")
    cam = _camera_dict(camera, *rgb_img.size)
    with tempfile.TemporaryDirectory(prefix="csglab-upload-") as tmp:
        folder = Path(tmp)
        write_bytes(folder / "rgb.img", bytes(rgb))
        write_bytes(folder / "depth.png", bytes(depth))
        write_bytes(folder / "camera.json", json.dumps(cam).encode())
        try:
            return load_rgbd(folder / "rgb.img", folder / "depth.png", folder / "camera.json", name=name)
        except ValueError as e:
            raise ValueError(str(e).replace(str(folder) + "/", "")) from None


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def broken_uploads(rgb: bytes, depth: bytes, camera: bytes) -> dict[str, tuple[bytes, bytes, bytes]]:
    """Three broken variants of a good upload (notebook 08's bad-input demo), what is wrong → (rgb, depth,
    camera): an 8-bit depth PNG, depth at half the RGB's size, a camera JSON without fx."""
    d16 = np.asarray(Image.open(io.BytesIO(depth)))
    cam = {k: v for k, v in json.loads(camera).items() if k != "fx"}
    return {"an 8-bit depth PNG": (rgb, _png((d16 // 256).astype(np.uint8)), camera),
            "depth at half the RGB's size": (rgb, _png(d16[::2, ::2].copy()), camera),
            "a camera JSON without fx": (rgb, depth, json.dumps(cam).encode())}
