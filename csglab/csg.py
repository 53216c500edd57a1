"""CSG of positive and negative primitives (paper Sec. Method, negative primitives).

    O(x) = relu(O+(x) − O−(x)),   O± = max over the positive / negative indicators C_k(x)

and an approximate signed distance of the same solid, for sphere tracing and meshing:

    sdf(x) = max(Φ+(x), −Φ−(x)),  Φ+ = min over positives Φ_j,  Φ− = min over negatives Φ_k

(a union is the min of distances, a difference A − B is max(A, −B)). Φ is the log-sum-exp smooth max
of halfspace distances, an under-estimate of the true distance by at most log(f)/δ, which is why the
sphere tracer steps by 0.8·sdf.
"""

from __future__ import annotations

import torch
from torch import Tensor

from csglab.primitives import SIGMA, Primitives, indicator, smooth_max
from csglab.primitives import halfspaces as _halfspaces

NO_NEGATIVE = -1
"""The negative index of a face-label triple whose surface belongs to a positive primitive."""


def _split_phi(prims: Primitives, points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Halfspaces h (*b, N, K, f) and Φ (*b, N, K) split at k_pos: (h, Φ+, Φ−)."""
    h = _halfspaces(prims, points)
    phi = smooth_max(h, prims.sharpness)
    return h, phi[..., : prims.k_pos], phi[..., prims.k_pos:]


def occupancy(prims: Primitives, points: Tensor, sigma: float = SIGMA) -> Tensor:
    """O(x) = relu(O+ − O−) ∈ [0, 1] at ``points`` (N, 3) or (*batch, N, 3): (*batch, N)."""
    _, phi_pos, phi_neg = _split_phi(prims, points)
    o_pos = indicator(phi_pos, sigma).amax(-1)
    if prims.k_neg == 0:
        return o_pos
    return torch.relu(o_pos - indicator(phi_neg, sigma).amax(-1))


def sdf(prims: Primitives, points: Tensor) -> Tensor:
    """Approximate signed distance max(min Φ+, −min Φ−) (< 0 inside): (*batch, N)."""
    _, phi_pos, phi_neg = _split_phi(prims, points)
    d = phi_pos.amin(-1)
    if prims.k_neg == 0:
        return d
    return torch.maximum(d, -phi_neg.amin(-1))


def face_triples(prims: Primitives, points: Tensor) -> Tensor:
    """Which primitive and face answer at each point: (*batch, N, 3) long triples
    (face i, positive j, negative k) as the paper's supplementary Sec. Face counts defines them.

    j is the positive with the smallest Φ (the one the point lies in or nearest). Where the CSG's
    surface is the positive's own (Φ+ ≥ −Φ−) the face is that positive's most active halfspace
    argmax_i h_i and k = NO_NEGATIVE; where a negative carves it, k is the nearest negative and i
    is that negative's most active face. Hence at most f·K+·(1 + K−) distinct triples.
    """
    h, phi_pos, phi_neg = _split_phi(prims, points)
    d_pos, j = phi_pos.min(-1)
    face_of = h.argmax(-1)  # (*b, N, K)
    face_pos = face_of.gather(-1, j[..., None])[..., 0]
    if prims.k_neg == 0:
        return torch.stack((face_pos, j, torch.full_like(j, NO_NEGATIVE)), -1)
    d_neg, k = phi_neg.min(-1)
    face_neg = face_of[..., prims.k_pos:].gather(-1, k[..., None])[..., 0]
    carved = -d_neg > d_pos
    return torch.stack((torch.where(carved, face_neg, face_pos), j,
                        torch.where(carved, k, torch.full_like(k, NO_NEGATIVE))), -1)


def max_face_labels(faces: int, k_pos: int, k_neg: int) -> int:
    """The bound on distinct face labels, f·K+·(1 + K−) (paper Sec. Method; supp. Face counts)."""
    return faces * k_pos * (1 + k_neg)
