"""Data-parallel training over several processes (torchrun): the process group, rank-0-first calls,
sums over the ranks, and BatchNorm over the global batch (`csglab.train` runs under it; see its docstring)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import Tensor, nn

from csglab.net import pick_device

__all__ = ["distributed", "rank_world", "rank0_first", "sum_over_ranks", "GlobalBatchNorm2d",
           "global_batchnorm"]

T = TypeVar("T")


@contextmanager
def distributed(device: str | torch.device | None = None) -> Iterator[tuple[int, int]]:
    """The process group that torchrun's environment asks for: with ``WORLD_SIZE`` > 1 (and ``RANK``,
    ``MASTER_ADDR``, ``MASTER_PORT``; ``LOCAL_RANK`` picks the GPU) it opens one, gloo on CPU or nccl on
    CUDA (``device`` as `pick_device`), and closes it at the end. Yields (rank, world size): (0, 1)
    outside torchrun. A group already open (the caller's) is used as it is and left open."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 or dist.is_initialized():
        yield rank_world()
        return
    cuda = pick_device(device).type == "cuda"
    if cuda:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group("nccl" if cuda else "gloo")
    try:
        yield rank_world()
    finally:
        dist.destroy_process_group()


def rank_world() -> tuple[int, int]:
    """(rank, world size) of the open process group, (0, 1) without one."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def rank0_first(fn: Callable[[], T], share: bool) -> T:
    """``fn()`` on rank 0; then its result is sent to every rank (``share``), or the other ranks call
    ``fn()`` themselves, finding what rank 0 has just written (a cache); on another machine, whose
    cache may not be shared, its first rank (``LOCAL_RANK`` 0) calls it before the rest, so that one
    process at a time writes a cache. Without a process group: ``fn()``. An exception on rank 0 is
    raised on every rank, so that none waits for a stopped peer."""
    rank, world = rank_world()
    if world == 1:
        return fn()
    box: list[Any] = [None]
    if rank == 0:
        try:
            value = fn()
            box[0] = (None, value if share else None)
        except Exception as e:  # re-raised below, on every rank
            box[0] = (e, None)
    dist.broadcast_object_list(box, src=0)
    error, sent = box[0]
    if error is not None:
        raise error
    if share:
        return value if rank == 0 else sent
    first_here = rank != 0 and int(os.environ.get("LOCAL_RANK", rank)) == 0
    if first_here:
        value = fn()
    dist.barrier()
    return value if rank == 0 or first_here else fn()


def sum_over_ranks(values: list[float], device: torch.device) -> list[float]:
    """The sum over the ranks of each value (the values themselves without a process group)."""
    if rank_world()[1] == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return t.tolist()


class _AllSum(torch.autograd.Function):
    """Σ over the ranks of ``group``, differentiable: the gradient of a sum over the ranks is the sum
    over the ranks of the gradients (each rank's loss depends on every rank's input through it)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, group: Any) -> Tensor:
        ctx.group = group
        out = x.clone()
        dist.all_reduce(out, group=group)
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        out = grad.clone()
        dist.all_reduce(out, group=ctx.group)
        return out, None


class GlobalBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are the global batch's, over the ranks of ``group``:
    μ = Σx / n and σ² = Σ(x − μ)² / n over all ranks' n pixels per channel (two all-reduces),
    y = (x − μ) / √(σ² + ε) · γ + β, computed in float32 and returned in x's dtype; the running
    statistics move as BatchNorm2d's do (by ``momentum``, with the unbiased σ²·n/(n − 1)). Eval mode:
    BatchNorm2d. Same parameters and buffers as BatchNorm2d (`global_batchnorm` swaps the class)."""

    group: Any = None

    def forward(self, x: Tensor) -> Tensor:
        if not self.training:
            return super().forward(x)
        xf = x.float()
        local = torch.cat((xf.sum((0, 2, 3)), xf.new_tensor([xf.numel() / xf.shape[1]])))
        total = _AllSum.apply(local, self.group)
        n = total[-1]
        mean = total[:-1] / n
        d = xf - mean[:, None, None]
        var = _AllSum.apply((d * d).sum((0, 2, 3)), self.group) / n
        y = d * (torch.rsqrt(var + self.eps) * self.weight)[:, None, None] + self.bias[:, None, None]
        with torch.no_grad():
            self.num_batches_tracked.add_(1)
            m = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
            self.running_mean.lerp_(mean, m)
            self.running_var.lerp_(var * n / (n - 1), m)
        return y.to(x.dtype)


def global_batchnorm(model: nn.Module, group: Any) -> None:
    """In place: every BatchNorm2d of ``model`` normalises by the global batch of ``group`` (becomes a
    `GlobalBatchNorm2d`, its parameters and buffers kept); ``group=None`` makes them BatchNorm2d again."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.__class__ = nn.BatchNorm2d if group is None else GlobalBatchNorm2d
            m.group = group
