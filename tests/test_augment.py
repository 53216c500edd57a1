"""Tests for csglab.augment: crops and flips keep depth, labels and intrinsics consistent, and the
samples of a view drawn from the scene's pool match those drawn from the view itself."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from csglab import synth
from csglab.augment import Crop, augment_frame, random_crop, scene_pool, view_samples
from csglab.sampling import KIND_FREE, make_samples


@pytest.fixture(scope="module")
def room():
    return synth.room_scene(5, 120, 160, stream="train")


def test_identity_crop_changes_nothing(room) -> None:
    v = augment_frame(room, Crop.identity(room.height, room.width))
    assert v.camera == room.camera
    for a in ("rgb", "depth", "valid", "labels", "normals"):
        assert np.array_equal(getattr(v, a), getattr(room, a)), a


def test_flip_mirrors_scene_and_intrinsics(room) -> None:
    v = augment_frame(room, Crop(0, 0, room.height, room.width, flip=True))
    assert v.camera.cx == pytest.approx(room.width - 1 - room.camera.cx)
    assert np.array_equal(v.depth, room.depth[:, ::-1])
    assert np.array_equal(v.labels, room.labels[:, ::-1])
    assert np.array_equal(v.rgb, room.rgb[:, ::-1])
    # the point cloud is the mirror image x -> -x of the original, pixel by pixel
    p0 = room.camera.rays()[:, ::-1] * room.depth[:, ::-1, None]
    p1 = v.camera.rays() * v.depth[..., None]
    assert np.allclose(p1[..., 0], -p0[..., 0], atol=1e-5)
    assert np.allclose(p1[..., 1:], p0[..., 1:], atol=1e-5)
    assert np.allclose(v.normals[..., 0], -room.normals[:, ::-1, 0])


def test_crop_keeps_depth_labels_and_intrinsics_consistent(room) -> None:
    c = Crop(top=10, left=17, height=96, width=128, flip=False)
    v = augment_frame(room, c)
    assert (v.height, v.width) == (room.height, room.width)
    # nearest-exact: view pixel (i, j) shows source pixel (top + ⌊(i+½)h/H⌋, left + ⌊(j+½)w/W⌋)
    i = np.arange(v.height)
    j = np.arange(v.width)
    si = c.top + np.floor((i + 0.5) * c.height / v.height).astype(int)
    sj = c.left + np.floor((j + 0.5) * c.width / v.width).astype(int)
    assert np.array_equal(v.depth, room.depth[si][:, sj])
    assert np.array_equal(v.labels, room.labels[si][:, sj])
    # ... and the source pixel's 3-D point projects (with the view's intrinsics) into the view pixel
    # nearest to it: within half a source pixel, ½·W/w view pixels
    pts = (room.camera.rays() * room.depth[..., None])[si][:, sj].reshape(-1, 3)
    uv = v.camera.project(pts).reshape(v.height, v.width, 2)
    assert np.abs(uv[..., 0] - j[None, :]).max() <= 0.5 * v.width / c.width + 1e-4
    assert np.abs(uv[..., 1] - i[:, None]).max() <= 0.5 * v.height / c.height + 1e-4


def test_random_crop_is_deterministic_and_bounded() -> None:
    a = [random_crop(120, 160, torch.Generator().manual_seed(3)) for _ in range(2)]
    assert a[0] == a[1]
    g = torch.Generator().manual_seed(0)
    crops = [random_crop(120, 160, g, scale=(0.8, 1.0)) for _ in range(50)]
    assert all(96 <= c.height <= 120 and c.top + c.height <= 120 and c.left + c.width <= 160 for c in crops)
    assert 5 < sum(c.flip for c in crops) < 45
    with pytest.raises(ValueError, match="crop scale"):
        random_crop(120, 160, g, scale=(0.2, 1.0))


@pytest.mark.parametrize("crop", [Crop(0, 0, 120, 160, True), Crop(12, 20, 100, 133, True),
                                  Crop(20, 5, 96, 128, False)])
def test_view_samples_match_make_samples_on_the_view(room, crop: Crop) -> None:
    pool = scene_pool(room, 2048, 4096, seed=0)
    v = augment_frame(room, crop)
    s = view_samples(pool, v, crop, 256, 1024, torch.Generator().manual_seed(0))
    ref = make_samples(v, n_free=10)
    # same normalisation as make_samples would use on the augmented frame
    assert np.allclose(s.normalisation.center, ref.normalisation.center)
    assert s.normalisation.scale == pytest.approx(ref.normalisation.scale)
    assert s.counts() == {"inside": 256, "outside": 256, "free": 1024}
    # free-space labels agree with the depth test against the augmented depth map
    q = s.normalisation.to_metric(s.points[s.kind == KIND_FREE]).numpy()
    cam = v.camera
    u = np.rint(q[:, 0] * cam.fx / q[:, 2] + cam.cx).astype(int)
    r = np.rint(q[:, 1] * cam.fy / q[:, 2] + cam.cy).astype(int)
    ok = (u >= 0) & (u < v.width) & (r >= 0) & (r < v.height)
    assert ok.mean() > 0.99
    label = q[ok, 2] >= v.depth[r[ok], u[ok]]
    assert (label == (s.labels[s.kind == KIND_FREE].numpy()[ok] > 0.5)).mean() > 0.97
    # inside / outside samples sit ε behind / in front of the surface along the ray
    n = 256
    assert torch.allclose((s.points[:n] - s.points[n:2 * n]).norm(dim=1), torch.full((n,), 0.04), atol=1e-5)
    assert float(s.points.abs().max()) < 1.0
    # like make_samples, the free-space box reaches towards the camera (in front of every surface point)
    free_z = s.points[s.kind == KIND_FREE][:, 2]
    assert int((free_z < s.surface[:, 2].min() - 0.05).sum()) > 0
