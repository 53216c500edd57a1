"""Sphere tracing: analytic depth, normals and face labels of boxes; the fast evaluator vs csglab.csg."""

import numpy as np
import pytest
import torch

from csglab import Primitives
from csglab.csg import CSGEvaluator, face_triples, sdf
from csglab.data import Camera
from csglab.render import render
from csglab.sampling import Normalisation

CAM = Camera(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)


def wall(z: float = 2.0, sharpness: float = 100.0) -> Primitives:
    """A 6 m × 6 m × 1 m box whose front face is the plane z = ``z`` (metres, camera frame)."""
    return Primitives.cuboid([0, 0, z + 0.5], [6, 6, 1], sharpness=sharpness)


def test_box_depth_normals_faces_match_the_plane():
    r = render(wall(2.0), CAM)
    assert r.mask.all()
    np.testing.assert_allclose(r.depth, 2.0, atol=1e-3)
    np.testing.assert_allclose(r.normals, np.broadcast_to([0, 0, -1], r.normals.shape), atol=1e-4)
    # cuboid faces are (+x, +y, +z, −x, −y, −z): the wall shows its −z face, positive 0, no negative.
    assert (r.faces == np.array([5, 0, -1])).all()


def test_normalisation_maps_rays_into_the_primitives_frame():
    norm = Normalisation(center=np.array([0.3, -0.2, 2.5]), scale=0.25)
    # The same wall, written in normalised units: centre (c − center)·s, size 6·s.
    p = Primitives.cuboid((np.array([0, 0, 2.5]) - norm.center) * norm.scale, [1.5, 1.5, 0.25],
                          sharpness=400.0)
    r = render(p, CAM, normalisation=norm)
    np.testing.assert_allclose(r.depth, 2.0, atol=1e-3 / norm.scale)


def test_tilted_plane_depth_is_analytic():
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


def test_negative_carves_a_pocket_with_its_own_face_label():
    pocket = Primitives.cuboid([0, 0, 2.1], [0.6, 0.6, 0.4], sharpness=100.0)  # spans z 1.9 … 2.3
    r = render(wall(2.0) - pocket, CAM)
    u, v = 15, 11  # the centre pixel looks into the pocket: its floor is the negative's +z face at 2.3
    assert r.depth[v, u] == pytest.approx(2.3, abs=1e-3)
    assert tuple(r.faces[v, u]) == (2, 0, 0)
    np.testing.assert_allclose(r.normals[v, u], [0, 0, -1], atol=1e-3)
    assert tuple(r.faces[0, 0]) == (5, 0, -1) and r.depth[0, 0] == pytest.approx(2.0 / 1.0, rel=1e-3)


def test_rays_that_miss_are_empty_and_batches_stack():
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


def test_bad_arguments():
    with pytest.raises(ValueError):
        render("not primitives", CAM)
    with pytest.raises(ValueError):
        render(wall(), CAM, min_step=0)
