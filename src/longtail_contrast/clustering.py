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

import numpy as np
import torch
from torch import Tensor, nn

from . import distributed
from ._checks import check_features, check_labels

__all__ = ["EvolvingFeatureClustering", "kmeans_faiss", "kmeans_plus_plus", "kmeans_torch"]

BACKENDS = ("faiss", "torch", "auto")
_CHUNK_ROWS = 65536


class EvolvingFeatureClustering(nn.Module):
    r"""A feature memory bank re-clustered by k-means on a schedule, with stable label ids.

    Parameters
    ----------
    num_samples : int
        Dataset size: the bank has one row per dataset index.
    dim : int
        Feature dimension ``D``.
    num_clusters : int
        $C$ (paper: 5).
    warmup_epochs : int
        No clustering before this epoch (paper: 10).
    every : int or None
        Re-cluster every ``every`` epochs after the warm-up (paper: 5). ``None``
        clusters once, at the end of the warm-up, and freezes the labels (the
        paper's static-clustering ablation).
    backend : {"faiss", "torch", "auto"}
        Both start from the same greedy k-means++ seeds (`kmeans_plus_plus`).
        ``"faiss"``: `faiss.Kmeans` trained on every seen row (faiss would
        otherwise subsample to 256 points per centroid). ``"torch"``: Lloyd's
        algorithm in pure torch, on the bank's device. ``"auto"``: torch for a
        CUDA bank, faiss otherwise.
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
        always runs in float32.

    Attributes
    ----------
    bank : Tensor
        ``(num_samples, D)`` the latest feature of every sample.
    seen : Tensor
        ``(num_samples,)`` bool, True once a sample's row was written.
    assignments : Tensor
        ``(num_samples,)`` int64 pseudo-label of every sample, ``-1`` for none.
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

    Notes
    -----
    Label ids are kept stable: the clusters of each re-clustering are matched to
    the previous centroids by the Hungarian algorithm on squared centroid
    distances, so a sample's id changes only when its cluster does. At the first
    clustering ids are ordered by decreasing cluster size. Under
    ``torch.distributed``, `update` gathers rows from every rank in rank order,
    rank 0 runs k-means and broadcasts centroids and labels, so every rank holds
    the same state.

    Examples
    --------
    >>> efc = EvolvingFeatureClustering(num_samples=1000, dim=32, warmup_epochs=1, every=1)
    >>> efc.update(torch.randn(1000, 32), torch.arange(1000))
    >>> efc.step(epoch=1)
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

    def __init__(
        self,
        num_samples: int,
        dim: int,
        num_clusters: int = 5,
        warmup_epochs: int = 10,
        every: int | None = 5,
        backend: str = "faiss",
        niter: int = 20,
        n_init: int = 1,
        seed: int = 0,
        bank_dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        for name, value, minimum in (
            ("num_samples", num_samples, 1),
            ("dim", dim, 1),
            ("num_clusters", num_clusters, 1),
            ("warmup_epochs", warmup_epochs, 0),
            ("niter", niter, 1),
            ("n_init", n_init, 1),
        ):
            if int(value) < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {value}")
        if every is not None and int(every) < 1:
            raise ValueError(f"every must be >= 1 or None, got {every}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if not bank_dtype.is_floating_point:
            raise ValueError(f"bank_dtype must be a floating dtype, got {bank_dtype}")
        self.num_samples = int(num_samples)
        self.dim = int(dim)
        self.num_clusters = int(num_clusters)
        self.warmup_epochs = int(warmup_epochs)
        self.every = None if every is None else int(every)
        self.backend = backend
        self.niter = int(niter)
        self.n_init = int(n_init)
        self.seed = int(seed)
        self.register_buffer("bank", torch.zeros(self.num_samples, self.dim, dtype=bank_dtype))
        self.register_buffer("seen", torch.zeros(self.num_samples, dtype=torch.bool))
        self.register_buffer("assignments", torch.full((self.num_samples,), -1, dtype=torch.long))
        self.register_buffer("centroids", torch.zeros(self.num_clusters, self.dim))
        self.register_buffer("centroid_valid", torch.zeros(self.num_clusters, dtype=torch.bool))
        self.register_buffer("stability_history", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("cluster_epochs", torch.zeros(0, dtype=torch.long))
        self.register_buffer("last_epoch", torch.tensor(-1, dtype=torch.long))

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
        """``(C,)`` number of samples carrying each label."""
        labelled = self.assignments[self.assignments >= 0]
        return torch.bincount(labelled, minlength=self.num_clusters)

    @torch.no_grad()
    def update(self, features: Tensor, indices: Tensor) -> None:
        """Write detached ``features`` ``(N, D)`` into the bank rows ``indices`` ``(N,)``.

        Duplicate indices: the last occurrence wins (under ``torch.distributed``,
        in the rank-order concatenation of every rank's batch).
        """
        check_features("features", features, f"(N, {self.dim})", 2)
        if features.shape[1] != self.dim:
            raise ValueError(f"features must be (N, {self.dim}), got {tuple(features.shape)}")
        self._check_indices(indices, features.shape[0])
        features = distributed.gather_concat(features.detach())
        indices = distributed.gather_concat(indices.to(self.bank.device, torch.long))
        if indices.numel() == 0:
            return
        unique, inverse = torch.unique(indices, return_inverse=True)
        positions = torch.arange(indices.numel(), device=indices.device)
        last = torch.full_like(unique, -1).scatter_reduce(0, inverse, positions, reduce="amax")
        rows = features[last].to(self.bank)
        if not bool(torch.isfinite(rows).all()):
            raise ValueError(f"features overflow the bank's {self.bank.dtype} (|x| too large)")
        self.bank[unique] = rows
        self.seen[unique] = True

    def step(self, epoch: int) -> bool:
        """Re-cluster if ``epoch`` is a clustering epoch; return whether it did.

        Fires when ``epoch >= warmup_epochs`` and ``(epoch - warmup_epochs) % every == 0``
        (with ``every=None``: only the first time), only for an epoch later than the
        last clustering's, and only once a sample has been seen.
        """
        epoch = int(epoch)
        if epoch < self.warmup_epochs or epoch <= int(self.last_epoch):
            return False
        if self.every is None:
            due = self.num_clusterings == 0
        else:
            due = (epoch - self.warmup_epochs) % self.every == 0
        if not due or not bool(self.seen.any()):
            return False
        self.recluster(epoch)
        return True

    @torch.no_grad()
    def recluster(self, epoch: int | None = None) -> None:
        """Cluster the seen rows now and relabel every seen sample (stable ids).

        ``epoch`` is recorded in `cluster_epochs` and `last_epoch`; without it the
        clustering is recorded at `last_epoch` (-1 before any scheduled one).
        """
        if epoch is not None:
            self.last_epoch.fill_(int(epoch))
        new_assignments = torch.full_like(self.assignments, -1)
        new_centroids = torch.zeros_like(self.centroids)
        new_valid = torch.zeros_like(self.centroid_valid)
        if distributed.rank() == 0:
            seen_rows = self.seen.nonzero().squeeze(1)
            features = self.bank[seen_rows].float()
            centroids, labels = self._kmeans(features)
            ids = self._stable_ids(centroids, torch.bincount(labels, minlength=len(centroids)))
            new_assignments[seen_rows] = ids[labels]
            new_centroids[ids] = centroids.to(new_centroids)
            new_valid[ids] = True
            new_valid &= torch.bincount(new_assignments[seen_rows], minlength=self.num_clusters) > 0
            new_centroids[~new_valid] = 0
        for tensor in (new_assignments, new_centroids, new_valid):
            distributed.broadcast_(tensor)
        if self.num_clusterings > 0:
            both = (self.assignments >= 0) & (new_assignments >= 0)
            ari = _adjusted_rand_index(self.assignments[both], new_assignments[both])
            self.stability_history = torch.cat(
                [self.stability_history, self.stability_history.new_tensor([ari])]
            )
        self.assignments.copy_(new_assignments)
        self.centroids.copy_(new_centroids)
        self.centroid_valid.copy_(new_valid)
        self.cluster_epochs = torch.cat(
            [self.cluster_epochs, self.last_epoch.reshape(1).to(self.cluster_epochs)]
        )

    def labels(self, indices: Tensor) -> Tensor:
        """Pseudo-labels ``(N,)`` of the samples ``indices`` ``(N,)``; ``-1`` where none yet."""
        if not isinstance(indices, Tensor):
            raise TypeError(f"indices must be an integer tensor, got {type(indices).__name__}")
        if indices.dim() != 1:
            raise ValueError(f"indices must be (N,), got {tuple(indices.shape)}")
        self._check_indices(indices, indices.shape[0])
        return self.assignments[indices.to(self.assignments.device)].clone()

    def _check_indices(self, indices: Tensor, n: int) -> None:
        check_labels("indices", indices, n)
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.num_samples):
            raise ValueError(
                f"indices must lie in [0, {self.num_samples}), got out-of-range values"
            )

    def plot_stability(self, ax: Any = None) -> Any:
        """Plot the ARI of each re-clustering against its epoch (the paper's Fig. 7).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw; a new figure when omitted.

        Returns
        -------
        matplotlib.axes.Axes
        """
        try:
            import matplotlib.pyplot as plt
        except ImportError as error:  # pragma: no cover - depends on the environment
            raise ImportError("plot_stability needs matplotlib: pip install matplotlib") from error
        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3))
        epochs = self.cluster_epochs[1:].tolist()
        ax.plot(epochs, self.stability, marker="o")
        ax.set_xlabel("epoch")
        ax.set_ylabel("ARI with the previous clustering")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title("EFC pseudo-label stability")
        ax.grid(alpha=0.3)
        return ax

    def _kmeans(self, features: Tensor) -> tuple[Tensor, Tensor]:
        num = min(self.num_clusters, features.shape[0])
        backend = self.backend
        if backend == "auto":
            backend = "torch" if features.is_cuda else "faiss"
        generator = torch.Generator(device=features.device).manual_seed(self.seed)
        best: tuple[Tensor, Tensor] | None = None
        best_inertia = math.inf
        for _ in range(self.n_init):
            initial = kmeans_plus_plus(features, num, generator)
            if backend == "faiss":
                centroids, labels = kmeans_faiss(features, initial, self.niter)
            else:
                centroids, labels = kmeans_torch(features, initial, self.niter)
            if self.n_init == 1:
                return centroids, labels
            point_norms = (features * features).sum(1)
            inertia = float(_assign(features, point_norms, centroids, accumulate=False)[1].sum())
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
        self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any
    ) -> None:
        # the histories grow with training: take the checkpoint's length before copying
        for name in ("stability_history", "cluster_epochs"):
            incoming = state_dict.get(prefix + name)
            if incoming is not None:
                setattr(self, name, torch.empty_like(incoming, device=getattr(self, name).device))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return (
            f"num_samples={self.num_samples}, dim={self.dim}, num_clusters={self.num_clusters}, "
            f"warmup_epochs={self.warmup_epochs}, every={self.every}, backend={self.backend!r}, "
            f"niter={self.niter}, n_init={self.n_init}"
        )


def kmeans_faiss(features: Tensor, initial: Tensor, niter: int) -> tuple[Tensor, Tensor]:
    """k-means with `faiss.Kmeans` on every row of ``features`` ``(n, D)``.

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
    kmeans.train(points, init_centroids=np.ascontiguousarray(initial.float().cpu().numpy()))
    _, labels = kmeans.index.search(points, 1)
    centroids = torch.from_numpy(kmeans.centroids.copy()).to(features.device)
    return centroids, torch.from_numpy(labels[:, 0].astype(np.int64)).to(features.device)


@torch.no_grad()
def kmeans_torch(features: Tensor, initial: Tensor, niter: int) -> tuple[Tensor, Tensor]:
    """Lloyd's k-means in torch, on the device of ``features`` ``(n, D)``.

    Each iteration is one pass over the data in chunks: the assignment
    (nearest centroid by one matmul) and the centroid sums (a one-hot matmul) of a
    chunk are computed while it is in cache. An empty cluster is re-seeded
    with the point farthest from its centroid.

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
        ``(k, D)`` float32.
    labels : Tensor
        ``(n,)`` int64 index of the nearest centroid.
    """
    points = features.float()
    point_norms = (points * points).sum(1)
    centroids = initial.float().to(points.device)
    for _ in range(niter):
        labels, distances, sums, counts = _assign(points, point_norms, centroids, accumulate=True)
        empty = (counts == 0).nonzero().squeeze(1)
        if empty.numel():
            far = distances.topk(empty.numel()).indices
            sums[empty], counts[empty] = points[far], 1.0
        centroids = sums / counts.unsqueeze(1)
    labels, _, _, _ = _assign(points, point_norms, centroids, accumulate=False)
    return centroids, labels


def _assign(
    points: Tensor, point_norms: Tensor, centroids: Tensor, accumulate: bool
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Nearest centroid and squared distance of every point, chunk by chunk.

    With ``accumulate``, also the per-cluster sums ``(k, D)`` and counts ``(k,)``
    of the points, by a one-hot matmul on each chunk while it is in cache.
    """
    k = centroids.shape[0]
    centroid_norms = (centroids * centroids).sum(1)
    labels = torch.empty(points.shape[0], dtype=torch.long, device=points.device)
    distances = torch.empty(points.shape[0], dtype=points.dtype, device=points.device)
    sums = torch.zeros_like(centroids)
    counts = torch.zeros(k, dtype=points.dtype, device=points.device)
    for start in range(0, points.shape[0], _CHUNK_ROWS):
        stop = min(start + _CHUNK_ROWS, points.shape[0])
        chunk = points[start:stop]
        # ||x - c||^2 = ||x||^2 - 2 x.c + ||c||^2; ||x||^2 does not change the argmin
        partial = torch.addmm(centroid_norms, chunk, centroids.T, alpha=-2.0)
        best, nearest = partial.min(dim=1)
        labels[start:stop] = nearest
        distances[start:stop] = (best + point_norms[start:stop]).clamp(min=0)
        if accumulate:
            one_hot = torch.nn.functional.one_hot(nearest, k).to(points.dtype)
            sums.addmm_(one_hot.T, chunk)
            counts += one_hot.sum(0)
    return labels, distances, sums, counts


@torch.no_grad()
def kmeans_plus_plus(features: Tensor, num_clusters: int, generator: torch.Generator) -> Tensor:
    """Greedy k-means++ seeding of ``(num_clusters, D)`` centroids from ``features`` ``(n, D)``.

    The first centroid is a uniformly drawn point. Each next one is the best of
    ``2 + ln(num_clusters)`` candidates drawn with probability proportional to
    the squared distance to the nearest centroid so far: the candidate that
    lowers the total squared distance most (as scikit-learn seeds). Plain
    k-means++ with one draw per step often splits a large cluster and merges two
    small ones when the cluster sizes are long-tailed.
    """
    points = features.float()
    n = points.shape[0]
    point_norms = (points * points).sum(1)
    num_candidates = 2 + int(math.log(num_clusters))
    first = torch.randint(n, (1,), generator=generator, device=generator.device).to(points.device)
    centroids = [points[first[0]]]

    def squared_distances_to(candidates: Tensor) -> Tensor:  # (c, D) -> (c, n)
        cross = candidates @ points.T
        return (point_norms - 2 * cross + (candidates * candidates).sum(1, keepdim=True)).clamp(
            min=0
        )

    closest = squared_distances_to(centroids[0].unsqueeze(0))[0]
    for _ in range(1, num_clusters):
        cumulative = closest.double().cumsum(0)
        if float(cumulative[-1]) <= 0:  # every point coincides with a centroid: duplicates
            picks = torch.randint(
                n, (num_candidates,), generator=generator, device=generator.device
            )
        else:  # inverse-CDF draws: torch.multinomial is limited to 2^24 categories
            uniform = torch.rand(
                num_candidates, generator=generator, device=generator.device, dtype=torch.float64
            )
            picks = torch.searchsorted(cumulative, uniform.to(points.device) * cumulative[-1])
        candidates = points[picks.to(points.device).clamp(max=n - 1)]
        potentials = torch.minimum(closest, squared_distances_to(candidates))  # (c, n)
        best = int(potentials.double().sum(1).argmin())
        centroids.append(candidates[best])
        closest = potentials[best]
    return torch.stack(centroids)


def _adjusted_rand_index(first: Tensor, second: Tensor) -> float:
    """sklearn's ARI of two labelings of the same samples (1.0 when there are none)."""
    if first.numel() == 0:
        return 1.0
    from sklearn.metrics import adjusted_rand_score

    return float(adjusted_rand_score(first.cpu().numpy(), second.cpu().numpy()))
