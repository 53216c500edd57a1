"""Benchmark / study: face counts and the K− ≈ K_total/3 ratio over the data_samples rooms (paper supp.
Sec. "Face counts", "Optimal Ratio of Negative Primitives", Tables nyu_full, laion_6_full, laion_12_full).

    .venv/bin/python bench/bench_faces.py [--size 120x160] [--steps 100] [--n-free 50000] [--seed 0]
        [--k-totals 12,24,36] [--faces12 12,24] [--rooms 24] [--real] [--log runs/bench_faces.jsonl]
        [--jobs 1] [--report]

For every room (frame-major, so the finished frames have every configuration) and every configuration
— K− = 0, 4, …, K_total − 4 at each K_total with 6 faces, and the same with 12 faces at the K_totals of
``--faces12`` — `csglab.faces.sweep` fits one random start with ``--steps`` steps of `csglab.fit.polish`
(default losses; the same samples and seeds for every configuration), renders it and appends one JSON
line to ``--log`` (its `csglab.faces.face_table` row and the settings). A rerun skips what the log already
holds, so an interrupted run resumes. ``--jobs N`` runs N frames at once (one torch thread each).
``--report`` only reads the log.

Prints one JSON object over the frames that have every configuration: labels ≤ bound for every fit, the
mean label count per configuration and whether it rises with K− at each K_total, the AbsRel- and
SegAcc-optimal K−/K_total per K_total beside the paper's 1/3, and 6 vs 12 faces at equal (K_total, K−).
The paper's protocol for a random start is 1000 steps (about 25 s a fit here, 4 h for the 648 fits); the
defaults, 100 steps and 50000 free-space samples, ran the 648 fits in 30 minutes (2.8 s a fit) on the shared
2-core machine, `--jobs 1`.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from csglab import faces
from csglab.data import list_samples, load_real_frame, load_sample, parse_size
from csglab.ensemble import Config
from csglab.losses import LossWeights


def _configs(k_totals: list[int], faces12: list[int]) -> list[Config]:
    return [*faces.sweep_configs(k_totals), *faces.sweep_configs(faces12, faces=12)]


def _frames(rooms: int, real: bool) -> list[str]:
    names = [n for n in list_samples() if n.startswith("room_")][:rooms]
    return names + (["real:nyu_test_0000"] if real and load_real_frame() is not None else [])


def _load(name: str, size: tuple[int, int]):
    f = load_real_frame(name.split(":", 1)[1]) if name.startswith("real:") else load_sample(name)
    return f.resized(*size)


def _settings(args: argparse.Namespace) -> dict:
    return {"size": list(args.size), "steps": args.steps, "n_free": args.n_free, "seed": args.seed}


def _done(log: Path, settings: dict) -> set[tuple[str, str]]:
    if not log.is_file():
        return set()
    out = set()
    for line in log.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:  # a line cut by an interruption
            continue
        if all(r.get(k) == v for k, v in settings.items()):
            out.add((r["frame"], r["config"]))
    return out


def _run_frame(name: str, configs: list[Config], args: argparse.Namespace) -> int:
    """Fit the configurations of one frame that the log lacks; append one line per fit."""
    torch.set_num_threads(1)
    settings = _settings(args)
    todo = [c for c in configs if (name, c.name) not in _done(args.log, settings)]
    if not todo:
        return 0
    frame = _load(name, args.size)
    weights = asdict(LossWeights())
    for c in todo:
        t = time.perf_counter()
        row = faces.sweep([frame], [c], steps=args.steps, seed=args.seed, n_free=args.n_free).table.iloc[0]
        rec = {**{k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}, "frame": name,
               **settings, "wall_seconds": time.perf_counter() - t, "weights": weights}
        rec = {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in rec.items()}
        with open(args.log, "a") as fh:  # one short line per write: appends do not interleave
            fh.write(json.dumps(rec) + "\n")
    return len(todo)


def _report(args: argparse.Namespace, configs: list[Config], seconds: float) -> dict:
    settings = _settings(args)
    lines = args.log.read_text().splitlines() if args.log.is_file() else []
    rows = [json.loads(x) for x in lines if x.strip()]
    t = pd.DataFrame([r for r in rows if all(r.get(k) == v for k, v in settings.items())])
    names = {c.name for c in configs}
    if t.empty:
        return {"bench": "faces", "frames_complete": 0, **settings}
    t = t[t.config.isin(names)].drop_duplicates(["frame", "config"])
    complete = [f for f, g in t.groupby("frame") if set(g.config) == names]
    t = t[t.frame.isin(complete)].astype({"seg_acc": float})
    out: dict = {"bench": "faces", **settings, "frames_complete": len(complete), "configs": len(configs),
                 "fits": int(len(t)), "run_seconds": round(seconds, 1)}
    if not complete:
        return out
    s = faces.summary(t)
    out["labels_within_bound_every_fit"] = bool((t.n_face_labels <= t.face_label_bound).all())
    out["mean_labels"] = {f"{r.k_total}:{r.k_neg}:{r.faces}": round(float(r.n_face_labels), 1)
                          for r in s.itertuples()}
    rising = {}
    for (k, f), g in s.groupby(["k_total", "faces"]):
        v = g.sort_values("k_neg").n_face_labels.to_numpy()
        rising[f"{k}:{f}f"] = {"strictly_rising": bool(np.all(np.diff(v) > 0)),
                              "spearman": round(float(pd.Series(v).corr(pd.Series(np.arange(len(v))),
                                                                         method="spearman")), 3)}
    out["labels_rise_with_k_neg"] = rising
    out["optimum"] = json.loads(faces.optimum(t).to_json(orient="records"))
    wins = {}
    for k in sorted(t[t.faces == 6].k_total.unique()):
        a = t[(t.faces == 6) & (t.k_total == k)].pivot(index="frame", columns="k_neg", values="absrel")
        third = int(round(k / 3 / 4)) * 4  # the grid point nearest K_total/3
        if third in a and third != 0:
            wins[f"{k}:{third} beats {k}:0"] = round(float((a[third] < a[0]).mean()), 3)
    out["share_of_frames_third_beats_positives_only"] = wins
    if (t.faces == 12).any():
        cmp = faces.compare_faces(t)
        out["faces_6_vs_12"] = json.loads(cmp[cmp.k_neg == -1].round(5).to_json(orient="records"))
        out["faces_6_vs_12_per_config"] = json.loads(cmp[cmp.k_neg >= 0].round(5).to_json(orient="records"))
        out["paper_6_vs_12"] = {"laion_r2s_absrel_6": 0.0193, "laion_r2s_absrel_12": 0.0178}
    out["mean_fit_seconds"] = round(float(t.wall_seconds.mean()), 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=parse_size, default=(120, 160), help="HxW, height first")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--n-free", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k-totals", default="12,24,36")
    ap.add_argument("--faces12", default="12,24", help="K_totals also fitted with 12 faces ('' for none)")
    ap.add_argument("--rooms", type=int, default=24)
    ap.add_argument("--real", action="store_true", help="also the real frame, if present")
    ap.add_argument("--log", type=Path, default=Path("runs/bench_faces.jsonl"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--report", action="store_true", help="only summarise the log")
    args = ap.parse_args()
    ints = [[int(x) for x in s.split(",") if x.strip()] for s in (args.k_totals, args.faces12)]
    configs = _configs(*ints)
    args.log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if not args.report:
        names = _frames(args.rooms, args.real)
        if args.jobs <= 1:
            for n in names:
                _run_frame(n, configs, args)
        else:
            from concurrent.futures import ProcessPoolExecutor

            os.environ["OMP_NUM_THREADS"] = "1"
            with ProcessPoolExecutor(args.jobs) as pool:
                list(pool.map(_run_frame, names, [configs] * len(names), [args] * len(names)))
    print(json.dumps(_report(args, configs, time.perf_counter() - t0)))


if __name__ == "__main__":
    main()
