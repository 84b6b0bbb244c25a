r"""k-means for EFC: greedy k-means++ seeding and Lloyd's algorithm over points that may be
sharded across ``torch.distributed`` ranks, and faiss's k-means for one process.

The points of one k-means are `Points`: the selected rows of a tensor (EFC's memory bank),
read in float32 chunks so that a float16 bank is never copied whole to float32. Ranks hold
contiguous blocks of one global order (rank 0's rows first), and every sum over the points
(cluster sums and counts, the seeding's potentials) is a local sum followed by an all-reduce,
so every rank computes the same centroids as one process holding all the rows. On one process
the all-reduce is the identity and this is plain chunked k-means.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
from torch import Tensor

from . import distributed
from ._scaling import power_of_two_scale

__all__ = [
    "Points",
    "assign",
    "kmeans_faiss",
    "kmeans_plus_plus",
    "kmeans_torch",
    "lloyd",
    "seed_centroids",
]

_CHUNK_ROWS = 8192  # 4 MiB of float32 at D = 128: a chunk stays in cache between its two matmuls


class Points:
    """The points of one k-means on this rank: the rows of ``data`` where ``rows`` is True.

    Parameters
    ----------
    data : Tensor
        ``(R, D)`` any floating dtype; never copied whole (chunks of 8,192 rows are read in
        float32).
    rows : Tensor, optional
        ``(R,)`` bool, the rows that are points; ``None``: every row.
    sharded : bool
        The points are this rank's block of a global set spread over every rank of
        ``torch.distributed`` (rank order = global order); ``False``: these are all the points.

    Attributes
    ----------
    count : int
        This rank's points.
    total : int
        Every rank's points.
    rank : int
        This process's rank among the ranks holding points (0 unsharded).
    offset : int
        Global position of this rank's first point.
    scale : float
        The power of two the points are multiplied by as they are read: 1 unless the largest
        ``|x|`` lies outside ``[2^-32, 2^33)``, where it brings that into ``[0.5, 1)`` so that
        float32 squared distances neither overflow nor underflow. k-means is scale-equivariant
        and a power of two scales exactly: labels are unchanged, centroids come out in the
        scaled units (divide by `scale`).
    norms : Tensor
        ``(count,)`` float32 squared norms (of the scaled points).
    """

    def __init__(self, data: Tensor, rows: Tensor | None = None, *, sharded: bool = False) -> None:
        self.data = data
        # the data row of each point, or None when every row is one
        self._row_of = None if rows is None or bool(rows.all()) else rows.nonzero().squeeze(1)
        self.sharded = sharded and distributed.world_size() > 1
        self.count = int(data.shape[0] if self._row_of is None else self._row_of.numel())
        counts = [self.count]
        if self.sharded:
            local = torch.tensor([self.count], dtype=torch.long, device=data.device)
            counts = [int(c) for c in distributed.gather_concat(local)]
        self.counts = counts
        self.rank = distributed.rank() if self.sharded else 0
        self.offset = sum(counts[: self.rank])
        self.total = sum(counts)
        # chunks are read into these buffers: a new chunk-sized tensor per read would cost
        # the allocator (page faults) several times the copy itself
        size = (min(_CHUNK_ROWS, max(self.count, 1)), data.shape[1])
        direct = data.dtype == torch.float32 and self._row_of is None
        self._buffer = None if direct else torch.empty(size, device=data.device)
        self._staging = None if self._row_of is None else data.new_empty(size)
        self.scale = 1.0  # chunks() reads the scale: the peak is found in the data's units
        self.scale = _scale_for(self._peak())
        if self.scale != 1.0 and self._buffer is None:
            self._buffer = torch.empty(size, device=data.device)  # direct reads cannot scale
        self.norms = torch.empty(self.count, device=data.device)
        for where, chunk in self.chunks():
            self.norms[where] = (chunk * chunk).sum(1)

    @property
    def dim(self) -> int:
        return self.data.shape[1]

    @property
    def device(self) -> torch.device:
        return self.data.device

    def chunks(self) -> Iterator[tuple[slice, Tensor]]:
        """``(positions, (m, D) float32)`` over this rank's points, in order. The chunk is a
        buffer that the next one overwrites."""
        for start in range(0, self.count, _CHUNK_ROWS):
            where = slice(start, min(start + _CHUNK_ROWS, self.count))
            if self._buffer is None:
                yield where, self.data[where]
                continue
            rows = self.data[where]
            if self._row_of is not None:
                assert self._staging is not None
                picked = self._staging[: where.stop - start]
                rows = torch.index_select(self.data, 0, self._row_of[where], out=picked)
            chunk = self._buffer[: where.stop - start].copy_(rows)
            yield where, chunk if self.scale == 1.0 else chunk.mul_(self.scale)

    def _peak(self) -> float:
        """The largest ``|x|`` over every rank's points (0 without points)."""
        peak = torch.zeros(1, device=self.device)
        for _, chunk in self.chunks():
            peak = torch.maximum(peak, chunk.abs().amax().reshape(1))
        if self.sharded:
            peak = distributed.gather_concat(peak).amax().reshape(1)
        return float(peak)

    def gather(self) -> Tensor:
        """``(count, D)`` float32 copy of this rank's (scaled) points (for faiss)."""
        rows = self.data if self._row_of is None else self.data[self._row_of]
        # out of place: for a float32 bank ``rows.float()`` is the bank itself
        return rows.float() if self.scale == 1.0 else rows.float() * self.scale

    def all_reduce(self, tensor: Tensor) -> Tensor:
        """``tensor`` summed over the ranks holding points, in place; returns it."""
        return distributed.all_reduce_(tensor) if self.sharded else tensor

    def at(self, positions: Tensor) -> Tensor:
        """``(m, D)`` float32 points at global ``positions`` ``(m,)``, on every rank."""
        local = positions.to(self.device) - self.offset
        mine = (local >= 0) & (local < self.count)
        picked = torch.zeros(positions.shape[0], self.dim, device=self.device)
        if bool(mine.any()):
            rows = local[mine] if self._row_of is None else self._row_of[local[mine]]
            picked[mine] = self.data[rows].float() * self.scale
        return self.all_reduce(picked)  # one owner per point: the sum is a copy

    def squared_distances(self, centres: Tensor) -> Tensor:
        """``(c, count)`` squared distances from ``centres`` ``(c, D)`` to this rank's points."""
        out = torch.empty(centres.shape[0], self.count, device=self.device)
        centre_norms = (centres * centres).sum(1, keepdim=True)
        for where, chunk in self.chunks():
            cross = centres @ chunk.T
            out[:, where] = (self.norms[where] - 2 * cross + centre_norms).clamp(min=0)
        return out

    def farthest(self, distances: Tensor, count: int) -> Tensor:
        """Global positions of the ``count`` points with the largest ``distances`` ``(count,)``
        (this rank's), farthest first."""
        values, where = distances.topk(min(count, self.count))
        if not self.sharded:
            return where
        values = distributed.gather_concat(values)
        positions = distributed.gather_concat(where + self.offset)
        return positions[values.topk(count).indices]


def _scale_for(peak: float) -> float:
    """The power of two that the points are multiplied by as read (`power_of_two_scale`)."""
    return float(power_of_two_scale(torch.tensor(peak, dtype=torch.float32)))  # chunks: float32


def assign(
    points: Points, centroids: Tensor, *, accumulate: bool, previous: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    r"""Nearest centroid of every point, $\operatorname{argmin}_j \|f_i - \mu_j\|^2$, chunk by
    chunk; ``centroids`` ``(k, D)`` and every result are in the units of the points as read
    (``points.scale`` times the data's).

    Parameters
    ----------
    accumulate : bool
        Also sum the points of each cluster (else ``sums`` and ``counts`` are zeros).
    previous : Tensor, optional
        ``(count,)`` int64 labels of this rank's points from the last assignment: ``sums``
        and ``counts`` are then the changes since it, the points that joined each cluster
        minus those that left it. Once Lloyd's iterations settle few points move, and reading
        only those saves most of a pass's float64 work.

    Returns
    -------
    labels : Tensor
        ``(count,)`` int64, this rank's points.
    distances : Tensor
        ``(count,)`` float32 squared distance to the nearest centroid.
    sums, counts : Tensor
        ``(k, D)`` and ``(k,)`` float64 per-cluster sums and sizes over every rank's points
        (or their changes since ``previous``).
    """
    k = centroids.shape[0]
    centroid_norms = (centroids * centroids).sum(1)
    # (m, D) @ (D, k), a plain matmul and an add (faster than addmm for k ~ 5 columns): in MKL a
    # point's distances then do not depend on its chunk or the threads, so the labels are the
    # same however the points are sharded; (k, D) @ (D, m) is faster but moves boundary points
    minus_twice = -2.0 * centroids.T
    labels = torch.empty(points.count, dtype=torch.long, device=points.device)
    distances = torch.empty(points.count, device=points.device)
    sums = torch.zeros(k, points.dim, dtype=torch.float64, device=points.device)
    counts = torch.zeros(k, dtype=torch.float64, device=points.device)
    if accumulate and previous is None:  # a reused buffer: a new one per chunk page-faults
        rows = min(_CHUNK_ROWS, max(points.count, 1))
        wide = torch.empty(rows, points.dim, dtype=torch.float64, device=points.device)
    for where, chunk in points.chunks():
        # ||x - c||^2 = ||x||^2 - 2 x.c + ||c||^2; ||x||^2 does not change the argmin
        partial = (chunk @ minus_twice).add_(centroid_norms)
        best, nearest = partial.min(dim=1)
        labels[where] = nearest
        distances[where] = (best + points.norms[where]).clamp(min=0)
        if not accumulate:
            continue
        # the sums run point by point in float64, so that they do not depend on the chunks or
        # on how the points are sharded (up to the rounding of one float64 addition per rank
        # and iteration: the later iterations add each rank's change to the running sums)
        if previous is None:
            sums.index_add_(0, nearest, wide[: chunk.shape[0]].copy_(chunk))
            counts += torch.bincount(nearest, minlength=k)
            continue
        left = previous[where]
        moved = (nearest != left).nonzero().squeeze(1)
        if moved.numel():
            moving = chunk[moved].double()
            sums.index_add_(0, nearest[moved], moving).index_add_(0, left[moved], moving, alpha=-1)
            counts += torch.bincount(nearest[moved], minlength=k)
            counts -= torch.bincount(left[moved], minlength=k)
    if accumulate:
        points.all_reduce(sums)
        points.all_reduce(counts)
    return labels, distances, sums, counts


@torch.no_grad()
def lloyd(points: Points, initial: Tensor, niter: int) -> tuple[Tensor, Tensor]:
    r"""Lloyd's k-means: ``niter`` rounds of assignment and $\mu_j = \frac{1}{|C_j|}\sum_{f_i
    \in C_j} f_i$ (sums in float64, updated by the points that moved), an empty cluster
    re-seeded with the point farthest from its centroid.

    ``initial`` and the centroids are in the units of the points as read (``points.scale``
    times the data's).

    Returns
    -------
    centroids : Tensor
        ``(k, D)`` float32, the same on every rank.
    labels : Tensor
        ``(count,)`` int64 nearest centroid of this rank's points.
    """
    centroids = initial.float().to(points.device)
    k = centroids.shape[0]
    # the sums and counts of the clusters as last assigned (``labels``), kept up to date
    sums = torch.zeros(k, points.dim, dtype=torch.float64, device=points.device)
    counts = torch.zeros(k, dtype=torch.float64, device=points.device)
    labels: Tensor | None = None
    for _ in range(niter):
        labels, distances, sums_change, counts_change = assign(
            points, centroids, accumulate=True, previous=labels
        )
        sums += sums_change
        counts += counts_change
        means, sizes = sums.clone(), counts.clone()
        empty = (sizes == 0).nonzero().squeeze(1)
        if empty.numel():
            far = points.farthest(distances, empty.numel())
            means[empty], sizes[empty] = points.at(far).double(), 1.0
        centroids = (means / sizes.unsqueeze(1)).float()
    return centroids, assign(points, centroids, accumulate=False)[0]


@torch.no_grad()
def seed_centroids(points: Points, num_clusters: int, generator: torch.Generator) -> Tensor:
    """Greedy k-means++ seeding of ``(num_clusters, D)`` float32 centroids.

    The first centroid is a uniformly drawn point. Each next one is the best of
    ``2 + ln(num_clusters)`` candidates drawn with probability proportional to the squared
    distance to the nearest centroid so far: the candidate that lowers the total squared
    distance most (as scikit-learn seeds). Plain k-means++ with one draw per step often splits
    a large cluster and merges two small ones when the cluster sizes are long-tailed. Draws
    are inverse-CDF searches in the global order (rank 0's points first), so they do not
    depend on how the points are sharded. The centroids are points as read (``points.scale``
    times the data).
    """
    device = generator.device
    num_candidates = 2 + int(math.log(num_clusters))
    first = torch.randint(points.total, (1,), generator=generator, device=device)
    centroids = [points.at(first)[0]]
    closest = points.squared_distances(centroids[0].unsqueeze(0))[0]
    for _ in range(1, num_clusters):
        cumulative = closest.double().cumsum(0)
        totals = torch.zeros(len(points.counts), dtype=torch.float64, device=points.device)
        if points.count:
            totals[points.rank] = cumulative[-1]
        ends = points.all_reduce(totals).cumsum(0)  # each rank's end in the global cumulative
        if float(ends[-1]) <= 0:  # every point coincides with a centroid: duplicates
            picks = torch.randint(
                points.total, (num_candidates,), generator=generator, device=device
            )
        else:
            uniform = torch.rand(
                num_candidates, generator=generator, device=device, dtype=torch.float64
            )
            picks = _inverse_cdf(points, cumulative, ends, uniform.to(points.device) * ends[-1])
        candidates = points.at(picks.to(points.device).clamp(max=points.total - 1))
        potentials = torch.minimum(closest, points.squared_distances(candidates))  # (c, count)
        best = int(points.all_reduce(potentials.sum(1, dtype=torch.float64)).argmin())
        centroids.append(candidates[best])
        closest = potentials[best]
    return torch.stack(centroids)


def _inverse_cdf(points: Points, cumulative: Tensor, ends: Tensor, targets: Tensor) -> Tensor:
    """Global positions of the first point whose global cumulative potential reaches each of
    ``targets``; the owning rank finds it in its ``cumulative`` and the others add 0."""
    holding = (torch.tensor(points.counts, device=points.device) > 0).nonzero().squeeze(1)
    # the ranks' ends rise; among the ranks that hold points, the first that reaches the target
    owner = holding[torch.searchsorted(ends[holding], targets).clamp(max=holding.numel() - 1)]
    picks = torch.zeros(targets.shape[0], dtype=torch.long, device=points.device)
    mine = owner == points.rank
    if bool(mine.any()):
        start = ends[points.rank - 1] if points.rank > 0 else ends.new_zeros(())
        local = torch.searchsorted(start + cumulative, targets[mine])
        picks[mine] = points.offset + local.clamp(max=points.count - 1)
    return points.all_reduce(picks)


def kmeans_plus_plus(features: Tensor, num_clusters: int, generator: torch.Generator) -> Tensor:
    """Greedy k-means++ seeding of ``(num_clusters, D)`` float32 centroids from ``features``
    ``(n, D)`` (one process; see `seed_centroids`)."""
    points = Points(features)
    return seed_centroids(points, num_clusters, generator) / points.scale


def kmeans_torch(features: Tensor, initial: Tensor, niter: int) -> tuple[Tensor, Tensor]:
    """Lloyd's k-means in torch, on the device of ``features`` ``(n, D)`` (one process).

    Each iteration is one pass over the data in chunks: the assignment (nearest centroid by
    one matmul) and the centroid sums of a chunk are computed while it is in cache. An empty
    cluster is re-seeded with the point farthest from its centroid.

    Parameters
    ----------
    features : Tensor
        ``(n, D)`` points, any floating dtype (read in float32 chunks).
    initial : Tensor
        ``(k, D)`` initial centroids (e.g. from `kmeans_plus_plus`).
    niter : int
        Lloyd iterations.

    Returns
    -------
    centroids : Tensor
        ``(k, D)`` float32.
    labels : Tensor
        ``(n,)`` int64 index of the nearest centroid.
    """
    points = Points(features)
    centroids, labels = lloyd(points, initial * points.scale, niter)
    return centroids / points.scale, labels


def kmeans_faiss(features: Tensor, initial: Tensor, niter: int) -> tuple[Tensor, Tensor]:
    """k-means with `faiss.Kmeans` on every row of ``features`` ``(n, D)`` (one process; faiss
    needs a float32 copy of the rows).

    Parameters
    ----------
    features : Tensor
        ``(n, D)`` points.
    initial : Tensor
        ``(k, D)`` initial centroids (e.g. from `kmeans_plus_plus`).
    niter : int
        Lloyd iterations.

    Returns
    -------
    centroids : Tensor
        ``(k, D)`` float32, on the device of ``features``.
    labels : Tensor
        ``(n,)`` int64 index of the nearest centroid.
    """
    try:
        import faiss
    except ImportError as error:  # pragma: no cover - faiss-cpu is a core dependency
        raise ImportError("the faiss backend needs faiss: pip install faiss-cpu") from error
    points = np.ascontiguousarray(features.detach().float().cpu().numpy())
    n, dim = points.shape
    # faiss's float32 squared distances overflow (or vanish) for |x| beyond 2^±32: scale by
    # a power of two, which k-means is equivariant to and float32 represents exactly
    scale = _scale_for(max(float(points.max()), -float(points.min()))) if n else 1.0
    if scale != 1.0:  # out of place: ``points`` may share memory with ``features``
        points = points * np.float32(scale)
    num_clusters = initial.shape[0]
    kmeans = faiss.Kmeans(
        dim,
        num_clusters,
        niter=niter,
        verbose=False,
        # train on every point: faiss subsamples to max_points_per_centroid * k otherwise
        max_points_per_centroid=math.ceil(n / num_clusters) + 1,
        min_points_per_centroid=1,
    )
    initial_scaled = np.ascontiguousarray(initial.float().cpu().numpy() * np.float32(scale))
    kmeans.train(points, init_centroids=initial_scaled)
    _, labels = kmeans.index.search(points, 1)
    assert kmeans.centroids is not None  # set by train
    centroids = torch.from_numpy(kmeans.centroids / np.float32(scale)).to(features.device)
    return centroids, torch.from_numpy(labels[:, 0].astype(np.int64)).to(features.device)
