"""Render speed: (36, 12) primitives, 6 faces, at 240×320 by the C tracer and the torch tracer
(target: the default path ≤ 0.5 s on a 2-core CPU).

The primitives are a random start placed in a data_samples room (`csglab.fit.random_start` with the
room's samples), so the rays meet a scene-like clutter of boxes. Both tracers run in the same process
(the torch one by hiding the kernel: `csglab._ctrace.load` → None), after one warm-up each. Prints
one JSON line: per path the median and every run's seconds, their ratio, how far the two renderings
differ, march steps per ray, hit fraction, peak resident memory, threads and the 1-minute load average
before and after (the machine may be shared).

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python bench/bench_render.py [--runs 5] [--threads N] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
from unittest import mock

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sample", default="room_000")
    args = ap.parse_args(argv)
    if args.runs < 1:
        raise ValueError(f"--runs must be ≥ 1, got {args.runs}")
    if args.threads:
        torch.set_num_threads(args.threads)
    from csglab import _ctrace
    from csglab.data import load_sample
    from csglab.fit import random_start
    from csglab.render import render
    from csglab.sampling import make_samples

    load_before = os.getloadavg()[0]
    frame = load_sample(args.sample)
    samples = make_samples(frame, n_free=100_000)
    prims = random_start(36, 12, 6, seed=0, samples=samples).to(args.device)

    def runs() -> list:
        render(prims, frame.camera, 240, 320, normalisation=samples.normalisation)  # warm-up
        return [render(prims, frame.camera, 240, 320, normalisation=samples.normalisation)
                for _ in range(args.runs)]

    has_c = args.device == "cpu" and _ctrace.load() is not None
    c = runs() if has_c else None
    with mock.patch.object(_ctrace, "load", lambda: None):
        ref = runs()

    def summary(rs: list) -> dict:
        return {"seconds_median": statistics.median(x.seconds for x in rs),
                "seconds": [x.seconds for x in rs]}

    r = ref[-1]
    out = {"bench": "render", "k_total": 36, "k_neg": 12, "faces": 6, "size": [240, 320],
           "device": args.device, "c": summary(c) if c else None, "torch": summary(ref)}
    if c:
        a, both = c[-1], c[-1].mask & r.mask
        out["torch_over_c"] = out["torch"]["seconds_median"] / out["c"]["seconds_median"]
        out["agreement"] = {
            "mask_differs": float((a.mask != r.mask).mean()),
            "depth_max_abs_m": float(np.abs(a.depth - r.depth)[both].max()),
            "steps_differ": float((a.steps != r.steps).mean()),
            "faces_differ": float((a.faces != r.faces).any(-1)[both].mean()),
            "normals_max_abs": float(np.abs(a.normals - r.normals)[both].max()),
        }
    out.update({"steps_mean": float(r.steps.mean()), "steps_max": int(r.steps.max()),
                "hit_fraction": r.hit_fraction,
                "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
                "threads": torch.get_num_threads(), "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                "loadavg_1min": [load_before, os.getloadavg()[0]], "target_seconds": 0.5})
    json.dump(out, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
