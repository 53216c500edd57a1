"""Tests for csglab.synth and the committed data_samples."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from csglab import data, synth
from csglab.data import NYU_CAMERA
from csglab.sampling import point_cloud


@pytest.fixture(scope="module")
def room():
    scene = synth.make_room(0)
    return scene, synth.render_scene(scene, NYU_CAMERA.scaled(240, 320))


def _max_mesh_distance(points: np.ndarray, mesh: trimesh.Trimesh, n: int = 1500) -> float:
    idx = np.random.default_rng(0).choice(len(points), min(n, len(points)), replace=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, points[idx].astype(np.float64))
    return float(dist.max())


def test_room_frame_contents(room):
    scene, f = room
    assert (f.height, f.width) == (240, 320) and f.camera == NYU_CAMERA.scaled(240, 320)
    assert f.rgb.dtype == np.uint8 and f.valid.all()
    assert set(np.unique(f.labels)) <= set(f.classes) and {"floor", "wall"} <= set(f.classes.values())
    assert {"table", "shelf", "chair"} <= {o.cls for o in scene.objects}
    assert 1.4 <= scene.cam_to_world[2, 3] <= 1.7  # person height
    # RGB carries information: objects differ in colour and texture varies inside an object.
    means = [f.rgb[f.labels == i].mean(0) for i in np.unique(f.labels)]
    assert np.ptp(np.array(means), axis=0).max() > 40
    n = f.normals[f.valid]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    rays = f.camera.rays()[f.valid]
    assert np.all(np.einsum("ij,ij->i", n, rays) < 0)  # facing the camera


def test_backprojected_depth_lies_on_meshes(room):
    scene, f = room
    pts, _ = point_cloud(f)
    assert _max_mesh_distance(pts, scene.combined_mesh("camera")) < 1e-3


def test_committed_sample_depth_within_1mm_of_meshes():
    f = data.load_sample("room_005")
    pts, _ = point_cloud(f)
    assert _max_mesh_distance(pts, synth.make_room(5).combined_mesh("camera")) < 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_interpenetration_and_inside_room(seed):
    scene = synth.make_room(seed)
    W, D, H = scene.room
    furniture = [o.mesh for o in scene.objects if o.cls not in ("floor", "wall", "ceiling")]
    assert len(furniture) >= 4
    for m in furniture:
        lo, hi = m.bounds
        assert lo[0] >= 0 and lo[1] >= 0 and lo[2] >= -1e-9 and hi[0] <= W and hi[1] <= D and hi[2] <= H
    for a, b in itertools.combinations(furniture, 2):
        if np.all(a.bounds[0] < b.bounds[1]) and np.all(b.bounds[0] < a.bounds[1]):
            inter = trimesh.boolean.intersection([a, b], engine="manifold")
            assert inter.volume < 1e-8


def test_deterministic_and_streams_independent():
    a, b = synth.make_room(7), synth.make_room(7)
    assert np.array_equal(a.cam_to_world, b.cam_to_world)
    assert all(np.array_equal(x.vertices, y.vertices) for x, y in zip(a.meshes, b.meshes, strict=True))
    train = synth.make_room(7, stream="train")
    assert not np.allclose(train.cam_to_world, a.cam_to_world)
    assert not np.allclose(synth.make_room(8).cam_to_world, a.cam_to_world)
    with pytest.raises(ValueError, match="unknown seed stream"):
        synth.make_room(0, stream="nope")


@pytest.mark.parametrize("name", synth.OBJECT_NAMES)
def test_object_scenes(name):
    mesh = synth.object_mesh(name)
    assert mesh.is_watertight and mesh.volume > 0 and abs(mesh.bounds[0, 2]) < 1e-9
    f = synth.object_scene(name, 120, 160)
    assert 0.2 < f.valid_fraction < 1.0  # rays missing the floor patch are holes
    obj = [i for i, c in f.classes.items() if c == name]
    assert len(obj) == 1 and (f.labels == obj[0]).mean() > 0.03


def test_cube_minus_cube_is_exact():
    m = synth.object_mesh("cube_minus_cube")
    assert m.volume == pytest.approx(0.6**3 * 7 / 8, rel=1e-6)  # manifold works in float32
    with pytest.raises(ValueError, match="unknown object scene"):
        synth.object_mesh("teapot")


def test_data_samples_listed_small_and_loadable():
    names = data.list_samples()
    assert names == sorted(synth.data_sample_names() + list(data.REAL_SAMPLES)) and len(names) == 30
    size = sum(p.stat().st_size for p in data.samples_dir().rglob("*") if p.is_file())
    assert size < 15e6
    f = data.load_sample("donut")
    assert (f.width, f.height) == (320, 240) and f.labels is not None and f.normals is not None
    assert f.classes[2] == "donut" and 0 < f.valid_fraction < 1


@pytest.mark.parametrize("name", ["room_003", "cube_minus_cube"])
def test_data_samples_regenerate_byte_identical(tmp_path, name):
    out = synth.write_data_sample(name, tmp_path)
    ref = data.samples_dir() / name
    files = sorted(p.name for p in ref.iterdir())
    assert files == sorted(p.name for p in out.iterdir())
    for fn in files:
        assert (out / fn).read_bytes() == (ref / fn).read_bytes(), fn


def test_generate_rooms_into_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CSGLAB_CACHE", str(tmp_path))
    root = synth.generate_rooms(2, width=80, height=60, progress=False)
    assert root.parent == tmp_path and sorted(p.name for p in root.iterdir()) == [
        "room_000000", "room_000001"]
    f = data.load_frame_dir(root / "room_000001")
    assert (f.width, f.height) == (80, 60)
    stamp = (root / "room_000000" / "rgb.png").stat().st_mtime_ns
    synth.generate_rooms(2, width=80, height=60, progress=False)  # resumes: nothing rewritten
    assert (root / "room_000000" / "rgb.png").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="reserved"):
        synth.generate_rooms(1, tmp_path, stream="sample")


def test_fallback_ray_caster_matches_embree(monkeypatch):
    scene, cam = synth.make_room(2), NYU_CAMERA.scaled(30, 40)
    fast = synth.render_scene(scene, cam)
    monkeypatch.setattr(trimesh.ray, "has_embree", False)
    slow = synth.render_scene(scene, cam)
    np.testing.assert_allclose(slow.depth, fast.depth, atol=1e-6)
    assert np.array_equal(slow.labels, fast.labels)
