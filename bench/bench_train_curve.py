"""Study: network-start quality against training compute (issue 19; paper Fig. FineTune12, Sec.
Implementation Details: 20000 iterations at batch 96 = 1.92 M images).

    # train one shared zoo (csglab.zoonet) per loss reading, float16 snapshots at the given steps
    .venv/bin/python bench/bench_train_curve.py train --reading split --out DIR --steps 2000 \
        --snapshots 30,120,480,2000 [--scenes 2048] [--batch 32] [--minutes M]
    # score every snapshot of every run on the 24 data_samples rooms (+ the shared real frames)
    .venv/bin/python bench/bench_train_curve.py score --runs split=DIR1,joint=DIR2 \
        [--configs 24:8,24:0] [--final-configs 12:4,12:0,24:8,24:0,36:12,36:0] [--seeds 0,1] \
        --out bench/results/train_curve.json
    # the whole study at a small budget (minutes): both readings, 4 rooms
    .venv/bin/python bench/bench_train_curve.py small

Scoring, per frame at the training size (120×160) with the same samples and seeds for every start:
the raw network start (AbsRel, Δ_remove = AbsRel without the negatives − AbsRel, Neg_per_pos, face
labels), the network start after complete 50-, 100- and 200-step polishing schedules, and random
starts after 200 and 1000 steps. Every snapshot is scored for ``--configs``; the last one of each run
also for ``--final-configs`` and every seed. The JSON holds per-frame rows and the summary
(means, paired wins, the log-linear trend of AbsRel against images seen and where it would cross
random + 1000); ``--figure`` draws the curve with the paper's 1.92 M images marked.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from csglab.atomic import write_bytes
from csglab.data import list_samples, load_frame_dir, load_sample, real_rgbd_dir
from csglab.ensemble import Config, parse_configs
from csglab.fit import polish_sets, random_start
from csglab.metrics import absrel
from csglab.negatives import measure
from csglab.net import predict_start
from csglab.render import render
from csglab.sampling import make_samples
from csglab.train import TrainConfig
from csglab.zoonet import load_zoo, train_shared

PAPER_IMAGES = 20000 * 96
NET_STEPS = (50, 100, 200)
RANDOM_STEPS = (200, 1000)


def frames_to_score(rooms: int, size: tuple[int, int], real: bool = True) -> list:
    """The first ``rooms`` data_samples rooms and (when present) the shared real frames, at ``size``."""
    names = [n for n in list_samples() if n.startswith("room_")][:rooms]
    frames = [load_sample(n).resized(*size) for n in names]
    root = real_rgbd_dir() if real else None
    if root is not None:
        dirs = [d for d in sorted(root.iterdir()) if d.is_dir()]
        frames += [load_frame_dir(d, name=d.name).resized(*size) for d in dirs]
    return frames


def _absrel(p, frame, samples) -> float:
    return absrel(frame, render(p, frame.camera, frame.height, frame.width, samples.normalisation))


def score_frame(frame, seed: int, starts: dict[str, object], random_configs: list[Config]) -> list[dict]:
    """Rows for one frame and seed: each network start (key → Primitives) raw and polished, and random
    starts of ``random_configs``."""
    from csglab.metrics import evaluate

    samples = make_samples(frame, n_free=100_000, seed=seed)
    rows = []
    keys = list(starts)
    for key in keys:
        p = starts[key]
        m = measure(p, frame, samples)
        rd = render(p, frame.camera, frame.height, frame.width, samples.normalisation)
        rows.append({"key": key, "start": "network", "steps": 0, "absrel": m["absrel"],
                     "delta_remove": m["delta_remove"], "neg_per_pos": m["neg_per_pos"],
                     "n_face_labels": evaluate(frame, rd)["n_face_labels"]})
    for steps in NET_STEPS:
        fits = polish_sets([starts[k] for k in keys], samples, steps=steps, seed=seed, progress=False)
        rows += [{"key": k, "start": "network", "steps": steps,
                  "absrel": _absrel(f.primitives, frame, samples)} for k, f in zip(keys, fits, strict=True)]
    rnd = [random_start(c.k_total, c.k_neg, c.faces, seed=seed, samples=samples) for c in random_configs]
    for steps in RANDOM_STEPS:
        fits = polish_sets(rnd, samples, steps=steps, seed=seed, progress=False)
        rows += [{"key": f"random/{c.name}", "start": "random", "steps": steps,
                  "absrel": _absrel(f.primitives, frame, samples)}
                 for c, f in zip(random_configs, fits, strict=True)]
    for r in rows:
        r.update(frame=frame.name, seed=seed)
    return rows


def _snapshots(run_dir: Path) -> list[Path]:
    return sorted(run_dir.glob("zoo_step*.pt"))


def score(runs: dict[str, Path], configs: list[Config], final_configs: list[Config], seeds: list[int],
          rooms: int, real: bool = True, progress: bool = True) -> dict:
    from tqdm.auto import tqdm

    zoos = {(name, p): load_zoo(p) for name, d in runs.items() for p in _snapshots(d)}
    if not zoos:
        raise SystemExit("no snapshots (zoo_step*.pt) in " + ", ".join(map(str, runs.values())))
    size = next(iter(zoos.values())).size
    frames = frames_to_score(rooms, size, real)
    last = {name: _snapshots(d)[-1] for name, d in runs.items()}
    meta = {f"{name}@{z.provenance['steps']}/{c.name}": {"run": name, "steps": z.provenance["steps"],
                                                          "images_seen": z.provenance["images_seen"],
                                                          "config": c.name}
            for (name, p), z in zoos.items() for c in (final_configs if p == last[name] else configs)}
    rows = []
    t0 = time.perf_counter()
    todo = [(f, s) for s in seeds for f in frames]
    for frame, seed in tqdm(todo, desc="frames x seeds", disable=not progress):
        starts = {}
        for (name, p), z in zoos.items():
            cs = final_configs if p == last[name] else configs
            if seed != seeds[0] and p != last[name]:
                continue
            for c in cs:
                starts[f"{name}@{z.provenance['steps']}/{c.name}"] = predict_start(z.net(c), frame, size)
        rnd = sorted({c for c in final_configs + configs})
        rows += score_frame(frame, seed, starts, rnd)
    return {"bench": "train_curve", "size": list(size), "frames": [f.name for f in frames], "seeds": seeds,
            "paper_images": PAPER_IMAGES, "runs": {k: str(v) for k, v in runs.items()},
            "provenance": {name: zoos[(name, last[name])].provenance for name in runs},
            "starts": meta, "rows": rows, "seconds": round(time.perf_counter() - t0, 1),
            "summary": summarise(rows, meta)}


def summarise(rows: list[dict], meta: dict) -> dict:
    """Means per start key and step count, paired comparisons against random + 1000, and the trend."""
    import pandas as pd

    df = pd.DataFrame(rows)
    out: dict = {"network": {}, "random": {}}
    rnd = df[df.start == "random"]
    for (key, steps), g in rnd.groupby(["key", "steps"]):
        out["random"].setdefault(key.split("/", 1)[1], {})[str(steps)] = float(g.absrel.mean())
    net = df[df.start == "network"]
    for key, g in net.groupby("key"):
        m = meta[key]
        ref = rnd[(rnd.key == f"random/{m['config']}") & (rnd.steps == 1000)]
        ref = ref.set_index(["frame", "seed"]).absrel
        row = {**m, "n": int(len(g[g.steps == 0]))}
        for steps, h in g.groupby("steps"):
            row[f"absrel_{steps}"] = float(h.absrel.mean())
        raw = g[g.steps == 0]
        if raw.delta_remove.notna().any():
            row.update(delta_remove_mean=float(raw.delta_remove.mean()),
                       delta_remove_positive=float((raw.delta_remove > 0).mean()),
                       neg_per_pos_mean=float(raw.neg_per_pos.mean()))
        row["n_face_labels_mean"] = float(raw.n_face_labels.mean())
        h100 = g[g.steps == 100].set_index(["frame", "seed"]).absrel
        d = (h100 - ref.reindex(h100.index)).dropna()
        row.update(d100_vs_random1000=float(d.mean()), wins100_vs_random1000=int((d < 0).sum()),
                   of=int(len(d)))
        out["network"][key] = row
    out["trend"] = trend(out["network"], out["random"])
    return out


def trend(network: dict, random: dict) -> dict:
    """Per run and configuration: least squares AbsRel(net + 100) = a + b·log10(images seen) over the
    snapshots, and the images where it would reach random + 1000 (None when it does not fall)."""
    out = {}
    groups: dict = {}
    for r in network.values():
        groups.setdefault((r["run"], r["config"]), []).append(r)
    for (run, config), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["images_seen"])
        if len(rs) < 3:
            continue
        x = np.log10([r["images_seen"] for r in rs])
        fit = {}
        for s in NET_STEPS[:2] + (0,):
            y = np.array([r[f"absrel_{s}"] for r in rs])
            b, a = np.polyfit(x, y, 1)
            target = random.get(config, {}).get("1000")
            cross = None if b >= 0 or target is None else float(10 ** ((target - a) / b))
            fit[f"net+{s}"] = {"intercept": float(a), "slope_per_decade": float(b),
                               "images_to_random1000": cross}
        out[f"{run}/{config}"] = fit
    return out


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["summary"]
    configs = sorted({r["config"] for r in s["network"].values()
                      if sum(q["config"] == r["config"] for q in s["network"].values()) > 2})
    fig, axes = plt.subplots(1, len(configs), figsize=(5.5 * len(configs), 4.2), squeeze=False)
    for ax, config in zip(axes[0], configs):
        for run, style in zip(sorted(result["runs"]), ("-", "--")):
            rs = sorted((r for r in s["network"].values() if r["run"] == run and r["config"] == config),
                        key=lambda r: r["images_seen"])
            x = [r["images_seen"] for r in rs]
            for steps, color in zip((0, 100, 200), ("tab:gray", "tab:blue", "tab:green")):
                ax.plot(x, [r[f"absrel_{steps}"] for r in rs], style, marker="o", color=color,
                        label=f"{run}: net + {steps}")
        for steps, color in (("200", "tab:orange"), ("1000", "tab:red")):
            v = s["random"].get(config, {}).get(steps)
            if v is not None:
                ax.axhline(v, color=color, lw=1, ls=":", label=f"random + {steps}")
        ax.axvline(PAPER_IMAGES, color="k", lw=1)
        ax.text(PAPER_IMAGES, ax.get_ylim()[1], " paper: 1.92 M", va="top", fontsize=8)
        ax.set(xscale="log", xlabel="training images seen", ylabel="mean depth AbsRel",
               title=f"({config.replace(':', ', ')})")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _parse_runs(text: str) -> dict[str, Path]:
    out = {}
    for part in text.split(","):
        name, _, d = part.partition("=")
        if not d:
            raise SystemExit(f"--runs takes name=DIR pairs, got {part!r}")
        out[name] = Path(d)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="stage", required=True)
    t = sub.add_parser("train")
    t.add_argument("--reading", default="split")
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--steps", type=int, default=2000)
    t.add_argument("--snapshots", default="30,120,480,2000")
    t.add_argument("--scenes", type=int, default=2048)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--minutes", type=float, default=None)
    t.add_argument("--threads", type=int, default=None)
    s = sub.add_parser("score")
    s.add_argument("--runs", required=True)
    s.add_argument("--configs", default="24:8,24:0")
    s.add_argument("--final-configs", default="12:4,12:0,24:8,24:0,36:12,36:0")
    s.add_argument("--seeds", default="0,1")
    s.add_argument("--rooms", type=int, default=24)
    s.add_argument("--no-real", action="store_true")
    s.add_argument("--out", type=Path, default=None)
    s.add_argument("--figure", type=Path, default=None)
    sub.add_parser("small", help="the whole study at a small budget into a temporary folder")
    a = ap.parse_args(argv)
    if a.stage == "train":
        base = TrainConfig(scenes=a.scenes, batch=a.batch, val_scenes=0, checkpoint_every=100)
        r = train_shared(a.out, base=base, reading=a.reading, steps=a.steps, minutes=a.minutes,
                         snapshots=[int(v) for v in a.snapshots.split(",")], threads=a.threads)
        rate = r.steps_done * a.batch / max(r.seconds, 1e-9)
        print(json.dumps({"stage": "train", "reading": a.reading, "steps": r.steps_done,
                          "seconds": round(r.seconds, 1), "images_per_second": round(rate, 2)}))
        return 0
    if a.stage == "small":
        with tempfile.TemporaryDirectory(prefix="csglab-curve-") as tmp:
            runs = {}
            for reading in ("split", "joint"):
                runs[reading] = Path(tmp) / reading
                train_shared(runs[reading], configs=parse_configs("24:8,24:0"),
                             base=TrainConfig(scenes=64, batch=8, val_scenes=0), reading=reading, steps=16,
                             snapshots=[2, 4, 8, 16], progress=False)
            pair = list(parse_configs("24:8,24:0"))
            res = score(runs, pair, pair, [0], rooms=4, real=False)
        print(json.dumps(res["summary"]))
        return 0
    res = score(_parse_runs(a.runs), list(parse_configs(a.configs)), list(parse_configs(a.final_configs)),
                [int(v) for v in a.seeds.split(",")], a.rooms, real=not a.no_real)
    text = json.dumps(res["summary"])
    print(text)
    if a.out:
        write_bytes(a.out, (json.dumps(res, indent=1) + "\n").encode())
    if a.figure:
        figure(res, a.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
