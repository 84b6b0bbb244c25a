"""Logits over a masked set, ready for a log-sum-exp or a log-softmax that stays NaN-free (in
value and gradient) when a row's set is empty: AMCL's weights over the selected negatives and
FDCL's denominator over the negatives both need it."""

from __future__ import annotations

import torch
from torch import Tensor


def masked_logits(
    logits: Tensor, keep: Tensor, dim: int | tuple[int, ...]
) -> tuple[Tensor, Tensor]:
    r"""``logits`` with the entries outside ``keep`` at $-\infty$, and ``has``, whether each
    row keeps any (``keep.any(dim, keepdim=True)``).

    A row that keeps nothing is filled with the finite dummy 0 instead: its reduction over
    ``dim`` would be NaN (and so would the gradient of everything upstream); mask the
    reduction's result where ``has`` is False.

    Parameters
    ----------
    logits : Tensor
        Any shape.
    keep : Tensor
        Bool, ``logits``' shape: the entries in the set.
    dim : int or tuple of int
        The dimensions that the set runs over.
    """
    has = keep.any(dim=dim, keepdim=True)
    # one select against a per-row fill: cheaper than two full-size masked fills
    outside = torch.where(has, float("-inf"), 0.0).to(logits.dtype)
    return torch.where(keep, logits, outside), has
