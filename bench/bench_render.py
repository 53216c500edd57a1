"""Render speed and memory: (36, 12) primitives at 240×320 (target: ≤ 2 s, ≤ 2 GB on a 2-core CPU).

The primitives are a random start placed in a data_samples room (`csglab.fit.random_start` with the
room's samples), so the rays meet a scene-like clutter of boxes. Prints JSON: the median and every
run's seconds, march steps per ray, hit fraction, peak resident memory, threads and load average.

    .venv/bin/python bench/bench_render.py [--runs 5] [--threads N] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys

import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sample", default="room_000")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from csglab.data import load_sample
    from csglab.fit import random_start
    from csglab.render import render
    from csglab.sampling import make_samples

    frame = load_sample(args.sample)
    samples = make_samples(frame, n_free=100_000)
    prims = random_start(36, 12, 6, seed=0, samples=samples).to(args.device)
    def once():
        return render(prims, frame.camera, 240, 320, normalisation=samples.normalisation)

    once()  # warm-up
    runs = [once() for _ in range(args.runs)]
    r = runs[-1]
    out = {
        "bench": "render", "k_total": 36, "k_neg": 12, "faces": 6, "size": [320, 240], "device": args.device,
        "seconds_median": statistics.median(x.seconds for x in runs), "seconds": [x.seconds for x in runs],
        "steps_mean": float(r.steps.mean()), "steps_max": int(r.steps.max()), "hit_fraction": r.hit_fraction,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "threads": torch.get_num_threads(), "loadavg_1min": os.getloadavg()[0],
        "target": {"seconds": 2.0, "peak_gb": 2.0},
    }
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
