"""Property-based tests (hypothesis): for any valid primitive set — any counts, 4 to 12 faces, sharpness
anywhere in [50, 300], offsets from almost 0 to almost −1 — and any points, near or far, occupancy, the
SDF, the losses and their gradients are finite; the flat layout round-trips; ``a | b`` and ``a - b``
are the union and difference of the solids; and the one-level rule refuses what it cannot express.
Example counts are bounded so the file runs in well under 30 s."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from csglab import Primitives, csg
from csglab.losses import loss_terms
from csglab.primitives import GENERAL, PARALLELEPIPED, layout_size

# derandomized (the same examples every run, like every other seeded test) and no example database on disk
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def raw_sets(draw, max_total: int = 6, logit: float = 40.0, positive_only: bool = False):
    """(flat raw vector, k_total, k_neg, faces, mode): any raw vector decodes to valid primitives;
    logits up to ±40 push offsets to almost 0 or −1 and the sharpness to 50 or 300."""
    k_total = draw(st.integers(1, max_total))
    k_neg = 0 if positive_only else draw(st.integers(0, k_total - 1))
    faces = draw(st.integers(4, 12))
    mode = draw(st.sampled_from([PARALLELEPIPED, GENERAL])) if faces == 6 else GENERAL
    seed = draw(st.integers(0, 2**31 - 1))
    gen = torch.Generator().manual_seed(seed)
    flat = (torch.rand(k_total * layout_size(faces, mode), generator=gen) * 2 - 1) * logit
    return flat, k_total, k_neg, faces, mode


@st.composite
def point_sets(draw, n_max: int = 64):
    """Points uniform in a box of half-size 10^e, e ∈ [−3, 3] (from next to a centre to far away)."""
    n = draw(st.integers(1, n_max))
    scale = 10.0 ** draw(st.floats(-3, 3))
    seed = draw(st.integers(0, 2**31 - 1))
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=gen) * 2 - 1) * scale


def _decode(raw) -> Primitives:
    flat, k_total, k_neg, faces, mode = raw
    return Primitives.from_flat(flat, k_total, k_neg, faces, mode)


@SETTINGS
@given(raw=raw_sets(), points=point_sets())
def test_occupancy_and_sdf_are_finite(raw, points) -> None:
    p = _decode(raw)
    occ, d = csg.occupancy(p, points), csg.sdf(p, points)
    assert torch.isfinite(occ).all() and ((occ >= 0) & (occ <= 1)).all()
    assert torch.isfinite(d).all()
    assert torch.isfinite(p.phi(points)).all()


@SETTINGS
@given(raw=raw_sets(), points=point_sets(), backend=st.sampled_from(["auto", "torch"]),
       seed=st.integers(0, 2**31 - 1))
def test_losses_and_their_gradients_are_finite(raw, points, backend, seed) -> None:
    flat, k_total, k_neg, faces, mode = raw
    flat = flat.clone().requires_grad_(True)
    gen = torch.Generator().manual_seed(seed)
    n = len(points)
    labels = torch.randint(0, 2, (n,), generator=gen).float()
    kind = torch.randint(0, 3, (n,), generator=gen)
    terms = loss_terms(Primitives.from_flat(flat, k_total, k_neg, faces, mode), points, labels, kind,
                       backend=backend)
    for name, v in terms.items():
        assert torch.isfinite(v).all(), name
    terms["total"].backward()
    assert flat.grad is not None and torch.isfinite(flat.grad).all()


@SETTINGS
@given(raw=raw_sets(logit=8.0))
def test_flat_layout_round_trips(raw) -> None:
    """from_flat ∘ to_flat is the identity on primitives (the raw vector itself is not unique: angles)."""
    p = _decode(raw)
    _, k_total, k_neg, faces, mode = raw
    q = Primitives.from_flat(p.to_flat(), k_total, k_neg, faces, mode)
    for name in ("center", "normals", "offsets", "sharpness"):
        torch.testing.assert_close(getattr(q, name), getattr(p, name), atol=2e-4, rtol=1e-4)
    assert (q.k_total, q.k_neg, q.faces, q.mode) == (p.k_total, p.k_neg, p.faces, p.mode)


def _member(p: Primitives, points: torch.Tensor) -> torch.Tensor:
    """Membership of each primitive's smoothed solid Φ_k < 0: (N, K)."""
    return p.phi(points) < 0


def _clear(p: Primitives, points: torch.Tensor, margin: float) -> torch.Tensor:
    """Points at least ``margin`` from every primitive's surface |Φ_k| (where the indicators are ~0 or ~1)."""
    return (p.phi(points).abs() > margin).all(-1)


@st.composite
def cuboid_sets(draw, k_max: int = 3):
    """Nearly sharp random boxes (δ = 300) about the origin, as a positive set."""
    k = draw(st.integers(1, k_max))
    p = Primitives.random(k, 0, 6, seed=draw(st.integers(0, 2**31 - 1)), extent=0.3, size=(0.1, 0.3))
    return Primitives(p.center, p.normals, p.offsets, torch.full_like(p.sharpness, 300.0), mode=p.mode)


@SETTINGS
@given(a=cuboid_sets(), b=cuboid_sets(), c=cuboid_sets(), seed=st.integers(0, 2**31 - 1))
def test_union_and_difference_are_the_set_operations(a, b, c, seed) -> None:
    """Away from every surface (|Φ| > 0.06, so each indicator is within 0.011 of 0 or 1):
    x ∈ a | b ⇔ x ∈ a or x ∈ b;  x ∈ a − b ⇔ x ∈ a and x ∉ b;  x ∈ (a − b) − c ⇔ x ∈ a, ∉ b, ∉ c."""
    pts = torch.rand(2000, 3, generator=torch.Generator().manual_seed(seed)) - 0.5
    abc = a | b | c
    keep = _clear(abc, pts, 0.06)
    assert keep.float().mean() > 0.2
    pts = pts[keep]
    ina, inb, inc = (_member(s, pts).any(-1) for s in (a, b, c))
    assert torch.equal(csg.occupancy(a | b, pts) > 0.5, ina | inb)
    assert torch.equal(csg.occupancy(a - b, pts) > 0.5, ina & ~inb)
    assert torch.equal(csg.occupancy((a - b) - c, pts) > 0.5, ina & ~inb & ~inc)


@SETTINGS
@given(a=raw_sets(max_total=4), b=raw_sets(max_total=4))
def test_the_one_level_rule_raises_for_what_it_cannot_express(a, b) -> None:
    """relu(O+ − O−) holds one union minus one union: a union where either side has negatives, or a
    difference by a set with negatives, would need a second level and raises; everything else works."""
    pa, pb = _decode(a), _decode(b)
    if pa.faces != pb.faces or pa.mode != pb.mode:
        with pytest.raises(ValueError):
            pa | pb
        return
    if pa.k_neg or pb.k_neg:
        with pytest.raises(ValueError, match="one-level"):
            pa | pb
    else:
        assert (pa | pb).k_total == pa.k_total + pb.k_total
    if pb.k_neg:
        with pytest.raises(ValueError, match="one-level"):
            pa - pb
    else:
        d = pa - pb
        assert (d.k_total, d.k_neg) == (pa.k_total + pb.k_total, pa.k_neg + pb.k_total)
