r"""The few ``torch.distributed`` helpers the stateful modules need.

Every helper is the identity when ``torch.distributed`` is not initialised,
so single-process code pays nothing.

Conventions (documented once, on the docs' "Distributed training" page):

* State is identical on every rank, except the block of EFC's sharded memory
  bank that each rank holds. Queue keys and memory-bank rows are all-gathered
  **in rank order** (rank 0's rows first) before they are written; k-means
  runs on every rank over its block, with its sums all-reduced.
* Losses are local: each rank's loss averages over its own anchors, and the
  gathered state only supplies negatives. With ``DistributedDataParallel``,
  which averages gradients over ranks, and equal per-rank numbers of valid
  anchors, the update equals the single-process update on the concatenated
  batch. For a leaf tensor without DDP, rank $r$'s gradient is therefore
  ``world_size`` times the single-process gradient of its rows.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor

__all__ = [
    "all_reduce_",
    "broadcast_",
    "gather_concat",
    "gather_with_grad",
    "local_offset",
    "rank",
    "world_size",
]


def _active() -> bool:
    return dist.is_available() and dist.is_initialized()


def world_size() -> int:
    """Number of processes, 1 when ``torch.distributed`` is not initialised."""
    return dist.get_world_size() if _active() else 1


def rank() -> int:
    """This process's rank, 0 when ``torch.distributed`` is not initialised."""
    return dist.get_rank() if _active() else 0


def _gather_padded(tensor: Tensor) -> tuple[list[Tensor], list[int]]:
    """All-gather tensors whose first dimension may differ between ranks."""
    length = torch.tensor([tensor.shape[0]], dtype=torch.long, device=tensor.device)
    lengths = [torch.zeros_like(length) for _ in range(world_size())]
    dist.all_gather(lengths, length)
    sizes = [int(size) for size in lengths]
    padded = tensor.new_zeros((max(sizes), *tensor.shape[1:]))
    padded[: tensor.shape[0]] = tensor
    gathered = [torch.empty_like(padded) for _ in sizes]
    dist.all_gather(gathered, padded.contiguous())
    return gathered, sizes


@torch.no_grad()
def gather_concat(tensor: Tensor) -> Tensor:
    """Every rank's ``tensor`` concatenated along dim 0 in rank order (no gradient).

    Parameters
    ----------
    tensor : Tensor
        ``(B_r, ...)`` on rank ``r``; the ``B_r`` may differ between ranks.

    Returns
    -------
    Tensor
        ``(sum_r B_r, ...)``, identical on every rank; ``tensor`` itself when
        not distributed.
    """
    if world_size() == 1:
        return tensor
    gathered, sizes = _gather_padded(tensor.detach())
    return torch.cat([part[:size] for part, size in zip(gathered, sizes, strict=True)])


def local_offset(length: int, device: torch.device | None = None) -> int:
    """Where this rank's ``length`` rows start in a rank-order concatenation (0 when alone)."""
    if world_size() == 1:
        return 0
    lengths = [torch.zeros(1, dtype=torch.long, device=device) for _ in range(world_size())]
    dist.all_gather(lengths, torch.tensor([length], dtype=torch.long, device=device))
    return int(sum(int(size) for size in lengths[: rank()]))


class _GatherWithGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, tensor: Tensor) -> Tensor:  # type: ignore[override]
        gathered, sizes = _gather_padded(tensor)
        ctx.sizes = sizes
        ctx.rank = rank()
        return torch.cat([part[:size] for part, size in zip(gathered, sizes, strict=True)])

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> Tensor:  # type: ignore[override]
        grad = grad_output.contiguous()
        dist.all_reduce(grad)
        start = sum(ctx.sizes[: ctx.rank])
        return grad[start : start + ctx.sizes[ctx.rank]]


def gather_with_grad(tensor: Tensor) -> Tensor:
    """Like `gather_concat`, differentiable w.r.t. this rank's ``tensor``.

    The gradient that reaches ``tensor`` is the sum over ranks of the gradients
    w.r.t. its slice of the concatenation (each rank's loss sees every slice).
    """
    if world_size() == 1:
        return tensor
    return _GatherWithGrad.apply(tensor)


@torch.no_grad()
def broadcast_(tensor: Tensor, src: int = 0) -> Tensor:
    """Overwrite ``tensor`` in place with rank ``src``'s; returns it."""
    if world_size() > 1:
        dist.broadcast(tensor, src=src)
    return tensor


@torch.no_grad()
def all_reduce_(tensor: Tensor) -> Tensor:
    """Overwrite ``tensor`` in place with its sum over the ranks; returns it."""
    if world_size() > 1:
        dist.all_reduce(tensor)
    return tensor
