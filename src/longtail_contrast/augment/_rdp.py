r"""Ramer–Douglas–Peucker on batches of trajectories, every row at once (`simplify`'s core).

RDP keeps a polyline's first and last points and, recursively, the interior point farthest
from the segment between two kept points while that distance exceeds $\epsilon$. Here one
loop pass is one recursion depth for every open segment of every row.
"""

from __future__ import annotations

import torch
from torch import Tensor


def rdp_keep(points: Tensor, valid: Tensor, epsilon: Tensor) -> Tensor:
    """``(N, T)`` bool: the points RDP keeps, over the valid points of each row.

    ``points`` ``(N, T, 2)`` (no grad, float32 or float64), ``epsilon`` ``(N,)`` >= 0.
    The valid points of each row are first packed to the front (time order kept), RDP runs on
    the packed rows, and the result is scattered back to the original time steps.
    """
    n, steps = valid.shape
    count = valid.sum(dim=1)
    if bool(valid.all()):
        return rdp_packed(points, count, epsilon)
    order = valid_first(valid, count)  # (N, T) permutation: valid steps first, in time order
    packed = points.gather(1, order.unsqueeze(2).expand(n, steps, 2))
    keep_packed = rdp_packed(packed, count, epsilon)
    return torch.zeros_like(valid).scatter_(1, order, keep_packed)


def valid_first(valid: Tensor, count: Tensor) -> Tensor:
    """The per-row permutation of the time steps that puts the valid ones first (both in order)."""
    steps = valid.shape[1]
    valid_rank = valid.cumsum(dim=1) - 1
    invalid_rank = (~valid).cumsum(dim=1) - 1 + count.unsqueeze(1)
    destination = torch.where(valid, valid_rank, invalid_rank)
    time = torch.arange(steps, device=valid.device).expand_as(destination)
    return torch.empty_like(destination).scatter_(1, destination, time)


def rdp_packed(points: Tensor, count: Tensor, epsilon: Tensor) -> Tensor:
    r"""RDP on rows whose first ``count[r]`` points are the valid ones.

    Every open segment is a pair of flat indices ``(start, end)`` into the flattened points,
    with at least one point between them. One pass of the loop is one recursion depth for all
    open segments at once: each segment's interior points are read as one padded row of a
    sliding-window view (columns past the segment's end are masked to distance 0), the
    farthest interior point is a row-wise ``max`` (first index on ties), and the segments
    whose maximum exceeds $\epsilon$ split into two.
    """
    n, steps = points.shape[:2]
    dtype = points.dtype
    rows = torch.arange(n, device=points.device) * steps
    keep = torch.zeros(n * steps, dtype=torch.bool, device=points.device)
    occupied = count > 0
    keep[rows[occupied]] = True
    keep[(rows + count - 1)[occupied]] = True
    open_rows = count >= 3
    if not bool(open_rows.any()):
        return keep.view(n, steps)

    # flat coordinates relative to each row's first valid point (so that global coordinates
    # of 1e5 m lose no precision in the products below), padded so that every window of up to
    # T - 2 points stays in bounds
    pad = points.new_zeros(steps)
    x = torch.cat([(points[..., 0] - points[:, :1, 0]).reshape(-1), pad])
    y = torch.cat([(points[..., 1] - points[:, :1, 1]).reshape(-1), pad])
    # inside[L, j] = 1 if interior point j + 1 exists in a segment with L interior points
    inside = (
        torch.arange(1, steps - 1, device=points.device)
        <= torch.arange(steps, device=points.device).unsqueeze(1)
    ).to(dtype)
    open_index = open_rows.nonzero().squeeze(1)
    tolerance2 = (epsilon * epsilon).index_select(0, open_index)
    start = rows.index_select(0, open_index)
    end = start + count.index_select(0, open_index) - 1
    kept = []
    while start.numel() > 0:
        interior = end - start - 1  # (S,), >= 1
        width = int(interior.max())
        first = start + 1
        px = x.unfold(0, width, 1).index_select(0, first)  # (S, width): interior points
        py = y.unfold(0, width, 1).index_select(0, first)
        ax, ay = x.index_select(0, start).unsqueeze(1), y.index_select(0, start).unsqueeze(1)
        abx = x.index_select(0, end).unsqueeze(1) - ax
        aby = y.index_select(0, end).unsqueeze(1) - ay
        length2 = abx * abx + aby * aby
        degenerate = (length2 == 0).to(dtype)  # a = b: any unit direction gives |p - a|
        abx = abx + degenerate
        # u = (p - a) . (b - a) and (b - a) x (p - a), from p directly (one fused op per term)
        along = torch.addcmul(-(ax * abx + ay * aby), px, abx).addcmul_(py, aby)
        cross = torch.addcmul(aby * ax - abx * ay, py, abx).addcmul_(px, aby, value=-1)
        beyond = (along - length2).clamp_(min=0)
        before = along.clamp_(max=0)
        # dist^2 * |b - a|^2; the factor is constant per segment, so it leaves the argmax alone
        numerator = cross.mul_(cross).addcmul_(before, before).addcmul_(beyond, beyond)
        numerator.mul_(inside[:, :width].index_select(0, interior))  # 0 past the segment end
        farthest, offset = numerator.max(dim=1)
        split = (farthest > tolerance2 * (length2 + degenerate).squeeze(1)).nonzero().squeeze(1)
        if split.numel() == 0:
            break
        pivot = (first + offset).index_select(0, split)
        kept.append(pivot)
        start = torch.cat([start.index_select(0, split), pivot])
        end = torch.cat([pivot, end.index_select(0, split)])
        tolerance2 = tolerance2.index_select(0, split).repeat(2)
        still_open = (end - start >= 2).nonzero().squeeze(1)
        if still_open.numel() < start.numel():
            start = start.index_select(0, still_open)
            end = end.index_select(0, still_open)
            tolerance2 = tolerance2.index_select(0, still_open)
    if kept:
        keep[torch.cat(kept)] = True
    return keep.view(n, steps)
