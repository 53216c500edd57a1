"""`csglab.metrics.score` speed: (36, 12) primitives on a 240×320 frame (issue target ≤ 1.0 s), Kluger's
occlusion-aware distance (the default) beside the ray variant measured in the same run, with the time
per phase (render, the OA mesh and d_near, Kluger's occluded distance).

The primitives are a random start polished for ``--steps`` steps on a data_samples room. Prints one JSON
line: medians of ``--runs`` interleaved runs of each mode, their ratio, the per-phase medians.

    .venv/bin/python bench/bench_score.py [--runs 5] [--steps 200] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--sample", default="room_000")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from csglab import metrics
    from csglab.data import load_sample
    from csglab.fit import polish, random_start
    from csglab.sampling import make_samples

    frame = load_sample(args.sample)
    if (frame.height, frame.width) != (240, 320):
        frame = frame.resized(320, 240)
    samples = make_samples(frame, n_free=100_000)
    prims = polish(random_start(36, 12, 6, seed=0, samples=samples), samples, steps=args.steps,
                   progress=False).primitives.detach()
    norm = samples.normalisation

    phases: dict[str, list[float]] = {}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t = time.perf_counter()
            out = fn(*a, **kw)
            phases.setdefault(name, []).append(time.perf_counter() - t)
            return out
        return wrapper

    # Per-phase timing by wrapping the module's own functions (the values are unchanged).
    metrics._surface_and_near = timed("oa_mesh_and_near", metrics._surface_and_near)
    metrics._kluger_occluded = timed("oa_kluger_occluded", metrics._kluger_occluded)
    metrics.render = timed("render", metrics.render)

    seconds: dict[str, list[float]] = {"kluger": [], "ray": []}
    values = {}
    metrics.score(prims, frame, norm)  # warm-up
    phases.clear()
    for _ in range(args.runs):
        for mode in ("ray", "kluger"):
            t = time.perf_counter()
            m, _ = metrics.score(prims, frame, norm, oa_mode=mode)
            seconds[mode].append(time.perf_counter() - t)
            values[mode] = {k: m[k] for k in ("auc_10", "oa_mean", "absrel")}
    med = {k: statistics.median(v) for k, v in seconds.items()}
    out = {
        "bench": "score", "k_total": 36, "k_neg": 12, "size": [320, 240], "polish_steps": args.steps,
        "seconds_median": med["kluger"], "seconds_median_ray": med["ray"],
        "kluger_over_ray": med["kluger"] / med["ray"], "seconds": seconds,
        "phase_median": {k: statistics.median(v) for k, v in phases.items()},
        "values": values, "threads": torch.get_num_threads(), "loadavg_1min": os.getloadavg()[0],
        "target": {"seconds": 1.0},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
