"""Gross slow-down check (issue 15): the fast paths' costs as ratios to a reference computation timed
in the same run, against the ratios committed in bench/results/regression_reference.json.

Each workload is small (a 120×160 room frame, one torch thread) and is timed interleaved with the
*unit*: one dense evaluation of the loss reference `csglab.scratch.reference_terms` on fixed points
(plain torch, no C kernel). A shared or slower machine slows both alike, so the ratio
``workload / unit`` moves little; a bad change to a fast path moves it many-fold. Workloads:

* ``polish``: 40 `csglab.fit.polish` steps of (12, 4) on the frame's samples;
* ``render``: `csglab.render.render` of the polished (12, 4) at 120×160;
* ``score``: `csglab.metrics.score` (every metric) of the same.

Prints one JSON line: each workload's median seconds, the unit's, their ratio and the committed one.
``--check`` exits 1 when a ratio exceeds ``--factor`` (5) times its committed value (only against a
reference recorded with the same C-kernel availability); ``--write`` records the measured ratios as
the new reference (atomically). `make test` runs ``--check`` (tests/test_speed.py).

    .venv/bin/python bench/bench_regression.py [--runs 5] [--check] [--factor 5] [--write]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import torch  # noqa: E402

from csglab import _cscan  # noqa: E402
from csglab.atomic import write_bytes  # noqa: E402
from csglab.data import load_sample  # noqa: E402
from csglab.fit import polish, random_start  # noqa: E402
from csglab.metrics import score  # noqa: E402
from csglab.render import render  # noqa: E402
from csglab.sampling import make_samples  # noqa: E402
from csglab.scratch import reference_terms  # noqa: E402

REFERENCE = Path(__file__).parent / "results" / "regression_reference.json"


def workloads() -> tuple[dict[str, Callable[[], object]], Callable[[], None]]:
    """The workloads (name -> zero-argument callable) and the unit, all on one small frame."""
    frame = load_sample("room_000").resized(120, 160)
    samples = make_samples(frame, n_free=100_000, seed=0)
    start = random_start(12, 4, 6, seed=0, samples=samples)
    prims = polish(start, samples, steps=40, progress=False).primitives
    norm = samples.normalisation
    g = torch.Generator().manual_seed(0)
    idx = torch.randperm(len(samples), generator=g)[:16_000]
    pts, lab, kind = samples.points[idx], samples.labels[idx], samples.kind[idx]

    def unit():
        with torch.no_grad():
            reference_terms(start, pts, lab, kind)

    jobs = {
        "polish": lambda: polish(start, samples, steps=40, progress=False),
        "render": lambda: render(prims, frame.camera, normalisation=norm),
        "score": lambda: score(prims, frame, norm),
    }
    return jobs, unit


def measure(runs: int) -> dict:
    torch.set_num_threads(1)
    jobs, unit = workloads()
    for f in (unit, *jobs.values()):  # warm-up: the kernels' builds, first calls
        f()
    out = {}
    for name, job in jobs.items():
        t_job, t_unit = [], []
        for _ in range(runs):
            t = time.perf_counter()
            unit()
            t_unit.append(time.perf_counter() - t)
            t = time.perf_counter()
            job()
            t_job.append(time.perf_counter() - t)
        sj, su = statistics.median(t_job), statistics.median(t_unit)
        out[name] = {"seconds": round(sj, 4), "unit_seconds": round(su, 4), "ratio": round(sj / su, 3)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--check", action="store_true", help="exit 1 on a ratio > factor × the committed one")
    ap.add_argument("--factor", type=float, default=5.0)
    ap.add_argument("--write", action="store_true", help="record the measured ratios as the reference")
    ap.add_argument("--reference", type=Path, default=REFERENCE, help="the committed ratios (JSON)")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.factor <= 1:
        print("bench_regression: need --runs >= 1 and --factor > 1", file=sys.stderr)
        return 2
    kernel = _cscan.load() is not None
    got = measure(args.runs)
    ref = json.loads(args.reference.read_text()) if args.reference.exists() else None
    comparable = ref is not None and ref.get("c_kernel") == kernel
    slow = []
    for name, r in got.items():
        if comparable and name in ref["ratios"]:
            r["reference_ratio"] = ref["ratios"][name]
            r["slowdown"] = round(r["ratio"] / ref["ratios"][name], 2)
            if r["slowdown"] > args.factor:
                slow.append(name)
    print(json.dumps({"bench": "regression", "c_kernel": kernel, "factor": args.factor, "workloads": got,
                      "reference": str(args.reference) if comparable else None, "too_slow": slow,
                      "loadavg_1min": os.getloadavg()[0]}))
    if args.write:
        write_bytes(args.reference, (json.dumps({
            "c_kernel": kernel, "ratios": {k: v["ratio"] for k, v in got.items()},
            "machine": f"{platform.machine()}, {os.cpu_count()} cpus", "recorded": time.strftime("%Y-%m-%d"),
        }, indent=2) + "\n").encode())
    return 1 if args.check and slow else 0


if __name__ == "__main__":
    sys.exit(main())
