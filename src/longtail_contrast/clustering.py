r"""Evolving Feature Clustering (EFC): periodic k-means pseudo-labels, SAIL §3.7.

A memory bank keeps one feature per dataset sample. After a warm-up, k-means
is re-run every few epochs on the whole bank,

$$
\min_{\mathcal{P}^{(e)}} \sum_{j=1}^C \sum_{f_i \in \mathcal{C}_j} \| f_i - \mu_j \|^2,
\qquad
PL_i^{(e)} = \operatorname{argmin}_{j} \| f_i - \mu_j \|^2 ,
$$

and the pseudo-labels $PL^{(e)}$ supervise FDCL until the next re-clustering.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from . import distributed
from ._state import refuse_mismatched
from .checks import check_choice, check_count, check_features, check_labels
from .kmeans import Points, assign, kmeans_faiss, lloyd, seed_centroids
from .metrics import adjusted_rand_index

__all__ = ["EvolvingFeatureClustering"]

BACKENDS = ("faiss", "torch", "auto")


class EvolvingFeatureClustering(nn.Module):
    r"""A feature memory bank re-clustered by k-means on a schedule, with stable label ids.

    Parameters
    ----------
    num_samples : int
        Dataset size: the bank has one row per dataset index (see `AgentIndexMap` for flat
        agents, so that padding slots take no row).
    dim : int
        Feature dimension ``D``.
    num_clusters : int
        $C$ (paper: 5).
    warmup_epochs : int
        No clustering before this epoch (paper: 10).
    recluster_every : int or None
        Re-cluster every ``recluster_every`` epochs after the warm-up (paper: 5). ``None``
        clusters once, at the end of the warm-up, and freezes the labels (the
        paper's static-clustering ablation).
    backend : {"auto", "faiss", "torch"}
        Both start from the same greedy k-means++ seeds (`kmeans.seed_centroids`).
        ``"faiss"``: `faiss.Kmeans` trained on every seen row (faiss would
        otherwise subsample to 256 points per centroid), on a float32 copy of them, in one
        process. ``"torch"``: Lloyd's algorithm in torch on the bank's device, in chunks
        (no float32 copy of a float16 bank), distributed over the ranks of a sharded bank.
        ``"auto"``: torch for a sharded, CUDA or non-float32 bank (a float16 or bfloat16 bank
        stays the only copy: the chunked torch path holds the bank plus a bounded working
        set, where faiss would add a float32 copy and more), faiss otherwise.
    niter : int
        k-means iterations.
    n_init : int
        k-means runs from different k-means++ seeds; the run with the lowest
        intra-cluster variance is kept. One run (the default, as in the
        benchmark's baselines) misses well-separated long-tailed clusters about
        once in a hundred layouts; three runs make that vanishingly rare at three
        times the cost.
    seed : int
        Seed of the k-means initialisation.
    bank_dtype : torch.dtype
        Storage dtype of the bank; ``torch.float16`` halves its memory. k-means
        always computes in float32 (sums in float64), chunk by chunk.
    sharded : bool or None
        Under ``torch.distributed``, each rank stores only its block of the bank (rows
        ``[r S, (r + 1) S)`` with ``S = ceil(num_samples / world_size)``) and k-means runs on
        every rank over its block. ``None`` (default): sharded when ``torch.distributed`` is
        initialised at construction. ``False``: every rank holds the whole bank and rank 0
        clusters it (any backend). The layout is fixed at construction.

    Attributes
    ----------
    bank : Tensor
        ``(R, D)`` the latest feature of each of this rank's samples: ``R = num_samples``
        unsharded, about ``num_samples / world_size`` sharded (`shard_start` is the first).
    seen : Tensor
        ``(R,)`` bool, True once a row was written.
    assignments : Tensor
        ``(num_samples,)`` int32 pseudo-label of every sample, ``-1`` for none; the same on
        every rank.
    centroids : Tensor
        ``(C, D)`` float32 centroids of the last clustering (zeros where invalid).
    centroid_valid : Tensor
        ``(C,)`` bool, False for ids without a cluster.
    stability_history : Tensor
        ``(R,)`` float64 ARI between each clustering and the one before.
    cluster_epochs : Tensor
        ``(K,)`` int64 epochs at which clustering ran.
    last_epoch : Tensor
        ``()`` int64 epoch of the last clustering, ``-1`` before any.
    shard_layout : Tensor
        ``(2,)`` int64 ``(rank, world size)`` of the bank's layout (``(0, 1)`` unsharded).

    Notes
    -----
    Label ids are kept stable: the clusters of each re-clustering are matched to
    the previous centroids by the Hungarian algorithm on squared centroid
    distances, so a sample's id changes only when its cluster does. At the first
    clustering ids are ordered by decreasing cluster size. Under
    ``torch.distributed``, `update` gathers rows from every rank in rank order and each
    rank keeps the rows of its block; k-means all-reduces per-cluster sums and counts, so
    centroids, labels, ids and the ARI are the same on every rank and equal to one process
    clustering the same rows. A sharded `state_dict` holds this rank's block (and the
    layout): it loads on the same rank of the same world size only.

    Examples
    --------
    >>> efc = EvolvingFeatureClustering(1000, 32, warmup_epochs=1, recluster_every=1)
    >>> efc.update(torch.randn(1000, 32), torch.arange(1000))
    >>> efc.recluster_if_due(epoch=1)
    True
    >>> efc.labels(torch.tensor([0, 1, 2])).shape
    torch.Size([3])
    """

    bank: Tensor
    seen: Tensor
    assignments: Tensor
    centroids: Tensor
    centroid_valid: Tensor
    stability_history: Tensor
    cluster_epochs: Tensor
    last_epoch: Tensor
    shard_layout: Tensor

    def __init__(
        self,
        num_samples: int,
        dim: int,
        *,
        num_clusters: int = 5,
        warmup_epochs: int = 10,
        recluster_every: int | None = 5,
        backend: str = "auto",
        niter: int = 20,
        n_init: int = 1,
        seed: int = 0,
        bank_dtype: torch.dtype = torch.float32,
        sharded: bool | None = None,
    ) -> None:
        super().__init__()
        for name, value, minimum in (
            ("num_samples", num_samples, 1),
            ("dim", dim, 1),
            ("num_clusters", num_clusters, 1),
            ("warmup_epochs", warmup_epochs, 0),
            ("niter", niter, 1),
            ("n_init", n_init, 1),
            ("seed", seed, 0),
        ):
            check_count(name, value, minimum)
        if recluster_every is not None:
            check_count("recluster_every", recluster_every)
        check_choice("backend", backend, BACKENDS)
        if not isinstance(bank_dtype, torch.dtype) or not bank_dtype.is_floating_point:
            raise ValueError(f"bank_dtype must be a floating torch.dtype, got {bank_dtype!r}")
        world = distributed.world_size()
        sharded = world > 1 if sharded is None else bool(sharded)
        if sharded and world > 1 and backend == "faiss":
            raise ValueError(
                "backend='faiss' clusters in one process, but the bank is sharded over "
                f"{world} ranks: use backend='torch' or 'auto', or sharded=False"
            )
        self.num_samples = int(num_samples)
        self.dim = int(dim)
        self.num_clusters = int(num_clusters)
        self.warmup_epochs = int(warmup_epochs)
        self.recluster_every = None if recluster_every is None else int(recluster_every)
        self.backend = backend
        self.niter = int(niter)
        self.n_init = int(n_init)
        self.seed = int(seed)
        self.shard_count = world if sharded else 1
        self.shard_rank = distributed.rank() if sharded else 0
        block = math.ceil(self.num_samples / self.shard_count)
        self.shard_start = min(self.shard_rank * block, self.num_samples)
        rows = min(block, self.num_samples - self.shard_start)
        self.register_buffer("bank", torch.zeros(rows, self.dim, dtype=bank_dtype))
        self.register_buffer("seen", torch.zeros(rows, dtype=torch.bool))
        self.register_buffer("assignments", torch.full((self.num_samples,), -1, dtype=torch.int32))
        self.register_buffer("centroids", torch.zeros(self.num_clusters, self.dim))
        self.register_buffer("centroid_valid", torch.zeros(self.num_clusters, dtype=torch.bool))
        self.register_buffer("stability_history", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("cluster_epochs", torch.zeros(0, dtype=torch.long))
        self.register_buffer("last_epoch", torch.tensor(-1, dtype=torch.long))
        # (rank, world size) of the bank's layout: a sharded state loads only where it was saved
        self.register_buffer("shard_layout", torch.tensor([self.shard_rank, self.shard_count]))

    @property
    def sharded(self) -> bool:
        """Whether this rank holds only its block of the bank."""
        return self.shard_count > 1

    @property
    def num_clusterings(self) -> int:
        """How many times the bank was clustered."""
        return int(self.cluster_epochs.numel())

    @property
    def stability(self) -> list[float]:
        """ARI between consecutive clusterings, one value per re-clustering (paper Fig. 7)."""
        return self.stability_history.tolist()

    @property
    def cluster_sizes(self) -> Tensor:
        """``(C,)`` int64 number of samples carrying each label."""
        labelled = self.assignments[self.assignments >= 0].long()
        return torch.bincount(labelled, minlength=self.num_clusters)

    @torch.no_grad()
    def update(self, features: Tensor, indices: Tensor) -> None:
        """Write detached ``features`` ``(N, D)`` into the bank rows ``indices`` ``(N,)``.

        Duplicate indices: the last occurrence wins (under ``torch.distributed``,
        in the rank-order concatenation of every rank's batch). Sharded, each rank keeps
        the rows of its block.
        """
        check_features("features", features, f"(N, {self.dim})", 2, width=self.dim)
        self._check_indices(indices, features.shape[0])
        features = distributed.gather_concat(features.detach())
        indices = distributed.gather_concat(indices.to(self.bank.device, torch.long))
        if indices.numel() == 0:
            return
        unique, inverse = torch.unique(indices, return_inverse=True)
        positions = torch.arange(indices.numel(), device=indices.device)
        last = torch.full_like(unique, -1).scatter_reduce(0, inverse, positions, reduce="amax")
        rows = features[last].to(self.bank)
        # every rank checks every row, so that all of them raise together
        if not bool(torch.isfinite(rows).all()):
            raise ValueError(f"features overflow the bank's {self.bank.dtype} (|x| too large)")
        local = unique - self.shard_start
        mine = (local >= 0) & (local < self.bank.shape[0])
        self.bank[local[mine]] = rows[mine]
        self.seen[local[mine]] = True

    def recluster_if_due(self, epoch: int) -> bool:
        """Re-cluster if ``epoch`` is a clustering epoch; return whether it did.

        Fires when ``epoch >= warmup_epochs`` and
        ``(epoch - warmup_epochs) % recluster_every == 0`` (with ``recluster_every=None``: only
        the first time), only for an epoch later than the
        last clustering's, and only once a sample has been seen (on any rank).
        """
        epoch = check_count("epoch", epoch, 0)
        if epoch < self.warmup_epochs or epoch <= int(self.last_epoch):
            return False
        if self.recluster_every is None:
            due = self.num_clusterings == 0
        else:
            due = (epoch - self.warmup_epochs) % self.recluster_every == 0
        if not due or not self._any_seen():
            return False
        self.recluster(epoch)
        return True

    @torch.no_grad()
    def recluster(self, epoch: int | None = None) -> None:
        """Cluster the seen rows now and relabel every seen sample (stable ids).

        ``epoch`` is recorded in `cluster_epochs` and `last_epoch`; without it the
        clustering is recorded at `last_epoch` (-1 before any scheduled one). Nothing
        changes until the clustering has succeeded.
        """
        if epoch is not None:
            epoch = check_count("epoch", epoch, 0)
        if not self._any_seen():
            raise ValueError("nothing to cluster: no row of the bank has been written (update)")
        new_assignments = torch.full_like(self.assignments, -1)
        new_centroids = torch.zeros_like(self.centroids)
        new_valid = torch.zeros_like(self.centroid_valid)
        replicated = not self.sharded and distributed.world_size() > 1
        if not replicated or distributed.rank() == 0:
            points = Points(self.bank, self.seen, sharded=self.sharded)
            centroids, labels = self._kmeans(points)
            centroids = centroids / points.scale
            if not bool(torch.isfinite(centroids).all()):
                raise ValueError(
                    "the centroids overflow float32: the bank holds features too large to "
                    "cluster (|x| near 3.4e38)"
                )
            sizes = points.all_reduce(torch.bincount(labels, minlength=len(centroids)))
            ids = self._stable_ids(centroids, sizes)
            block = torch.full((self.bank.shape[0],), -1, dtype=torch.int32, device=ids.device)
            block[self.seen] = ids[labels].to(torch.int32)
            new_assignments = self._gather_blocks(block)
            new_centroids[ids] = centroids.to(new_centroids)
            new_valid[ids] = sizes > 0
            new_centroids[~new_valid] = 0
        if replicated:
            for tensor in (new_assignments, new_centroids, new_valid):
                distributed.broadcast_(tensor)
        history = self.stability_history
        if self.num_clusterings > 0:
            both = (self.assignments >= 0) & (new_assignments >= 0)
            ari = adjusted_rand_index(self.assignments[both], new_assignments[both])
            history = torch.cat([history, history.new_tensor([ari])])
        self.assignments.copy_(new_assignments)
        self.centroids.copy_(new_centroids)
        self.centroid_valid.copy_(new_valid)
        self.stability_history = history
        if epoch is not None:
            self.last_epoch.fill_(int(epoch))
        self.cluster_epochs = torch.cat(
            [self.cluster_epochs, self.last_epoch.reshape(1).to(self.cluster_epochs)]
        )

    def labels(self, indices: Tensor) -> Tensor:
        """Pseudo-labels ``(N,)`` int64 of the samples ``indices`` ``(N,)``; ``-1`` where none
        yet (a local lookup on every rank)."""
        self._check_indices(indices, None)
        return self.assignments[indices.to(self.assignments.device)].long()

    def _check_indices(self, indices: Tensor, n: int | None) -> None:
        check_labels("indices", indices, n)
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.num_samples):
            raise ValueError(
                f"indices must lie in [0, {self.num_samples}), got out-of-range values"
            )

    def _any_seen(self) -> bool:
        seen = self.seen.any().reshape(1).to(torch.int32)
        return bool((distributed.all_reduce_(seen) if self.sharded else seen) > 0)

    def _gather_blocks(self, block: Tensor) -> Tensor:
        """Every rank's block of labels, concatenated into ``(num_samples,)``."""
        if not self.sharded:
            return block
        size = math.ceil(self.num_samples / self.shard_count)
        padded = torch.full((size,), -1, dtype=block.dtype, device=block.device)
        padded[: block.shape[0]] = block
        return distributed.gather_concat(padded)[: self.num_samples]

    def _kmeans(self, points: Points) -> tuple[Tensor, Tensor]:
        """Centroids ``(k, D)`` (the same on every rank) and this rank's labels."""
        num = min(self.num_clusters, points.total)
        backend = self.backend
        if backend == "auto":
            bounded = self.sharded or points.device.type == "cuda"
            backend = "torch" if bounded or self.bank.dtype != torch.float32 else "faiss"
        generator = torch.Generator(device=points.device).manual_seed(self.seed)
        best: tuple[Tensor, Tensor] | None = None
        best_inertia = math.inf
        for _ in range(self.n_init):
            initial = seed_centroids(points, num, generator)
            if backend == "faiss":
                centroids, labels = kmeans_faiss(points.gather(), initial, self.niter)
            else:
                centroids, labels = lloyd(points, initial, self.niter)
            if self.n_init == 1:
                return centroids, labels
            distances = assign(points, centroids, accumulate=False)[1]
            inertia = float(points.all_reduce(distances.double().sum().reshape(1)))
            if inertia < best_inertia:
                best, best_inertia = (centroids, labels), inertia
        assert best is not None
        return best

    def _stable_ids(self, centroids: Tensor, sizes: Tensor) -> Tensor:
        """Map each new cluster to an id in ``[0, C)`` (Hungarian matching to the old centroids)."""
        from scipy.optimize import linear_sum_assignment

        num_new = centroids.shape[0]
        ids = torch.full((num_new,), -1, dtype=torch.long, device=centroids.device)
        old_ids = self.centroid_valid.nonzero().squeeze(1)
        if self.num_clusterings > 0 and old_ids.numel() > 0:
            old = self.centroids[old_ids].to(centroids)
            cost = torch.cdist(centroids.double(), old.double()).pow(2).cpu().numpy()
            new_rows, old_cols = linear_sum_assignment(cost)
            ids[torch.as_tensor(new_rows, device=ids.device)] = old_ids[
                torch.as_tensor(old_cols, device=ids.device)
            ]
        free = [i for i in range(self.num_clusters) if i not in set(ids.tolist())]
        unmatched = (ids < 0).nonzero().squeeze(1)
        # unmatched (or all, at the first clustering) clusters: the largest gets the lowest free id
        order = unmatched[torch.argsort(sizes[unmatched], descending=True, stable=True)]
        ids[order] = torch.as_tensor(free[: order.numel()], dtype=torch.long, device=ids.device)
        return ids

    def _load_from_state_dict(
        self,
        state_dict: dict[str, Any],
        prefix: str,
        local_metadata: dict[str, Any],
        strict: bool,
        missing_keys: list[str],
        unexpected_keys: list[str],
        error_msgs: list[str],
    ) -> None:
        if prefix + "shard_layout" not in state_dict and prefix + "bank" in state_dict:
            # a checkpoint from before the bank could be sharded holds one whole bank
            state_dict[prefix + "shard_layout"] = torch.tensor([0, 1])
        histories = ("stability_history", "cluster_epochs")
        if refuse_mismatched(self, state_dict, prefix, strict, missing_keys, error_msgs, histories):
            return
        layout = state_dict.get(prefix + "shard_layout")
        if layout is not None and not torch.equal(layout.cpu(), self.shard_layout.cpu()):
            rank, count = layout.tolist()
            raise RuntimeError(
                f"this EFC state is block {rank} of a bank sharded over {count} rank(s), but "
                f"this EFC is block {self.shard_rank} of {self.shard_count}: resume on the "
                "same world size (labels and centroids are the same on every rank; to resume "
                "elsewhere, load the state without bank, seen and shard_layout, with "
                "strict=False: the bank refills as training writes it)"
            )
        # the histories grow with training: take the checkpoint's length before copying
        for name in histories:
            incoming = state_dict.get(prefix + name)
            if incoming is not None:
                setattr(self, name, torch.empty_like(incoming, device=getattr(self, name).device))
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )

    def extra_repr(self) -> str:
        shards = f", shard {self.shard_rank} of {self.shard_count}" if self.sharded else ""
        return (
            f"num_samples={self.num_samples}, dim={self.dim}, num_clusters={self.num_clusters}, "
            f"warmup_epochs={self.warmup_epochs}, recluster_every={self.recluster_every}, "
            f"backend={self.backend!r}, niter={self.niter}, n_init={self.n_init}{shards}"
        )
