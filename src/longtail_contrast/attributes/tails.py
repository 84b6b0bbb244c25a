"""Long-tail evaluation subsets: Top 1–5 %, Rest and All by any per-sample value (SAIL §4.1.2)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from ..checks import check_features, check_real, check_valid

__all__ = ["tail_mask", "tail_subsets"]


def tail_mask(values: Tensor, top_percent: float, valid: Tensor | None = None) -> Tensor:
    """The samples whose value is among the largest ``top_percent`` % of the valid ones.

    Parameters
    ----------
    values : Tensor
        ``(N,)`` per-sample values (an attribute, a model's minFDE, ...).
    top_percent : float
        In ``(0, 100]``; the tail holds ``ceil(top_percent / 100 * n_valid)`` samples.
    valid : Tensor, optional
        ``(N,)`` bool; invalid samples are never in the tail.

    Returns
    -------
    Tensor
        ``(N,)`` bool. Ties are broken by index (a stable descending sort), so
        the size is exact and the result reproducible.
    """
    check_features("values", values, "(N,)", 1)
    top_percent = check_real("top_percent", top_percent)
    if not 0 < top_percent <= 100:
        raise ValueError(f"top_percent must lie in (0, 100], got {top_percent}")
    valid = check_valid("valid", valid, tuple(values.shape), values.device)
    num_valid = int(valid.sum())
    # round away floating-point dust (1% of 300 must be 3, not 4)
    size = math.ceil(round(top_percent * num_valid / 100, 9))
    ranked = torch.where(valid, values.to(torch.float64), float("-inf"))
    order = torch.sort(ranked, descending=True, stable=True).indices
    mask = torch.zeros_like(valid)
    mask[order[:size]] = True
    return mask & valid


def tail_subsets(
    values: Tensor, percents: Sequence[float] = (1, 2, 3, 4, 5), valid: Tensor | None = None
) -> dict[str, Tensor]:
    """The paper's evaluation subsets: ``"Top p%"`` for each ``p``, ``"Rest"`` and ``"All"``.

    Parameters
    ----------
    values : Tensor
        ``(N,)`` per-sample values.
    percents : Sequence[float]
        The tail sizes, in percent.
    valid : Tensor, optional
        ``(N,)`` bool.

    Returns
    -------
    dict[str, Tensor]
        ``(N,)`` bool masks, nested (Top 1% ⊆ Top 2% ⊆ …); ``"Rest"`` is the valid
        samples outside the largest Top subset, ``"All"`` every valid sample.
    """
    check_features("values", values, "(N,)", 1)
    if isinstance(percents, str) or not isinstance(percents, Sequence) or not percents:
        raise ValueError(f"percents must be a sequence of tail sizes in percent, got {percents!r}")
    valid = check_valid("valid", valid, tuple(values.shape), values.device)
    subsets = {f"Top {_format_percent(p)}%": tail_mask(values, p, valid) for p in percents}
    largest = subsets[f"Top {_format_percent(max(percents))}%"]
    subsets["Rest"] = valid & ~largest
    subsets["All"] = valid.clone()
    return subsets


def _format_percent(percent: float) -> str:
    return f"{percent:g}"
