"""EvolvingFeatureClustering modules with filled banks and a drifting run, for the tests here."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor

from longtail_contrast import EvolvingFeatureClustering

BACKENDS = ("faiss", "torch")
EQUAL_SIZES = (200, 200, 200, 200, 200)


def clustered(
    features: Tensor,
    *,
    backend: str,
    num_clusters: int,
    seed: int = 0,
    niter: int = 20,
    n_init: int = 1,
    bank_dtype: torch.dtype = torch.float32,
) -> EvolvingFeatureClustering:
    """A module whose bank holds ``features`` (row i at index i), clustered once at epoch 0."""
    num_samples, dim = features.shape
    efc = EvolvingFeatureClustering(
        num_samples,
        dim,
        num_clusters=num_clusters,
        warmup_epochs=0,
        recluster_every=1,
        backend=backend,
        niter=niter,
        n_init=n_init,
        seed=seed,
        bank_dtype=bank_dtype,
    )
    efc.update(features, torch.arange(num_samples))
    assert efc.recluster_if_due(0)
    return efc


def all_labels(efc: EvolvingFeatureClustering) -> Tensor:
    return efc.labels(torch.arange(efc.bank.shape[0]))


def loose_epoch_batch(epoch: int, num_samples: int = 300, dim: int = 4) -> tuple[Tensor, Tensor]:
    """Deterministic per-epoch features of overlapping, drifting blobs for some of the samples.

    Epoch e writes a random half of the first 150 + 10 e samples, so samples keep arriving until
    epoch 15. The blobs overlap, so the k-means result depends on its initialisation: runs agree
    only if every random choice is reproduced.
    """
    centres = torch.Generator().manual_seed(7)
    base = torch.randn(3, dim, generator=centres) * 3.0
    members = torch.arange(num_samples) % 3
    generator = torch.Generator().manual_seed(1000 + epoch)
    features = base[members] + 0.05 * epoch + torch.randn(num_samples, dim, generator=generator)
    available = min(num_samples, 150 + 10 * epoch)
    indices = torch.randperm(available, generator=generator)[: available // 2]
    return features[indices], indices


def run_loose_epochs(efc: EvolvingFeatureClustering, epochs: Iterable[int]) -> list[Tensor]:
    """Update then step for each epoch; return the labels after each clustering."""
    history = []
    for epoch in epochs:
        efc.update(*loose_epoch_batch(epoch))
        if efc.recluster_if_due(epoch):
            history.append(all_labels(efc))
    return history


def loose_module(backend: str = "torch") -> EvolvingFeatureClustering:
    return EvolvingFeatureClustering(
        300, 4, num_clusters=4, warmup_epochs=10, recluster_every=4, backend=backend, seed=3
    )
