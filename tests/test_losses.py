"""csglab.losses: hand-computed terms, fast (C and torch scans) vs the dense autograd reference."""

import pytest
import torch

from csglab import _cscan
from csglab.losses import TERMS, LossWeights, loss_terms, loss_terms_sets
from csglab.primitives import Primitives
from csglab.scratch import reference_terms, terms_and_grad

BACKENDS = ["torch"] + (["c"] if _cscan.load() is not None else [])


def _problem(k_total=8, k_neg=3, faces=6, n=2000, seed=1):
    p = Primitives.random(k_total, k_neg, faces, seed=seed, size=(0.1, 0.3))
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 3, generator=g) - 0.5
    y = (x.norm(dim=1) < 0.35).float()
    kind = torch.randint(0, 3, (n,), generator=g)
    return p, x, y, kind


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [(8, 3, 6), (5, 0, 6), (6, 2, 12)])
def test_fast_matches_reference_values_and_gradients(backend, shape):
    p, x, y, kind = _problem(*shape)
    w = LossWeights(manhattan=0.5)
    fast, g_fast = terms_and_grad(p, lambda q: loss_terms(q, x, y, kind, w, backend=backend))
    ref, g_ref = terms_and_grad(p, lambda q: reference_terms(q, x, y, kind, w))
    for name in (*TERMS, "total"):
        assert fast[name] == pytest.approx(ref[name], rel=1e-4, abs=1e-7), name
    assert torch.allclose(g_fast, g_ref, rtol=1e-3, atol=1e-6)


READINGS = {
    "R1 occupied guides, tau 2": LossWeights(neg_guide="occupied", tau=2.0),
    "R2 false-positive guides": LossWeights(neg_guide="false_positive"),
    "cvxnet guidance": LossWeights(guidance_form="cvxnet"),
    "product carve + hidden": LossWeights(carve="product", hidden=0.5),
    "relu + hidden + R2": LossWeights(hidden=0.3, neg_guide="false_positive", tau=2.0),
    "split 1 + R2": LossWeights(split=1.0, neg_guide="false_positive"),
    "split 0.5, product": LossWeights(split=0.5, carve="product"),
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("reading", list(READINGS))
def test_readings_for_negatives_match_reference(backend, reading):
    """Every reading of the terms for negatives (`LossWeights` neg_guide, guidance_form, carve,
    hidden, tau): the fast values and gradients equal the dense formulas."""
    p, x, y, kind = _problem(9, 4, 6, n=3000, seed=3)
    w = READINGS[reading]
    fast, g_fast = terms_and_grad(p, lambda q: loss_terms(q, x, y, kind, w, backend=backend))
    ref, g_ref = terms_and_grad(p, lambda q: reference_terms(q, x, y, kind, w))
    for name in (*TERMS, "total"):
        assert fast[name] == pytest.approx(ref[name], rel=1e-4, abs=1e-7), name
    assert torch.allclose(g_fast, g_ref, rtol=1e-3, atol=1e-6)
    if w.hidden:
        assert float(ref["hidden"]) > 0  # the problem has free samples under a negative


def test_false_positive_guides_are_free_samples_the_positives_cover():
    """R2: a negative's guide samples are free (y = 0) samples inside the positives (O+ > 1/2)."""
    from csglab.losses import scan

    box = Primitives.cuboid([0, 0, 0], [0.6, 0.6, 0.6], sharpness=299.0)
    neg = Primitives.cuboid([0.5, 0.5, 0.5], [0.1, 0.1, 0.1], sharpness=299.0)
    p = box - neg
    x = torch.tensor([[0.1, 0.1, 0.1], [0.2, 0.0, 0.0], [0.9, 0.9, 0.9], [0.0, 0.1, 0.0]])
    y = torch.tensor([0.0, 1.0, 0.0, 0.0])  # 0 and 3: free but covered; 2 free, not covered
    free = torch.ones(4, dtype=torch.bool)
    for backend in BACKENDS:
        sc = scan(p, x, y, free, LossWeights(neg_guide="false_positive", guidance_k=4), backend=backend)
        assert sorted(i for i in sc.top[1].tolist() if i >= 0) == [0, 3], backend
        assert int(sc.nearest[1]) == 0, backend  # the covered free sample nearest to the negative


@pytest.mark.parametrize("backend", BACKENDS)
def test_far_blocks_skipped_exactly(backend):
    """Spatially ordered points over a wide box, small primitives: most blocks of points are far from
    most primitives, which the C kernel skips (C ≤ e^-20), most of them by the block's bounding sphere
    alone (3748 of the 6000 points change winner when such skipped pairs stop competing); values and
    gradients still match."""
    from csglab.sampling import spatial_order

    p = Primitives.random(10, 3, 6, seed=4, size=(0.05, 0.12))
    g = torch.Generator().manual_seed(4)
    x = torch.rand(6000, 3, generator=g) * 2.4 - 1.2
    y = (x[:, 1] > 0.1).float()
    kind = torch.randint(0, 3, (6000,), generator=g)
    order = spatial_order(x)
    x, y, kind = x[order], y[order], kind[order]
    w = LossWeights()
    fast, g_fast = terms_and_grad(p, lambda q: loss_terms(q, x, y, kind, w, backend=backend))
    ref, g_ref = terms_and_grad(p, lambda q: reference_terms(q, x, y, kind, w))
    for name in (*TERMS, "total"):
        assert fast[name] == pytest.approx(ref[name], rel=1e-4, abs=1e-7), name
    assert torch.allclose(g_fast, g_ref, rtol=1e-3, atol=1e-6)


def test_hand_computed_terms_on_one_cube():
    cube = Primitives.cuboid([0, 0, 0], [0.4, 0.4, 0.4], sharpness=299.0)
    x = torch.tensor([[0.0, 0.0, 0.0], [0.45, 0.0, 0.0], [0.0, 0.3, 0.0]])
    y = torch.tensor([1.0, 0.0, 0.0])
    kind = torch.tensor([2, 2, 0])
    t = loss_terms(cube, x, y, kind)
    c = cube.indicator(x)[:, 0]
    assert float(t["sample"]) == pytest.approx(float(((c[:2] - y[:2]) ** 2).mean()), rel=1e-5)
    assert float(t["surface"]) == pytest.approx(float(c[2] ** 2), rel=1e-5)
    assert float(t["overlap"]) == 0.0  # one primitive: Σ C ≤ 1 = τ
    assert float(t["unique"]) == pytest.approx(0.2 ** 2, rel=1e-5)
    assert float(t["localisation"]) == pytest.approx(0.0, abs=1e-12)  # centre on the occupied sample
    assert float(t["guidance"]) == pytest.approx(0.0, abs=1e-12)  # the occupied sample is inside
    assert float(t["manhattan"]) == pytest.approx(0.0, abs=1e-6)  # axis-aligned faces
    w = LossWeights()
    assert float(t["total"]) == pytest.approx(float(w.total(t)), rel=1e-6)


def test_overlap_of_two_coincident_cubes():
    two = Primitives.cuboid([[0, 0, 0], [0, 0, 0]], [0.4, 0.4, 0.4], sharpness=299.0)
    x = torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.4, 0.4]])
    t = loss_terms(two, x, torch.ones(2), torch.full((2,), 2))
    c = two.indicator(x)
    expected = (torch.relu(c.sum(1) - 1) ** 2).mean()
    assert float(t["overlap"]) == pytest.approx(float(expected), rel=1e-4)
    assert float(t["overlap"]) > 0.4


def test_batched_terms_equal_separate_sets():
    p, x, y, kind = _problem()
    q = Primitives.random(8, 3, 6, seed=7, size=(0.1, 0.3))
    both = loss_terms(Primitives.stack([p, q]), x, y, kind)
    for b, s in enumerate((p, q)):
        alone = loss_terms(s, x, y, kind)
        for name in both:
            assert float(both[name][b]) == pytest.approx(float(alone[name]), rel=1e-6, abs=1e-9)
    per_set = loss_terms(Primitives.stack([p, q]), torch.stack([x, x.flip(0)]), torch.stack([y, y.flip(0)]),
                         torch.stack([kind, kind.flip(0)]))
    assert float(per_set["total"][1]) == pytest.approx(float(loss_terms(q, x, y, kind)["total"]), rel=1e-5)


@pytest.mark.skipif("c" not in BACKENDS, reason="needs the C kernel")
def test_sets_in_one_scan_equal_each_set_alone():
    """An ensemble's sets of different sizes (with and without negatives) in one kernel pass: every
    term and every set's gradient equal the set's own `loss_terms` (values to 1e-6, gradients 1e-5)."""
    _, x, y, kind = _problem(n=3000)
    shapes = ((8, 3), (5, 0), (12, 4))
    sets = [Primitives.random(kt, kn, 6, seed=kt + kn, size=(0.1, 0.3)) for kt, kn in shapes]
    raws = [p.to_flat().requires_grad_(True) for p in sets]
    decoded = [Primitives.from_flat(r, p.k_total, p.k_neg, p.faces, p.mode) for r, p in zip(raws, sets)]
    joint = loss_terms_sets(decoded, x, y, kind)
    joint["total"].sum().backward()
    for s, (p, raw) in enumerate(zip(sets, raws)):
        alone, grad = terms_and_grad(p, lambda q: loss_terms(q, x, y, kind, backend="c"))
        for name, v in alone.items():
            assert float(joint[name][s].detach()) == pytest.approx(v, rel=1e-6, abs=1e-9), name
        torch.testing.assert_close(raw.grad, grad, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="one number of faces"):
        loss_terms_sets([sets[0], Primitives.random(4, 1, 12, seed=0)], x, y, kind)


def test_bad_inputs():
    p, x, y, kind = _problem()
    with pytest.raises(ValueError, match="do not match"):
        loss_terms(p, x, y[:-1], kind)
    with pytest.raises(ValueError, match="tau"):
        LossWeights(tau=-1.0)
    with pytest.raises(ValueError, match="backend"):
        loss_terms(p, x, y, kind, backend="gpu")


def test_default_reading_is_the_one_measured_as_default():
    """`LossWeights()` is the reading `csglab.negatives.DEFAULT` names (the split with R2's guides),
    and the readings that claim the paper's joint gradient have split 0."""
    from csglab.negatives import DEFAULT, READINGS

    assert READINGS[DEFAULT].weights == LossWeights()
    assert LossWeights().split == 1.0 and LossWeights().neg_guide == "false_positive"
    assert READINGS["R0"].weights.split == 0.0 and READINGS["R0"].weights.neg_guide == "free"


def test_split_one_makes_the_positives_follow_the_positives_only_fit():
    """With split = 1 the positives' gradient ignores the negatives: a (K, K−) polish moves its positives
    exactly as the (K − K−, 0) polish does, whatever the negatives do."""
    from csglab.fit import polish, random_start
    from csglab.sampling import Samples

    g = torch.Generator().manual_seed(0)
    x = torch.rand(4000, 3, generator=g) - 0.5
    s = Samples.from_points(x, (x.abs() < 0.3).all(1) & ~((x[:, 0] > 0) & (x[:, 1] > 0)))
    both = polish(random_start(5, 2, 6, seed=1, samples=s), s, steps=30, progress=False).primitives
    alone = polish(random_start(3, 0, 6, seed=1, samples=s), s, steps=30, progress=False).primitives
    assert torch.allclose(both.positives.center, alone.center, atol=1e-5)
    assert torch.allclose(both.positives.offsets, alone.offsets, atol=1e-5)
    joint = polish(random_start(5, 2, 6, seed=1, samples=s), s, steps=30, progress=False,
                   weights=LossWeights(split=0.0)).primitives
    assert not torch.allclose(joint.positives.center, alone.center, atol=1e-4)
