"""csglab.fit: schedule, determinism, batching, errors, descent lowers the loss."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from csglab import _cscan
from csglab.fit import EpochSampler, check_frame, lr_at, polish, random_start
from csglab.primitives import Primitives
from csglab.sampling import Samples


def _ball(n=4000, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 3, generator=g) - 0.5
    return Samples.from_points(x, x.norm(dim=1) < 0.3)


def test_schedule_values():
    steps, lr = 200, 0.01
    assert lr_at(0, steps, lr) == pytest.approx(lr / 50)
    assert lr_at(49, steps, lr) == pytest.approx(lr)  # end of the 25% warm-up
    assert lr_at(50, steps, lr) == pytest.approx(lr)
    assert lr_at(99, steps, lr) == pytest.approx(lr)
    assert lr_at(100, steps, lr) == pytest.approx(lr / 2)  # 50%
    assert lr_at(150, steps, lr) == pytest.approx(lr / 4)  # 75%
    assert lr_at(199, steps, lr) == pytest.approx(lr / 4)
    warm = [lr_at(s, steps, lr) for s in range(50)]
    assert all(b > a for a, b in zip(warm, warm[1:], strict=False))
    r = polish(Primitives.random(2, 0, seed=0), _ball(500), steps=8, progress=False)
    assert np.allclose(r.history["lr"], [lr_at(s, 8) for s in range(8)])


def test_polish_lowers_the_loss_and_is_deterministic():
    s = _ball()
    start = random_start(4, 1, 6, seed=0, samples=s)
    a = polish(start, s, steps=60, seed=3, progress=False)
    b = polish(start, s, steps=60, seed=3, progress=False)
    c = polish(start, s, steps=60, seed=4, progress=False)
    assert a.history["total"][-5:].mean() < 0.75 * a.history["total"][:5].mean()  # seeds 3-5: 0.51-0.56
    assert torch.equal(a.primitives.to_flat(), b.primitives.to_flat())
    assert not torch.equal(a.primitives.to_flat(), c.primitives.to_flat())
    assert set(a.history) >= {"sample", "surface", "overlap", "unique", "guidance", "localisation", "total"}
    assert a.history["total"].shape == (60,)


def test_batched_polish_equals_separate_polishes():
    s = _ball()
    p, q = random_start(3, 1, 6, seed=1, samples=s), random_start(3, 1, 6, seed=2, samples=s)
    both = polish(Primitives.stack([p, q]), s, steps=20, seed=5, progress=False)
    assert both.history["total"].shape == (20, 2)
    for b, one in enumerate((p, q)):
        alone = polish(one, s, steps=20, seed=5, progress=False)
        assert torch.allclose(both.primitives.unbind()[b].to_flat(), alone.primitives.to_flat(), atol=1e-5)
    s2 = _ball(seed=9)
    per_frame = polish(Primitives.stack([p, q]), [s, s2], steps=10, seed=5, progress=False)
    alone = polish(q, s2, steps=10, seed=5, progress=False)
    assert torch.allclose(per_frame.primitives.unbind()[1].to_flat(), alone.primitives.to_flat(), atol=1e-5)


def test_metrics_callback():
    r = polish(Primitives.random(2, 0, seed=0), _ball(500), steps=10, progress=False, metrics_every=4,
               metrics_fn=lambda p: {"k": p.k_total})
    assert [m["step"] for m in r.metrics] == [4, 8, 10] and r.metrics[0]["k"] == 2


def test_errors():
    s = _ball(500)
    p = Primitives.random(2, 0, seed=0)
    for steps in (0, -3):
        with pytest.raises(ValueError, match="steps"):
            polish(p, s, steps=steps)
    bad = dataclasses.replace(s, labels=s.labels.clone(), kind=s.kind.clone())
    bad.kind[:10] = 0
    bad.labels[:10] = math.nan  # NaN labels on surface samples only
    with pytest.raises(ValueError, match=r"'(surface|sample)'.*step 0"):  # torch path: 'sample'
        polish(p, bad, steps=5, fraction=1.0, progress=False)
    with pytest.raises(ValueError, match="batch"):
        polish(p, [s, s], steps=2)


def test_check_frame():
    from csglab.data import Camera

    @dataclasses.dataclass
    class F:
        camera: Camera
        height: int
        width: int

    @dataclasses.dataclass
    class S2:
        camera: Camera
        frame_shape: tuple

    cam = Camera(100, 100, 16, 12, 32, 24)
    check_frame(S2(cam, (24, 32)), F(cam, 24, 32))
    with pytest.raises(ValueError, match="another frame"):
        check_frame(S2(Camera(90, 100, 16, 12, 32, 24), (24, 32)), F(cam, 24, 32))


@pytest.fixture(params=[True, False], ids=["c_kernel", "torch"])
def kernel(request, monkeypatch) -> bool:
    """Both sampler paths: the C epoch kernel, and the torch draw (the kernel hidden)."""
    if request.param and _cscan.load() is None:
        pytest.skip("no C kernel here")
    if not request.param:
        monkeypatch.setattr(_cscan, "load", lambda: None)
    return request.param


def test_sampler_deals_disjoint_uniform_subsets_in_spatial_order(kernel):
    n = 103
    s = _ball(n, seed=3)
    s.labels = torch.arange(n, dtype=torch.float32)  # labels carry each sample's identity
    sampler = EpochSampler(s, 0.3, seed=5, device=torch.device("cpu"))
    assert sampler.per_epoch == 3 and sampler.kernel == kernel
    rank = torch.empty(n, dtype=torch.long)
    rank[sampler.labels.long()] = torch.arange(n)  # position in the spatial order
    hits, sizes = torch.zeros(n), []
    for _epoch in range(400):
        seen = []
        for _ in range(sampler.per_epoch):
            x, y, kind = sampler.next()
            ids = y.long()
            assert x.shape == (len(ids), 3) and kind.shape == ids.shape
            assert torch.equal(x, s.points[ids]) and bool((kind == 2).all())
            assert bool((rank[ids].diff() > 0).all())  # spatial order kept
            seen.append(ids)
            sizes.append(len(ids))
        ids = torch.cat(seen)
        assert len(ids.unique()) == len(ids)  # disjoint within the epoch
        hits[ids] += 1
    # each step takes a sample with probability 0.3: 1200 steps, so 360 ± 16 (sd) hits per sample
    assert float((hits - 360).abs().max()) < 80
    assert abs(np.mean(sizes) - 0.3 * n) < 1.0 and min(sizes) > 0
    first = EpochSampler(s, 0.3, seed=5, device=torch.device("cpu")).next()[1]
    assert torch.equal(EpochSampler(s, 0.3, seed=5, device=torch.device("cpu")).next()[1], first)  # per seed
    assert not torch.equal(EpochSampler(s, 0.3, seed=6, device=torch.device("cpu")).next()[1], first)


def test_sampler_never_draws_an_empty_step():
    s = _ball(3, seed=0)
    sampler = EpochSampler(s, 0.1, seed=0, device=torch.device("cpu"))
    for _ in range(40):
        x, y, kind = sampler.next()
        assert len(x) >= 1 and bool(torch.isfinite(x).all())


def test_sampler_epochs_longer_than_int16(kernel):
    """fraction 2e-5: 50000 steps per epoch, more than an int16 step index holds."""
    n = 20_000
    s = _ball(n, seed=1)
    s.labels = torch.arange(n, dtype=torch.float32)
    sampler = EpochSampler(s, 2e-5, seed=0, device=torch.device("cpu"))
    assert sampler.per_epoch == 50_000
    sampler.next()
    start = torch.tensor(sampler.start)
    assert len(start) == 50_001 and bool((start.diff() >= 0).all()) and int(start[-1]) <= n
    ids = sampler.epoch[1][:int(start[-1])].long()
    assert len(ids.unique()) == len(ids)  # disjoint subsets


def test_polish_sets_equals_each_polish_alone():
    """A zoo of sets of different sizes polished together follows, set by set, the path each follows
    alone with the same seed (same draws, element-wise AdamW): parameters to float rounding."""
    from csglab.fit import polish_sets

    s = _ball(3000, seed=2)
    starts = [random_start(kt, kn, 6, seed=1, samples=s) for kt, kn in ((6, 2), (4, 0), (8, 4))]
    together = polish_sets(starts, s, steps=25)
    for p, fit in zip(starts, together, strict=True):
        alone = polish(p, s, steps=25)
        torch.testing.assert_close(fit.primitives.to_flat(), alone.primitives.to_flat(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(fit.history["total"], alone.history["total"], rtol=1e-4)
    with pytest.raises(ValueError, match="non-empty"):
        polish_sets([], s)
