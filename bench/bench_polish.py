"""Benchmark: `csglab.fit.polish` against the straightforward autograd reference, same run.

    .venv/bin/python bench/bench_polish.py [--runs 3] [--steps 200] [--ref-steps 5] [--threads N]

Workload (issue 4): (K_total, K−) = (36, 12), 6 faces, 200 steps, on the samples of one 240×320
frame (data_samples room_000): 2·76,800 surface samples + 1M free-space samples kept after the
frustum test (make_samples draws until about 1M remain), 10% per step. The reference
(`csglab.scratch.reference_polish`) costs the same every step, so it is timed over ``--ref-steps`` steps
and scaled to ``--steps``. Memory: peak RSS growth (getrusage ru_maxrss) over the fast runs.
Prints one JSON object; times are medians over ``--runs``.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time

import torch

from csglab import _cscan
from csglab.data import load_sample
from csglab.fit import polish, random_start
from csglab.sampling import make_samples
from csglab.scratch import reference_polish


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--ref-steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--sample", default="room_000")
    ap.add_argument("--free", type=int, default=1_000_000, help="free-space samples kept")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    frame = load_sample(args.sample)
    probe = make_samples(frame, n_free=100_000)
    keep = max(probe.counts()["free"], 1) / 100_000
    samples = make_samples(frame, n_free=int(args.free / keep))
    prims = random_start(36, 12, 6, seed=0, samples=samples)
    _cscan.load()  # build / load the kernel outside the timings
    polish(prims, samples, steps=2, progress=False)  # warm-up

    rss0 = _rss_mb()
    fast = []
    for run in range(args.runs):
        t = time.perf_counter()
        res = polish(prims, samples, steps=args.steps, seed=run, progress=False)
        fast.append(time.perf_counter() - t)
    rss_fast = _rss_mb() - rss0

    pts, lab, kind = samples.points, samples.labels, samples.kind
    ref = []
    for run in range(args.runs):
        t = time.perf_counter()
        reference_polish(prims, pts, lab, kind, steps=args.ref_steps, seed=run)
        ref.append((time.perf_counter() - t) / args.ref_steps * args.steps)

    out = {
        "benchmark": "polish (36, 12), 6 faces",
        "frame": f"{args.sample} {frame.height}x{frame.width}",
        "samples": len(samples), "samples_per_step": round(0.1 * len(samples)),
        "counts": samples.counts(), "steps": args.steps, "runs": args.runs,
        "threads": torch.get_num_threads(), "c_kernel": _cscan.load() is not None,
        "fast_seconds_median": round(statistics.median(fast), 3), "fast_seconds": [round(x, 3) for x in fast],
        "reference_seconds_median": round(statistics.median(ref), 2),
        "reference_seconds": [round(x, 2) for x in ref],
        "reference_timed_steps": args.ref_steps,
        "speedup": round(statistics.median(ref) / statistics.median(fast), 1),
        "peak_rss_growth_mb_fast": round(rss_fast, 1),
        "peak_rss_mb_total": round(_rss_mb(), 1),
        "final_total_loss": float(res.history["total"][-1]),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
