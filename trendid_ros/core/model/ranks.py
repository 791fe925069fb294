"""The processes of one training run (torch.distributed) and what training asks of them.

One process (`SINGLE`) is the plain run. Under ``torchrun`` (`from_env`: ``WORLD_SIZE`` > 1)
rank r of W owns the sessions k with k mod W = r (`Ranks.shard`): their images, their
Trend parameters (stage 1's e_s, stage 2's Z_0 and eps) and their optimiser state live on
that rank only. F and G are replicated and wrapped in DistributedDataParallel (`Ranks.wrap`)
with a gradient hook that sums the ranks' gradients, so each rank's loss is its share of
the one-process loss (sums over its grasps / the global count) and both F, G and the Trend
parameters see the one-process gradient. Backend (`backend`): ``gloo``, and ``nccl`` for CUDA
tensors where CUDA is available (``cpu:gloo,cuda:nccl``); training's tensors are on the CPU
today, so its collectives take gloo (docs/INTERFACE.md).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

T = TypeVar('T')


def _sum_hook(state: object, bucket: Any) -> torch.futures.Future[torch.Tensor]:
    """DDP communication hook: the sum (not the mean) of the ranks' gradients."""
    work = dist.all_reduce(bucket.buffer(), async_op=True)
    assert work is not None
    out: torch.futures.Future[torch.Tensor] = work.get_future().then(lambda f: f.value()[0])
    return out


# DDP checks the hook's annotations as objects (this module's are strings)
_sum_hook.__annotations__ = {
    'state': object,
    'bucket': getattr(dist, 'GradBucket'),  # noqa: B009 - not among torch's typed exports
    'return': torch.futures.Future[torch.Tensor],
}


class _AllReduce(torch.autograd.Function):
    """Sum over the ranks, differentiable: the gradient is the ranks' summed gradients."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        """The sum of x over the ranks."""
        out = x.clone()
        dist.all_reduce(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        """The sum of the ranks' gradients."""
        out = grad.clone()
        dist.all_reduce(out)
        return out


class _SyncBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of the batch over all ranks.

    mean = S_1 / n, var = S_2 / n - mean^2 with S_1, S_2, n the ranks' summed sums of x, x^2
    and counts (a differentiable all-reduce: the backward pass sums the ranks' gradients of
    the statistics); torch's SyncBatchNorm takes GPU tensors only. Eval: BatchNorm2d.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise x with the statistics of all ranks' batches (training)."""
        if not self.training:
            return super().forward(x)
        c = x.shape[1]
        count = torch.full((1,), x.numel() / c, dtype=x.dtype)
        sums = torch.cat([x.sum(dim=(0, 2, 3)), (x * x).sum(dim=(0, 2, 3)), count])
        tot: torch.Tensor = _AllReduce.apply(sums)  # type: ignore[no-untyped-call]
        n = tot[-1]
        mean = tot[:c] / n
        var = (tot[c : 2 * c] / n - mean * mean).clamp_min(0.0)
        assert self.running_mean is not None and self.running_var is not None
        assert self.num_batches_tracked is not None and self.momentum is not None
        with torch.no_grad():
            self.num_batches_tracked.add_(1)
            m = self.momentum
            self.running_mean.mul_(1 - m).add_(m * mean)
            self.running_var.mul_(1 - m).add_(m * var * n / (n - 1).clamp_min(1.0))
        shape = (1, c, 1, 1)
        xhat = (x - mean.reshape(shape)) * torch.rsqrt(var + self.eps).reshape(shape)
        out: torch.Tensor = xhat * self.weight.reshape(shape) + self.bias.reshape(shape)
        return out


@dataclass(frozen=True)
class Ranks:
    """Rank and world size of this process (module docstring)."""

    rank: int = 0
    """This process's rank, 0 .. world - 1 (rank 0 writes files and prints)."""
    world: int = 1
    """Processes in the run (1: no torch.distributed)."""

    @property
    def distributed(self) -> bool:
        """True under torch.distributed with more than one process."""
        return self.world > 1

    @property
    def main(self) -> bool:
        """True on rank 0."""
        return self.rank == 0

    def shard(self, n: int) -> list[int]:
        """Positions of the sessions of n that this rank owns: r, r + W, ..."""
        return list(range(self.rank, n, self.world))

    def owner(self, k: int) -> int:
        """Rank that owns session k."""
        return k % self.world

    def gather(self, obj: T) -> list[T]:
        """Every rank's ``obj``, by rank (all ranks get the list)."""
        if not self.distributed:
            return [obj]
        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def sum(self, *values: float) -> list[float]:
        """Sums over the ranks of each value (float64)."""
        if not self.distributed:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64)
        dist.all_reduce(t)
        return [float(v) for v in t]

    def mean(self, values: torch.Tensor) -> float:
        """The mean of all the ranks' ``values`` (float64 sums across ranks)."""
        if not self.distributed:
            return float(values.mean())
        total, count = self.sum(float(values.sum()), float(values.numel()))
        return total / count

    def same_buffers(self, module: nn.Module) -> None:
        """Give every rank rank 0's buffers of ``module`` (BatchNorm running statistics)."""
        if self.distributed:
            for b in module.buffers():
                dist.broadcast(b, 0)

    @contextmanager
    def synced_batchnorm(self, module: nn.Module) -> Iterator[None]:
        """Within: the BatchNorm2d layers of ``module`` normalise over all ranks' batches."""
        layers = [m for m in module.modules() if type(m) is nn.BatchNorm2d]
        if self.distributed:
            for m in layers:
                m.__class__ = _SyncBatchNorm2d
        try:
            yield
        finally:
            for m in layers:
                m.__class__ = nn.BatchNorm2d

    def wrap(self, module: nn.Module) -> nn.Module:
        """DDP around ``module`` with gradients summed over the ranks; itself in one process."""
        if not self.distributed:
            return module
        ddp = DistributedDataParallel(module)  # rank 0's buffers at every forward
        ddp.register_comm_hook(None, _sum_hook)
        return ddp


SINGLE = Ranks()
"""One process."""


def backend() -> str:
    """``cpu:gloo,cuda:nccl`` where CUDA is available (each tensor's device picks), else gloo."""
    return 'cpu:gloo,cuda:nccl' if torch.cuda.is_available() else 'gloo'


def from_env(timeout_s: float = 600.0) -> Ranks:
    """The ranks torchrun describes (``RANK``, ``WORLD_SIZE``; init from ``MASTER_*``).

    Initialises the default process group (`backend`) where ``WORLD_SIZE`` > 1; `SINGLE`
    otherwise.
    """
    world = int(os.environ.get('WORLD_SIZE', '1'))
    if world <= 1:
        return SINGLE
    if not dist.is_initialized():
        dist.init_process_group(backend(), timeout=timedelta(seconds=timeout_s))
    return Ranks(dist.get_rank(), dist.get_world_size())


def close(ranks: Ranks) -> None:
    """Leave the process group (after a run under torchrun)."""
    if ranks.distributed and dist.is_initialized():
        dist.destroy_process_group()
