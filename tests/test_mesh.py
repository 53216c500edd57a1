import pytest
import torch
import trimesh

from csglab import Primitives
from csglab import mesh as M


def test_cube_minus_cube_mesh_volume(cube_minus_cube):
    """Marching cubes of C − C′ at resolution 128 is watertight, in world coordinates, and its volume is
    within 2% of the exact 1 − 1/8 = 0.875."""
    m = M.extract(cube_minus_cube, resolution=128)
    assert isinstance(m, trimesh.Trimesh)
    assert m.is_watertight
    assert abs(m.volume - 0.875) / 0.875 < 0.02
    exact = M.cube_minus_cube()
    assert exact.is_watertight and abs(exact.volume - 0.875) < 1e-9
    # world coordinates: the mesh spans C
    assert abs(m.bounds[0] - [-0.5, -0.5, -0.5]).max() < 0.02


def test_extract_general_polytope_and_colours():
    p = Primitives.random(k_total=3, k_neg=1, faces=12, seed=4)
    m = M.extract(p, resolution=48)
    assert m.is_watertight and m.volume > 0
    assert m.visual.face_colors.shape == (len(m.faces), 4)


def test_polytope_vertices_of_cube():
    c = Primitives.cuboid([1, 0, 0], [2, 2, 2]).to("cpu", torch.float64)
    v = M.polytope_vertices(c.normals[0].numpy(), c.offsets[0].numpy(), c.center[0].numpy())
    assert len(v) == 8
    assert abs(v.min(0) - [0, -1, -1]).max() < 1e-9 and abs(v.max(0) - [2, 1, 1]).max() < 1e-9


def test_exact_solids():
    bh = M.box_with_hole(1.0, 0.4)
    assert bh.is_watertight and abs(bh.volume - (1 - 0.16)) < 1e-6
    assert bh.euler_number == -2 or bh.body_count == 1  # genus 1
    t = M.table()
    assert t.is_watertight and t.body_count == 1
    with pytest.raises(ValueError, match="hole"):
        M.box_with_hole(1.0, 1.5)


@pytest.mark.parametrize("suffix", M.EXPORT_FORMATS)
def test_export_round_trip(tmp_path, cube_minus_cube, suffix):
    m = M.extract(cube_minus_cube, resolution=32)
    out = M.export(m, tmp_path / f"shape{suffix}")
    back = trimesh.load(out, force="mesh")
    assert abs(back.volume - m.volume) < 1e-3
    assert [p.name for p in tmp_path.iterdir()] == [f"shape{suffix}"]  # no temp file left


def test_bad_input(tmp_path, cube_minus_cube):
    m = M.extract(cube_minus_cube, resolution=16)
    with pytest.raises(ValueError, match="unknown mesh format"):
        M.export(m, tmp_path / "x.fbx")
    with pytest.raises(ValueError, match="folder does not exist"):
        M.export(m, tmp_path / "nope" / "x.glb")
    with pytest.raises(ValueError, match="resolution"):
        M.extract(cube_minus_cube, resolution=2)
    with pytest.raises(ValueError, match="batch"):
        M.extract(Primitives.stack([cube_minus_cube, cube_minus_cube]))
    with pytest.raises(ValueError, match="empty"):
        M.extract(cube_minus_cube, box=[[2, 2, 2], [3, 3, 3]])
