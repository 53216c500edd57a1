"""Tests for csglab.train: training runs, determinism, resume, checkpoints, scene-set caching, the
template start, the command line and bad input (the augmentation is tested in test_augment.py)."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from csglab import synth
from csglab.net import load_checkpoint, predict_start
from csglab.sampling import make_samples
from csglab.scenes import load_scene_set
from csglab.train import TrainConfig, template_start, train

H, W = 48, 64


def test_config_bad_input() -> None:
    with pytest.raises(ValueError, match="at least 32x32"):
        TrainConfig(size=(24, 32))
    with pytest.raises(ValueError, match="k_neg"):
        TrainConfig(k_total=4, k_neg=4)
    with pytest.raises(ValueError, match="batch"):
        TrainConfig(batch=0)
    cfg = TrainConfig(size=(48, 64), steps=3)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def _cfg(**kw) -> TrainConfig:
    base = dict(k_total=4, k_neg=1, scenes=4, size=(H, W), steps=2, batch=2, n_surface=64, n_free=128,
                pool_surface=256, pool_free=512, val_scenes=1, val_every=2, checkpoint_every=100,
                template_steps=10)
    base.update(kw)
    return TrainConfig(**base)


def _weights(model) -> list[torch.Tensor]:
    return [t.detach().clone() for t in model.state_dict().values()]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, cache):
    return train(_cfg(steps=4), tmp_path_factory.mktemp("run") / "a", progress=False)


def test_train_deterministic_resume_and_overwrite(tmp_path, cache, trained) -> None:
    a = trained
    assert a.steps_done == 4 and len(a.history["train"]) == 4 and len(a.history["val"]) == 2
    assert all(np.isfinite(h["loss"]) for h in a.history["train"])
    assert (cache / "train_sets").is_dir()  # the scene set was cached
    # refuses to overwrite without force
    with pytest.raises(ValueError, match="already exists.*force"):
        train(_cfg(steps=4), a.checkpoint.parent, progress=False)
    # 2 steps, then resume to 4: bit-identical to 4 steps in one go (and to a forced rerun)
    train(_cfg(steps=2), tmp_path / "b", progress=False)
    b = train(_cfg(steps=4), tmp_path / "b", resume=True, progress=False)
    assert b.steps_done == 4
    assert all(torch.equal(x, y) for x, y in zip(_weights(a.model), _weights(b.model), strict=True))
    assert [h["loss"] for h in b.history["train"]] == [h["loss"] for h in a.history["train"]]
    # resuming with another data / model config is refused
    with pytest.raises(ValueError, match="config differs in \\['batch'\\]"):
        train(_cfg(steps=6, batch=3), tmp_path / "b", resume=True, progress=False)
    with pytest.raises(ValueError, match="not k_neg=0"):
        train(_cfg(steps=6, k_neg=0), tmp_path / "b", resume=True, progress=False)
    # the checkpoint holds the full config and loads to the same predictions
    model, ckpt = load_checkpoint(a.checkpoint, 4, 1, 6)
    assert TrainConfig.from_dict(ckpt["config"]) == _cfg(steps=4)
    frame = synth.room_scene(0, H, W)  # a data_samples-stream room: never in training
    p0 = predict_start(a.model, frame)
    p1 = predict_start(a.checkpoint, frame)
    assert torch.equal(p0.center, p1.center) and torch.equal(p0.offsets, p1.offsets)
    assert (p1.k_total, p1.k_neg, p1.batch_shape) == (4, 1, ())


def test_scene_set_cache_roundtrip(cache) -> None:
    a = load_scene_set(2, (H, W), pool_surface=64, pool_free=64)
    n = len(list((cache / "train_sets").glob("*.pt")))
    b = load_scene_set(2, (H, W), pool_surface=64, pool_free=64)  # from the cache
    assert len(list((cache / "train_sets").glob("*.pt"))) == n
    assert np.array_equal(a.frames[1].depth, b.frames[1].depth)
    assert torch.equal(a.pools[1].free, b.pools[1].free)
    with pytest.raises(ValueError, match="source"):
        load_scene_set(2, (H, W), source="imagenet", cache=False)


def test_cli_train_and_fit_from_checkpoint(tmp_path, cache, trained, capsys) -> None:
    from csglab.cli import main

    out = tmp_path / "cli_run"
    args = ["train", "--k-total", "4", "--k-neg", "1", "--scenes", "4", "--size", f"{H}x{W}", "--steps", "1",
            "--batch", "2", "--val-scenes", "0", "--out", str(out), "--quiet"]
    assert main(args) == 0
    summary = json.loads((out / "train.json").read_text())
    assert summary["steps"] == 1 and (out / "checkpoint.pt").is_file()
    assert main(args) == 2  # an existing checkpoint without --force
    assert "already exists" in capsys.readouterr().err
    assert main([*args, "--force"]) == 0
    assert main(["train", "--k-total", "4", "--size", "16x16", "--out", str(tmp_path / "x")]) == 2
    assert "at least 32x32" in capsys.readouterr().err
    # fit --checkpoint on a data_samples room (never in training), polishing the network's prediction
    fit = ["fit", "--sample", "room_001", "--size", f"{H}x{W}", "--k-total", "4", "--k-neg", "1",
           "--checkpoint", str(trained.checkpoint), "--steps", "2", "--n-free", "2000",
           "--mesh-resolution", "24", "--quiet", "--out", str(tmp_path / "fit")]
    assert main(fit) == 0
    m = json.loads((tmp_path / "fit" / "metrics.json").read_text())
    assert m["start"] == "network" and m["steps"] == 2
    assert 0 < m["unpolished"]["absrel"] and 0 < m["absrel"]
    fit[fit.index("--k-neg") + 1] = "2"
    assert main(fit) == 2
    assert "(4, 1, 6), not k_neg=2" in capsys.readouterr().err


def test_nyu_mat_source(tmp_path) -> None:
    import h5py

    rng = np.random.default_rng(0)
    path = tmp_path / "nyu.mat"
    with h5py.File(path, "w") as f:  # laid out like nyu_depth_v2_labeled.mat (column-major, 640x480)
        f["images"] = rng.integers(0, 255, (3, 3, 640, 480), dtype=np.uint8)
        f["depths"] = rng.uniform(1, 4, (3, 640, 480)).astype(np.float32)
    tr = load_scene_set(2, (H, W), "train", source="nyu", nyu_mat=str(path), pool_surface=64, pool_free=64,
                        cache=False)
    va = load_scene_set(1, (H, W), "val", source="nyu", nyu_mat=str(path), pool_surface=64, pool_free=64,
                        cache=False)
    assert tr.names == ["nyu_0000", "nyu_0001"] and va.names == ["nyu_0002"]  # held out: the file's last
    assert tr.frames[0].depth.shape == (H, W) and len(tr.pools[1].free) > 0
    with pytest.raises(ValueError, match="has 3 frames, 5 asked"):
        load_scene_set(5, (H, W), source="nyu", nyu_mat=str(path), cache=False)
    with pytest.raises(ValueError, match="needs the path"):
        load_scene_set(2, (H, W), source="nyu", cache=False)


def test_template_start_is_a_descent_fit_and_the_untrained_prediction(cache) -> None:
    from csglab.fit import random_start
    from csglab.losses import loss_terms
    from csglab.net import PrimitiveNet, prepare_input

    cfg = _cfg(template_steps=60, template_rooms=2)
    scenes = load_scene_set(2, cfg.size, "train", progress=False)
    tmpl = template_start(scenes, cfg)
    both = [make_samples(f, n_free=50_000, seed=cfg.seed + 5) for f in scenes.frames]
    samples = both[0]
    rnd = random_start(cfg.k_total, cfg.k_neg, cfg.faces, seed=cfg.seed, samples=samples)

    def loss(p):  # over both template rooms
        return sum(float(loss_terms(p, q.points, q.labels, q.kind)["total"]) for q in both)

    assert loss(tmpl) < 0.75 * loss(rnd)
    model = PrimitiveNet(cfg.k_total, cfg.k_neg).eval()
    model.set_start(tmpl)
    with torch.no_grad():
        model.head.weight.zero_()  # the bias alone: what the network predicts for any image
        pred = model.predict(prepare_input(scenes.frames[1], samples.normalisation))
    for name in ("center", "normals", "offsets", "sharpness"):
        assert torch.allclose(getattr(pred, name), getattr(tmpl, name), atol=1e-4), name
    with pytest.raises(ValueError, match="set_start"):
        model.set_start(random_start(cfg.k_total + 1, cfg.k_neg))
    with pytest.raises(ValueError, match="template_steps"):
        _cfg(template_steps=-1)


# ---- data-parallel training (DDP, 2 CPU processes) -------------------------------------------------

DDP_TIMEOUT = 240  # seconds for both workers, start to end; then they are killed and the test fails


def _ddp_worker(rank: int, port: int, cfg: dict, out: str) -> None:
    """One of 2 ranks, set up as torchrun sets them up. Into ``out``: ``global`` (1 step, global-batch
    BatchNorm), ``resumed`` (a copy of it resumed to 3 steps) and ``fresh3`` (3 steps in one go), and
    ``local`` (1 step with each rank's own BatchNorm statistics, what plain DDP would do)."""
    import shutil
    from pathlib import Path

    import torch.distributed as dist

    import csglab.train as tr

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE="2", MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    config = TrainConfig.from_dict(cfg)
    with tr.distributed("cpu") as (r, world):
        assert (r, world) == (rank, 2)
        tr.train(config, Path(out, "global"), progress=False, device="cpu")
        if rank == 0:
            shutil.copytree(Path(out, "global"), Path(out, "resumed"))
        dist.barrier()
        tr.train(replace(config, steps=3), Path(out, "resumed"), resume=True, progress=False, device="cpu")
        tr.train(replace(config, steps=3), Path(out, "fresh3"), progress=False, device="cpu")
        tr.global_batchnorm = lambda model, group: None
        tr.train(config, Path(out, "local"), progress=False, device="cpu")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_ddp(cfg: TrainConfig, out) -> None:
    """The 2 workers, spawned; killed (and the test failed) past DDP_TIMEOUT."""
    import time

    import torch.multiprocessing as mp

    ctx = mp.start_processes(_ddp_worker, args=(_free_port(), cfg.to_dict(), str(out)), nprocs=2, join=False,
                             daemon=True, start_method="spawn")
    deadline = time.monotonic() + DDP_TIMEOUT
    try:
        while not ctx.join(timeout=1):  # raises when a worker fails (and ends the other)
            assert time.monotonic() < deadline, f"the DDP workers did not finish in {DDP_TIMEOUT} s"
    finally:
        for p in ctx.processes:
            if p.is_alive():
                p.kill()
                p.join()


def _payload(path) -> dict:
    return torch.load(path / "checkpoint.pt", weights_only=True)


def _max_diffs(a: dict, b: dict) -> dict[str, float]:
    """Max |Δ| between two checkpoints: weights, BatchNorm running statistics, AdamW's first moment
    exp_avg = (1 − β1)·gradient after one step, and its largest |exp_avg| (the gradient's scale)."""
    sa, sb = a["state_dict"], b["state_dict"]
    ma, mb = a["optimizer"]["state"], b["optimizer"]["state"]

    def diff(keys) -> float:
        return max(float((sa[k].float() - sb[k].float()).abs().max()) for k in keys)

    stats = ("running_mean", "running_var", "num_batches_tracked")
    return {"weights": diff(k for k in sa if not k.endswith(stats)),
            "bn_stats": diff(k for k in sa if k.endswith(stats[:2])),
            "grad": max(float((ma[i]["exp_avg"] - mb[i]["exp_avg"]).abs().max()) for i in ma),
            "grad_scale": max(float(m["exp_avg"].abs().max()) for m in mb.values())}


def test_ddp_step_equals_single_process_step(tmp_path, cache) -> None:
    """2 CPU ranks (gloo) on a global batch of 5 (shares of 2 and 3) against one process on the same
    batch, one step: the gradients (AdamW's first moment), BatchNorm running statistics and recorded
    loss agree to float precision, the weights to a small part of one step (Adam's g / (|g| + ε),
    ε = 1e-8, magnifies float noise of near-zero gradients by up to lr / ε); only rank 0 wrote. With
    each rank's own BatchNorm statistics both are off by far more, so the test sees what global
    statistics change. Resuming under DDP continues bit-for-bit (rank 0 reads and sends the checkpoint)."""
    cfg = _cfg(steps=1, batch=5, amp=False, val_scenes=0)
    single = train(cfg, tmp_path / "single", progress=False, device="cpu")
    _run_ddp(cfg, tmp_path / "ddp")
    s1 = _payload(tmp_path / "single")
    g1, local, resumed, fresh = (_payload(tmp_path / "ddp" / n)
                                 for n in ("global", "local", "resumed", "fresh3"))
    assert sorted(p.name for p in (tmp_path / "ddp" / "global").iterdir()) == ["checkpoint.pt"]
    d, dl = _max_diffs(g1, s1), _max_diffs(local, s1)
    print(f"\nDDP vs one process, 1 step: {d}\nper-rank BatchNorm statistics instead: {dl}")
    assert d["grad"] < 1e-5 * d["grad_scale"] and d["bn_stats"] < 1e-5, d
    assert d["weights"] < 0.1 * cfg.lr, d
    assert abs(g1["history"]["train"][0]["loss"] - single.history["train"][0]["loss"]) < 1e-6
    assert dl["grad"] > 100 * d["grad"] and dl["bn_stats"] > 100 * d["bn_stats"] and dl["weights"] > cfg.lr
    assert resumed["step"] == fresh["step"] == 3
    assert all(torch.equal(v, fresh["state_dict"][k]) for k, v in resumed["state_dict"].items())


@pytest.mark.parametrize("lr", [float("inf"), float("nan"), -1e-3, 0.0])
def test_config_refuses_a_learning_rate_that_is_not_finite_and_positive(lr) -> None:
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        TrainConfig(lr=lr)


def test_non_finite_weights_are_never_saved(tmp_path) -> None:
    from csglab.net import PrimitiveNet, save_checkpoint

    model = PrimitiveNet(4, 1)
    with torch.no_grad():
        model.head.weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match="no longer finite"):
        save_checkpoint(tmp_path / "c.pt", model)
    assert not list(tmp_path.iterdir())


def test_config_refuses_more_scenes_than_fit() -> None:
    with pytest.raises(ValueError, match="scenes must be at most 200,000"):
        TrainConfig(scenes=10 ** 9)
