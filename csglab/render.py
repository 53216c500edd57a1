"""Sphere tracing of the CSG's approximate SDF: depth, normals, face labels (paper supplementary
Sec. "Optimizing the Inference Pipeline" and Sec. "Face counts").

Primitives are fitted in the *normalised* frame of their samples (``normalised = (metric − c)·s``,
`csglab.sampling.Normalisation`). A pinhole ray through pixel centre (u, v) has the metric direction
r = ((u − cx)/fx, (v − cy)/fy, 1); a similarity keeps directions, so in the normalised frame the ray
starts at o = (0 − c)·s and runs along r̂ = r/|r|. Along it we march

    t ← t + max(0.8·sdf(o + t·r̂), min_step)

(sdf = max(min Φ+, −min Φ−), csglab.csg.sdf). The SDF is 1-Lipschitz (∇Φ is a convex combination of
unit face normals), so a step of 0.8·sdf never crosses the surface; only a ``min_step`` step can. The
first point with sdf < 0 brackets the surface between it and the previous point, and interval halving
(``bisect_steps`` times) refines the hit to min_step/2^bisect_steps. The paper uses min_step = 0.001
(normalised units) for metrics and 0.0001 for beauty renders, in FP32 (it sees artefacts in lower
precision); we do the same.

Speed: rays are first clipped to bounding spheres of the positive polytopes (`bounding_spheres`, from
the exact polytope vertices; negatives only remove material), only unconverged rays are evaluated each
iteration, the SDF is evaluated under ``torch.no_grad`` in chunks (bounded memory). Outputs, per pixel:
z-depth in metres (0 where no hit), the unit outward normal in the camera frame (∇sdf at the hit,
analytic: the softmax of the active primitive's halfspaces), the hit mask, the face-label triple (face
i, positive j, negative k or NO_NEGATIVE) of `csglab.csg.face_triples` (−1 everywhere where no hit), and
the number of march steps each ray took.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from csglab.csg import NO_NEGATIVE
from csglab.data import Camera
from csglab.mesh import positive_vertices
from csglab.primitives import Primitives, face_bias

__all__ = ["Rendering", "render", "camera_rays", "CSGEvaluator", "bounding_spheres", "MIN_STEP_METRICS",
           "MIN_STEP_BEAUTY"]

MIN_STEP_METRICS = 1e-3
"""The paper's minimum march step for metrics (normalised units)."""
MIN_STEP_BEAUTY = 1e-4
"""The paper's minimum march step for beauty renders."""


@dataclass(frozen=True)
class Rendering:
    """What `render` returns (numpy, on the CPU); leading batch axes when the primitives are batched.

    ``depth`` (H, W) float32 z-depth in metres, 0 where no hit; ``normals`` (H, W, 3) float32 unit outward
    normals in the camera frame (OpenCV: x right, y down, z forward), 0 where no hit; ``mask`` (H, W)
    bool hit mask; ``faces`` (H, W, 3) int64 face-label triples (face i, positive j, negative k or −1),
    −1 where no hit; ``steps`` (H, W) int32 march steps per ray; ``seconds`` wall time.
    """

    depth: np.ndarray
    normals: np.ndarray
    mask: np.ndarray
    faces: np.ndarray
    steps: np.ndarray
    camera: Camera
    seconds: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return tuple(self.depth.shape[-2:])

    @property
    def hit_fraction(self) -> float:
        return float(self.mask.mean())


def camera_rays(camera: Camera) -> tuple[Tensor, Tensor]:
    """Unit ray directions (H·W, 3) float32 through the pixel centres, row-major, and their
    z-components r_z = 1/|r| (z-depth = ray length · r_z)."""
    r = torch.from_numpy(camera.rays().reshape(-1, 3))
    norm = r.norm(dim=-1, keepdim=True)
    return r / norm, (1.0 / norm[:, 0])


class CSGEvaluator:
    """csglab.csg's sdf and face triples, evaluated fast for tracing.

    Same formulas as `csglab.csg.sdf` / `csglab.csg.face_triples`, but the log-sum-exp is computed only
    for the primitives that can attain the min: since max_i h_i ≤ Φ ≤ max_i h_i + log(f)/δ, primitive k
    is a candidate for min_k Φ_k only if max_i h_ik ≤ min_k' (max_i h_ik' + log(f)/δ_k'). Near a surface
    that leaves one or two of K candidates, so a march step costs one (N, 3)×(3, f·K) product and a max.
    The exponent δ(h − max h) ≤ 0 is clamped at −80 (a weight below e⁻⁸⁰ changes nothing in FP32) so that
    the exponential never takes its slow underflow path. Tests check it against csglab.csg.
    """

    def __init__(self, prims: Primitives) -> None:
        k, f = prims.k_total, prims.faces
        self.k, self.f, self.k_pos = k, f, prims.k_pos
        self.normals = prims.normals  # (K, f, 3)
        # Face-major columns (i·K + k): the max over faces reduces over a middle axis of contiguous rows.
        self.w = prims.normals.permute(2, 1, 0).reshape(3, f * k).contiguous()
        bias = face_bias(prims.normals, prims.offsets, prims.center)  # (K, f)
        self.b = bias.T.reshape(f * k).contiguous()
        self.delta = prims.sharpness
        self.slack = math.log(f) / prims.sharpness + 1e-5

    def halfspaces(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """h (N, f, K) and its max over faces (N, K)."""
        h = torch.addmm(self.b, points, self.w).view(len(points), self.f, self.k)
        return h, h.amax(1)

    def phi_min(self, h: Tensor, hmax: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """min Φ over the positives and over the negatives, with their argmins: (N,) each; the
        negatives' min is +inf (and their argmin meaningless) without negatives."""
        n_pts, kp = len(hmax), self.k_pos
        ub = hmax + self.slack  # Φ ≤ max h + log(f)/δ
        m_pos = ub[:, :kp].amin(-1, keepdim=True)
        thresh = m_pos
        if kp < self.k:
            m_neg = ub[:, kp:].amin(-1, keepdim=True)
            thresh = torch.cat((m_pos.expand(-1, kp), m_neg.expand(-1, self.k - kp)), 1)
        n, k = (hmax <= thresh).nonzero(as_tuple=True)
        delta = self.delta[k]
        hm = hmax[n, k]
        z = (delta[:, None] * (h[n, :, k] - hm[:, None])).clamp_min_(-80.0)
        phi = hm + z.exp_().sum(-1).log_() / delta
        neg = (k >= kp).long()
        slot = 2 * n + neg
        out = hmax.new_full((2 * n_pts,), math.inf).scatter_reduce_(0, slot, phi, "amin")
        best = phi == out[slot]
        arg = torch.full((2 * n_pts,), self.k, dtype=torch.long, device=hmax.device)
        arg.scatter_reduce_(0, slot[best], k[best] - neg[best] * kp, "amin")
        out, arg = out.view(n_pts, 2), arg.view(n_pts, 2).clamp_max_(self.k - 1)
        return out[:, 0], arg[:, 0], out[:, 1], arg[:, 1]

    def lower_bound(self, hmax: Tensor) -> Tensor:
        """A lower bound of sdf from max h alone: max(min max h+, −min (max h− + log(f)/δ))."""
        d = hmax[:, :self.k_pos].amin(-1)
        if self.k_pos < self.k:
            d = torch.maximum(d, -(hmax[:, self.k_pos:] + self.slack[self.k_pos:]).amin(-1))
        return d

    def sdf(self, points: Tensor, chunk: int, near: float = 0.0) -> Tensor:
        """max(min Φ+, −min Φ−) at points (N, 3), in chunks of ``chunk`` points. With ``near`` > 0,
        points whose lower bound exceeds ``near`` get that (≤ sdf, within log(f)/δ of it) instead."""
        parts = []
        for i in range(0, len(points), chunk):
            h, hmax = self.halfspaces(points[i:i + chunk])
            if near > 0:
                d = self.lower_bound(hmax)
                close = (d <= near).nonzero().squeeze(-1)
                if len(close):
                    d[close] = self._exact(h[close], hmax[close])
            else:
                d = self._exact(h, hmax)
            parts.append(d)
        return torch.cat(parts) if parts else points.new_zeros(0)

    def _exact(self, h: Tensor, hmax: Tensor) -> Tensor:
        d_pos, _, d_neg, _ = self.phi_min(h, hmax)
        return torch.maximum(d_pos, -d_neg)

    def surface(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """At surface points: unit outward normal ∇sdf (N, 3) and face triples (N, 3) as
        csglab.csg.face_triples (face i, positive j, negative k or NO_NEGATIVE)."""
        h, hmax = self.halfspaces(points)
        d_pos, j, d_neg, kn = self.phi_min(h, hmax)
        owner, sign = j, torch.ones_like(d_pos)
        k = torch.full_like(j, NO_NEGATIVE)
        if self.k_pos < self.k:
            carved = -d_neg > d_pos
            owner = torch.where(carved, kn + self.k_pos, j)
            sign = torch.where(carved, -1.0, 1.0)
            k = torch.where(carved, kn, k)
        rows = torch.arange(len(points), device=points.device)
        ho = h[rows, :, owner]  # (N, f) the answering primitive's halfspaces
        w = torch.softmax(self.delta[owner, None] * ho, dim=-1)  # ∇Φ = Σ_i softmax(δh)_i n_i
        g = sign[:, None] * (w[..., None] * self.normals[owner]).sum(-2)
        g = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return g, torch.stack((ho.argmax(-1), j, k), -1)


def bounding_spheres(prims: Primitives) -> tuple[Tensor, Tensor]:
    """Centres (K+, 3) and radii (K+,) of spheres around the positive polytopes (about their centre c,
    radius = the farthest polytope vertex, `csglab.mesh.polytope_vertices`); the smoothed primitive lies
    inside its polytope, and negatives only remove material, so every hit lies in one of them."""
    centres = prims.positives.center.detach().to("cpu", torch.float64).numpy()
    radii = [np.linalg.norm(v - c, axis=-1).max()
             for v, c in zip(positive_vertices(prims), centres, strict=True)]
    return prims.positives.center.detach(), torch.tensor(radii, dtype=torch.float32, device=prims.device)


def _sphere_interval(origin: Tensor, dirs: Tensor, centers: Tensor, radii: Tensor
                     ) -> tuple[Tensor, Tensor]:
    """Per ray, [t0, t1] spanning its entry into and exit from the union of the spheres
    (|o + t·d − c| = R); t1 < t0 where it meets none."""
    oc = centers - origin  # (K, 3)
    b = dirs @ oc.T  # (N, K) ray parameter of the closest approach
    disc = b * b - ((oc * oc).sum(-1) - radii * radii)
    meets = disc >= 0
    root = disc.clamp_min(0).sqrt()
    t0 = torch.where(meets, b - root, torch.full_like(b, math.inf)).amin(-1).clamp_min(0.0)
    t1 = torch.where(meets, b + root, torch.full_like(b, -math.inf)).amax(-1)
    return t0, t1


def _trace(ev: CSGEvaluator, origin: Tensor, dirs: Tensor, t0: Tensor, t1: Tensor, min_step: float,
           step_scale: float, max_steps: int, bisect_steps: int, chunk: int
           ) -> tuple[Tensor, Tensor, Tensor]:
    """March every ray from t0; returns (t_hit, hit mask, steps)."""
    n = len(dirs)
    t = t0.clone()
    t_prev = t0.clone()
    steps = torch.zeros(n, dtype=torch.int32, device=dirs.device)
    hit = torch.zeros(n, dtype=torch.bool, device=dirs.device)
    active = torch.nonzero(t1 >= t0).squeeze(-1)
    near = 2.0 * float(ev.slack.max()) + min_step / step_scale  # below this lower bound: exact sdf
    for _ in range(max_steps):
        if len(active) == 0:
            break
        ta = t[active]
        s = ev.sdf(origin + ta[:, None] * dirs[active], chunk, near=near)
        inside = s < 0
        hit[active[inside]] = True
        keep = ~inside
        out, ta, s = active[keep], ta[keep], s[keep]
        t_prev[out] = ta
        t_new = ta + torch.clamp_min(step_scale * s, min_step)
        t[out] = t_new
        steps[out] += 1
        active = out[t_new <= t1[out]]
    # Interval halving between the last point outside (t_prev) and the first inside (t).
    idx = torch.nonzero(hit).squeeze(-1)
    lo, hi = t_prev[idx], t[idx]
    for _ in range(bisect_steps):
        mid = 0.5 * (lo + hi)
        inside = ev.sdf(origin + mid[:, None] * dirs[idx], chunk) < 0
        hi = torch.where(inside, mid, hi)
        lo = torch.where(inside, lo, mid)
    t[idx] = 0.5 * (lo + hi)
    return t, hit, steps


def _render_one(prims: Primitives, camera: Camera, center: np.ndarray, scale: float, min_step: float,
                step_scale: float, max_steps: int, bisect_steps: int, chunk: int) -> dict[str, np.ndarray]:
    dev = prims.device
    dirs, rz = (x.to(dev) for x in camera_rays(camera))
    origin = torch.as_tensor(-center * scale, dtype=torch.float32, device=dev)
    ev = CSGEvaluator(prims)
    t0, t1 = _sphere_interval(origin, dirs, *bounding_spheres(prims))
    t, hit, steps = _trace(ev, origin, dirs, t0, t1, min_step, step_scale, max_steps, bisect_steps, chunk)
    idx = torch.nonzero(hit).squeeze(-1)
    n = len(dirs)
    depth = torch.zeros(n, device=dev)
    depth[idx] = t[idx] * rz[idx] / scale
    normals = torch.zeros(n, 3, device=dev)
    faces = torch.full((n, 3), -1, dtype=torch.long, device=dev)
    for i in range(0, len(idx), chunk):
        sel = idx[i:i + chunk]
        normals[sel], faces[sel] = ev.surface(origin + t[sel, None] * dirs[sel])
    h, w = camera.height, camera.width
    return {"depth": depth.reshape(h, w).cpu().numpy(), "normals": normals.reshape(h, w, 3).cpu().numpy(),
            "mask": hit.reshape(h, w).cpu().numpy(), "faces": faces.reshape(h, w, 3).cpu().numpy(),
            "steps": steps.reshape(h, w).cpu().numpy()}


def render(prims: Primitives, camera: Camera, height: int | None = None, width: int | None = None,
           normalisation=None, min_step: float = MIN_STEP_METRICS, max_steps: int = 512,
           step_scale: float = 0.8, bisect_steps: int = 6, chunk: int = 65_536) -> Rendering:
    """Sphere-trace ``prims`` from a pinhole ``camera`` at ``height`` × ``width`` (default the camera's
    size; other sizes use `Camera.scaled`).

    ``normalisation`` (a `csglab.sampling.Normalisation`, usually ``samples.normalisation``) maps the
    camera's metric frame to the primitives' frame; None means the primitives live in camera-frame
    metres. ``min_step`` is in the primitives' units. Rays that miss every positive's bounding sphere, or
    take more than ``max_steps`` march steps, miss. Runs on the primitives' device, in FP32. Batched
    primitives render one set at a time and stack the results along the leading axes.
    """
    if not isinstance(prims, Primitives):
        raise ValueError(f"render needs Primitives, got {type(prims).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"render needs a csglab.data.Camera, got {type(camera).__name__}")
    height = camera.height if height is None else int(height)
    width = camera.width if width is None else int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not (min_step > 0 and 0 < step_scale <= 1 and max_steps >= 1 and bisect_steps >= 0 and chunk >= 1):
        raise ValueError("need min_step > 0, 0 < step_scale ≤ 1, max_steps ≥ 1, bisect_steps ≥ 0, chunk ≥ 1")
    if (height, width) != camera.shape:
        camera = camera.scaled(width, height)
    if normalisation is None:
        center, scale = np.zeros(3), 1.0
    else:
        center, scale = np.asarray(normalisation.center, dtype=np.float64), float(normalisation.scale)
    start = time.perf_counter()
    sets = prims.detach().to(torch.float32)
    flat = [sets] if not sets.batch_shape else _flatten(sets)
    with torch.no_grad():
        parts = [_render_one(p, camera, center, scale, min_step, step_scale, max_steps, bisect_steps, chunk)
                 for p in flat]
    out = {k: np.stack([p[k] for p in parts]).reshape(*sets.batch_shape, *parts[0][k].shape)
           for k in parts[0]}
    return Rendering(**out, camera=camera, seconds=time.perf_counter() - start)


def _flatten(prims: Primitives) -> list[Primitives]:
    sets = [prims]
    while sets[0].batch_shape:
        sets = [q for p in sets for q in p.unbind()]
    return sets
