r"""Paired bootstrap intervals for a variant's change against the plain predictor.

A study compares a variant with variant 0 trained with the same seed, on the same test windows
and on one subset of them (e.g. the Top 1 % by a fixed ranking). Per seed $s$ the change of the
mean error over the subset $T$ is

$$
\Delta_s = 100 \, \frac{\bar e^{ours}_{s,T} - \bar e^{plain}_{s,T}}{\bar e^{plain}_{s,T}} \ \%,
\qquad \Delta = \frac{1}{S} \sum_s \Delta_s .
$$

`paired_change` gives $\Delta$ and a percentile bootstrap interval that resamples at both
levels where the uncertainty lies: the seeds (drawn with replacement) and, within each drawn
seed, the windows of $T$ (drawn with replacement, the same draw for both models, so that the
pairing of the two errors of a window is kept).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["Change", "paired_change"]

_CHUNK = 64  # bootstrap draws per batch: (64, S, |T|) indices at a time


class Change(NamedTuple):
    """A mean paired change in % (negative: the variant is better) with its interval."""

    percent: float
    low: float
    high: float


def _change(ours: Tensor, plain: Tensor) -> Tensor:
    """``(..., W)`` errors → ``(...)`` changes of the mean, in %."""
    return 100 * (ours.mean(dim=-1) - plain.mean(dim=-1)) / plain.mean(dim=-1)


def paired_change(
    ours: Mapping[int, Tensor],
    plain: Mapping[int, Tensor],
    subset: Tensor,
    *,
    resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Change:
    r"""$\Delta$ and its paired bootstrap interval (module docstring).

    Parameters
    ----------
    ours, plain : Mapping[int, Tensor]
        Seed → ``(W,)`` per-window errors (e.g. minFDE) of the variant and of variant 0, over
        the same windows in the same order. The seeds both have are compared; there must be
        at least one.
    subset : Tensor
        ``(W,)`` bool, the windows of $T$ (fixed across seeds, e.g. by a ranking that is not
        the compared models' own); at least one, with a positive mean error of ``plain``.
    resamples : int
        Bootstrap draws.
    confidence : float
        Of the interval, in (0, 1).
    seed : int
        Of the bootstrap's generator: the same inputs and seed give the same interval.

    Returns
    -------
    Change
        ``percent`` = $\Delta$; ``low``, ``high`` = the percentile interval.
    """
    seeds = sorted(set(ours) & set(plain))
    if not seeds:
        raise ValueError("ours and plain must share at least one seed")
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be an integer >= 1, got {resamples!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if not isinstance(subset, Tensor) or subset.dtype != torch.bool or subset.dim() != 1:
        raise ValueError("subset must be a (W,) bool tensor")
    windows = subset.nonzero().squeeze(1)
    if len(windows) == 0:
        raise ValueError("subset must hold at least one window")
    pairs = []
    for s in seeds:
        a, b = ours[s], plain[s]
        if a.shape != subset.shape or b.shape != subset.shape:
            raise ValueError(
                f"seed {s}: errors must be (W,) = {tuple(subset.shape)} like subset, got "
                f"{tuple(a.shape)} and {tuple(b.shape)}"
            )
        pairs.append((a.double()[windows], b.double()[windows]))
    ours_t = torch.stack([a for a, _ in pairs])  # (S, |T|)
    plain_t = torch.stack([b for _, b in pairs])
    if not bool(torch.isfinite(ours_t).all() and torch.isfinite(plain_t).all()):
        raise ValueError("errors must be finite")
    if bool((plain_t.mean(dim=1) <= 0).any()):
        raise ValueError("plain's mean error over the subset must be > 0 for every seed")

    generator = torch.Generator().manual_seed(seed)
    count, size = len(seeds), len(windows)
    changes = []
    for start in range(0, resamples, _CHUNK):
        draws = min(_CHUNK, resamples - start)
        drawn_seeds = torch.randint(count, (draws, count), generator=generator)  # (b, S)
        drawn_windows = torch.randint(size, (draws, count, size), generator=generator)
        rows = drawn_seeds.unsqueeze(-1).expand(-1, -1, size)
        changes.append(
            _change(ours_t[rows, drawn_windows], plain_t[rows, drawn_windows]).mean(dim=1)
        )
    changes = torch.cat(changes)  # (B,)
    tail = (1 - float(confidence)) / 2
    low, high = torch.quantile(changes, torch.tensor([tail, 1 - tail], dtype=changes.dtype))
    return Change(float(_change(ours_t, plain_t).mean()), float(low), float(high))
