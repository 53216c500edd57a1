"""`csglab.metrics.score` speed: (36, 12) primitives on a 240×320 frame (issue target ≤ 1.0 s), Kluger's
occlusion-aware distance (the default) beside the ray variant measured in the same run, and beside the
metrics' numpy / torch path (what runs without the C kernels of `csglab._cmetrics`; the renderer keeps
its own kernel), with the time per phase (render, the OA mesh and d_near, Kluger's occluded distance,
Neg_per_pos).

The primitives are a random start polished for ``--steps`` steps on a data_samples room. Prints one JSON
line: medians of ``--runs`` interleaved runs of each C-path mode (``--fallback-runs`` of the numpy path),
their ratios, the per-phase medians of the Kluger runs, the load average before and after.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python bench/bench_score.py [--runs 5] [--steps 200] [--threads N]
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
    ap.add_argument("--fallback-runs", type=int, default=3)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--sample", default="room_000")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from csglab import _cmetrics, metrics, oa
    from csglab.data import load_sample
    from csglab.fit import polish, random_start
    from csglab.sampling import make_samples

    frame = load_sample(args.sample)
    if (frame.height, frame.width) != (240, 320):
        frame = frame.resized(240, 320)
    samples = make_samples(frame, n_free=100_000)
    prims = polish(random_start(36, 12, 6, seed=0, samples=samples), samples, steps=args.steps,
                   progress=False).primitives.detach()
    norm = samples.normalisation
    load_before = os.getloadavg()[0]

    phases: dict[str, list[float]] = {}
    record = [False]

    def timed(name, fn):
        def wrapper(*a, **kw):
            t = time.perf_counter()
            out = fn(*a, **kw)
            if record[0]:
                phases.setdefault(name, []).append(time.perf_counter() - t)
            return out
        return wrapper

    # Per-phase timing by wrapping the module's own functions (the values are unchanged).
    for module, name, attr in ((metrics, "render", "render"), (oa, "oa_mesh_and_near", "_surface_and_near"),
                               (oa, "oa_kluger", "_kluger_oa"), (metrics, "neg_per_pos", "neg_per_pos")):
        setattr(module, attr, timed(name, getattr(module, attr)))

    def run(mode: str) -> float:
        record[0] = mode == "kluger"
        t = time.perf_counter()
        m, _ = metrics.score(prims, frame, norm, oa_mode=mode)
        seconds = time.perf_counter() - t
        values[mode] = {k: m[k] for k in ("auc_10", "auc_5", "oa_mean", "absrel", "neg_per_pos")}
        record[0] = False
        return seconds

    values: dict[str, dict] = {}
    run("kluger")  # warm-up (kernel builds, caches)
    seconds: dict[str, list[float]] = {"kluger": [], "ray": [], "kluger_fallback": []}
    for _ in range(args.runs):
        for mode in ("ray", "kluger"):
            seconds[mode].append(run(mode))
    c_load = _cmetrics.load
    _cmetrics.load = lambda: None  # the metrics' numpy / torch path
    try:
        for _ in range(args.fallback_runs):
            t = time.perf_counter()
            m, _ = metrics.score(prims, frame, norm)
            seconds["kluger_fallback"].append(time.perf_counter() - t)
        values["kluger_fallback"] = {k: m[k] for k in ("auc_10", "auc_5", "oa_mean", "absrel", "neg_per_pos")}
    finally:
        _cmetrics.load = c_load
    med = {k: statistics.median(v) if v else None for k, v in seconds.items()}
    phase = {k: statistics.median(v) for k, v in phases.items()}
    phase["rest"] = med["kluger"] - sum(phase.values())
    out = {
        "bench": "score", "k_total": 36, "k_neg": 12, "size": [240, 320], "polish_steps": args.steps,
        "seconds_median": med["kluger"], "seconds_median_ray": med["ray"],
        "seconds_median_fallback": med["kluger_fallback"], "kluger_over_ray": med["kluger"] / med["ray"],
        "fallback_over_kluger": med["kluger_fallback"] / med["kluger"] if med["kluger_fallback"] else None,
        "seconds": seconds, "phase_median": phase, "values": values, "threads": torch.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "loadavg_1min": [load_before, os.getloadavg()[0]], "target": {"seconds": 1.0},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
