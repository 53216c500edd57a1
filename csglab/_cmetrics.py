"""C kernels for `csglab.metrics` (CPU only, optional), float64, OpenMP over points: the CSG's SDF and
face labels at points, the exact distance from points to a triangle mesh, and Kluger's occlusion-aware
distance per point. They compute what the numpy / torch code of `csglab.metrics` computes, by the same
formulas (`load()` is None where there is no compiler, or with ``CSGLAB_NO_CKERNEL=1``, and that code
runs instead):

    h_ik = n_ik·x + b_ik,   Φ_k = m + log Σ_i exp(max(δ_k (h_ik − m), −80)) / δ_k   (m = max_i h_ik),
    sdf = max(min_{k<K+} Φ_k, −min_{k≥K+} Φ_k),

pruned as `csglab.csg.CSGEvaluator` prunes (Φ_k only where max_i h_ik ≤ min_k' (max_i h_ik' +
log(f)/δ_k'), the others cannot attain the min), and, for 8 points at a time, first by the bounds of
max_i h_ik over their bounding box.

The mesh is a `Forest`, one box tree per face label: the label's triangles in leaf order, ``leaf`` to a
leaf, under a complete binary tree of axis-aligned boxes stored as a heap (node 1 the root, children 2i
and 2i + 1) and built by median splits along the longest axis; a top tree of the same kind has the
labels' trees as leaves. A query descends nearer child first and skips a box no nearer than the best
distance so far, so it is exact. For the distance to the whole mesh, a `Grid` of the marching-cubes
voxels (each holds its triangles) answers first: the voxels within two of the point's are searched, and
the answer is exact once it lies within them; otherwise the forest finishes from there.

Kluger's distance follows `csglab.oa._kluger_oa` point by point: the segment to the camera is
clipped to every sharp polytope, the primitives are visited farthest exit first while their exit can
still raise d_OA, a clipped piece that the sharp bounds of the other primitives show off the CSG surface
(buried or carved away throughout) is skipped, and Newton's method from its ends finds the crossings.
Built at install time and loaded by `csglab.ckernels`.
"""

from __future__ import annotations

import ctypes
import functools
import math
from typing import NamedTuple

import numpy as np
import torch

from csglab import ckernels
from csglab._cscan import ptr
from csglab.primitives import Primitives, face_bias


@functools.cache
def load() -> ctypes.CDLL | None:
    """The compiled kernels (`csglab.ckernels.load`); None where they were not built (no compiler), were
    built for another CPU, or with ``CSGLAB_NO_CKERNEL=1``."""
    return ckernels.load("metrics")


class Polytopes(NamedTuple):
    """One primitive set as the kernels read it (float64, contiguous): face-major normals w (3, f·K)
    (column i·K + k) and biases b = d − n·c (f·K,), sharpness δ (K,), the pruning slack log(f)/δ + 1e-5
    (K,), and K+."""
    w: torch.Tensor
    bias: torch.Tensor
    delta: torch.Tensor
    slack: torch.Tensor
    k_pos: int


class Forest(NamedTuple):
    """Triangles (T, 3, 3) as one box tree per segment (module docstring): segment s holds the
    triangles [seg[s], seg[s + 1]) in leaf order, its tree of depth ``depth[s]`` the boxes (lo xyz, hi
    xyz) from row ``offset[s]``; ``labels`` (S,) the segments' sorted face-label codes; a top tree of
    depth ``top_depth`` (boxes ``top_boxes``) has the segments' trees ``top_order`` as leaves."""
    triangles: torch.Tensor
    boxes: torch.Tensor
    seg: torch.Tensor
    offset: torch.Tensor
    depth: torch.Tensor
    labels: torch.Tensor
    leaf: int
    top_boxes: torch.Tensor
    top_order: torch.Tensor
    top_depth: int


class Grid(NamedTuple):
    """A forest's triangles binned by the cell of their centroid: cubes of side ``h`` from ``lo`` (3,),
    ``dims`` (3,) cells an axis, cell c holding items[start[c]:start[c + 1]]; ``spill`` the farthest a
    triangle reaches out of its cell."""
    lo: torch.Tensor
    h: float
    dims: torch.Tensor
    start: torch.Tensor
    items: torch.Tensor
    spill: float


def polytopes(prims: Primitives) -> Polytopes:
    """``prims`` (one set, no batch axes) as the kernels read them."""
    p = prims.detach().to("cpu", torch.float64)
    w = p.normals.permute(2, 1, 0).reshape(3, -1).contiguous()
    bias = face_bias(p.normals, p.offsets, p.center).T.reshape(-1).contiguous()
    delta = p.sharpness.contiguous()
    return Polytopes(w, bias, delta, (math.log(p.faces) / delta + 1e-5).contiguous(), p.k_pos)


def forest(triangles: np.ndarray, codes: np.ndarray, leaf: int = 4) -> tuple[Forest, np.ndarray]:
    """One box tree per face label over triangles (T, 3, 3) sorted by their codes (T,): the forest and
    the triangles' order in it (indices into ``triangles``). Each tree splits its triangles in two halves
    at the median box centre along the longest axis, down to ``leaf`` a leaf."""
    labels, start = np.unique(codes, return_index=True)
    seg = np.append(start, len(codes)).astype(np.int64)
    depth = np.ceil(np.log2(np.maximum(-(-np.diff(seg) // leaf), 1))).astype(np.int32)
    offset = np.cumsum(np.concatenate(([0], 2 ** (depth.astype(np.int64) + 1))))
    tri = _f64(np.asarray(triangles).reshape(-1, 3, 3))
    order = torch.empty(len(codes), dtype=torch.int64)
    boxes = torch.empty(int(offset[-1]), 6, dtype=torch.float64)
    seg_t, off_t, depth_t = (torch.from_numpy(np.ascontiguousarray(a)) for a in (seg, offset[:-1], depth))
    top_depth = math.ceil(math.log2(max(1, len(labels))))
    top_order = torch.empty(len(labels), dtype=torch.int64)
    top_boxes = torch.empty(2 ** (top_depth + 1), 6, dtype=torch.float64)
    rc = _lib().tree_build(ctypes.c_int64(len(labels)), ptr(seg_t), ptr(off_t), ptr(depth_t),
                           ctypes.c_int(leaf), ptr(tri), ctypes.c_int(top_depth), _threads(), ptr(order),
                           ptr(boxes), ptr(top_order), ptr(top_boxes))
    if rc != 0:
        raise MemoryError("the metrics kernel could not allocate its work buffers")
    out = Forest(tri[order].contiguous(), boxes, seg_t, off_t, depth_t,
                 torch.from_numpy(labels.astype(np.int64)), leaf, top_boxes, top_order, top_depth)
    return out, order.numpy()


def grid(f: Forest, lo: np.ndarray, h: float, dims: tuple[int, int, int]) -> Grid:
    """The forest's triangles on a grid of ``dims`` cubes of side h from lo (3,) (best: the marching-cubes
    voxels, which hold their triangles)."""
    lo_t, dims_t = _f64(lo), torch.tensor(dims, dtype=torch.int64)
    start = torch.empty(int(np.prod(dims)) + 1, dtype=torch.int32)
    items = torch.empty(len(f.triangles), dtype=torch.int32)
    spill = ctypes.c_double(0.0)
    if _lib().grid_build(ctypes.c_int64(len(f.triangles)), ptr(f.triangles), ptr(lo_t), ctypes.c_double(h),
                         ptr(dims_t), ptr(start), ptr(items), ctypes.byref(spill)):
        raise MemoryError("the metrics kernel could not allocate its work buffers")
    return Grid(lo_t, float(h), dims_t, start, items, spill.value)


def _f64(a: np.ndarray | torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(a).to(torch.float64).contiguous()


def _threads() -> ctypes.c_int:
    return ctypes.c_int(max(1, torch.get_num_threads()))


def _lib() -> ctypes.CDLL:
    lib = load()
    if lib is None:
        raise RuntimeError("the metrics kernels are not available (no compiler, or CSGLAB_NO_CKERNEL=1)")
    return lib


def _prims_args(p: Polytopes) -> tuple:
    k = len(p.delta)
    return (ctypes.c_int(k), ctypes.c_int(len(p.bias) // k), ctypes.c_int(p.k_pos), ptr(p.w), ptr(p.bias),
            ptr(p.delta), ptr(p.slack))


def _forest_args(f: Forest) -> tuple:
    return (ptr(f.triangles), ptr(f.boxes), ctypes.c_int64(len(f.labels)), ptr(f.seg), ptr(f.offset),
            ptr(f.depth), ctypes.c_int(f.leaf), ptr(f.top_boxes), ptr(f.top_order), ctypes.c_int(f.top_depth))


def sdf_and_triples(p: Polytopes, points: np.ndarray, triples: bool = False
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """sdf (N,) at points (N, 3) and, with ``triples``, the face-label triples (N, 3) int64."""
    pts = _f64(points)
    n = len(pts)
    sdf, tri = torch.empty(n, dtype=torch.float64), torch.empty(n, 3, dtype=torch.int64)
    rc = _lib().csg_sdf(ctypes.c_int64(n), ptr(pts), *_prims_args(p), _threads(), ptr(sdf),
                        ptr(tri) if triples else ctypes.c_void_p(None))
    if rc != 0:
        raise MemoryError("the metrics kernel could not allocate its work buffers")
    return sdf.numpy(), tri.numpy() if triples else None


def mesh_distance(f: Forest, g: Grid, points: np.ndarray, rings: int = 2) -> np.ndarray:
    """The exact distance (N,) from points (N, 3) to all the forest's triangles, by the grid's cells
    within ``rings`` of each point's, else by the forest."""
    pts = _f64(points)
    out = torch.empty(len(pts), dtype=torch.float64)
    if _lib().mesh_distance(ctypes.c_int64(len(pts)), ptr(pts), *_forest_args(f), ptr(g.lo),
                            ctypes.c_double(g.h), ptr(g.dims), ptr(g.start), ptr(g.items),
                            ctypes.c_double(g.spill), ctypes.c_int(rings), _threads(), ptr(out)):
        raise ValueError("mesh_distance needs a mesh with triangles")
    return out.numpy()


def kluger(p: Polytopes, points: np.ndarray, origin: np.ndarray, d_near: np.ndarray, f: Forest,
           on_tol: float, widen: float, iters: int, tol: float) -> np.ndarray:
    """max(d_near, d_occ) (N,) per point, as `csglab.oa._kluger_oa` (the forest's segments are the
    face labels)."""
    pts, o, dn = _f64(points), _f64(origin), _f64(d_near)
    out = torch.empty(len(pts), dtype=torch.float64)
    rc = _lib().kluger(ctypes.c_int64(len(pts)), ptr(pts), ptr(o), ptr(dn), *_prims_args(p),
                       *_forest_args(f), ptr(f.labels), ctypes.c_double(on_tol), ctypes.c_double(widen),
                       ctypes.c_int(iters), ctypes.c_double(tol), _threads(), ptr(out))
    if rc != 0:
        raise MemoryError("the metrics kernel could not allocate its work buffers")
    return out.numpy()
