"""The paper's metrics for a rendered primitive representation (paper Sec. "Evaluating a Primitive
Representation", supplementary Sec. "Face counts"; Kluger et al. 2021 for the occlusion-aware distance).

All distances are in metres (normalised distances divide by ``normalisation.scale``). Let V be the
valid ground-truth pixels, d their depth, d̂ the rendered depth. **A pixel whose ray misses every
primitive predicts nothing: d̂ = 0 and n̂ = 0.** It is never dropped; it scores what that prediction
scores: relative error |0 − d|/d = 1 and normal angle arccos(0) = 90°.

* ``absrel``  = mean over V of |d̂ − d| / d.
* ``normal_mean``, ``normal_median``: angle in degrees between rendered and GT normals over the pixels
  of V with a GT normal (the frame's ``normals``, else `csglab.sampling.gt_normals`, image gradients of
  the point cloud).
* Occlusion-aware distance (Kluger et al. 2021, "Cuboids Revisited"), for each observed point y (the
  back-projected pixel of V):  d_OA(y) = max(d_near(y), d_occ(y)), with d_near the distance from y to
  the nearest primitive surface and d_occ the distance from y to the primitive surface that occludes it
  from the camera. Kluger et al. compute both in closed form for cuboids; for smoothed convex polytopes
  under CSG we adapt both:
    - d_near: the surface {sdf = 0} is meshed by marching cubes on a narrow band (`surface_mesh`: a
      coarse grid certifies, by the SDF's 1-Lipschitz bound, which blocks cannot hold surface; only the
      others are sampled at full resolution) over the observed points' box padded by ``pad``; d_near is
      the exact point-to-triangle distance to that mesh (the triangles near y, by a k-d tree on their
      centroids). Error ≈ the grid's interpolation error, well under one voxel on faces.
    - d_occ: the occluder is read from the rendering. y lies on the camera ray of its own pixel; the
      first surface along that ray is the rendered hit at ray length t̂ = d̂·|r|, r = ((u − cx)/fx,
      (v − cy)/fy, 1). If t̂ < |y| the hit occludes y and d_occ = |y| − t̂ (the distance from y to the
      occluding point, along the ray); else (or on a miss) d_occ = 0. Of all occluding surfaces the
      first hit is the farthest from y, so this is the max over occluders.
  ``oa_mean`` / ``oa_median`` pool d_OA over V; ``auc_50/20/10/5`` are the areas under the curve
  F(x) = fraction of points with d_OA < x on [0, τ], normalised by τ (τ = 0.5, 0.2, 0.1, 0.05 m), which in
  closed form is mean(max(0, 1 − d_OA/τ)).
* ``seg_acc``: pixels sharing a face-label triple (face i, positive j, negative k) form a region; each
  region takes its majority GT label; the fraction of labelled GT pixels (label > 0) whose region's label
  is theirs. Labelled pixels the rendering misses count as wrong. None without GT labels.
* ``n_face_labels``: distinct triples in the rendering; ``face_label_bound`` = f·K+·(1 + K−).
* ``neg_per_pos``: the mean over positives of the number of negatives that *touch* it; touching means
  the two (unsmoothed) polytopes overlap with positive volume: the largest ball inside both,
  max t s.t. n_i·x + b_i + t ≤ 0 for every face of both (a linear programme), has radius t > 0. The
  smoothed primitives lie inside their polytopes, within log(f)/δ of them. 0 without negatives.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import linprog
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from csglab.csg import max_face_labels
from csglab.data import RGBDFrame
from csglab.primitives import Primitives, face_bias
from csglab.render import CSGEvaluator, Rendering, bounding_spheres, render
from csglab.sampling import Normalisation, backproject, gt_normals

__all__ = ["AUC_THRESHOLDS", "KEYS", "evaluate", "score", "absrel", "normal_angles", "oa_distances",
           "auc", "seg_acc", "neg_per_pos", "surface_mesh", "point_mesh_distance"]

AUC_THRESHOLDS = {"auc_50": 0.5, "auc_20": 0.2, "auc_10": 0.1, "auc_5": 0.05}
"""AUC keys and their thresholds τ in metres."""
KEYS = ("absrel", "normal_mean", "normal_median", *AUC_THRESHOLDS, "oa_mean", "oa_median", "seg_acc",
        "n_face_labels", "face_label_bound", "neg_per_pos", "miss_fraction")
"""Every key `evaluate` returns."""


def _check(frame: RGBDFrame, rendering: Rendering) -> None:
    if not isinstance(frame, RGBDFrame) or not isinstance(rendering, Rendering):
        raise ValueError("evaluate needs an RGBDFrame and a Rendering")
    if rendering.depth.ndim != 2:
        raise ValueError(f"evaluate scores one rendering, got batch shape {rendering.depth.shape[:-2]}")
    if rendering.shape != (frame.height, frame.width):
        raise ValueError(f"rendering is {rendering.shape[1]}x{rendering.shape[0]} but the frame is "
                         f"{frame.width}x{frame.height}: render at the frame's size")


def absrel(frame: RGBDFrame, rendering: Rendering) -> float:
    """mean over valid GT pixels of |d̂ − d|/d (a miss has d̂ = 0, error 1)."""
    d = frame.depth[frame.valid].astype(np.float64)
    return float(np.mean(np.abs(rendering.depth[frame.valid] - d) / d))


def normal_angles(frame: RGBDFrame, rendering: Rendering) -> np.ndarray:
    """Angles in degrees between rendered and GT normals at the valid pixels with a GT normal
    (a miss has n̂ = 0: 90°)."""
    gt = frame.normals if frame.normals is not None else gt_normals(frame)
    ok = frame.valid & (np.linalg.norm(gt, axis=-1) > 0.5)
    cos = np.sum(rendering.normals[ok].astype(np.float64) * gt[ok], axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def surface_mesh(prims: Primitives, box: np.ndarray, resolution: int = 160, block: int = 8,
                 chunk: int = 65_536) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of sdf = 0 inside ``box`` (2, 3) on a narrow band: (vertices (V, 3), faces (T, 3)).

    Voxels are cubes of side h = (largest box extent)/resolution, grouped in blocks of ``block``³. The
    SDF is 1-Lipschitz, so a block whose centre has |sdf| > (√3/2)·block·h holds no surface: its nodes
    keep the sign of its centre and are never evaluated. Empty arrays when no surface crosses the box."""
    box = np.asarray(box, dtype=np.float64)
    h = float((box[1] - box[0]).max()) / resolution
    nb = np.maximum(1, np.ceil((box[1] - box[0]) / (block * h)).astype(int))  # blocks per axis
    ev = CSGEvaluator(prims.detach().to("cpu", torch.float32))

    def sdf_at(idx: np.ndarray, offset: float) -> np.ndarray:
        pts = torch.from_numpy((box[0] + (idx + offset) * h).astype(np.float32))
        return ev.sdf(pts, chunk).numpy()

    with torch.no_grad():
        blocks = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3)
        centre = sdf_at(blocks * block, block / 2).reshape(*nb)
        near = np.abs(centre) <= 0.5 * math.sqrt(3) * block * h * 1.01 + 1e-6
        if not near.any():
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        # Each node touches the blocks (i − 1)//block and i//block along every axis.
        axes = [np.arange(n * block + 1) for n in nb]
        lo = [np.clip((a - 1) // block, 0, n - 1) for a, n in zip(axes, nb, strict=True)]
        hi = [np.clip(a // block, 0, n - 1) for a, n in zip(axes, nb, strict=True)]
        flag = np.zeros([len(a) for a in axes], dtype=bool)
        for ix in (lo[0], hi[0]):
            for iy in (lo[1], hi[1]):
                for iz in (lo[2], hi[2]):
                    flag |= near[np.ix_(ix, iy, iz)]
        values = np.sign(centre[np.ix_(*hi)]).astype(np.float32) * np.float32(block * h)
        nodes = np.argwhere(flag)
        values[flag] = sdf_at(nodes, 0.0)
    if values.min() >= 0 or values.max() <= 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(h, h, h))
    return verts + box[0], faces.astype(np.int64)


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points of triangles (a, b, c) to points p, all (M, 3) (Ericson, Real-Time Collision
    Detection, 5.1.5: vertex, edge and face regions by barycentric tests)."""
    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)[:, None]

    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    eps = 1e-30
    denom = 1.0 / np.where(np.abs(va + vb + vc) < eps, eps, va + vb + vc)
    e_bc = (d4 - d3) / np.maximum((d4 - d3) + (d5 - d6), eps)
    conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
             (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
             (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    choices = [a, b, a + ab * (d1 / np.maximum(d1 - d3, eps)), c, a + ac * (d2 / np.maximum(d2 - d6, eps)),
               b + (c - b) * e_bc]
    inside = a + ab * (vb * denom) + ac * (vc * denom)
    return np.select([np.broadcast_to(m, p.shape) for m in conds], choices, inside)


def point_mesh_distance(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, k: int = 8) -> np.ndarray:
    """Distance from each point (N, 3) to a triangle mesh: exact point-to-triangle distance to the ``k``
    triangles with the nearest centroids (exact whenever the nearest triangle is among them)."""
    tri = verts[faces]  # (T, 3, 3)
    k = min(k, len(tri))
    _, idx = cKDTree(tri.mean(1)).query(points, k=k)
    idx = idx.reshape(len(points), k)
    p = np.repeat(points, k, axis=0)
    t = tri[idx.reshape(-1)]
    q = _closest_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
    return np.linalg.norm(p - q, axis=-1).reshape(len(points), k).min(1)


def oa_distances(frame: RGBDFrame, rendering: Rendering, prims: Primitives,
                 normalisation: Normalisation | None = None, resolution: int = 160, pad: float = 0.05
                 ) -> np.ndarray:
    """The occlusion-aware distance d_OA = max(d_near, d_occ) in metres of every valid pixel's point,
    row-major (see the module docstring). ``pad`` (normalised units) widens the meshed box."""
    _check(frame, rendering)
    norm = normalisation or Normalisation(center=np.zeros(3), scale=1.0)
    pts = backproject(frame.depth, frame.camera)[frame.valid].astype(np.float64)
    pn = norm.to_normalised(pts)
    box = np.stack((pn.min(0) - pad, pn.max(0) + pad))
    verts, faces = surface_mesh(prims, box, resolution)
    if len(faces):
        d_near = point_mesh_distance(pn, verts, faces) / norm.scale
    else:  # no surface near the scene: fall back on |sdf|, a lower bound of the distance
        ev = CSGEvaluator(prims.detach().to("cpu", torch.float32))
        with torch.no_grad():
            d_near = np.abs(ev.sdf(torch.from_numpy(pn.astype(np.float32)), 65_536).numpy()) / norm.scale
    ray_len = np.linalg.norm(frame.camera.rays(), axis=-1)[frame.valid]
    hit = rendering.mask[frame.valid]
    t_hat = rendering.depth[frame.valid] * ray_len
    d_occ = np.where(hit, np.maximum(np.linalg.norm(pts, axis=-1) - t_hat, 0.0), 0.0)
    return np.maximum(d_near, d_occ)


def auc(distances: np.ndarray, tau: float) -> float:
    """(1/τ) ∫₀^τ F(x) dx with F the fraction of distances below x, = mean(max(0, 1 − d/τ))."""
    return float(np.mean(np.maximum(0.0, 1.0 - np.asarray(distances) / tau)))


def seg_acc(frame: RGBDFrame, rendering: Rendering) -> float | None:
    """Majority-label segmentation accuracy of the face-label regions (None without GT labels)."""
    if frame.labels is None:
        return None
    labelled = frame.labels > 0
    total = int(labelled.sum())
    if total == 0:
        return None
    sel = labelled & rendering.mask
    _, region = np.unique(rendering.faces[sel].reshape(-1, 3), axis=0, return_inverse=True)
    region = region.reshape(-1)
    _, gt = np.unique(frame.labels[sel], return_inverse=True)
    counts = np.zeros((region.max() + 1, gt.max() + 1), dtype=np.int64)
    np.add.at(counts, (region, gt.reshape(-1)), 1)
    return float(counts.max(1).sum() / total)


def _overlap_radius(n: np.ndarray, b: np.ndarray) -> float:
    """max t s.t. n_i·x + b_i + t ≤ 0 for all rows (unit n_i), 0 ≤ t ≤ 10: the inscribed ball radius."""
    a = np.hstack((n, np.ones((len(n), 1))))
    res = linprog(np.array([0, 0, 0, -1.0]), A_ub=a, b_ub=-b, bounds=[(None, None)] * 3 + [(0, 10)],
                  method="highs")
    return float(res.x[3]) if res.status == 0 else 0.0


def neg_per_pos(prims: Primitives, min_radius: float = 1e-6) -> float:
    """Mean over positives of the number of negatives whose polytope overlaps theirs (module docstring)."""
    if prims.k_neg == 0:
        return 0.0
    p = prims.detach().to("cpu", torch.float64)
    normals = p.normals.numpy()
    bias = face_bias(p.normals, p.offsets, p.center).numpy()
    # Bounding spheres (of every primitive, as positives) rule out far pairs without an LP.
    centres, radii = (t.numpy() for t in bounding_spheres(p._replace(k_neg=0)))
    touches = 0
    for j in range(p.k_pos):
        for k in range(p.k_pos, p.k_total):
            if np.linalg.norm(centres[j] - centres[k]) > radii[j] + radii[k]:
                continue
            rows = np.concatenate((normals[j], normals[k])), np.concatenate((bias[j], bias[k]))
            touches += _overlap_radius(*rows) > min_radius
    return touches / p.k_pos


def evaluate(frame: RGBDFrame, rendering: Rendering, prims: Primitives | None = None,
             normalisation: Normalisation | None = None, oa_resolution: int = 160) -> dict:
    """Every metric of the module docstring as a JSON-ready dict (keys `KEYS`; distances in metres).

    ``rendering`` must be at the frame's size (`csglab.render.render` of ``prims`` with the frame's
    camera and ``normalisation``). Without ``prims`` the keys that need the primitives (auc_*, oa_*,
    face_label_bound, neg_per_pos) are None; without GT labels seg_acc is None."""
    _check(frame, rendering)
    angles = normal_angles(frame, rendering)
    hit_faces = rendering.faces[rendering.mask].reshape(-1, 3)
    out: dict = {
        "absrel": absrel(frame, rendering),
        "normal_mean": float(angles.mean()) if len(angles) else None,
        "normal_median": float(np.median(angles)) if len(angles) else None,
        **dict.fromkeys((*AUC_THRESHOLDS, "oa_mean", "oa_median")),
        "seg_acc": seg_acc(frame, rendering),
        "n_face_labels": int(len(np.unique(hit_faces, axis=0))) if len(hit_faces) else 0,
        "face_label_bound": None, "neg_per_pos": None,
        "miss_fraction": float(1.0 - rendering.mask[frame.valid].mean()),
    }
    if prims is not None:
        if prims.batch_shape:
            raise ValueError(f"evaluate scores one primitive set, got batch shape {prims.batch_shape}")
        d = oa_distances(frame, rendering, prims, normalisation, oa_resolution)
        out.update({key: auc(d, tau) for key, tau in AUC_THRESHOLDS.items()})
        out.update(oa_mean=float(d.mean()), oa_median=float(np.median(d)),
                   face_label_bound=max_face_labels(prims.faces, prims.k_pos, prims.k_neg),
                   neg_per_pos=neg_per_pos(prims))
    return out


def score(prims: Primitives, frame: RGBDFrame, normalisation: Normalisation | None = None,
          **render_kw) -> tuple[dict, Rendering]:
    """Render ``prims`` from the frame's camera at its size and `evaluate`: (metrics, rendering)."""
    r = render(prims, frame.camera, frame.height, frame.width, normalisation=normalisation, **render_kw)
    return evaluate(frame, r, prims, normalisation), r
