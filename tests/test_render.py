"""Sphere tracing: analytic depth, normals and face labels of boxes on both tracers (the C kernel of
csglab._ctrace and the torch loop); the C tracer against the torch one on cluttered random scenes; the
fallback without a compiler; the fast evaluator vs csglab.csg."""

import numpy as np
import pytest
import torch

from csglab import Primitives, _ctrace
from csglab.csg import CSGEvaluator, face_triples, sdf
from csglab.data import Camera
from csglab.render import MIN_STEP_BEAUTY, MIN_STEP_METRICS, render
from csglab.sampling import Normalisation

CAM = Camera(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)
HAS_C = _ctrace.load() is not None
BACKENDS = ["torch"] + (["c"] if HAS_C else [])


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """The torch tracer and, where the kernel builds, the C one (the default on CPU)."""
    if request.param == "torch":
        monkeypatch.setattr(_ctrace, "load", lambda: None)
    return request.param


def wall(z: float = 2.0, sharpness: float = 100.0) -> Primitives:
    """A 6 m × 6 m × 1 m box whose front face is the plane z = ``z`` (metres, camera frame)."""
    return Primitives.cuboid([0, 0, z + 0.5], [6, 6, 1], sharpness=sharpness)


def test_box_depth_normals_faces_match_the_plane(backend):
    r = render(wall(2.0), CAM)
    assert r.mask.all()
    np.testing.assert_allclose(r.depth, 2.0, atol=1e-3)
    np.testing.assert_allclose(r.normals, np.broadcast_to([0, 0, -1], r.normals.shape), atol=1e-4)
    # cuboid faces are (+x, +y, +z, −x, −y, −z): the wall shows its −z face, positive 0, no negative.
    assert (r.faces == np.array([5, 0, -1])).all()


def test_normalisation_maps_rays_into_the_primitives_frame(backend):
    norm = Normalisation(center=np.array([0.3, -0.2, 2.5]), scale=0.25)
    # The same wall, written in normalised units: centre (c − center)·s, size 6·s.
    p = Primitives.cuboid((np.array([0, 0, 2.5]) - norm.center) * norm.scale, [1.5, 1.5, 0.25],
                          sharpness=400.0)
    r = render(p, CAM, normalisation=norm)
    np.testing.assert_allclose(r.depth, 2.0, atol=1e-3 / norm.scale)


def test_tilted_plane_depth_is_analytic(backend):
    # A box rotated 30° about y: its front face is the plane n·x = n·p0 with n = R·(0, 0, −1).
    a = np.radians(30)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c = np.array([0.0, 0.0, 3.0])
    p = Primitives.cuboid(c, [8, 8, 1], rotation=rot, sharpness=200.0)
    r = render(p, CAM)
    n = rot @ np.array([0, 0, -1.0])
    p0 = c + 0.5 * n
    rays = CAM.rays()  # z = 1: depth z solves n·(z·r) = n·p0
    expect = (n @ p0) / (rays @ n)
    np.testing.assert_allclose(r.depth[r.mask], expect[r.mask], atol=2e-3)
    assert r.mask.mean() > 0.95
    np.testing.assert_allclose(r.normals[r.mask] @ n, 1.0, atol=1e-4)


def test_negative_carves_a_pocket_with_its_own_face_label(backend):
    pocket = Primitives.cuboid([0, 0, 2.1], [0.6, 0.6, 0.4], sharpness=100.0)  # spans z 1.9 … 2.3
    r = render(wall(2.0) - pocket, CAM)
    u, v = 15, 11  # the centre pixel looks into the pocket: its floor is the negative's +z face at 2.3
    assert r.depth[v, u] == pytest.approx(2.3, abs=1e-3)
    assert tuple(r.faces[v, u]) == (2, 0, 0)
    np.testing.assert_allclose(r.normals[v, u], [0, 0, -1], atol=1e-3)
    assert tuple(r.faces[0, 0]) == (5, 0, -1) and r.depth[0, 0] == pytest.approx(2.0 / 1.0, rel=1e-3)


def test_rays_that_miss_are_empty_and_batches_stack(backend):
    small = Primitives.cuboid([0, 0, 3], [0.5, 0.5, 0.5])
    r = render(small, CAM)
    assert 0 < r.mask.mean() < 0.5
    assert (r.depth[~r.mask] == 0).all() and (r.faces[~r.mask] == -1).all()
    assert (r.normals[~r.mask] == 0).all()
    both = render(Primitives.stack([small, wall(2.0)]), CAM, 12, 16)
    assert both.depth.shape == (2, 12, 16) and both.faces.shape == (2, 12, 16, 3)
    assert both.mask[1].all() and not both.mask[0].all()


@pytest.mark.parametrize("k_total, k_neg, faces", [(12, 0, 6), (12, 4, 6), (8, 3, 12)])
def test_fast_evaluator_equals_csg(k_total, k_neg, faces):
    p = Primitives.random(k_total, k_neg, faces, seed=3)
    x = torch.rand(4000, 3) - 0.5
    ev = CSGEvaluator(p)
    with torch.no_grad():
        torch.testing.assert_close(ev.sdf(x, 1000), sdf(p, x), atol=1e-6, rtol=0)
        g, tri = ev.surface(x)
        assert (tri == face_triples(p, x)).all()
    xg = x.clone().requires_grad_(True)
    (ref,) = torch.autograd.grad(sdf(p, xg).sum(), xg)
    torch.testing.assert_close(g, ref / ref.norm(dim=-1, keepdim=True), atol=1e-4, rtol=0)


@pytest.mark.parametrize("kw", [dict(min_step=0), dict(step_scale=1.5), dict(step_scale=0), dict(max_steps=0),
                                dict(bisect_steps=-1), dict(chunk=0), dict(height=0), dict(width=-2)])
def test_bad_arguments(backend, kw):
    with pytest.raises(ValueError):
        render(wall(), CAM, **kw)


def test_bad_inputs():
    with pytest.raises(ValueError, match="Primitives"):
        render("not primitives", CAM)
    with pytest.raises(ValueError, match="Camera"):
        render(wall(), (40.0, 40.0, 15.5, 11.5))


# ---- the C tracer against the torch one --------------------------------------------------------------

SCENE_CAM = Camera(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=64, height=48)
SCENE_NORM = Normalisation(center=np.array([0.0, 0.0, 2.0]), scale=0.5)  # the camera at z = −1 normalised


def scene(k_total: int, k_neg: int, faces: int, seed: int) -> Primitives:
    """A cluttered random set (centres in [−0.4, 0.4]³) with sharpness δ spread over [50, 300]."""
    p = Primitives.random(k_total, k_neg, faces, seed=seed)
    delta = 50.0 + 250.0 * torch.rand(k_total, generator=torch.Generator().manual_seed(seed))
    return Primitives(p.center, p.normals, p.offsets, delta, p.k_neg, p.mode)


@pytest.mark.skipif(not HAS_C, reason="no C compiler: only the torch tracer")
@pytest.mark.parametrize("backend", ["c"], indirect=True)
@pytest.mark.parametrize("k_total, k_neg, faces, seed, min_step, bisect, max_steps",
                         [(36, 12, 6, 0, MIN_STEP_METRICS, 6, 512), (24, 8, 12, 1, MIN_STEP_METRICS, 6, 512),
                          (12, 0, 6, 2, MIN_STEP_METRICS, 6, 512), (36, 12, 6, 3, MIN_STEP_BEAUTY, 3, 512),
                          (36, 12, 6, 0, MIN_STEP_METRICS, 6, 8)])
def test_c_tracer_agrees_with_torch(backend, monkeypatch, k_total, k_neg, faces, seed, min_step, bisect,
                                    max_steps):
    """Both run one algorithm in FP32 and differ by rounding only, so a halving may decide the other way
    where the sdf at its midpoint is within rounding of 0: the hit parameters t then differ by at most
    one final bracket, |Δt| ≤ min_step / 2^bisect_steps, plus 1e-6 (a few FP32 ulps of t ≈ 1-2) in
    normalised units (|Δdepth| ≤ that / scale). Measured on these scenes (3072 rays each; the last stops
    most rays at 8 steps, 39 % hit): the masks equal, |Δt| ≤ 1.0014 brackets, steps differ on ≤ 2 rays,
    faces equal on every common hit, normals within 5e-5 wherever the hit points agree to 1e-6 and
    within 1e-4 on all but ≤ 5 hits (≤ 0.2 %; ≤ 1e-3 there, ~δ·|Δt| near an edge). The bounds below
    leave a little room."""
    p = scene(k_total, k_neg, faces, seed)
    kw = dict(normalisation=SCENE_NORM, min_step=min_step, bisect_steps=bisect, max_steps=max_steps)
    c = render(p, SCENE_CAM, **kw)
    monkeypatch.setattr(_ctrace, "load", lambda: None)
    ref = render(p, SCENE_CAM, **kw)
    assert 0.3 < ref.hit_fraction < 1.0
    assert (c.mask != ref.mask).mean() <= 1e-3  # grazing pixels may flip
    both = c.mask & ref.mask
    dt = np.abs(c.depth - ref.depth)[both] * SCENE_NORM.scale
    assert dt.max() <= min_step / 2 ** bisect + 1e-6
    assert (c.steps == ref.steps).mean() >= 0.998
    assert (c.faces == ref.faces).all(-1)[both].mean() >= 0.999
    dn = np.abs(c.normals - ref.normals).max(-1)[both]
    assert dn[dt <= 1e-6].max() <= 1e-4 and (dn <= 1e-4).mean() >= 0.995 and dn.max() <= 1e-2
    miss = ~c.mask
    assert (c.depth[miss] == 0).all() and (c.faces[miss] == -1).all() and (c.normals[miss] == 0).all()


@pytest.mark.skipif(not HAS_C, reason="no C compiler: only the torch tracer")
@pytest.mark.parametrize("backend", ["c"], indirect=True)
def test_c_tracer_renders_batches_set_by_set(backend):
    sets = [scene(12, 4, 6, s) for s in (4, 5)]
    both = render(Primitives.stack(sets), SCENE_CAM, 24, 32, normalisation=SCENE_NORM)
    for i, p in enumerate(sets):
        one = render(p, SCENE_CAM, 24, 32, normalisation=SCENE_NORM)
        for key in ("depth", "normals", "mask", "faces", "steps"):
            np.testing.assert_array_equal(getattr(both, key)[i], getattr(one, key))


@pytest.mark.parametrize("backend", ["c"], indirect=True)
@pytest.mark.parametrize("why", ["not built", "CSGLAB_NO_CKERNEL=1"])
def test_without_the_c_kernel_render_falls_back_to_torch(backend, monkeypatch, why):
    from csglab import ckernels

    if why == "not built":
        monkeypatch.setattr(ckernels, "library_path", lambda name: None)
        monkeypatch.setattr(ckernels, "_WARNED", set())
    else:
        monkeypatch.setenv("CSGLAB_NO_CKERNEL", "1")
    _ctrace.load.cache_clear()
    try:
        if why == "not built":
            with pytest.warns(RuntimeWarning, match="using the slower torch path"):
                assert _ctrace.load() is None
        else:
            assert _ctrace.load() is None
        r = render(wall(2.0), CAM)
        assert r.mask.all()
        np.testing.assert_allclose(r.depth, 2.0, atol=1e-3)
    finally:
        _ctrace.load.cache_clear()  # later tests load the real kernel again
