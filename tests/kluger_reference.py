"""A small, readable re-implementation of Kluger et al.'s (2021, "Cuboids Revisited") occlusion-aware
distance and AUC for sharp cuboids, the reference `csglab.metrics` is checked against (tests only).

Written from their evaluation code (fkluger/cuboids_revisited: util/consistency.py
`cuboid_occlusion_batched`, util/sampling.py `count_inliers_batched`, evaluate.py / consistency.py
`calc_auc_values_np`). A cuboid is (centre t, half-sizes a, rotation R whose columns are its axes, as
`csglab.Primitives.cuboid`); in its frame a point is q = Rᵀ(y − t) and the camera o = Rᵀ(0 − t). Per
cuboid and per face (axis c, side s = ±1, plane q_c = s·a_c):

    squared distance to the face rectangle   D = (q_c − s·a_c)² + Σ_{c' ≠ c} max(|q_c'| − a_c', 0)²
    the line from y towards the camera        q + λ·v,  v = (o − q)/|o − q|,  λ = (s·a_c − q_c)/v_c
    the face occludes y                       λ > 0 and |q + λv|_c' ≤ a_c' + slack for every c'

Over all cuboids: d_near² = min over faces of D, d_occ² = max over occluding faces of D (0 if none),
d_OA = sqrt(max(d_near², d_occ²)). Kluger's slack is 1 cm (``slack=0.01``); λ is unbounded (faces behind
the camera count).
"""

from __future__ import annotations

import numpy as np

from csglab.data import Camera, RGBDFrame


def cuboid_oa(points: np.ndarray, cuboids: list[tuple], slack: float = 0.0) -> np.ndarray:
    """d_OA (N,) of points (N, 3) for cuboids given as (centre (3,), full size (3,), rotation (3, 3) whose
    columns are the cuboid's axes, or None)."""
    near_sq = np.full(len(points), np.inf)
    occ_sq = np.zeros(len(points))
    for centre, size, rot in cuboids:
        r = np.eye(3) if rot is None else np.asarray(rot, dtype=np.float64)
        a = np.asarray(size, dtype=np.float64) / 2
        q = (points - np.asarray(centre)) @ r
        o = (-np.asarray(centre, dtype=np.float64)) @ r
        v = o - q
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        for c in range(3):
            others = [c2 for c2 in range(3) if c2 != c]
            outside_sq = sum(np.maximum(np.abs(q[:, c2]) - a[c2], 0) ** 2 for c2 in others)
            for s in (1.0, -1.0):
                dist_sq = (q[:, c] - s * a[c]) ** 2 + outside_sq
                near_sq = np.minimum(near_sq, dist_sq)
                with np.errstate(divide="ignore", invalid="ignore"):
                    lam = (s * a[c] - q[:, c]) / v[:, c]
                    hit = q + lam[:, None] * v
                on_face = np.all(np.abs(hit[:, others]) <= a[others] + slack, axis=1)
                occludes = (lam > 0) & on_face
                occ_sq = np.where(occludes, np.maximum(occ_sq, dist_sq), occ_sq)
    return np.sqrt(np.maximum(near_sq, occ_sq))


def calc_auc(distances: np.ndarray, tau: float) -> float:
    """Kluger's AUC@τ: trapezoids under (sorted d_i, i/Y) for d_i < τ, closed at (τ, last value),
    divided by τ; 0 when two or fewer distances are below τ."""
    d = np.sort(np.asarray(distances, dtype=np.float64))
    recall = np.arange(len(d)) / len(d)
    below = d < tau
    if below.sum() <= 2:
        return 0.0
    x = np.append(d[below], tau)
    y = np.append(recall[below], recall[below][-1])
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / tau)


def ray_box(rays: np.ndarray, boxes) -> np.ndarray:
    """Ray length to the first axis-aligned box (centre, size) along unit rays from the origin (inf on
    a miss), by the slab test."""
    t_best = np.full(len(rays), np.inf)
    for c, s in boxes:
        lo, hi = np.subtract(c, np.divide(s, 2)), np.add(c, np.divide(s, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = lo / rays, hi / rays
        t0, t1 = np.nanmax(np.minimum(ta, tb), 1), np.nanmin(np.maximum(ta, tb), 1)
        t_best = np.where((t1 >= t0) & (t0 > 0), np.minimum(t_best, t0), t_best)
    return t_best


def box_frame(boxes, camera: Camera) -> RGBDFrame:
    """The exact depth frame of axis-aligned boxes (centre, size) seen by ``camera`` (labels all 0)."""
    r = camera.rays().reshape(-1, 3).astype(np.float64)
    unit = r / np.linalg.norm(r, axis=1, keepdims=True)
    depth = (ray_box(unit, boxes) * unit[:, 2]).reshape(camera.height, camera.width)
    ok = np.isfinite(depth)
    labels = np.zeros(depth.shape, np.int32)
    return RGBDFrame(np.zeros((*depth.shape, 3), np.uint8), np.where(ok, depth, 0), ok, camera, labels=labels)
