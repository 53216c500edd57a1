"""Metrics: AbsRel / normals of exact renderings, the occlusion-aware distance against Kluger et al.'s
cuboid formula (tests/kluger_reference.py) and the exact ray formula, SegAcc, face counts and
Neg_per_pos on hand-made cases."""

import numpy as np
import pytest
from kluger_reference import box_frame as _box_frame
from kluger_reference import cuboid_oa, ray_box

from csglab import Primitives
from csglab.data import Camera, RGBDFrame
from csglab.metrics import KEYS, absrel, evaluate, neg_per_pos, oa_distances, seg_acc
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
