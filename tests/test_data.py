"""Tests for csglab.data: cameras, frames, loaders, bad input."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from PIL import Image
from scipy.io import savemat

from csglab import data, nyu
from csglab.data import NYU_CAMERA, Camera, MissingFileError, RGBDFrame

REAL = data.real_rgbd_dir() or data.samples_dir()  # the shared frames, or the two data_samples ships
needs_real = pytest.mark.skipif(
    not (REAL / "nyu_test_0000").is_dir(), reason="real RGB-D frame absent"
)


def _frame(h: int = 24, w: int = 32, depth: float = 2.0) -> RGBDFrame:
    cam = NYU_CAMERA.scaled(h, w)
    d = np.full((h, w), depth, np.float32)
    d[0, 0] = 0.0
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), d, d > 0, cam)


def _write_rgbd(tmp_path, rgb_hw=(24, 32), depth_hw=(24, 32), cam=None):
    rgb = np.random.default_rng(0).integers(0, 255, rgb_hw + (3,), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    mm = np.full(depth_hw, 1500, np.uint16)
    mm[:2] = 0
    Image.fromarray(mm).save(tmp_path / "depth.png")
    cam = cam or NYU_CAMERA.scaled(*depth_hw)
    (tmp_path / "camera.json").write_text(json.dumps(cam.to_dict()))
    return tmp_path / "rgb.png", tmp_path / "depth.png", tmp_path / "camera.json"


# ----------------------------------------------------------------- camera


def test_nyu_camera_constant_and_K():
    assert (NYU_CAMERA.fx, NYU_CAMERA.fy, NYU_CAMERA.cx, NYU_CAMERA.cy) == (
        518.86, 519.47, 325.58, 253.74)
    assert (NYU_CAMERA.width, NYU_CAMERA.height) == (640, 480)
    K = NYU_CAMERA.K
    assert K.shape == (3, 3) and K[0, 0] == 518.86 and K[1, 2] == 253.74 and K[2, 2] == 1


def test_camera_dict_round_trip_ignores_extra_keys():
    d = NYU_CAMERA.to_dict() | {"invalid_depth": 0}
    assert Camera.from_dict(d) == NYU_CAMERA
    with pytest.raises(ValueError, match="camera description lacks fy, cx, cy, width, height"):
        Camera.from_dict({"fx": 1.0})


def test_rays_project_back_to_their_pixel_centres():
    cam = NYU_CAMERA.scaled(240, 320)
    r = cam.rays()
    assert r.shape == (240, 320, 3) and np.all(r[..., 2] == 1)
    uv = cam.project(r.reshape(-1, 3).astype(np.float64) * 3.0)
    vv, uu = np.mgrid[0:240, 0:320]
    np.testing.assert_allclose(uv[:, 0], uu.ravel(), atol=1e-4)
    np.testing.assert_allclose(uv[:, 1], vv.ravel(), atol=1e-4)


def test_scaled_maps_image_boundary_and_centre_consistently():
    cam = NYU_CAMERA.scaled(240, 320)
    assert cam.fx == pytest.approx(518.86 / 2) and cam.fy == pytest.approx(519.47 / 2)
    # The image edge u = -0.5 stays the edge; 3-D point projections scale by exactly 1/2
    # in the (u + 0.5) frame.
    p = np.array([[0.3, -0.2, 2.0]])
    u640 = NYU_CAMERA.project(p)[0]
    u320 = cam.project(p)[0]
    np.testing.assert_allclose(u320 + 0.5, (u640 + 0.5) / 2, atol=1e-9)
    assert NYU_CAMERA.scaled(480, 640) == NYU_CAMERA


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"cx": 900.0}, "intrinsics do not fit the image"),
        ({"fx": -1.0}, "focal lengths must be positive"),
        ({"width": 0}, "image size must be positive"),
        ({"fy": float("nan")}, "finite"),
    ],
)
def test_bad_intrinsics_raise(kw, msg):
    d = NYU_CAMERA.to_dict() | kw
    with pytest.raises(ValueError, match=msg):
        Camera(**d)


# ----------------------------------------------------------------- frame


def test_frame_masks_invalid_and_reports_size():
    f = _frame()
    assert (f.height, f.width) == (24, 32)
    assert not f.valid[0, 0] and f.valid.sum() == 24 * 32 - 1
    assert f.depth.dtype == np.float32 and f.rgb.dtype == np.uint8


@pytest.mark.parametrize(
    "bad, msg",
    [
        (np.zeros((24, 32), np.float32), "no valid pixel"),
        (np.full((24, 32), np.nan, np.float32), "NaN or inf"),
        (np.full((24, 32), np.inf, np.float32), "NaN or inf"),
        (np.full((24, 32), -1.0, np.float32), "negative"),
    ],
)
def test_bad_depth_raises(bad, msg):
    with pytest.raises(ValueError, match=msg):
        RGBDFrame(np.zeros((24, 32, 3), np.uint8), bad, np.ones((24, 32), bool),
                  NYU_CAMERA.scaled(24, 32))


def test_rgb_depth_size_mismatch_raises():
    with pytest.raises(ValueError, match="different sizes"):
        RGBDFrame(np.zeros((24, 30, 3), np.uint8), np.ones((24, 32), np.float32),
                  np.ones((24, 32), bool), NYU_CAMERA.scaled(24, 32))


def test_camera_not_fitting_frame_raises():
    with pytest.raises(ValueError, match="intrinsics do not fit the image"):
        RGBDFrame(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32),
                  np.ones((24, 32), bool), NYU_CAMERA)


def test_resized_keeps_geometry():
    f = _frame(48, 64)
    f.labels = np.arange(48 * 64, dtype=np.int32).reshape(48, 64)
    g = f.resized(24, 32)
    assert (g.height, g.width) == (24, 32) and g.camera == f.camera.scaled(24, 32)
    # Nearest neighbour: each output label is one of the input labels, and rays through
    # the chosen source pixel and the output pixel differ by under one output pixel.
    src = g.labels.ravel()
    sv, su = np.divmod(src, 64)
    vv, uu = np.mgrid[0:24, 0:32]
    pts = np.stack([(su - f.camera.cx) / f.camera.fx, (sv - f.camera.cy) / f.camera.fy,
                    np.ones_like(su, dtype=float)], 1)
    uv = g.camera.project(pts)
    assert np.abs(uv[:, 0] - uu.ravel()).max() < 0.5 and np.abs(uv[:, 1] - vv.ravel()).max() < 0.5


# ----------------------------------------------------------------- loaders


def test_load_rgbd_round_trip(tmp_path):
    paths = _write_rgbd(tmp_path)
    f = data.load_rgbd(*paths)
    assert f.depth[5, 5] == pytest.approx(1.5) and not f.valid[:2].any() and f.valid[2:].all()


def test_load_rgbd_missing_file(tmp_path):
    rgb, depth, cam = _write_rgbd(tmp_path)
    depth.unlink()
    with pytest.raises(ValueError, match="missing file") as e:
        data.load_rgbd(rgb, depth, cam)
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, MissingFileError)


def test_load_rgbd_size_mismatch(tmp_path):
    with pytest.raises(ValueError, match="different sizes"):
        data.load_rgbd(*_write_rgbd(tmp_path, rgb_hw=(20, 32)))


def test_load_rgbd_camera_not_fitting(tmp_path):
    with pytest.raises(ValueError, match="intrinsics do not fit the image"):
        data.load_rgbd(*_write_rgbd(tmp_path, cam=NYU_CAMERA))


@pytest.mark.parametrize("camera, message", [
    ({"fx": None}, "camera file .*camera.json's fx must be a finite number, got None"),
    ({"width": True}, "width must be a finite number, got True"),
    ({"cy": "12"}, "cy must be a finite number, got '12'"),
    ({"width": float("inf")}, "width must be a finite number, got inf"),
    ({"fx": float("nan")}, "fx must be a finite number, got nan"),
])
def test_load_rgbd_camera_values_that_are_not_numbers(tmp_path, camera, message):
    rgb, depth, cam = _write_rgbd(tmp_path)
    cam.write_text(json.dumps(json.loads(cam.read_text()) | camera))
    with pytest.raises(ValueError, match=message):
        data.load_rgbd(rgb, depth, cam)
    cam.write_text("[1, 2]")
    with pytest.raises(ValueError, match="must be an object"):
        data.load_rgbd(rgb, depth, cam)


def test_load_rgbd_nan_npy_depth(tmp_path):
    rgb, _, cam = _write_rgbd(tmp_path)
    d = np.ones((24, 32), np.float32)
    d[3, 3] = np.nan
    np.save(tmp_path / "depth.npy", d)
    with pytest.raises(ValueError, match="NaN"):
        data.load_rgbd(rgb, tmp_path / "depth.npy", cam)


def test_load_rgbd_all_invalid(tmp_path):
    rgb, depth, cam = _write_rgbd(tmp_path)
    Image.fromarray(np.zeros((24, 32), np.uint16)).save(depth)
    with pytest.raises(ValueError, match="no valid pixel"):
        data.load_rgbd(rgb, depth, cam)


def test_save_and_load_frame_dir(tmp_path):
    f = _frame()
    f.labels = np.ones((24, 32), np.int32)
    f.classes = {1: "wall"}
    n = np.zeros((24, 32, 3), np.float32)
    n[..., 2] = -1
    f.normals = n
    data.save_frame(f, tmp_path / "x")
    g = data.load_frame_dir(tmp_path / "x")
    assert g.camera == f.camera and g.classes == {1: "wall"}
    np.testing.assert_array_equal(g.valid, f.valid)
    np.testing.assert_allclose(g.depth, f.depth, atol=5e-4)
    np.testing.assert_allclose(g.normals[g.valid], n[g.valid], atol=1e-2)


def test_unknown_sample_name():
    with pytest.raises(ValueError, match="unknown sample name"):
        data.load_sample("no_such_sample")


def test_cache_dir_env(monkeypatch, tmp_path):
    monkeypatch.setenv("CSGLAB_CACHE", str(tmp_path))
    assert data.cache_dir() == tmp_path
    monkeypatch.delenv("CSGLAB_CACHE")
    assert data.cache_dir().name == "csglab"


def test_real_rgbd_dir_env(monkeypatch, tmp_path):
    monkeypatch.setenv("CSGLAB_REAL_RGBD", str(tmp_path / "absent"))
    assert data.real_rgbd_dir() is None
    for name in data.REAL_SAMPLES:  # without the shared folder, the copies data_samples ships
        f = data.load_real_frame(name)
        assert f.name == name and (f.width, f.height) == (640, 480) and f.labels is None
        assert data.load_sample(name).depth.shape == f.depth.shape
    assert data.load_real_frame("nyu_dining_1") is None
    monkeypatch.setenv("CSGLAB_REAL_RGBD", str(tmp_path))
    assert data.real_rgbd_dir() == tmp_path


@needs_real
def test_real_nyu_frame_valid_fraction_and_range():
    f = data.load_rgbd(REAL / "nyu_test_0000/rgb.jpg", REAL / "nyu_test_0000/depth.png",
                       REAL / "nyu_test_0000/camera.json")
    assert (f.width, f.height) == (640, 480)
    assert f.valid_fraction == pytest.approx(0.733, abs=0.002)
    d = f.depth[f.valid]
    assert d.min() >= 0.5 and d.max() <= 10.0
    assert d.max() == pytest.approx(6.625, abs=1e-3)
    g = f.resized(240, 320)
    assert g.valid_fraction == pytest.approx(0.733, abs=0.005)


# ----------------------------------------------------------------- NYU .mat


def _fake_nyu(path, n=3, h=12, w=16):
    """A tiny file laid out like nyu_depth_v2_labeled.mat as h5py sees it (column-major)."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        f["images"] = rng.integers(0, 255, (n, 3, w, h), dtype=np.uint8)
        depths = rng.uniform(1, 4, (n, w, h)).astype(np.float32)
        f["depths"] = depths
        raw = depths.copy()
        raw[:, :4] = 0
        f["rawDepths"] = raw
        labels = np.zeros((n, w, h), np.uint16)
        labels[:, :, 6:] = 2  # class 2 = "chair"
        inst = np.zeros((n, w, h), np.uint8)
        inst[:, :8, 6:] = 1
        inst[:, 8:, 6:] = 2
        f["labels"] = labels
        f["instances"] = inst
        refs = []
        for i, name in enumerate(["bed", "chair"]):
            ds = f.create_dataset(f"#refs#/{i}", data=np.array([[ord(c)] for c in name], np.uint16))
            refs.append(ds.ref)
        f.create_dataset("names", data=np.array([refs]), dtype=h5py.ref_dtype)
    return depths


def test_load_nyu_mat_layout(tmp_path):
    depths = _fake_nyu(tmp_path / "nyu.mat")
    cam = NYU_CAMERA.scaled(12, 16)
    f = nyu.load_nyu_mat(tmp_path / "nyu.mat", 1, camera=cam)
    assert f.rgb.shape == (12, 16, 3) and f.depth.shape == (12, 16)
    np.testing.assert_allclose(f.depth, depths[1].T)
    assert f.valid.all()
    # two chair instances, unlabelled pixels 0
    assert set(np.unique(f.labels)) == {0, 1, 2} and (f.labels[:6] == 0).all()
    assert f.classes == {1: "chair", 2: "chair"}
    raw = nyu.load_nyu_mat(tmp_path / "nyu.mat", 1, camera=cam, raw_depth=True)
    assert not raw.valid[:, :4].any()
    with pytest.raises(ValueError, match="out of range"):
        nyu.load_nyu_mat(tmp_path / "nyu.mat", 3, camera=cam)
    with pytest.raises(ValueError, match="intrinsics do not fit"):
        nyu.load_nyu_mat(tmp_path / "nyu.mat", 0)


def test_nyu_split(tmp_path):
    perm = np.random.default_rng(0).permutation(1449) + 1
    savemat(tmp_path / "splits.mat", {"trainNdxs": perm[:795, None], "testNdxs": perm[795:, None]})
    tr, te = nyu.nyu_split("train", tmp_path / "splits.mat"), nyu.nyu_split("test", tmp_path / "splits.mat")
    assert len(tr) == 795 and len(te) == 654 and len(np.intersect1d(tr, te)) == 0
    assert tr.min() >= 0 and max(tr.max(), te.max()) == 1448
    with pytest.raises(ValueError, match="split must be"):
        nyu.nyu_split("val", tmp_path / "splits.mat")


def test_parse_size_height_first():
    from csglab.data import parse_size

    assert parse_size("240x320") == (240, 320)
    with pytest.raises(ValueError, match="HxW"):
        parse_size("240by320")
    with pytest.raises(ValueError, match="positive"):
        parse_size("0x320")


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _not_an_image(path):
    path.write_bytes(b"this is no image at all")


def _float_mm(path):  # a float32 TIFF in millimetres (a float image is read as metres: 1500 m)
    Image.fromarray(np.full((24, 32), 1500.0, np.float32)).save(path.with_suffix(".tif"))


@pytest.mark.parametrize("which, damage, message", [
    ("rgb", _truncate, "RGB image .*rgb.png is not an image that can be read"),
    ("rgb", _not_an_image, "RGB image .*rgb.png is not an image that can be read"),
    ("depth", _truncate, "depth image .*depth.png is not an image that can be read"),
    ("depth", _not_an_image, "depth image .*depth.png is not an image that can be read"),
])
def test_load_rgbd_corrupt_images_name_the_file(tmp_path, which, damage, message):
    paths = _write_rgbd(tmp_path)
    damage(paths[0] if which == "rgb" else paths[1])
    with pytest.raises(ValueError, match=message) as e:
        data.load_rgbd(*paths)
    assert "\n" not in str(e.value)


def test_load_rgbd_depth_units_and_float_images(tmp_path):
    rgb, depth, cam = _write_rgbd(tmp_path)
    Image.fromarray(np.full((24, 32), 1.5, np.float32)).save(tmp_path / "metres.tif")  # float TIFF: metres
    f = data.load_rgbd(rgb, tmp_path / "metres.tif", cam)
    assert f.depth.max() == pytest.approx(1.5)
    _float_mm(tmp_path / "mm")
    with pytest.raises(ValueError, match="median depth 1500 m is outside"):
        data.load_rgbd(rgb, tmp_path / "mm.tif", cam)
    np.save(tmp_path / "mm.npy", np.full((24, 32), 1500.0, np.float32))  # .npy in millimetres
    with pytest.raises(ValueError, match="median depth 1500 m"):
        data.load_rgbd(rgb, tmp_path / "mm.npy", cam)
    np.save(tmp_path / "zero.npy", np.zeros((24, 32), np.float32))
    with pytest.raises(ValueError, match="no valid pixel"):
        data.load_rgbd(rgb, tmp_path / "zero.npy", cam)
    with pytest.raises(ValueError, match="is a folder, not a file"):
        data.load_rgbd(tmp_path, depth, cam)
