"""Tests for csglab.zoonet: the shared zoo's network, its one-file format, training and resume, and its
use as an ensemble's network starts (the shipped pretrained zoo where it is present)."""

from __future__ import annotations

import pytest
import torch

from csglab import data
from csglab.ensemble import Config, make_starts, parse_configs
from csglab.net import predict_start
from csglab.sampling import make_samples
from csglab.train import TrainConfig
from csglab.zoonet import SharedZooNet, load_zoo, pretrained_path, save_zoo, train_shared

H, W = 48, 64
CONFIGS = parse_configs("4:0,4:1")


def _base(**kw) -> TrainConfig:
    d = dict(scenes=4, size=(H, W), batch=2, n_surface=64, n_free=128, pool_surface=256, pool_free=512,
             val_scenes=0, checkpoint_every=2, template_steps=5)
    d.update(kw)
    return TrainConfig(**d)


@pytest.fixture(scope="module")
def run(tmp_path_factory, cache):
    out = tmp_path_factory.mktemp("zoo") / "run"
    return out, train_shared(out, CONFIGS, _base(), "split", steps=3, snapshots=[1, 3], progress=False)


def test_heads_share_encoder_and_trunk_and_predict_their_counts():
    m = SharedZooNet(CONFIGS)
    a, b = (m.nets[c] for c in CONFIGS)
    assert a.encoder is b.encoder and a.decoder is b.decoder and a.head is not b.head
    x = torch.randn(2, 4, H, W)
    flats = m(x)
    for c in CONFIGS:
        assert torch.allclose(flats[c], m.nets[c](x), atol=1e-5)
        p = m.nets[c].predict(x)
        assert (p.k_total, p.k_neg) == (c.k_total, c.k_neg) and p.batch_shape == (2,)


def test_train_snapshots_provenance_and_exact_resume(run, cache):
    out, res = run
    assert res.steps_done == 3
    assert sorted(p.name for p in out.glob("zoo_step*.pt")) == ["zoo_step000001.pt", "zoo_step000003.pt"]
    z = load_zoo(out / "zoo.pt")
    assert z.provenance["steps"] == 3 and z.provenance["images_seen"] == 6
    assert z.provenance["reading"] == "split" and z.size == (H, W) and z.configs == CONFIGS
    # a run stopped after 1 step and resumed ends with the same weights as one that did not stop
    other = out.parent / "resumed"
    train_shared(other, CONFIGS, _base(checkpoint_every=1), "split", steps=1, progress=False)
    again = train_shared(other, CONFIGS, _base(checkpoint_every=1), "split", steps=3, progress=False)
    for k, v in res.model.state_dict().items():
        assert torch.equal(v, again.model.state_dict()[k]), k
    with pytest.raises(ValueError, match="cannot resume"):
        train_shared(other, CONFIGS, _base(checkpoint_every=1), "joint", steps=4, progress=False)


def test_save_load_roundtrip_is_float16_close(tmp_path):
    m = SharedZooNet(CONFIGS).eval()
    path = save_zoo(tmp_path / "z.pt", m, {"steps": 0, "size": [H, W]})
    z = load_zoo(path)
    x = torch.randn(1, 4, H, W)
    with torch.no_grad():
        for c in CONFIGS:
            assert torch.allclose(z.net(c)(x), m.nets[c](x), atol=5e-2)
    assert z.net(Config(12, 4)) is None
    assert z.provenance["versions"]["torch"] == torch.__version__


@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    (b"not a zoo at all", "corrupt or truncated"),
    ("foreign", "is not a csglab shared zoo"),
])
def test_bad_zoo_files_give_one_line_naming_the_file(tmp_path, content, message):
    path = tmp_path / "zoo.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "foreign":
        torch.save({"hello": 1}, path)
    with pytest.raises(ValueError, match=message) as e:
        load_zoo(path)
    assert str(path.name) in str(e.value) and "\n" not in str(e.value)


def test_ensemble_starts_from_a_shared_zoo_file(run):
    out, _ = run
    frame = data.load_sample("room_000").resized(H, W)
    samples = make_samples(frame, n_free=2000)
    starts = make_starts(frame, samples, [*CONFIGS, Config(12, 4)], out / "zoo.pt")
    assert [s.source for s in starts] == ["network", "network", "random"]
    z = load_zoo(out / "zoo.pt")
    want = predict_start(z.net(CONFIGS[1]), frame, (H, W))
    assert torch.allclose(starts[1].primitives.center, want.center)


@pytest.mark.skipif(not pretrained_path().is_file(), reason="no pretrained zoo in this checkout")
def test_pretrained_zoo_holds_the_papers_18_with_provenance():
    from csglab.ensemble import PAPER_ZOO

    z = load_zoo()
    assert set(PAPER_ZOO) <= set(z.configs)
    for key in ("reading", "steps", "images_seen", "train_seconds", "commit", "size"):
        assert key in z.provenance
    assert pretrained_path().stat().st_size < 60e6


def _curve_rows():
    """Score rows of a made-up study: AbsRel(net + 100) = 0.099 − 0.01·log10(images) on two frames, random +
    1000 at 0.05, so the trend must find slope −0.01 per decade and reach 0.05 at 10^4.9 images."""
    import numpy as np

    rows = []
    for frame in ("a", "b"):
        rows.append({"key": "random/24:8", "config": "24:8", "start": "random", "steps": 1000, "absrel": 0.05,
                     "frame": frame, "seed": 0})
        for images in (100, 1000, 10000):
            for steps in (0, 100, 200):
                rows.append({"key": f"split@{images}/24:8", "run": "split", "snapshot": images // 10,
                             "images_seen": images, "config": "24:8", "start": "network", "steps": steps,
                             "absrel": 0.1 - 0.01 * np.log10(images) - 0.001 * steps / 100, "frame": frame,
                             "seed": 0, "delta_remove": 0.001 if steps == 0 else None,
                             "neg_per_pos": 1.5 if steps == 0 else None, "n_face_labels": 40})
    return rows


def test_training_curve_summary_trend_table_and_figure():
    import matplotlib

    matplotlib.use("Agg")
    from csglab.study import summarise_curve, training_curve_figure, trend_table

    s = summarise_curve(_curve_rows())
    row = s["network"]["split@10000/24:8"]
    assert row["absrel_100"] == pytest.approx(0.1 - 0.04 - 0.001)
    want = {"d_mean": pytest.approx(0.1 - 0.04 - 0.001 - 0.05), "wins": 0, "of": 2}
    assert row["vs_random1000_100"] == want
    assert row["delta_remove_positive"] == 1.0 and row["neg_per_pos_mean"] == 1.5
    fit = s["trend"]["split/24:8"]["net+100"]
    assert fit["slope_per_decade"] == pytest.approx(-0.01)
    assert fit["images_to_random1000"] == pytest.approx(10 ** 4.9, rel=1e-6)  # 0.099 − 0.01·x = 0.05
    table = trend_table({"summary": s, "runs": {"split": "x"}})
    assert table.loc[("split", "24:8"), "snapshots"] == 3
    fig = training_curve_figure({"summary": s, "runs": {"split": "x"}})
    assert len(fig.axes) == 1 and fig.axes[0].get_xscale() == "log"


def test_playground_network_start_from_a_shared_zoo_file(run):
    from csglab.playground import Playground, Setting, check_setting, starts

    out, _ = run
    assert starts(out / "zoo.pt") == ("random", "network")
    with pytest.raises(ValueError, match="not in"):
        check_setting(Setting("room_000", 12, 4, start="network"), zoo_dir=out / "zoo.pt")
    pg = Playground(size=(36, 48), n_free=2000, include_real=False, zoo_dir=out / "zoo.pt")
    view = pg.fit(Setting("room_000", 4, 1, 6, 5, 0, start="network"))
    assert view.setting.start == "network" and 0 < view.metrics["absrel"] < 1
