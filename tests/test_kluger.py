"""The occlusion-aware distance and AUCs against Kluger et al.'s formulas (tests/kluger_reference.py) on
sharp cuboids seen at grazing angles, the reference on hand cases, and the data-set aggregation."""

import numpy as np
import pytest
from kluger_reference import box_frame, calc_auc, cuboid_oa

from csglab import Primitives, _cmetrics
from csglab.data import Camera
from csglab.metrics import AUC_THRESHOLDS, aggregate, auc, evaluate
from csglab.oa import oa_distances
from csglab.render import render
from csglab.sampling import backproject, normalise

CAM = Camera(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
RES, PAD = 160, 0.05


def rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


# A room seen from 25 cm above its floor (camera frame: y down, z forward): floor, back wall, left wall,
# a box. The floor and the left wall are seen at grazing angles (down to about 2°).
GT_BOXES = [((0, 0.40, 3.2), (4, 0.3, 6.0)), ((0, -1.45, 6.45), (4, 3.4, 0.5)),
            ((-1.65, -1.45, 3.2), (0.3, 3.4, 6.0)), ((0.3, 0.0, 2.5), (0.5, 0.5, 0.5))]
# A disjoint sharp fit: the floor raised 3 cm, the back wall 10 cm closer, the left wall turned 3°, the box
# moved and turned 20°. Sharpness 3e4 rounds edges by log(2)/δ ≈ 0.2 mm only: a line grazing an edge
# crosses the kit's primitive where it crosses Kluger's cuboid.
FIT = [((0.1, 0.37, 3.1), (3.6, 0.3, 5.8), None), ((0, -1.6, 6.35), (4, 3.5, 0.5), None),
       ((-1.6, -1.5, 3.0), (0.3, 3.3, 5.6), rot_y(3)), ((0.4, -0.12, 2.35), (0.45, 0.5, 0.45), rot_y(20))]


@pytest.fixture(scope="module")
def grazing():
    gt = box_frame(GT_BOXES, CAM)
    y = backproject(gt.depth, CAM)[gt.valid].astype(np.float64)
    norm = normalise(y)
    prims = Primitives.cuboid(np.array([(np.array(c) - norm.center) * norm.scale for c, _, _ in FIT]),
                              np.array([np.array(s) * norm.scale for _, s, _ in FIT]),
                              np.stack([np.eye(3) if r is None else r for *_, r in FIT]), sharpness=30000.0)
    yn = norm.to_normalised(y)
    cell = float((yn.max(0) - yn.min(0) + 2 * PAD).max()) / RES / norm.scale  # the meshing grid, metres
    return gt, y, norm, prims, render(prims, CAM, normalisation=norm), cell


@pytest.mark.parametrize("kernels", [True, False], ids=["c", "numpy"])
def test_oa_distance_matches_kluger_on_sharp_cuboids_at_grazing_angles(grazing, kernels, monkeypatch):
    if kernels and _cmetrics.load() is None:
        pytest.skip("no C compiler")
    if not kernels:  # the metrics' numpy / torch path
        monkeypatch.setattr(_cmetrics, "load", lambda: None)
    gt, y, norm, prims, r, cell = grazing
    ref = cuboid_oa(y, [(c, s, rot) for c, s, rot in FIT])
    mine = oa_distances(gt, r, prims, norm, resolution=RES, pad=PAD)
    assert np.abs(mine - ref).max() < 1.5 * cell and np.abs(mine - ref).mean() < 0.03 * cell
    assert (ref > 0.05).mean() > 0.3  # the fit is off enough for occlusion to matter
    m = evaluate(gt, r, prims, norm, oa_resolution=RES)
    for key, tau in AUC_THRESHOLDS.items():
        assert m[key] == pytest.approx(calc_auc(ref, tau), abs=0.0025), key
    # The distance along the ray (the kit's former definition) is far from Kluger's here.
    ray = oa_distances(gt, r, prims, norm, resolution=RES, pad=PAD, mode="ray")
    assert auc(ray, 0.1) < calc_auc(ref, 0.1) - 0.2


def test_kluger_reference_on_hand_cases():
    cube = [((0, 0, 2), (1, 1, 1), None)]  # z from 1.5 to 2.5
    # Behind the cube: the line to the camera crosses its back (0.5 away) and front (1.5 away) faces.
    # Inside: 0.5 to every face along z. Beside it, nothing occludes: the distance to the nearest face.
    pts = np.array([[0, 0, 3.0], [0, 0, 2.0], [1.0, 0, 2.0]])
    assert cuboid_oa(pts, cube) == pytest.approx([1.5, 0.5, 0.5])
    # A floor raised by 3 cm, seen at a grazing angle: the straight-line distance is 3 cm (the ray's
    # distance to the raised top would be about 0.03/sin(3.8°) ≈ 0.45 m).
    floor = [((0, 0.37, 3.0), (4, 0.3, 6.0), None)]  # top at y = 0.22 (y down)
    assert cuboid_oa(np.array([[0, 0.25, 3.75]]), floor) == pytest.approx([0.03])
    # A cube turned 90° about y is the same solid: the rotation is applied consistently.
    turned = [((0, 0, 2), (1, 1, 1), rot_y(90))]
    assert cuboid_oa(pts, turned) == pytest.approx([1.5, 0.5, 0.5])


def test_kluger_auc_agrees_with_the_closed_form_and_its_quirk():
    d = np.random.default_rng(0).exponential(0.1, 5000)
    for tau in AUC_THRESHOLDS.values():
        assert calc_auc(d, tau) == pytest.approx(auc(d, tau), abs=2.0 / len(d))
    assert calc_auc(np.array([0.01, 0.02, 1.0, 1.0]), 0.05) == 0.0  # ≤ 2 points below τ: Kluger's 0


def test_aggregate_pools_points_and_averages_frame_means():
    frames = [np.array([0.0, 0.1]), np.array([0.2, 0.3, 0.4, 1.0])]
    out = aggregate(frames)
    pooled = np.concatenate(frames)
    assert out["auc_20"] == pytest.approx(auc(pooled, 0.2))
    assert out["oa_mean"] == pytest.approx((0.05 + 0.475) / 2)  # not the pooled mean 0.333
    assert out["oa_median"] == pytest.approx(0.25)
    assert (out["n_frames"], out["n_points"]) == (2, 6)
    for bad in ([], [np.zeros(0)], np.zeros(3)):
        with pytest.raises(ValueError):
            aggregate(bad)


def test_oa_mode_is_checked(grazing):
    gt, _, norm, prims, r, _ = grazing
    with pytest.raises(ValueError, match="oa mode"):
        oa_distances(gt, r, prims, norm, mode="along")
