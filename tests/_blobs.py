"""Shared test data: well-separated Gaussian blobs and partition comparisons.

Nothing here imports ``longtail_contrast``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from sklearn.metrics import adjusted_rand_score
from torch import Tensor

LONG_TAILED_SIZES: tuple[int, ...] = (500, 200, 80, 30, 10)


def blob_centres(
    num_blobs: int,
    dim: int,
    *,
    min_distance: float,
    generator: torch.Generator,
    max_tries: int = 10_000,
) -> Tensor:
    """``num_blobs`` random centres in ``dim`` dimensions, pairwise at least ``min_distance`` apart.

    Rejection sampling in a box wide enough that a free spot is always easy to find.
    """
    side = 2.0 * min_distance * num_blobs
    centres: list[Tensor] = []
    for _ in range(max_tries):
        if len(centres) == num_blobs:
            break
        candidate = (torch.rand(dim, generator=generator, dtype=torch.float64) - 0.5) * side
        if all(torch.linalg.vector_norm(candidate - c) >= min_distance for c in centres):
            centres.append(candidate)
    if len(centres) != num_blobs:
        raise RuntimeError(f"could not place {num_blobs} centres {min_distance} apart in {dim}-D")
    return torch.stack(centres)


def make_blobs(
    sizes: Sequence[int],
    dim: int,
    *,
    min_distance: float = 20.0,
    sigma: float = 1.0,
    seed: int = 0,
    shuffle: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """Isotropic Gaussian blobs of the given sizes with centres ``>= min_distance`` apart.

    Returns
    -------
    features : (N, dim) float32, N = sum(sizes)
    truth : (N,) int64, the blob of each row
    centres : (len(sizes), dim) float32
    """
    generator = torch.Generator().manual_seed(seed)
    centres = blob_centres(len(sizes), dim, min_distance=min_distance, generator=generator)
    truth = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(list(sizes)))
    noise = torch.randn(len(truth), dim, generator=generator, dtype=torch.float64) * sigma
    features = centres[truth] + noise
    if shuffle:
        order = torch.randperm(len(truth), generator=generator)
        features, truth = features[order], truth[order]
    return features.float(), truth, centres.float()


def ari(a: Tensor, b: Tensor) -> float:
    """Adjusted Rand Index between two labelings of the same samples."""
    return float(adjusted_rand_score(a.cpu().numpy(), b.cpu().numpy()))


# every persistent buffer of EvolvingFeatureClustering (its whole state)
EFC_BUFFERS = (
    "bank",
    "seen",
    "assignments",
    "centroids",
    "centroid_valid",
    "stability_history",
    "cluster_epochs",
    "last_epoch",
    "shard_layout",
)
