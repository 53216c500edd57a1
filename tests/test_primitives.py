import math

import pytest
import torch

from csglab import Primitives
from csglab.primitives import (
    GENERAL,
    OFFSET_MAX,
    PARALLELEPIPED,
    SIGMA,
    halfspaces,
    indicator,
    layout_size,
    smooth_max,
)


def test_cuboid_faces_and_halfspaces():
    p = Primitives.cuboid([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert (p.k_total, p.k_neg, p.faces, p.mode) == (1, 0, 6, PARALLELEPIPED)
    h = halfspaces(p, torch.tensor([[1.0, 2.0, 3.0], [2.5, 2.0, 3.0]]))
    assert h.shape == (2, 1, 6)
    # centre: h_i = d_i = −half size; point 1.5 along +x: h_0 = 1.5 − 1 = 0.5, h_3 = −1.5 − 1
    torch.testing.assert_close(h[0, 0], torch.tensor([-1.0, -2.0, -3.0, -1.0, -2.0, -3.0]))
    torch.testing.assert_close(h[1, 0, [0, 3]], torch.tensor([0.5, -2.5]))


def test_cuboid_rotation_moves_normals():
    r = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z
    p = Primitives.cuboid([0, 0, 0], [2.0, 1.0, 1.0], rotation=r)
    torch.testing.assert_close(p.normals[0, 0], torch.tensor([0.0, 1.0, 0.0]))
    # long axis now along y: (0, 0.9, 0) is inside, (0.9, 0, 0) outside
    inside = p.indicator(torch.tensor([[0.0, 0.9, 0.0], [0.9, 0.0, 0.0]]))[:, 0]
    assert inside[0] > 0.99 and inside[1] < 0.01


def test_smooth_max_formula_and_stability():
    h = torch.tensor([[[[0.1, -0.2, 0.3, -0.4]]]])
    for delta in (1.0, 50.0, 300.0):
        s = torch.tensor([delta])
        expect = math.log(sum(math.exp(delta * v) for v in (0.1, -0.2, 0.3, -0.4))) / delta
        torch.testing.assert_close(smooth_max(h, s)[0, 0, 0], torch.tensor(expect))
    big = torch.full((1, 1, 1, 6), 10.0)  # exp(300·10) overflows naively
    out = smooth_max(big, torch.tensor([300.0]))
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out[0, 0, 0], torch.tensor(10.0 + math.log(6) / 300.0))
    # Φ ≥ max h, and → max h as δ grows
    assert smooth_max(h, torch.tensor([300.0])) >= 0.3 - 1e-6


def test_indicator_is_sigmoid_of_phi():
    phi = torch.tensor([-0.1, 0.0, 0.1])
    torch.testing.assert_close(indicator(phi), torch.sigmoid(-SIGMA * phi))
    assert indicator(phi)[1] == 0.5


@pytest.mark.parametrize("faces,mode", [(6, PARALLELEPIPED), (6, GENERAL), (12, GENERAL), (4, GENERAL)])
def test_flat_round_trip(faces, mode):
    p = Primitives.random(k_total=7, k_neg=2, faces=faces, seed=3, mode=mode)
    flat = p.to_flat()
    assert flat.shape == (7 * layout_size(faces, mode),)
    q = Primitives.from_flat(flat, 7, 2, faces, mode)
    for name in ("center", "normals", "offsets", "sharpness"):
        torch.testing.assert_close(getattr(q, name), getattr(p, name), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(q.to_flat(), flat, atol=1e-5, rtol=1e-5)


def test_flat_layout_sizes():
    assert layout_size(6, PARALLELEPIPED) == 16  # the paper's 16 DOF
    assert layout_size(12, GENERAL) == 40


def test_from_flat_batched_and_differentiable():
    flat = torch.randn(3, 5 * 16, requires_grad=True)
    p = Primitives.from_flat(flat, 5, 1)
    assert p.batch_shape == (3,)
    assert (p.offsets < 0).all() and (p.offsets > -OFFSET_MAX).all()
    assert ((p.sharpness >= 50) & (p.sharpness <= 300)).all()
    torch.testing.assert_close(p.normals[..., 3:, :], -p.normals[..., :3, :])
    p.indicator(torch.rand(10, 3)).sum().backward()
    assert flat.grad is not None and torch.isfinite(flat.grad).all()


def test_random_deterministic_and_batched():
    a = Primitives.random(k_total=6, k_neg=2, faces=12, seed=5)
    b = Primitives.random(k_total=6, k_neg=2, faces=12, seed=5)
    c = Primitives.random(k_total=6, k_neg=2, faces=12, seed=6)
    assert torch.equal(a.normals, b.normals) and not torch.equal(a.normals, c.normals)
    assert a.mode == GENERAL and Primitives.random(k_total=3).mode == PARALLELEPIPED
    batched = Primitives.random(k_total=4, k_neg=1, seed=0, batch=(2,))
    assert batched.batch_shape == (2,) and len(batched.unbind()) == 2


def test_stack_unbind_take():
    a, b = Primitives.random(k_total=4, k_neg=1, seed=0), Primitives.random(k_total=4, k_neg=1, seed=1)
    s = Primitives.stack([a, b])
    assert s.batch_shape == (2,)
    torch.testing.assert_close(s.unbind()[1].center, b.center)
    assert a.positives.k_total == 3 and a.positives.k_neg == 0
    assert a.negatives.k_total == 1 and a.negatives.k_neg == 0
    assert Primitives.random(k_total=3).negatives is None
    with pytest.raises(ValueError, match="does not match"):
        Primitives.stack([a, Primitives.random(k_total=5, seed=0)])


def test_csg_operators():
    a = Primitives.cuboid([0, 0, 0], [1, 1, 1])
    b = Primitives.cuboid([1, 0, 0], [1, 1, 1])
    n1 = Primitives.cuboid([0, 0, 0.5], [0.2, 0.2, 0.2])
    n2 = Primitives.cuboid([1, 0, 0.5], [0.2, 0.2, 0.2])
    u = a | b
    assert (u.k_total, u.k_neg) == (2, 0)
    d = (u - n1) - n2
    assert (d.k_total, d.k_neg) == (4, 2)
    torch.testing.assert_close(d.center[2:], torch.cat((n1.center, n2.center)))
    with pytest.raises(ValueError, match="one-level form"):
        d | b
    with pytest.raises(ValueError, match="one-level form"):
        b | d
    with pytest.raises(ValueError, match="one-level form"):
        a - (b - n1)
    with pytest.raises(ValueError, match="faces"):
        a | Primitives.random(k_total=1, faces=12)


def test_to_device_and_json_round_trip():
    p = Primitives.random(k_total=5, k_neg=2, faces=12, seed=1)
    q = Primitives.from_dict(p.to_dict())
    assert torch.equal(q.normals, p.normals) and q.k_neg == 2 and q.mode == GENERAL
    assert p.to(torch.float64).center.dtype == torch.float64
    with pytest.raises(ValueError, match="format"):
        Primitives.from_dict({"k_total": 1})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda():
    p = Primitives.random(k_total=4, k_neg=1, seed=0).to("cuda")
    assert p.indicator(torch.rand(8, 3, device="cuda")).is_cuda


# ---- bad input -----------------------------------------------------------------------------------

@pytest.mark.parametrize("kw,match", [
    (dict(k_total=4, k_neg=4), "smaller than k_total"),
    (dict(k_total=4, k_neg=5), "smaller than k_total"),
    (dict(k_total=4, k_neg=-1), "non-negative"),
    (dict(k_total=0, k_neg=0), "an integer in 1..1024"),
    (dict(k_total=4, faces=3), "faces"),
    (dict(k_total=4, faces=8, mode=PARALLELEPIPED), "exactly 6"),
    (dict(k_total=4, mode="sphere"), "mode"),
])
def test_random_bad_counts(kw, match):
    with pytest.raises(ValueError, match=match):
        Primitives.random(**kw)


def test_bad_tensors():
    good = Primitives.random(k_total=2)
    fields = dict(center=good.center, normals=good.normals, offsets=good.offsets, sharpness=good.sharpness)

    def make(**kw):
        return Primitives(**{**fields, **kw})

    with pytest.raises(ValueError, match="NaN"):
        make(center=torch.tensor([[0.0, float("nan"), 0.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN"):
        make(sharpness=torch.tensor([float("inf"), 100.0]))
    with pytest.raises(ValueError, match="floating"):
        make(center=torch.zeros(2, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="shape"):
        make(center=torch.zeros(2, 2))
    with pytest.raises(ValueError, match="match center"):
        make(offsets=torch.full((3, 6), -0.1))
    with pytest.raises(ValueError, match="offsets must be < 0"):
        make(offsets=good.offsets.abs())
    with pytest.raises(ValueError, match="unit"):
        make(normals=2 * good.normals)
    with pytest.raises(ValueError, match="opposites"):
        make(normals=torch.cat((good.normals[:, :3], good.normals[:, :3]), 1))
    with pytest.raises(ValueError, match="torch.Tensor"):
        make(center=[[0, 0, 0], [0, 0, 0]])


def test_bad_flat_and_points():
    with pytest.raises(ValueError, match="length 15, expected"):
        Primitives.from_flat(torch.zeros(15), 1)
    with pytest.raises(ValueError, match="NaN"):
        Primitives.from_flat(torch.full((16,), float("nan")), 1)
    with pytest.raises(ValueError, match="floating"):
        Primitives.from_flat(torch.zeros(16, dtype=torch.int32), 1)
    p = Primitives.random(k_total=2)
    with pytest.raises(ValueError, match="points"):
        p.indicator(torch.tensor([[0.0, float("nan"), 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        p.indicator(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="flat vector"):
        Primitives.cuboid([0, 0, 0], [1, 1, 1], sharpness=400.0).to_flat()
    with pytest.raises(ValueError, match="cuboid size"):
        Primitives.cuboid([0, 0, 0], [1, -1, 1])
    with pytest.raises(ValueError, match="orthonormal"):
        Primitives.cuboid([0, 0, 0], [1, 1, 1], rotation=2 * torch.eye(3))


@pytest.mark.parametrize("sigma", [float("nan"), float("inf"), -75.0, 0.0])
def test_indicator_refuses_a_slope_that_is_not_finite_and_positive(sigma):
    from csglab import csg

    p = Primitives.cuboid([0, 0, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="sigma"):
        csg.occupancy(p, torch.zeros(1, 3), sigma=sigma)


def test_counts_accept_numpy_integers_and_refuse_bools():
    import numpy as np

    p = Primitives.random(np.int64(4), np.int64(1), seed=0)
    assert (p.k_total, p.k_neg) == (4, 1)
    with pytest.raises(ValueError, match="k_neg"):
        Primitives.random(4, True, seed=0)


def test_mixed_dtypes_are_refused_by_the_constructor():
    p = Primitives.cuboid([0, 0, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="share one dtype"):
        p._replace(center=p.center.double())
