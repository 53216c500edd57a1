"""A fused C kernel for the no-grad "scan" of `csglab.losses` (CPU only, optional), and the
epoch draw of `csglab.fit`'s sampler (`epoch`).

For every point x and primitive k it evaluates h_i = n_i·x + b_i (b_i = d_i − n_i·c),
Φ_k = m + log Σ_i exp(δ_k (h_i − m)) / δ_k (m = max_i h_i) and C_k = 1 / (1 + exp(σ Φ_k)),
and keeps only what the losses need (see `csglab.losses.Scan`): per point the arg-min Φ over
the positives and over the negatives and Σ_k C_k of each set; per primitive the G smallest Φ_k
over its guidance points and the guidance point nearest to its centre. Nothing is stored per
(point, primitive) pair, which is what makes it fast: the dense (N, K, f) tensors of the
autograd reference never exist.

The source, ``csglab/kernels/scan.c``, is built when csglab is installed and loaded by `csglab.ckernels`.
Where it was not built (no compiler) or was built for another CPU, `load()` returns None and the losses use
the equivalent chunked torch scan instead.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence

import torch

from csglab import ckernels


@functools.cache
def load() -> ctypes.CDLL | None:
    """The scan kernel's library (`csglab.ckernels.load`); None where it is not available."""
    return ckernels.load("scan")


def ptr(t: torch.Tensor) -> ctypes.c_void_p:
    """The address of a contiguous tensor's data, for a ctypes call (keep the tensor alive)."""
    return ctypes.c_void_p(t.data_ptr())


def scan(points: torch.Tensor, labels: torch.Tensor, free: torch.Tensor, normals: torch.Tensor,
         bias: torch.Tensor, delta: torch.Tensor, center: torch.Tensor, k_pos: int | Sequence[int],
         sigma: float, g: int, tau: float, neg_guide: int = 0, carve: int = 0, split: float = 0.0,
         sizes: Sequence[int] | None = None) -> dict:
    """Run the kernel on CPU tensors: points (N, 3), labels (N,), free (N,) bool, and S primitive sets
    one after the other in normals (K, f, 3), bias (K, f), delta (K,), center (K, 3): ``sizes`` gives
    each set's number of primitives (default: one set of all K) and ``k_pos`` its positives (an int
    for one set). Returns a dict of top_val / top_idx (T, K, G), loc_val / loc_idx (T, K) per thread,
    and, summed over the threads, ``values`` (S, 6) = per set (Σ_free (O − y)², Σ_surface (O − y)²,
    Σ relu(S+ − τ)², Σ relu(S− − τ)², Σ hidden O+², the number of points with (O ≥ ½) ≠ (y ≥ ½)) and
    ``grads``, per set a (4, R_s) tensor: the gradients of the first two, of the overlap sum and of the
    hidden sum with respect to the set's [normals (K_s·f·3) | bias (K_s·f) | delta (K_s)]. For one set,
    values (6,) and grads (4, R), plus arg_pos, sum_pos, arg_neg, sum_neg (N,).
    ``neg_guide``: the negatives' guide points, 0 free (y = 0), 1 occupied, 2 free with O+ > ½;
    ``carve``: 0 O = relu(O+ − O−), 1 O = O+·(1 − O−); ``split`` s: the positives' sample-loss gradient
    is (1 − s) of the joint one plus s of their own error's (`csglab.losses.LossWeights.split`)."""
    lib = load()
    assert lib is not None
    n, (k, f) = points.shape[0], bias.shape
    one = sizes is None
    sizes = [k] if one else [int(x) for x in sizes]
    kpos = [int(k_pos)] if isinstance(k_pos, int) else [int(x) for x in k_pos]
    if sum(sizes) != k or len(kpos) != len(sizes) or not all(0 <= a <= b for a, b in zip(kpos, sizes)):
        raise ValueError(f"sets of sizes {sizes} with {kpos} positives do not match {k} primitives")
    threads = max(1, torch.get_num_threads())
    c = [t.detach().to(torch.float32).contiguous()
         for t in (points, labels, free, normals, bias, delta, center)]
    i32, f64 = dict(dtype=torch.int32), dict(dtype=torch.float64)
    r = [q * f * 4 + q for q in sizes]
    # the kernel writes the per-point outputs for one set (S = 1)
    per_point = {name: torch.empty(n if len(sizes) == 1 else 0, **(i32 if name.startswith("arg") else {}))
                 for name in ("arg_pos", "sum_pos", "arg_neg", "sum_neg")}
    out = dict(**per_point, top_val=torch.empty(threads, k, g), top_idx=torch.empty(threads, k, g, **i32),
               loc_val=torch.empty(threads, k), loc_idx=torch.empty(threads, k, **i32),
               values=torch.empty(threads, len(sizes), 6, **f64),
               grads=torch.empty(threads, 4 * sum(r), **f64))
    set_k, set_kpos = torch.tensor(sizes, **i32), torch.tensor(kpos, **i32)
    rc = lib.csg_scan(ctypes.c_int(n), *(ptr(t) for t in c[:3]), ctypes.c_int(len(sizes)), ptr(set_k),
                      ptr(set_kpos), ctypes.c_int(f), *(ptr(t) for t in c[3:]), ctypes.c_float(sigma),
                      ctypes.c_int(g), ctypes.c_float(tau), ctypes.c_int(neg_guide), ctypes.c_int(carve),
                      ctypes.c_float(split), ctypes.c_int(threads), *(ptr(t) for t in out.values()))
    if rc == -1:
        raise ValueError(f"the C scan kernel supports at most 64 faces, got {f}")
    if rc != 0:
        raise MemoryError("the C scan kernel could not allocate its work buffers")
    values = out["values"].sum(0)
    grads = [gq.reshape(4, -1) for gq in out["grads"].sum(0).split([4 * x for x in r])]
    out["values"], out["grads"] = (values[0], grads[0]) if one else (values, grads)
    if not one:
        for name in per_point:
            del out[name]
    return out


def epoch(points: torch.Tensor, labels: torch.Tensor, kind: torch.Tensor, steps: int, fraction: float,
          seed: int, out: dict[str, torch.Tensor]) -> torch.Tensor:
    """One epoch of `csglab.fit`'s sampler by the kernel (``csg_epoch``): deal the points (N, 3)
    float32, labels (N,) float32 and kind (N,) int8 into ``steps`` disjoint uniformly random subsets
    (each point in subset s with probability ``fraction``, in none with 1 − steps·fraction), laid out
    one after the other in ``out["points"]``, ``out["labels"]``, ``out["kind"]`` (buffers of N, reused
    from epoch to epoch; ``out["slot"]`` N int32 scratch), each subset in the input order. Returns the
    subsets' bounds (steps + 1,). ``seed`` < 2^63."""
    lib = load()
    assert lib is not None
    start = torch.empty(steps + 1, dtype=torch.int64)
    inputs = [t.contiguous() for t in (points, labels, kind)]  # alive until the call returns
    rc = lib.csg_epoch(ctypes.c_int64(points.shape[0]), ctypes.c_int64(steps), ctypes.c_double(fraction),
                       ctypes.c_uint64(seed), *(ptr(t) for t in inputs),
                       ptr(out["slot"]), ptr(start), ptr(out["points"]), ptr(out["labels"]),
                       ptr(out["kind"]))
    if rc == -1:
        raise ValueError(f"csg_epoch: {steps} subsets of a fraction {fraction} do not fit")
    if rc != 0:
        raise MemoryError("csg_epoch could not allocate its work buffers")
    return start
