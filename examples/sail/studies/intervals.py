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
from typing import NamedTuple, TypeVar

import torch
from torch import Tensor

__all__ = ["Change", "paired_change", "paired_changes", "percent_change"]

Mean = TypeVar("Mean", float, Tensor)
_CHUNK = 64  # bootstrap draws per batch: (64, S, |T|) indices at a time


class Change(NamedTuple):
    """A mean paired change in % (negative: the variant is better) with its interval."""

    percent: float
    low: float
    high: float


def percent_change(ours: Mean, plain: Mean) -> Mean:
    r"""$\Delta_s$ of the module docstring from the two mean errors (floats, or tensors of
    any shape, elementwise), in %."""
    return 100 * (ours - plain) / plain


def _change(ours: Tensor, plain: Tensor) -> Tensor:
    """``(..., W)`` errors → ``(...)`` changes of the mean, in %."""
    return percent_change(ours.mean(dim=-1), plain.mean(dim=-1))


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
    changes = paired_changes(
        {"": ours}, plain, subset, resamples=resamples, confidence=confidence, seed=seed
    )
    return changes[""]


def paired_changes(
    ours: Mapping[str, Mapping[int, Tensor]],
    plain: Mapping[int, Tensor],
    subset: Tensor,
    *,
    resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, Change]:
    """`paired_change` of several variants against the same ``plain`` (variant → seed →
    ``(W,)`` errors), each over the seeds it shares with ``plain``: the variants of the same
    seeds share the bootstrap's draws, as separate calls with the same ``seed`` would draw
    them, so that the draws are made and counted once."""
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be an integer >= 1, got {resamples!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if not isinstance(subset, Tensor) or subset.dtype != torch.bool or subset.dim() != 1:
        raise ValueError("subset must be a (W,) bool tensor")
    windows = subset.nonzero().squeeze(1)
    if len(windows) == 0:
        raise ValueError("subset must hold at least one window")
    groups: dict[tuple[int, ...], list[str]] = {}
    for name, errors in ours.items():
        seeds = tuple(sorted(set(errors) & set(plain)))
        if not seeds:
            raise ValueError("ours and plain must share at least one seed")
        groups.setdefault(seeds, []).append(name)
    changes = {}
    for seeds, names in groups.items():
        plain_t = _stacked(plain, seeds, subset, windows)  # (S, |T|)
        if bool((plain_t.mean(dim=1) <= 0).any()):
            raise ValueError("plain's mean error over the subset must be > 0 for every seed")
        ours_t = torch.stack([_stacked(ours[name], seeds, subset, windows) for name in names])
        draws = _resampled_changes(ours_t, plain_t, resamples, seed)  # (B, V)
        tail = (1 - float(confidence)) / 2
        levels = torch.tensor([tail, 1 - tail], dtype=draws.dtype)
        bounds = torch.quantile(draws, levels, dim=0)  # (2, V)
        means = _change(ours_t, plain_t).mean(dim=1)  # (V,)
        for index, name in enumerate(names):
            changes[name] = Change(
                float(means[index]), float(bounds[0, index]), float(bounds[1, index])
            )
    return {name: changes[name] for name in ours}


def _stacked(
    errors: Mapping[int, Tensor], seeds: tuple[int, ...], subset: Tensor, windows: Tensor
) -> Tensor:
    """``(S, |T|)`` float64 errors of ``seeds`` on the subset's windows, checked."""
    rows = []
    for s in seeds:
        if errors[s].shape != subset.shape:
            raise ValueError(
                f"seed {s}: errors must be (W,) = {tuple(subset.shape)} like subset, got "
                f"{tuple(errors[s].shape)}"
            )
        rows.append(errors[s].double()[windows])
    stacked = torch.stack(rows)
    if not bool(torch.isfinite(stacked).all()):
        raise ValueError("errors must be finite")
    return stacked


def _resampled_changes(ours: Tensor, plain: Tensor, resamples: int, seed: int) -> Tensor:
    r"""``(V, S, |T|)`` and ``(S, |T|)`` errors → ``(B, V)`` bootstrap draws of $\Delta$: per
    draw, ``S`` seeds drawn with replacement and, for each, ``|T|`` windows drawn with
    replacement, the same for every variant and for ``plain``."""
    variants, count, size = ours.shape
    # (|T|, (V + 1) S): plain's seeds, then each variant's
    errors = torch.cat([plain, ours.reshape(variants * count, size)]).T
    generator = torch.Generator().manual_seed(seed)
    changes = []
    for start in range(0, resamples, _CHUNK):
        draws = min(_CHUNK, resamples - start)
        drawn_seeds = torch.randint(count, (draws, count), generator=generator)  # (b, S)
        drawn_windows = torch.randint(size, (draws, count, size), generator=generator)
        # how often each window is drawn in each (draw, seed slot): the resampled sums of
        # every model and seed are then one product, instead of a gather of |T| per model
        slots = size * torch.arange(draws * count).view(draws, count, 1)
        times = torch.bincount((drawn_windows + slots).flatten(), minlength=draws * count * size)
        sums = times.view(draws * count, size).double() @ errors
        sums = sums.view(draws, count, variants + 1, count)  # (b, slot, model, seed)
        picked = drawn_seeds.view(draws, count, 1, 1).expand(-1, -1, variants + 1, 1)
        means = sums.gather(3, picked).squeeze(3) / size  # (b, slot, model): the drawn seed's
        relative = 100 * (means[..., 1:] - means[..., :1]) / means[..., :1]  # (b, S, V)
        changes.append(relative.mean(dim=1))
    return torch.cat(changes)
