"""Tests for csglab.net: architecture, input preparation, checkpoints and their bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from csglab.data import NYU_CAMERA, RGBDFrame
from csglab.net import (
    CHECKPOINT_VERSION,
    INVALID_DEPTH,
    PrimitiveNet,
    load_checkpoint,
    pick_device,
    prepare_input,
    save_checkpoint,
)
from csglab.primitives import layout_size
from csglab.sampling import make_samples


def _frame(h: int = 48, w: int = 64) -> RGBDFrame:
    rng = np.random.default_rng(0)
    depth = (2.0 + rng.random((h, w))).astype(np.float32)
    depth[:3, :3] = 0.0
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return RGBDFrame(rgb, depth, depth > 0, NYU_CAMERA.scaled(h, w))


@pytest.fixture(scope="module")
def net() -> PrimitiveNet:
    return PrimitiveNet(12, 4, seed=0).eval()


def test_architecture_matches_paper(net: PrimitiveNet) -> None:
    assert net.encoder.conv1.in_channels == 4
    lin = [m for m in net.decoder if isinstance(m, nn.Linear)]
    assert [m.out_features for m in lin] == [1048, 1048, 2048]
    assert sum(isinstance(m, nn.LeakyReLU) for m in net.decoder) == 3
    assert net.head.out_features == 12 * layout_size(6, "parallelepiped")
    # the depth filters start as the mean of the RGB filters
    w = net.encoder.conv1.weight
    assert torch.allclose(w[:, 3], w[:, :3].mean(1))


def test_prediction_is_valid_spread_in_unit_cube(net: PrimitiveNet) -> None:
    x = torch.randn(2, 4, 64, 96)
    with torch.no_grad():
        p = net.predict(x)
    assert (p.k_total, p.k_neg, p.faces, p.batch_shape) == (12, 4, 6, (2,))
    assert bool((p.center.abs() < 0.5).all()) and bool((p.offsets < 0).all())
    assert float(p.center.std(dim=-2).min()) > 0.1  # a spread, not all in one place
    # different inputs give (slightly) different predictions: the head is not dead
    assert not torch.equal(p.center[0], p.center[1])


def test_general_faces_and_autocast_output_float32() -> None:
    m = PrimitiveNet(4, 1, faces=12, seed=1).eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        flat = m(torch.randn(1, 4, 32, 32))
    assert flat.dtype == torch.float32 and flat.shape == (1, 4 * (3 * 12 + 4))
    p = m.decode(flat)
    assert p.mode == "general" and p.faces == 12


def test_same_seed_same_weights_and_determinism() -> None:
    a, b = PrimitiveNet(3, 0, seed=5), PrimitiveNet(3, 0, seed=5)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(),
                                                  strict=True))
    c = PrimitiveNet(3, 0, seed=6)
    assert not torch.equal(a.head.bias, c.head.bias)


def test_prepare_input_channels() -> None:
    f = _frame()
    s = make_samples(f, n_free=100)
    x = prepare_input(f, s.normalisation)
    assert x.shape == (4, 48, 64) and x.dtype == torch.float32
    d = x[3]
    assert float(d[0, 0]) == INVALID_DEPTH
    valid = torch.from_numpy(f.valid)
    assert float(d[valid].min()) >= -1.0 - 1e-5 and float(d[valid].max()) <= 1.0 + 1e-5
    # RGB: ImageNet-normalised
    r = (f.rgb[5, 7, 0] / 255.0 - 0.485) / 0.229
    assert abs(float(x[0, 5, 7]) - r) < 1e-5


@pytest.mark.parametrize("hw", [(16, 64), (48, 31)])
def test_too_small_frame_is_a_clear_error(net: PrimitiveNet, hw: tuple[int, int]) -> None:
    f = _frame(*hw)
    with pytest.raises(ValueError, match="at least 32x32"):
        prepare_input(f, make_samples(f, n_free=10).normalisation)
    with pytest.raises(ValueError, match="at least 32x32"):
        net(torch.zeros(1, 4, *hw))
    with pytest.raises(ValueError, match=r"\(B, 4, H, W\)"):
        net(torch.zeros(1, 3, 64, 64))


def test_checkpoint_roundtrip_bit_identical(tmp_path, net: PrimitiveNet) -> None:
    x = torch.randn(2, 4, 48, 64)
    with torch.no_grad():
        before = net(x)
    path = save_checkpoint(tmp_path / "m.pt", net, {"size": [48, 64]}, step=7)
    loaded, ckpt = load_checkpoint(path, k_total=12, k_neg=4, faces=6)
    with torch.no_grad():
        after = loaded(x)
    assert torch.equal(before, after)
    assert ckpt["config"] == {"size": [48, 64]} and ckpt["step"] == 7
    assert ckpt["format_version"] == CHECKPOINT_VERSION
    assert set(ckpt["versions"]) >= {"csglab", "torch", "torchvision"}
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temporary file


def test_checkpoint_refuses_overwrite(tmp_path, net: PrimitiveNet) -> None:
    path = save_checkpoint(tmp_path / "m.pt", net)
    with pytest.raises(ValueError, match="already exists.*force"):
        save_checkpoint(path, net)
    save_checkpoint(path, net, force=True)


def test_checkpoint_bad_input(tmp_path, net: PrimitiveNet) -> None:
    path = save_checkpoint(tmp_path / "m.pt", net)
    with pytest.raises(ValueError, match=r"\(k_total, k_neg, faces\) = \(12, 4, 6\), not k_neg=0"):
        load_checkpoint(path, k_total=12, k_neg=0)
    with pytest.raises(ValueError, match="not faces=12"):
        load_checkpoint(path, faces=12)
    data = path.read_bytes()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_checkpoint(trunc)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt or truncated"):
        load_checkpoint(junk)
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["format_version"] = CHECKPOINT_VERSION + 1
    torch.save(ckpt, tmp_path / "future.pt")
    with pytest.raises(ValueError, match="format version"):
        load_checkpoint(tmp_path / "future.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a csglab checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


BAD_DEVICES = [("gpu3", "is not a torch device"), ("meta", "runs on cpu or cuda")] + (
    [] if torch.cuda.is_available() else [("cuda", "no such CUDA GPU"), ("cuda:1", "no such CUDA GPU")])


@pytest.mark.parametrize("device, message", BAD_DEVICES)
def test_pick_device_refuses_what_this_machine_lacks(device, message):
    with pytest.raises(ValueError, match=message):
        pick_device(device)
    assert pick_device("cpu").type == "cpu"
