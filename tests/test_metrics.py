"""Metrics: AbsRel / normals of exact renderings, the occlusion-aware distance against Kluger et al.'s
cuboid formula (tests/kluger_reference.py) and the exact ray formula, SegAcc, face counts and
Neg_per_pos on hand-made cases; the narrow-band mesh against marching cubes of the whole grid, the
point-to-mesh distance against brute force, and the C kernels (csglab._cmetrics) against the numpy path."""

import numpy as np
import pytest
import torch
from kluger_reference import box_frame as _box_frame
from kluger_reference import cuboid_oa, ray_box
from scipy.optimize import linprog
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from csglab import Primitives, _cmetrics
from csglab.csg import sdf as csg_sdf
from csglab.data import Camera, RGBDFrame
from csglab.metrics import KEYS, absrel, evaluate, neg_per_pos, seg_acc
from csglab.oa import _closest_on_triangles, oa_distances, point_mesh_distance, surface_mesh
from csglab.overlap import overlap_radii
from csglab.render import Rendering, render
from csglab.sampling import backproject, gt_normals, normalise

CAM = Camera(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
# Disjoint axis-aligned boxes (centre, size) in camera-frame metres: a back wall, a floor slab, a cube.
GT_BOXES = [((0, 0, 4.25), (8, 6, 0.5)), ((0, 1.45, 2.5), (8, 0.3, 3.0)), ((-0.5, 0.3, 2.5), (0.8, 0.8, 0.8))]
FIT_BOXES = [((0, 0, 4.1), (8, 6, 0.4)), ((0, 1.5, 2.4), (8, 0.3, 3.0)), ((-0.3, 0.2, 2.2), (0.7, 0.7, 0.9))]


def box_frame(boxes) -> RGBDFrame:
    return _box_frame(boxes, CAM)


def exact_ray_oa(frame: RGBDFrame, boxes) -> np.ndarray:
    """The ray variant (``mode="ray"``) for disjoint axis-aligned boxes in closed form: d_near by the
    exact box SDF, d_occ = |y| − (ray length to the first box along y's ray)."""
    y = backproject(frame.depth, CAM)[frame.valid].astype(np.float64)
    d_near = np.full(len(y), np.inf)
    for c, s in boxes:  # exact box SDF; the boxes are disjoint, so |sdf| is the distance to the union
        q = np.abs(y - c) - np.divide(s, 2)
        box_sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        d_near = np.minimum(d_near, np.abs(box_sdf))
    length = np.linalg.norm(y, axis=1)
    d_occ = np.maximum(length - ray_box(y / length[:, None], boxes), 0)
    return np.maximum(d_near, np.where(np.isfinite(d_occ), d_occ, 0))


def boxes_to_prims(boxes, norm) -> Primitives:
    return Primitives.cuboid(np.array([(np.array(c) - norm.center) * norm.scale for c, _ in boxes]),
                             np.array([np.array(s) * norm.scale for _, s in boxes]), sharpness=3000.0)


def exact_rendering(frame: RGBDFrame) -> Rendering:
    faces = np.where(frame.valid[..., None], 0, -1) * np.ones(3, np.int64)
    return Rendering(frame.depth, gt_normals(frame), frame.valid.copy(), faces,
                     np.zeros(frame.depth.shape, np.int32), CAM)


def test_absrel_and_normals_of_the_ground_truth_are_zero_and_misses_count_as_error_one():
    frame = box_frame(GT_BOXES)
    m = evaluate(frame, exact_rendering(frame))
    assert m["absrel"] == 0.0 and m["normal_mean"] == pytest.approx(0.0, abs=1e-3)
    assert m["miss_fraction"] == 0.0
    r = exact_rendering(frame)
    miss = Rendering(np.zeros_like(r.depth), np.zeros_like(r.normals), np.zeros_like(r.mask), r.faces,
                     r.steps, CAM)
    assert absrel(frame, miss) == 1.0
    assert evaluate(frame, miss)["normal_median"] == pytest.approx(90.0)


def test_occlusion_aware_distance_matches_kluger_and_the_exact_ray_formula():
    gt = box_frame(GT_BOXES)
    norm = normalise(backproject(gt.depth, CAM)[gt.valid])
    prims = boxes_to_prims(FIT_BOXES, norm)
    r = render(prims, CAM, normalisation=norm)
    y = backproject(gt.depth, CAM)[gt.valid].astype(np.float64)
    voxel = 1.0 / (160 * norm.scale)  # metres (the meshed box is about one normalised unit wide)
    for mode, exact in (("kluger", cuboid_oa(y, [(c, s, None) for c, s in FIT_BOXES])),
                        ("ray", exact_ray_oa(gt, FIT_BOXES))):
        mine = oa_distances(gt, r, prims, norm, resolution=160, mode=mode)
        err = np.abs(mine - exact)
        assert err.max() < 1.5 * voxel and err.mean() < 0.1 * voxel, mode
        assert (exact > 0.05).mean() > 0.3  # the fit is off enough for occlusion to matter
        m = evaluate(gt, r, prims, norm, oa_mode=mode)
        for key, tau in (("auc_50", 0.5), ("auc_10", 0.1), ("auc_5", 0.05)):
            assert m[key] == pytest.approx(np.mean(np.maximum(0, 1 - exact / tau)), abs=0.01), (mode, key)
        assert m["oa_mean"] == pytest.approx(exact.mean(), abs=0.2 * voxel), mode
    # The ground truth itself scores (almost) perfectly.
    p_gt = boxes_to_prims(GT_BOXES, norm)
    d_gt = oa_distances(gt, render(p_gt, CAM, normalisation=norm), p_gt, norm)
    assert np.median(d_gt) < 0.1 * voxel


def test_seg_acc_majority_label_of_face_regions():
    frame = box_frame(GT_BOXES)
    labels = np.zeros(frame.depth.shape, np.int32)
    labels[:, :32], labels[:, 32:48], labels[:, 48:] = 1, 2, 3  # three GT segments
    frame.labels = labels
    r = exact_rendering(frame)
    faces = r.faces.copy()
    faces[:, :40] = (0, 0, -1)  # region A: 32 columns of label 1, 8 of label 2 → label 1
    faces[:, 40:] = (1, 0, 2)  # region B: 8 columns of label 2, 16 of label 3 → label 3
    r2 = Rendering(r.depth, r.normals, r.mask, faces, r.steps, CAM)
    assert seg_acc(frame, r2) == pytest.approx((32 + 16) / 64)
    frame.labels = None
    assert seg_acc(frame, r2) is None


def test_neg_per_pos_counts_overlapping_negatives():
    pos = Primitives.cuboid([[0, 0, 0], [3, 0, 0]], [1, 1, 1])
    neg = Primitives.cuboid([[0.5, 0.5, 0.5], [10, 0, 0], [3.2, 0, 0]], [0.5, 0.5, 0.5])
    # First positive: touched by negative 0; second by negative 2; negative 1 touches nothing.
    assert neg_per_pos(pos - neg) == pytest.approx(1.0)
    assert neg_per_pos(pos - neg.take([1])) == 0.0
    assert neg_per_pos(pos) == 0.0


def test_evaluate_keys_are_complete_and_finite():
    gt = box_frame(GT_BOXES)
    norm = normalise(backproject(gt.depth, CAM)[gt.valid])
    prims = boxes_to_prims(FIT_BOXES, norm) - Primitives.cuboid([0, 0, 0.3], [0.1, 0.1, 0.1])
    m = evaluate(gt, render(prims, CAM, normalisation=norm), prims, norm, oa_resolution=64)
    assert set(m) == set(KEYS)
    assert m["seg_acc"] is None  # every GT label is 0: nothing labelled
    assert m["face_label_bound"] == 6 * 3 * 2 and 1 <= m["n_face_labels"] <= m["face_label_bound"]
    assert all(np.isfinite(v) for k, v in m.items() if k != "seg_acc")
    with pytest.raises(ValueError):
        evaluate(gt.resized(24, 32), render(prims, CAM, normalisation=norm))


# ------------------------------------------------------------------ the C kernels and the numpy path

C_KERNELS = _cmetrics.load() is not None


@pytest.fixture(params=["c", "numpy"])
def backend(request, monkeypatch):
    """Run a test with the metrics' C kernels and again with their numpy / torch path."""
    if request.param == "c" and not C_KERNELS:
        pytest.skip("no C compiler")
    if request.param == "numpy":
        monkeypatch.setattr(_cmetrics, "load", lambda: None)
    return request.param


def carved_fit(norm) -> Primitives:
    """The fit boxes, one turned 20°, less a negative cutting the cube and the floor."""
    a = np.radians(20)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pos = Primitives.cuboid(np.array([(np.array(c) - norm.center) * norm.scale for c, _ in FIT_BOXES]),
                            np.array([np.array(s) * norm.scale for _, s in FIT_BOXES]),
                            np.stack([np.eye(3), np.eye(3), turn]), sharpness=300.0)
    neg = Primitives.cuboid((np.array([-0.2, 0.9, 2.2]) - norm.center) * norm.scale,
                            np.array([0.5, 1.2, 0.5]) * norm.scale, sharpness=300.0)
    return pos - neg


def scene_norm():
    gt = box_frame(GT_BOXES)
    return normalise(backproject(gt.depth, CAM)[gt.valid])


def test_surface_mesh_is_marching_cubes_of_the_whole_grid(backend):
    prims = carved_fit(scene_norm())
    box = np.array([[-0.6, -0.45, -0.5], [0.6, 0.45, 0.55]])
    verts, faces = surface_mesh(prims, box, resolution=48)
    # the reference: the SDF at every node of the grid
    h = float((box[1] - box[0]).max()) / 48
    shape = tuple(8 * np.ceil((box[1] - box[0]) / (8 * h)).astype(int) + 1)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    with torch.no_grad():
        values = csg_sdf(prims.to("cpu", torch.float64), torch.from_numpy(box[0] + index * h)).numpy()
    ref_verts, ref_faces, _, _ = marching_cubes(values.reshape(shape).astype(np.float32), level=0.0,
                                                spacing=(h, h, h))
    tri, ref = (np.sort(t, 1).reshape(-1, 9) for t in (verts[faces], (ref_verts + box[0])[ref_faces]))
    assert len(tri) == len(ref) > 1000
    assert cKDTree(ref).query(tri)[0].max() < 1e-5 and cKDTree(tri).query(ref)[0].max() < 1e-5
    with pytest.raises(ValueError, match="power of two"):
        surface_mesh(prims, box, block=6)


def test_point_mesh_distance_is_exact(backend):
    prims = carved_fit(scene_norm())
    verts, faces = surface_mesh(prims, np.array([[-0.6, -0.45, -0.5], [0.6, 0.45, 0.55]]), resolution=24)
    rng = np.random.default_rng(0)
    tri = verts[faces]
    points = np.concatenate((tri[rng.integers(0, len(tri), 150)].mean(1) + rng.normal(0, 0.02, (150, 3)),
                             rng.uniform(-1.5, 1.5, (50, 3))))  # near the surface and far from it
    p = np.repeat(points, len(tri), 0)
    t = np.tile(tri, (len(points), 1, 1))
    brute = np.linalg.norm(p - _closest_on_triangles(p, t[:, 0], t[:, 1], t[:, 2]), axis=-1)
    brute = brute.reshape(len(points), len(tri)).min(1)
    assert point_mesh_distance(points, verts, faces) == pytest.approx(brute, abs=1e-12)


def test_c_kernels_match_the_numpy_path(monkeypatch):
    if not C_KERNELS:
        pytest.skip("no C compiler")
    gt = box_frame(GT_BOXES)
    norm = normalise(backproject(gt.depth, CAM)[gt.valid])
    prims = carved_fit(norm)
    r = render(prims, CAM, normalisation=norm)
    c = {mode: oa_distances(gt, r, prims, norm, mode=mode) for mode in ("kluger", "ray")}
    m_c = evaluate(gt, r, prims, norm)
    monkeypatch.setattr(_cmetrics, "load", lambda: None)
    voxel = 1.0 / (160 * norm.scale)
    assert (c["kluger"] > c["ray"] + voxel).any() or (c["kluger"] < c["ray"] - voxel).any()  # they differ
    for mode in ("kluger", "ray"):
        assert oa_distances(gt, r, prims, norm, mode=mode) == pytest.approx(c[mode], abs=1e-6 * voxel), mode
    m_numpy = evaluate(gt, r, prims, norm)
    assert m_numpy["seg_acc"] is m_c["seg_acc"] is None
    assert {k: v for k, v in m_numpy.items() if v is not None} == pytest.approx(
        {k: v for k, v in m_c.items() if v is not None}, rel=1e-9)


def test_overlap_radii_in_one_programme_equal_one_per_set():
    rng = np.random.default_rng(1)
    prims = Primitives.random(12, 4, 6, seed=1, extent=0.2).to("cpu", torch.float64)
    normals = prims.normals.numpy()
    bias = (prims.offsets - (prims.normals * prims.center[:, None]).sum(-1)).numpy()
    pairs = rng.integers(0, 12, (40, 2))
    n, b = np.concatenate((normals[pairs[:, 0]], normals[pairs[:, 1]]), 1), np.concatenate(
        (bias[pairs[:, 0]], bias[pairs[:, 1]]), 1)
    one = []
    for rows_n, rows_b in zip(n, b, strict=True):  # the single LP with t in [0, 10] (0 where infeasible)
        a = np.hstack((rows_n, np.ones((len(rows_n), 1))))
        res = linprog(np.array([0, 0, 0, -1.0]), A_ub=a, b_ub=-rows_b, bounds=[(None, None)] * 3 + [(0, 10)],
                      method="highs")
        one.append(res.x[3] if res.status == 0 else 0.0)
    assert (np.array(one) > 0).any() and (np.array(one) == 0).any()
    assert overlap_radii(n, b) == pytest.approx(one, abs=1e-7)


def test_seg_acc_is_zero_when_the_rendering_misses_every_labelled_pixel():
    frame = box_frame(GT_BOXES)
    frame.labels = np.ones(frame.depth.shape, np.int32)
    r = exact_rendering(frame)
    miss = Rendering(r.depth, r.normals, np.zeros_like(r.mask), r.faces, r.steps, CAM)
    assert seg_acc(frame, miss) == 0.0


def test_error_breakdown_puts_the_error_where_it_is():
    from csglab.metrics import error_breakdown

    frame = box_frame(GT_BOXES)
    r = exact_rendering(frame)
    rows = {g["group"]: g for g in error_breakdown(frame, r)}
    assert rows["all"]["absrel"] == 0.0 and rows["all"]["pixels"] == 1.0
    assert sum(rows[k]["pixels"] for k in rows if k.startswith("depth") and "edges" not in k) == 1.0
    assert rows["depth edges"]["pixels"] > 0  # the cube's outline against the wall and the floor
    missed = r.mask & (frame.depth > 3.9)  # the rendering misses the back wall (at 4 m)
    r2 = Rendering(np.where(missed, 0, r.depth), np.where(missed[..., None], 0, r.normals), r.mask & ~missed,
                   r.faces, r.steps, CAM)
    rows = {g["group"]: g for g in error_breakdown(frame, r2)}
    assert rows["missed"]["absrel"] == 1.0 and rows["missed"]["error_share"] == pytest.approx(1.0)
    assert rows["missed"]["pixels"] == pytest.approx(missed[frame.valid].mean())
    assert rows["depth ≥ 4.5 m"]["error_share"] + rows["depth 3–4.5 m"]["error_share"] == pytest.approx(1.0)
    assert rows["depth 1.5–3 m"]["absrel"] == 0.0


def test_pooled_summaries_equal_aggregate_of_the_points():
    from csglab.metrics import aggregate, oa_summary, pool_summaries

    rng = np.random.default_rng(0)
    frames = [rng.lognormal(-3, 1.2, n) for n in (500, 1200, 80)] + [np.array([0.0, 0.0, 20.0])]
    exact, pooled = aggregate(frames), pool_summaries([oa_summary(d) for d in frames])
    for k in ("auc_50", "auc_20", "auc_10", "auc_5", "oa_mean", "n_frames", "n_points"):
        assert pooled[k] == pytest.approx(exact[k], rel=1e-12)
    assert abs(np.log(pooled["oa_median"] / exact["oa_median"])) < np.log(1.127)
    with pytest.raises(ValueError, match="finite"):
        oa_summary(np.array([np.nan]))
