import pytest
import torch

from csglab import Primitives, csg
from csglab.csg import NO_NEGATIVE, face_triples, max_face_labels, occupancy, sdf


def test_cube_minus_cube_occupancy(cube_minus_cube):
    """C − C′ is occupied in C away from C′ (below it, beside it) and empty in C ∩ C′ and in C′ alone."""
    pts = torch.tensor([[-0.25, -0.25, -0.25], [0.25, 0.25, -0.25], [0.25, 0.25, 0.25], [0.75, 0.75, 0.75]])
    o = occupancy(cube_minus_cube, pts)
    assert o[0] >= 0.99 and o[1] >= 0.99
    assert o[2] <= 0.01 and o[3] <= 0.01


def test_occupancy_is_relu_of_difference(cube_minus_cube):
    pts = torch.rand(500, 3) * 2 - 1
    c = cube_minus_cube.indicator(pts)
    expect = torch.relu(c[:, 0] - c[:, 1])
    torch.testing.assert_close(occupancy(cube_minus_cube, pts), expect)
    # without negatives the occupancy is the max over positives
    u = Primitives.cuboid([[0, 0, 0], [2, 0, 0]], [[1, 1, 1], [1, 1, 1]])
    torch.testing.assert_close(occupancy(u, pts), u.indicator(pts).amax(-1))


def test_sdf_signs_and_distance(cube_minus_cube):
    pts = torch.tensor([[-0.25, -0.25, -0.25], [0.25, 0.25, 0.25], [-0.8, 0.0, -0.2], [0.25, 0.25, -0.1]])
    d = sdf(cube_minus_cube, pts)
    assert d[0] < 0 and d[1] > 0 and d[2] > 0
    # far from edges, the smoothed SDF is the plane distance (within log(f)/δ)
    assert abs(float(d[2]) - 0.3) < 0.02
    assert abs(float(d[3]) + 0.1) < 0.02  # 0.1 below the carved floor z = 0


def test_batched_matches_separate():
    a, b = Primitives.random(k_total=5, k_neg=2, seed=0), Primitives.random(k_total=5, k_neg=2, seed=1)
    s = Primitives.stack([a, b])
    pts = torch.rand(100, 3) - 0.5
    torch.testing.assert_close(occupancy(s, pts), torch.stack([occupancy(a, pts), occupancy(b, pts)]))
    torch.testing.assert_close(sdf(s, pts), torch.stack([sdf(a, pts), sdf(b, pts)]))
    per_set = torch.stack([pts, pts + 0.1])
    torch.testing.assert_close(occupancy(s, per_set)[1], occupancy(b, pts + 0.1))


def test_face_triples(cube_minus_cube):
    # on C's free face x = −0.5 → face 3 (−x) of positive 0, no negative
    # on the carved floor z = 0 inside C′'s footprint → face 5 (−z) of negative 0
    pts = torch.tensor([[-0.5, 0.0, -0.2], [0.25, 0.25, 0.0], [0.0, 0.5, -0.25]])
    tri = face_triples(cube_minus_cube, pts)
    assert tri[0].tolist() == [3, 0, NO_NEGATIVE]
    assert tri[1].tolist() == [5, 0, 0]
    assert tri[2].tolist() == [1, 0, NO_NEGATIVE]


def test_face_label_bound():
    assert max_face_labels(6, 12, 0) == 72  # 12f
    assert max_face_labels(6, 6, 6) == 42 * 6  # the paper's 6/6 example: 42f
    p = Primitives.random(k_total=6, k_neg=2, seed=2)
    tri = face_triples(p, torch.rand(20000, 3) - 0.5)
    assert len(torch.unique(tri, dim=0)) <= max_face_labels(p.faces, p.k_pos, p.k_neg)


def test_bad_points(cube_minus_cube):
    with pytest.raises(ValueError, match="NaN"):
        occupancy(cube_minus_cube, torch.tensor([[float("inf"), 0.0, 0.0]]))
    with pytest.raises(ValueError, match="floating"):
        sdf(cube_minus_cube, torch.zeros(3, 3, dtype=torch.long))


def test_slice_points_plane():
    pts = csg.slice_points("y", 0.25, extent=1.0, resolution=5)
    assert pts.shape == (25, 3)
    assert torch.all(pts[:, 1] == 0.25)
    assert float(pts[:, 0].min()) == -1.0 and float(pts[:, 2].max()) == 1.0


def test_slice_field_of_cube(cube_minus_cube):
    occ = csg.slice_field(cube_minus_cube, "occupancy", "z", -0.25, extent=1.0, resolution=41)
    assert occ.shape == (41, 41)
    # z = −0.25 lies below C′: the slice is the full square |x|, |y| < 0.5 (grid step 0.05)
    assert occ[20, 20] > 0.99 and occ[26, 26] > 0.99  # (0, 0) and (0.3, 0.3)
    assert occ[36, 20] < 0.01  # (0, 0.8) is outside
    sd = csg.slice_field(cube_minus_cube, "sdf", "z", -0.25, resolution=41)
    assert sd[20, 20] < 0 and sd[0, 0] > 0


def test_bad_slice_arguments(cube_minus_cube):
    with pytest.raises(ValueError, match="axis"):
        csg.slice_points("w")
    with pytest.raises(ValueError, match="field"):
        csg.slice_field(cube_minus_cube, "colour")
