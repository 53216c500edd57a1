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
* Occlusion-aware distance (Kluger et al. 2021, "Cuboids Revisited"; their code's
  `cuboid_occlusion_batched`, `count_inliers_batched`, `calc_auc_values_np`), for each observed point y
  (the back-projected pixel of V): d_OA(y) = max(d_near(y), d_occ(y)), with d_near the distance from y to
  the nearest surface and d_occ the largest, over the faces that the line from y towards the camera
  crosses, of the straight-line distance from y to that face (0 where it crosses none). Kluger et al.
  compute both in closed form for cuboids (per cuboid, on its 6 face rectangles; min over cuboids for
  d_near, max for d_occ). For smoothed convex polytopes under CSG we adapt both:
    - d_near: the surface {sdf = 0} is meshed by marching cubes on a narrow band (`surface_mesh`: a
      coarse grid certifies, by the SDF's 1-Lipschitz bound, which blocks cannot hold surface; only the
      others are sampled at full resolution) over the observed points' box padded by ``pad``; d_near is
      the exact point-to-triangle distance to that mesh (the triangles near y, by a k-d tree on their
      centroids). Error ≈ the grid's interpolation error, well under one voxel on faces.
    - d_occ (``mode="kluger"``, the default): a face is a face-label patch of the CSG surface (triple
      (face i, positive j, negative k), `csglab.csg.face_triples`). The segment from y to the camera o
      crosses primitive k's boundary Φ_k = 0 at most twice (Φ_k is convex along it; the roots are found
      by golden-section search and bisection inside the segment's clip to the sharp polytope,
      `_primitive_crossings`); a crossing x counts where it lies on the CSG surface (|sdf(x)| ≤ 1e-4:
      buried or carved-away faces do not occlude). Its face is (i, k, none) on positive k, (i, j, k) on
      negative k carving positive j, with i the most active face at x; the distance from y to it is the
      exact distance to the mesh triangles carrying that label, capped by |y − x| (x is on the face).
      Crossings with |y − x| ≤ d_near(y) cannot change d_OA and are skipped. For disjoint sharp cuboids
      this is Kluger et al.'s formula (tests/kluger_reference.py checks it to 1.5 grid cells).
      Differences: Kluger's line is a half-line (λ > 0 unbounded: faces behind the camera count) and
      accepts intersections up to 1 cm outside a face rectangle; ours is the segment to the camera,
      exactly; for overlapping cuboids Kluger counts every cuboid's whole faces, we the union's surface.
      Occluders thinner than the renderer's min_step (slivers) count here, though the rendering may miss
      them.
    - d_occ (``mode="ray"``, the kit's earlier definition): the occluder is read from the rendering.
      y lies on the camera ray of its own pixel; the first surface along that ray is the rendered hit at
      ray length t̂ = d̂·|r|, r = ((u − cx)/fx, (v − cy)/fy, 1). If t̂ < |y| the hit occludes y and
      d_occ = |y| − t̂ (along the ray), else (or on a miss) 0. This is larger than Kluger's by up to
      1/cos θ on a surface seen at angle θ from its normal (a floor raised 3 cm, seen at grazing
      angles, scores several times worse on the floor pixels).
  ``oa_mean`` / ``oa_median`` pool d_OA over V; ``auc_50/20/10/5`` are the areas under the recall curve
  F(x) = fraction of points with d_OA < x on [0, τ], normalised by τ (τ = 0.5, 0.2, 0.1, 0.05 m), which in
  closed form is mean(max(0, 1 − d_OA/τ)) (Kluger's trapezoids on the sorted distances differ by
  O(1/|V|)). Over a data set, `aggregate` pools as Kluger et al. report.
  **Reading the paper's Table auc_NYU:** its mean and median are in metres although the header says cm
  (0.134 is 13.4 cm), and "AUC_n, the fraction of points within n cm" describes the recall F(n), not
  the area under F on [0, n] that it reports (AUC_n ≤ F(n)).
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

from csglab.csg import CSGEvaluator, max_face_labels
from csglab.data import RGBDFrame
from csglab.primitives import Primitives, face_bias, indicator, lse
from csglab.render import Rendering, bounding_spheres, render
from csglab.sampling import Normalisation, Samples, backproject, gt_normals

__all__ = ["AUC_THRESHOLDS", "KEYS", "OA_MODES", "evaluate", "score", "aggregate", "absrel", "normal_angles",
           "oa_distances", "auc", "seg_acc", "neg_per_pos", "surface_mesh", "point_mesh_distance"]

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


OA_MODES = ("kluger", "ray")
"""`oa_distances` modes: Kluger et al.'s straight-line occluded distance (default) or along the ray."""


def _surface_and_near(prims: Primitives, pn: np.ndarray, resolution: int, pad: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The narrow-band mesh around the points pn (N, 3, normalised) and d_near (normalised units)."""
    box = np.stack((pn.min(0) - pad, pn.max(0) + pad))
    verts, faces = surface_mesh(prims, box, resolution)
    if len(faces):
        return verts, faces, point_mesh_distance(pn, verts, faces)
    # no surface near the scene: fall back on |sdf|, a lower bound of the distance
    ev = CSGEvaluator(prims.detach().to("cpu", torch.float32))
    with torch.no_grad():
        return verts, faces, np.abs(ev.sdf(torch.from_numpy(pn.astype(np.float32)), 65_536).numpy())


def _label_codes(triples: torch.Tensor | np.ndarray, faces: int, k_pos: int) -> np.ndarray:
    """One integer per face-label triple (i, j, k): i + f·(j + K+·(k + 1))."""
    t = np.asarray(triples, dtype=np.int64)
    return t[:, 0] + faces * (t[:, 1] + k_pos * (t[:, 2] + 1))


def _lse(h: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """`csglab.primitives.lse` on numpy arrays: Φ over the last axis (h (m, f), δ (m,))."""
    return lse(torch.from_numpy(h), torch.from_numpy(delta)).numpy()


def _primitive_crossings(p: Primitives, pn: np.ndarray, origin: np.ndarray, reach: np.ndarray | None = None,
                         chunk: int = 8192, iters: int = 25
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where the segments from the points pn (N, 3) to the camera ``origin`` cross the boundary Φ_k = 0
    of a smoothed primitive k, positives and negatives alike: (point index (M,), crossing points (M, 3),
    primitive index (M,), its most active face there (M,)).

    Along x(λ) = y + λ(o − y), g(λ) = Φ_k(x(λ)) is convex (a log-sum-exp of affine functions), so it has
    at most two roots. The smoothed primitive lies inside its sharp polytope, so only λ ∈ [a, b], the
    segment clipped to the polytope (Cyrus–Beck: h_i(y) + λ n_i·(o − y) ≤ 0 for every face), can hold
    them; golden-section search finds g's minimum on [a, b] and bisection the roots on either side of it,
    to (b − a)·0.62^iters and 2^−(iters − 5). Bounding spheres skip far pairs first. With ``reach`` (N,), only
    crossings farther than reach from y are sought (a ≥ reach/|o − y|)."""
    normals, bias = p.normals.numpy(), face_bias(p.normals, p.offsets, p.center).numpy()  # (K, f, 3), (K, f)
    delta_k = p.sharpness.numpy()
    try:
        centres, radii = (t.numpy().astype(np.float64) for t in bounding_spheres(p._replace(k_neg=0)))
    except ValueError:  # an unbounded polytope: test every pair
        centres, radii = p.center.numpy(), np.full(p.k_total, np.inf)
    out = []
    for s in range(0, len(pn), chunk):
        y = pn[s:s + chunk]
        v = origin - y  # (n, 3)
        w = centres[None] - y[:, None]  # (n, K, 3)
        lam = np.clip(np.einsum("nkc,nc->nk", w, v) / np.maximum((v * v).sum(1), 1e-30)[:, None], 0, 1)
        gap = np.linalg.norm(w - lam[..., None] * v[:, None], axis=-1)
        n_i, k_i = np.nonzero(gap <= radii[None] * (1 + 1e-9) + 1e-9)
        hy = np.einsum("mfc,mc->mf", normals[k_i], y[n_i]) + bias[k_i]  # (m, f)
        hv = np.einsum("mfc,mc->mf", normals[k_i], v[n_i])
        with np.errstate(divide="ignore", invalid="ignore"):
            lam_f = -hy / hv
        lo = np.maximum(0.0, np.where(hv < 0, lam_f, -np.inf).max(-1))
        if reach is not None:
            lo = np.maximum(lo, reach[s:s + chunk][n_i] / np.linalg.norm(v[n_i], axis=-1))
        hi = np.minimum(1.0, np.where(hv > 0, lam_f, np.inf).min(-1))
        ok = (lo < hi) & ~((hv == 0) & (hy > 0)).any(-1)
        # widened by 1e-7 (clipped to the segment) so that g > 0 at an end that is off the polytope
        lo, hi = np.maximum(lo - 1e-7, 0.0), np.minimum(hi + 1e-7, 1.0)
        n_i, k_i, hy, hv, lo, hi = n_i[ok], k_i[ok], hy[ok], hv[ok], lo[ok], hi[ok]
        delta = delta_k[k_i]

        def g(lam, hy=hy, hv=hv, delta=delta):
            return _lse(hy + lam[:, None] * hv, delta)

        # golden-section search for the minimum of the convex g: one new evaluation per step
        r = (math.sqrt(5) - 1) / 2
        ga, gb = lo, hi
        x1, x2 = gb - r * (gb - ga), ga + r * (gb - ga)
        f1, f2 = g(x1), g(x2)
        for _ in range(iters):
            left = f1 < f2  # the minimum is in [ga, x2]; else in [x1, gb]
            ga, gb = np.where(left, ga, x1), np.where(left, x2, gb)
            keep_x, keep_f = np.where(left, x1, x2), np.where(left, f1, f2)
            xn = np.where(left, gb - r * (gb - ga), ga + r * (gb - ga))
            fn = g(xn)
            x1, f1 = np.where(left, xn, keep_x), np.where(left, fn, keep_f)
            x2, f2 = np.where(left, keep_x, xn), np.where(left, keep_f, fn)
        lam_min = (ga + gb) / 2
        inside = g(lam_min) < 0
        for end in (lo, hi):  # a root between the minimum and each end where g changes sign
            sel = inside & (g(end) > 0)
            a_, b_ = lam_min[sel], end[sel]  # g(a_) < 0 < g(b_)
            hy_s, hv_s, d_s = hy[sel], hv[sel], delta[sel]
            for _ in range(iters - 5):
                mid = (a_ + b_) / 2
                neg = _lse(hy_s + mid[:, None] * hv_s, d_s) < 0
                a_, b_ = np.where(neg, mid, a_), np.where(neg, b_, mid)
            root = (a_ + b_) / 2
            ni = n_i[sel]
            out.append((s + ni, y[ni] + root[:, None] * v[ni], k_i[sel],
                        (hy_s + root[:, None] * hv_s).argmax(-1)))
    if not out:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return tuple(np.concatenate(parts) for parts in zip(*out, strict=True))


def _triples(ev: CSGEvaluator, points: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """`csglab.csg.face_triples` at points (N, 3) by the evaluator, in chunks: (N, 3) int64."""
    parts = [ev.surface(torch.from_numpy(points[i:i + chunk].astype(np.float32)))[1].numpy()
             for i in range(0, len(points), chunk)]
    return np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)


def _kluger_occluded(prims: Primitives, pn: np.ndarray, origin: np.ndarray, verts: np.ndarray,
                     faces: np.ndarray, d_near: np.ndarray) -> np.ndarray:
    """d_occ (normalised units) in Kluger et al.'s sense: the largest, over the surface faces that the
    segment from y to the camera crosses, of the straight-line distance from y to that face (module
    docstring). A crossing x with |y − x| ≤ d_near(y) cannot raise max(d_near, d_occ) (the distance to
    x's face is at most |y − x|) and is skipped; so d_occ is exact only where it exceeds d_near."""
    p = prims.detach().to("cpu", torch.float64)
    idx, cross, owner, face = _primitive_crossings(p, pn, origin, reach=d_near)
    d_occ = np.zeros(len(pn))
    reach = np.linalg.norm(pn[idx] - cross, axis=-1)  # |y − x|
    if not len(idx):
        return d_occ
    ev = CSGEvaluator(prims.detach().to("cpu", torch.float32))
    tol = 1e-4  # x is on its primitive's boundary; float32 sdf
    with torch.no_grad():
        sdf = ev.sdf(torch.from_numpy(cross.astype(np.float32)), 65_536, near=tol).numpy()
    on = np.abs(sdf) <= tol  # on the CSG surface: not buried, not carved away
    idx, cross, face, owner, reach = idx[on], cross[on], face[on], owner[on], reach[on]
    if not len(idx):
        return d_occ
    # The crossed face's label: (i, k, none) on positive k; (i, the positive it carves, k) on negative k.
    neg = owner >= p.k_pos
    j = owner.copy()
    with torch.no_grad():
        if neg.any():
            j[neg] = _triples(ev, cross[neg])[:, 1]
        tri_code = _label_codes(_triples(ev, verts[faces].mean(1)), p.faces, p.k_pos)
    code = _label_codes(np.stack((face, j, np.where(neg, owner - p.k_pos, -1)), 1), p.faces, p.k_pos)
    dist = reach  # x is on its face, so the distance to the face is at most |y − x|
    order = np.argsort(tri_code, kind="stable")
    sorted_code = tri_code[order]
    for c in np.unique(code):
        lo, hi = np.searchsorted(sorted_code, c, side="left"), np.searchsorted(sorted_code, c, side="right")
        if hi > lo:
            sel = code == c
            dist[sel] = np.minimum(dist[sel], point_mesh_distance(pn[idx[sel]], verts, faces[order[lo:hi]]))
    np.maximum.at(d_occ, idx, dist)
    return d_occ


def oa_distances(frame: RGBDFrame, rendering: Rendering, prims: Primitives,
                 normalisation: Normalisation | None = None, resolution: int = 160, pad: float = 0.05,
                 mode: str = "kluger") -> np.ndarray:
    """The occlusion-aware distance d_OA = max(d_near, d_occ) in metres of every valid pixel's point,
    row-major (module docstring; paper Sec. "Evaluating a Primitive Representation", after Kluger et
    al. 2021). ``mode`` "kluger": d_occ is the straight-line distance from y to the occluding face;
    "ray": |y| − t̂ along the pixel's ray, from ``rendering``. ``pad`` (normalised units) widens the
    meshed box."""
    _check(frame, rendering)
    if mode not in OA_MODES:
        raise ValueError(f"oa mode must be one of {OA_MODES}, got {mode!r}")
    norm = normalisation or Normalisation(center=np.zeros(3), scale=1.0)
    pts = backproject(frame.depth, frame.camera)[frame.valid].astype(np.float64)
    pn = norm.to_normalised(pts)
    verts, faces, d_near = _surface_and_near(prims, pn, resolution, pad)
    if mode == "kluger":
        origin = norm.to_normalised(np.zeros((1, 3)))[0]
        d_occ = _kluger_occluded(prims, pn, origin, verts, faces, d_near) / norm.scale
        return np.maximum(d_near / norm.scale, d_occ)
    ray_len = np.linalg.norm(frame.camera.rays(), axis=-1)[frame.valid]
    hit = rendering.mask[frame.valid]
    t_hat = rendering.depth[frame.valid] * ray_len
    d_occ = np.where(hit, np.maximum(np.linalg.norm(pts, axis=-1) - t_hat, 0.0), 0.0)
    return np.maximum(d_near / norm.scale, d_occ)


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
             normalisation: Normalisation | None = None, oa_resolution: int = 160,
             oa_mode: str = "kluger") -> dict:
    """Every metric of the module docstring as a JSON-ready dict (keys `KEYS`; distances in metres).

    ``rendering`` must be at the frame's size (`csglab.render.render` of ``prims`` with the frame's
    camera and ``normalisation``). Without ``prims`` the keys that need the primitives (auc_*, oa_*,
    face_label_bound, neg_per_pos) are None; without GT labels seg_acc is None. ``oa_mode``: see
    `oa_distances`."""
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
        d = oa_distances(frame, rendering, prims, normalisation, oa_resolution, mode=oa_mode)
        out.update({key: auc(d, tau) for key, tau in AUC_THRESHOLDS.items()})
        out.update(oa_mean=float(d.mean()), oa_median=float(np.median(d)),
                   face_label_bound=max_face_labels(prims.faces, prims.k_pos, prims.k_neg),
                   neg_per_pos=neg_per_pos(prims))
    return out


def score(prims: Primitives, frame: RGBDFrame, normalisation: Normalisation | None = None,
          oa_mode: str = "kluger", **render_kw) -> tuple[dict, Rendering]:
    """Render ``prims`` from the frame's camera at its size and `evaluate`: (metrics, rendering)."""
    r = render(prims, frame.camera, frame.height, frame.width, normalisation=normalisation, **render_kw)
    return evaluate(frame, r, prims, normalisation, oa_mode=oa_mode), r


def aggregate(distances: list[np.ndarray]) -> dict:
    """Data-set OA metrics from each frame's d_OA (`oa_distances`, metres), as Kluger et al.'s
    evaluate.py reports them: ``auc_50/20/10/5`` = `auc` of all points of all frames pooled;
    ``oa_mean`` = the mean over frames of each frame's mean d_OA; ``oa_median`` = the median of all
    points pooled (Kluger reports no median; the paper's Table auc_NYU does, in metres though its
    header says cm); ``n_frames``, ``n_points``."""
    if not isinstance(distances, (list, tuple)) or not distances:
        raise ValueError("aggregate needs a non-empty list of per-frame distance arrays")
    frames = [np.asarray(d, dtype=np.float64).reshape(-1) for d in distances]
    if any(len(d) == 0 for d in frames):
        raise ValueError("aggregate: a frame has no distances (no valid pixel)")
    pooled = np.concatenate(frames)
    return {**{key: auc(pooled, tau) for key, tau in AUC_THRESHOLDS.items()},
            "oa_mean": float(np.mean([d.mean() for d in frames])), "oa_median": float(np.median(pooled)),
            "n_frames": len(frames), "n_points": int(len(pooled))}


def misclassified(prims: Primitives, samples: Samples, chunk: int = 65_536) -> float | np.ndarray:
    """S→R's score: the fraction of ``samples`` whose occupancy O(x) = relu(O⁺ − O⁻) is on the wrong
    side of ½, mean_x [(O(x) ≥ ½) ≠ (y(x) ≥ ½)] (paper Sec. Choosing the Number of Primitives; Table
    timing_breakdown's "Loss"). O± = max_k C_k = C(min_k Φ_k) (C is decreasing in Φ), so only each
    set's smallest Φ is needed (`csglab.csg.CSGEvaluator.phi_min`, pruned); equal to
    `csglab.csg.occupancy`'s up to float rounding.
    A float, or a (B,) array for primitives with batch shape (B,)."""
    if len(samples.points) == 0:
        raise ValueError("samples are empty")
    if len(prims.batch_shape) > 1:
        raise ValueError(f"misclassified takes one batch dimension, got {prims.batch_shape}")
    sets = prims.detach().unbind() if prims.batch_shape else [prims.detach()]
    out = []
    with torch.no_grad():
        for p in sets:
            wrong = 0
            ev = CSGEvaluator(p)
            for i in range(0, len(samples.points), chunk):
                pts = samples.points[i:i + chunk].to(p.device, p.center.dtype)
                phi_pos, _, phi_neg, _ = ev.phi_min(*ev.halfspaces(pts))
                occ = indicator(phi_pos)
                if p.k_neg:
                    occ = torch.relu(occ - indicator(phi_neg))
                lab = samples.labels[i:i + chunk].to(p.device) >= 0.5
                wrong += int(((occ >= 0.5) != lab).sum())
            out.append(wrong / len(samples.points))
    return out[0] if not prims.batch_shape else np.asarray(out)
