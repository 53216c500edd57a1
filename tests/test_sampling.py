"""Tests for csglab.sampling: point cloud, normalisation, GT normals, samples."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from csglab import data, synth
from csglab.sampling import (
    KIND_FREE,
    KIND_INSIDE,
    KIND_OUTSIDE,
    Normalisation,
    gt_normals,
    make_samples,
    normalise,
    point_cloud,
)

EPS = 0.02


@pytest.fixture(scope="module")
def frame():
    # An object scene has holes (rays missing the floor patch), exercising invalid pixels.
    return data.load_sample("box_with_hole")


@pytest.fixture(scope="module")
def samples(frame):
    return make_samples(frame, epsilon=EPS, n_free=200_000, seed=0)


@pytest.fixture(scope="module")
def real_frame():
    f = data.load_real_frame()
    if f is None:
        pytest.skip("shared real RGB-D frame absent")
    return f.resized(240, 320)


def _pixel_of(points_metric: np.ndarray, cam: data.Camera) -> tuple[np.ndarray, np.ndarray]:
    uv = np.rint(cam.project(points_metric)).astype(np.int64)
    return uv[:, 1], uv[:, 0]


def test_point_cloud_only_valid_pixels(frame):
    pts, pix = point_cloud(frame)
    assert len(pts) == frame.valid.sum() and frame.valid[pix[:, 0], pix[:, 1]].all()
    np.testing.assert_allclose(pts[:, 2], frame.depth[pix[:, 0], pix[:, 1]], rtol=1e-6)
    v, u = _pixel_of(pts.astype(np.float64), frame.camera)
    assert np.array_equal(v, pix[:, 0]) and np.array_equal(u, pix[:, 1])


def test_normalisation_unit_cube_and_round_trip(frame):
    pts, _ = point_cloud(frame)
    n = normalise(pts)
    q = n.to_normalised(pts)
    assert q.min() >= -0.5 - 1e-6 and q.max() <= 0.5 + 1e-6
    assert np.ptp(q, axis=0).max() == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(n.to_metric(q), pts, atol=1e-5)
    t = torch.from_numpy(q)
    assert isinstance(n.to_metric(t), torch.Tensor)
    np.testing.assert_allclose(n.to_metric(t).numpy(), pts, atol=1e-5)
    assert Normalisation.from_dict(n.to_dict()) == n
    assert n != Normalisation(n.center, 2 * n.scale)
    with pytest.raises(ValueError, match="non-empty"):
        normalise(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="zero extent"):
        normalise(np.ones((5, 3)))


def test_sample_layout(frame, samples):
    m = int(frame.valid.sum())
    c = samples.counts()
    assert c["inside"] == m and c["outside"] == m and 0 < c["free"] <= 200_000
    assert len(samples) == 2 * m + c["free"] == samples.points.shape[0]
    assert samples.points.dtype == torch.float32 and samples.labels.dtype == torch.float32
    assert samples.kind.dtype == torch.int64 and samples.surface.shape == (m, 3)
    assert samples.camera == frame.camera and samples.frame_shape == (240, 320)
    assert torch.all(samples.labels[samples.kind == KIND_INSIDE] == 1)
    assert torch.all(samples.labels[samples.kind == KIND_OUTSIDE] == 0)


def test_surface_samples_offset_by_eps_along_their_rays(frame, samples):
    """Inside samples lie eps behind the observed surface along the pixel's ray, outside
    ones eps in front of it (normalised units; eps / scale metres)."""
    m = samples.surface.shape[0]
    norm = samples.normalisation
    surf = norm.to_metric(samples.surface.double().numpy())
    ins = norm.to_metric(samples.points[:m].double().numpy())
    out = norm.to_metric(samples.points[m : 2 * m].double().numpy())
    pix = samples.pixels.numpy()
    assert frame.valid[pix[:, 0], pix[:, 1]].all()
    ray = frame.camera.rays()[pix[:, 0], pix[:, 1]].astype(np.float64)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    for q, sign in ((ins, 1.0), (out, -1.0)):
        off = q - surf
        # offset along the ray by exactly eps (normalised) ...
        np.testing.assert_allclose((off * ray).sum(1) * norm.scale, sign * EPS, atol=1e-5)
        # ... with no component across it, so the sample projects to its own pixel
        assert np.abs(np.cross(off, ray)).max() * norm.scale < 1e-5
        v, u = _pixel_of(q, frame.camera)
        assert np.array_equal(v, pix[:, 0]) and np.array_equal(u, pix[:, 1])
    d = frame.depth[pix[:, 0], pix[:, 1]]
    assert np.all(ins[:, 2] > d) and np.all(out[:, 2] < d)


def test_free_samples_depth_test_and_no_invalid_pixels(frame, samples):
    free = samples.kind == KIND_FREE
    q = samples.normalisation.to_metric(samples.points[free].double().numpy())
    v, u = _pixel_of(q, frame.camera)
    inside_img = (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
    assert inside_img.all() and frame.valid[v, u].all()
    expected = (q[:, 2] >= frame.depth[v, u]).astype(np.float32)
    agree = (samples.labels[free].numpy() == expected).mean()
    assert agree > 0.9999  # float32 vs float64 rounding at the surface only
    lab = samples.labels[free]
    assert 0.05 < lab.mean() < 0.95  # both free and occupied space are represented
    p = samples.points[free]
    s = samples.surface
    lo = s.min(0).values - 0.05 - 1e-5
    lo[2] = min(float(lo[2]), (0.05 * frame.depth[frame.valid].min() - samples.normalisation.center[2])
                * samples.normalisation.scale - 1e-5)
    assert torch.all(p >= lo) and torch.all(p <= s.max(0).values + 0.05 + 1e-5)
    # the box reaches towards the camera: nearer than any observed point there is only free space
    near = q[:, 2] < frame.depth[frame.valid].min()
    assert near.sum() > 100 and (samples.labels[free].numpy()[near] == 0).all()
    # ... down to 5 % of the nearest depth, so that no primitive can swallow the camera unpenalised
    assert q[:, 2].min() < 0.2 * frame.depth[frame.valid].min()


def test_real_frame_samples_avoid_holes(real_frame):
    s = make_samples(real_frame, n_free=100_000)
    assert s.counts()["inside"] == real_frame.valid.sum()
    q = s.normalisation.to_metric(s.points.double().numpy())
    v, u = _pixel_of(q, real_frame.camera)
    ok = (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
    assert ok.all() and real_frame.valid[v, u].all()


def test_deterministic_per_seed(frame):
    a = make_samples(frame, n_free=10_000, seed=3)
    b = make_samples(frame, n_free=10_000, seed=3)
    c = make_samples(frame, n_free=10_000, seed=4)
    assert torch.equal(a.points, b.points) and torch.equal(a.labels, b.labels)
    assert not torch.equal(a.points[a.kind == KIND_FREE][:100], c.points[c.kind == KIND_FREE][:100])


def test_subsample(samples):
    g = torch.Generator().manual_seed(0)
    sub = samples.subsample(0.1, generator=g)
    assert len(sub) == round(0.1 * len(samples))
    assert sub.normalisation is samples.normalisation and sub.camera == samples.camera
    assert sub.surface is samples.surface and sub.frame_shape == samples.frame_shape
    again = samples.subsample(0.1, generator=torch.Generator().manual_seed(0))
    assert torch.equal(sub.points, again.points)
    # every subsampled row is a row of the original, with its own label and kind
    ref = {tuple(p): (lab, k) for p, lab, k in zip(samples.points[:2000].tolist(),
                                                   samples.labels[:2000].tolist(),
                                                   samples.kind[:2000].tolist(), strict=True)}
    hits = [(tuple(p), lab, k) for p, lab, k in zip(sub.points.tolist(), sub.labels.tolist(),
                                                   sub.kind.tolist(), strict=True) if tuple(p) in ref]
    assert hits and all(ref[p] == (lab, k) for p, lab, k in hits)
    assert len(torch.unique(sub.points, dim=0)) == len(sub)  # without replacement
    with pytest.raises(ValueError, match="fraction"):
        samples.subsample(0.0)


def test_gt_normals_match_mesh_normals():
    f = synth.room_scene(1, 120, 160)
    n = gt_normals(f)
    good = np.linalg.norm(n, axis=-1) > 0
    assert good.mean() > 0.95
    np.testing.assert_allclose(np.linalg.norm(n[good], axis=-1), 1, atol=1e-5)
    ang = np.degrees(np.arccos(np.clip((n[good] * f.normals[good]).sum(-1), -1, 1)))
    assert np.median(ang) < 1.0 and np.mean(ang < 10) > 0.9
    rays = f.camera.rays()[good]
    assert np.all((n[good] * rays).sum(-1) <= 0)


def test_gt_normals_on_real_frame(real_frame):
    n = gt_normals(real_frame)
    good = np.linalg.norm(n, axis=-1) > 0
    assert not good[~real_frame.valid].any() and good.sum() > 0.9 * real_frame.valid.sum()


def test_bad_arguments(frame):
    with pytest.raises(ValueError, match="epsilon"):
        make_samples(frame, epsilon=0)
    with pytest.raises(ValueError, match="n_free"):
        make_samples(frame, n_free=-1)
    with pytest.raises(ValueError, match="step"):
        gt_normals(frame, step=0)
