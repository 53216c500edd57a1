"""Benchmark: numba (Python syntax a student can read) against the C scan kernel, side by side (issue 21).

    pip install numba; .venv/bin/python bench/bench_numba.py [--threads 1] [--runs 8]

numba is not a dependency of the kit: this script exits with status 2 when it is missing.
The numba function below is the scan's first pass only (per point the arg-min Φ and Σ_k C_k, in blocks of 64
points with the same bounding-sphere skip), written as a student would (`np.exp`, `np.log`, loops,
``prange`` over blocks). The C side is the whole kernel (`csglab._cscan.scan`: the first pass plus the
guidance, the sample loss's gradients and the overlap), on the same inputs (`bench_scan.scan_call`: one 10 %
draw of room_000's samples, (36, 12) primitives after 100 polishing steps). Calls alternate; medians.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
import torch

try:
    import numba as nb
except ImportError:  # not a dependency
    print("bench_numba: numba is not installed (pip install numba)", file=sys.stderr)
    sys.exit(2)

from bench_scan import scan_call

from csglab import _cscan

LANES = 64


@nb.njit(fastmath=True, parallel=True, cache=False)
def first_pass(pts, nrm, bias, delta, sigma, arg, sum_c):  # pragma: no cover (compiled)
    """Φ_k = m + log Σ_i e^(δ(h_i − m)) / δ, C_k = 1 / (1 + e^(σΦ_k)); arg-min Φ and Σ C per point."""
    n = pts.shape[0]
    k_total, faces = bias.shape
    for blk in nb.prange((n + LANES - 1) // LANES):
        base = blk * LANES
        nl = min(LANES, n - base)
        x = np.empty(LANES, np.float32)
        y = np.empty(LANES, np.float32)
        z = np.empty(LANES, np.float32)
        for lane in range(LANES):
            p = base + (lane if lane < nl else 0)
            x[lane], y[lane], z[lane] = pts[p, 0], pts[p, 1], pts[p, 2]
        best = np.full(LANES, np.float32(3e38))
        sc = np.zeros(LANES, np.float32)
        ab = np.zeros(LANES, np.int32)
        h = np.empty((faces, LANES), np.float32)
        bx, by, bz = (x.min() + x.max()) / 2, (y.min() + y.max()) / 2, (z.min() + z.max()) / 2
        rb = np.sqrt((x.max() - x.min()) ** 2 + (y.max() - y.min()) ** 2 + (z.max() - z.min()) ** 2) / 2
        for k in range(k_total):
            mb, nmax = np.float32(-3e38), np.float32(0)
            for i in range(faces):
                mb = max(mb, nrm[k, i, 0] * bx + nrm[k, i, 1] * by + nrm[k, i, 2] * bz + bias[k, i])
                nmax = max(nmax, nrm[k, i, 0] ** 2 + nrm[k, i, 1] ** 2 + nrm[k, i, 2] ** 2)
            mb -= np.sqrt(nmax) * rb
            if sigma * mb > 20:  # far block: C < e^-20 on every point
                for lane in range(LANES):
                    if mb < best[lane]:
                        best[lane], ab[lane] = mb, k
                continue
            for i in range(faces):
                for lane in range(LANES):
                    hx = nrm[k, i, 0] * x[lane] + nrm[k, i, 1] * y[lane] + nrm[k, i, 2] * z[lane]
                    h[i, lane] = hx + bias[k, i]
            for lane in range(LANES):
                m = h[:, lane].max()
                s = np.float32(0)
                for i in range(faces):
                    s += np.exp(max(delta[k] * (h[i, lane] - m), np.float32(-80)))
                phi = m + np.log(s) / delta[k]
                sc[lane] += 1 / (1 + np.exp(min(max(sigma * phi, np.float32(-80)), np.float32(80))))
                if phi < best[lane]:
                    best[lane], ab[lane] = phi, k
        for lane in range(nl):
            arg[base + lane], sum_c[base + lane] = ab[lane], sc[lane]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--runs", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    nb.set_num_threads(args.threads)
    if _cscan.load() is None:
        sys.exit("the C scan kernel is not built")
    call, p = scan_call()
    points, bias, sigma = call[0], call[4], call[8]
    arrays = [t.detach().contiguous().numpy() for t in (points, p.normals, bias, p.sharpness)]
    arg, sum_c = np.empty(len(points), np.int32), np.empty(len(points), np.float32)
    t = time.perf_counter()
    first_pass(*arrays, np.float32(sigma), arg, sum_c)
    compile_s = time.perf_counter() - t
    c_s, numba_s = [], []
    for _ in range(args.runs):
        t = time.perf_counter()
        ref = _cscan.scan(*call)
        c_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        first_pass(*arrays, np.float32(sigma), arg, sum_c)
        numba_s.append(time.perf_counter() - t)
    print(json.dumps({
        "bench": "numba vs C scan", "points": len(points), "k_total": p.k_total, "faces": p.faces,
        "threads": args.threads, "numba": nb.__version__, "runs": args.runs,
        "c_whole_scan_s_median": round(statistics.median(c_s), 4),
        "numba_first_pass_s_median": round(statistics.median(numba_s), 4),
        "numba_over_c": round(statistics.median(n / c for n, c in zip(numba_s, c_s, strict=True)), 2),
        "numba_compile_s": round(compile_s, 1),
        "sum_c_max_abs_diff": float(np.abs(sum_c - ref["sum_pos"].numpy() - ref["sum_neg"].numpy()).max()),
    }))


if __name__ == "__main__":
    main()
