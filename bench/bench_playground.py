"""Playground response times (issue 14): press Fit → result shown ≤ 3 s; a cached setting → ≤ 0.3 s.

Workload: the playground app (`csglab.playground.playground_app`) on data_samples room_000 at 120×160,
(K_total, K−) = (12, 4), 6 faces, 200 polishing steps from a random start. "Fit → shown" is the time
from the Fit button's click to the result panels (RGB | GT depth | fitted depth | normals | face labels)
and the image metrics (AbsRel, normals, SegAcc, face labels) being set on their widgets, over ``--runs``
uncached fits (seeds 0, 1, …); the metrics that need the primitives (AUC, OA distance, Neg_per_pos) and
the 3-D view follow, and are timed separately. "Cached redraw" moves the seed slider back to an already
fitted seed (result, metrics and 3-D view all from the cache). One warm-up fit comes first. Prints one
JSON object: medians, every run, the load average and the torch threads.

    .venv/bin/python bench/bench_playground.py [--runs 5] [--steps 200] [--threads N] [--no-3d]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

from csglab.playground import Playground, playground_app

TARGET_FIT_S, TARGET_CACHED_S = 3.0, 0.3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--no-3d", action="store_true", help="leave the 3-D view out of the app")
    args = ap.parse_args()
    if args.runs < 1 or args.steps < 1:
        ap.error("--runs and --steps must be ≥ 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    pg = Playground(include_real=False)
    pg.warm_up()
    app = playground_app(pg, steps=args.steps, show_3d=not args.no_3d)
    c = app.controls
    c["k_total"].value, c["k_neg"].value, c["faces"].value = 12, 4, 6
    marks: dict[str, float] = {}

    def mark(_change) -> None:  # first the image metrics beside the result, then the completed table
        marks["complete" if "shown" in marks else "shown"] = time.perf_counter()

    c["metrics"].observe(mark, names="value")
    fit_s, done_s, work_s, complete_s = [], [], [], []
    for seed in range(args.runs):
        c["seed"].value = seed
        marks.clear()
        t0 = time.perf_counter()
        c["fit"].click()
        done_s.append(time.perf_counter() - t0)
        assert "done:" in c["status"].value, c["status"].value
        fit_s.append(marks["shown"] - t0)
        complete_s.append(marks["complete"] - t0)
        work_s.append(pg.cached(app.setting()).metrics["seconds"])
    cached_s = []
    for i in range(args.runs):
        t0 = time.perf_counter()
        c["seed"].value = i % args.runs
        cached_s.append(time.perf_counter() - t0)
        assert "cached" in c["status"].value, c["status"].value
    med_fit, med_cached = statistics.median(fit_s), statistics.median(cached_s)
    print(json.dumps({
        "bench": "playground", "size": list(pg.size), "k_total": 12, "k_neg": 4, "faces": 6,
        "steps": args.steps, "n_free": pg.n_free, "runs": args.runs,
        "fit_to_shown_s": round(med_fit, 3), "fit_to_shown_runs": [round(t, 3) for t in fit_s],
        "all_metrics_shown_s": round(statistics.median(complete_s), 3),
        "fit_with_3d_s": round(statistics.median(done_s), 3),
        "fit_render_s": round(statistics.median(work_s), 3),
        "cached_redraw_s": round(med_cached, 4), "cached_redraw_runs": [round(t, 4) for t in cached_s],
        "target_fit_s": TARGET_FIT_S, "target_cached_s": TARGET_CACHED_S,
        "meets_targets": med_fit <= TARGET_FIT_S and med_cached <= TARGET_CACHED_S,
        "threads": torch.get_num_threads(), "loadavg": [round(x, 2) for x in os.getloadavg()],
    }))


if __name__ == "__main__":
    main()
