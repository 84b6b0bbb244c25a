"""Samplers driven by pseudo-labels: a class-balanced re-sampling baseline for the long tail."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import torch
from torch import Tensor
from torch.utils.data import Sampler

from . import distributed
from .checks import check_count, check_labels

__all__ = ["PseudoLabelBalancedSampler"]


class PseudoLabelBalancedSampler(Sampler[int]):
    r"""Draw dataset indices with probability inversely proportional to their cluster's size.

    With pseudo-labels $PL_i$ (e.g. from `EvolvingFeatureClustering`),
    sample $i$ is drawn with weight $1 / |\{j : PL_j = PL_i\}|$, so every
    cluster (and the group of samples still labelled ``-1``) is drawn equally
    often; before any label exists every sample has the same weight. Draws are
    with replacement and reproducible: epoch ``e`` uses a generator seeded
    with ``seed + e`` (call `set_epoch` each epoch). Draws use the inverse CDF
    of the weights, so datasets beyond `torch.multinomial`'s 2^24 categories
    work.

    Parameters
    ----------
    labels_fn : Callable[[], Tensor]
        Returns the ``(num_samples,)`` int64 pseudo-labels, ``-1`` for none;
        called at the start of every iteration over the sampler, so a new
        clustering takes effect at the next pass.
        E.g. ``lambda: efc.labels(torch.arange(num_samples))``.
    num_samples : int
        Dataset size.
    num_draws : int, optional
        Draws per epoch over all ranks (default ``num_samples``).
    seed : int
        Base seed; must be the same on every rank.
    rank, world_size : int, optional
        This process's share of the draws; default ``torch.distributed``'s (0 and 1
        when it is not initialised).

    Notes
    -----
    Under ``torch.distributed`` every rank draws the same global sequence of
    ``ceil(num_draws / world_size) * world_size`` indices and keeps the
    positions ``rank, rank + world_size, ...``: the ranks' shares are disjoint
    parts of one draw (an index may still occur on two ranks, as it may occur
    twice on one, because the draw is with replacement).

    Examples
    --------
    >>> labels = torch.tensor([0, 0, 0, 0, 1, -1])
    >>> sampler = PseudoLabelBalancedSampler(lambda: labels, num_samples=6, seed=0)
    >>> len(list(sampler))
    6
    """

    def __init__(
        self,
        labels_fn: Callable[[], Tensor],
        num_samples: int,
        *,
        num_draws: int | None = None,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
    ) -> None:
        self.labels_fn = labels_fn
        self.num_samples = check_count("num_samples", num_samples)
        self.num_draws = (
            self.num_samples if num_draws is None else check_count("num_draws", num_draws)
        )
        self.seed = check_count("seed", seed, 0)
        self.world_size = (
            distributed.world_size()
            if world_size is None
            else check_count("world_size", world_size)
        )
        self.rank = distributed.rank() if rank is None else check_count("rank", rank, 0)
        if not self.rank < self.world_size:
            raise ValueError(f"rank must lie in [0, {self.world_size}), got {self.rank}")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Use the draws of ``epoch`` (an integer >= 0, as `torch.utils.data.DistributedSampler`
        does)."""
        self.epoch = check_count("epoch", epoch, 0)

    def weights(self) -> Tensor:
        """``(num_samples,)`` float64 draw weights from the current labels (not normalised)."""
        labels = self.labels_fn()
        check_labels("labels_fn's labels", labels, self.num_samples)
        labels = labels.cpu()
        if labels.numel() and int(labels.min()) < -1:
            raise ValueError(
                f"labels_fn returned a label of {int(labels.min())}: pseudo-labels are >= 0, "
                "or -1 for none"
            )
        if bool((labels < 0).all()):
            return torch.ones(self.num_samples, dtype=torch.float64)
        _, group_of_sample, sizes = torch.unique(
            labels, return_inverse=True, return_counts=True
        )  # -1 is one group like any label
        return 1.0 / sizes[group_of_sample].to(torch.float64)

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed + self.epoch)
        total = math.ceil(self.num_draws / self.world_size) * self.world_size
        # inverse-CDF draws: torch.multinomial is limited to 2^24 categories
        cumulative = self.weights().cumsum(0)
        uniform = torch.rand(total, generator=generator, dtype=torch.float64)
        draws = torch.searchsorted(cumulative, uniform * cumulative[-1], right=True)
        draws = draws.clamp(max=self.num_samples - 1)
        return iter(draws[self.rank :: self.world_size].tolist())

    def __len__(self) -> int:
        return math.ceil(self.num_draws / self.world_size)
