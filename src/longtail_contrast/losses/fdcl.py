"""Focused Decoupled Contrastive Learning (FDCL), SAIL §3.8 and Algorithm 2."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..checks import (
    REDUCTIONS,
    check_choice,
    check_features,
    check_labels,
    check_non_negative,
    check_positive,
    check_real,
    check_valid,
    compute_dtype,
    connected_zero,
    reduce_loss,
)
from ._masked import masked_logits
from ._unit import unit_vectors

__all__ = ["FDCLLoss"]

WEIGHTINGS = ("logit", "log_prob")
DENOMINATORS = ("decoupled", "full")


class FDCLLoss(nn.Module):
    r"""Supervised contrastive loss with class-aware and focusing weights on the positives.

    Every one of the $2N$ views is an anchor $q_i$. Its positives are
    the other view $q_i^+$ and the set $\mathcal{P}_i$ of both views of
    every other sample with the same (pseudo-)label; its negatives
    $\mathcal{N}_i$ are the views with another label. With cosine
    similarities $s_{it} = \langle q_i, q_t \rangle$,

    $$
    w_r(q_t) = \begin{cases}
        \alpha(|\mathcal{P}_i| + 1) & q_t = q_i^+ \\
        (1 - \alpha)(|\mathcal{P}_i| + 1)/|\mathcal{P}_i| & q_t \in \mathcal{P}_i
    \end{cases}, \qquad
    w_t = w_r(q_t)\,(1 - s_{it})^{\eta},
    $$

    $$
    L_i = \frac{-1}{|\mathcal{P}_i| + 1} \sum_{q_t \in \{q_i^+\} \cup \mathcal{P}_i}
        \log \frac{\exp(w_t\, s_{it} / \tau_f)}
                  {\sum_{q_m \in \{q_t\} \cup \mathcal{N}_i} \exp(s_{im} / \tau_f)} .
    $$

    Parameters
    ----------
    temperature : float
        $\tau_f$ (the paper gives none; 0.1 is SupCon's).
    alpha : float
        $\alpha \in (0, 1)$, the share of the other view (the paper gives
        none; 1/7 is DSCL's released default, $\beta = 6$).
    focusing : float
        $\eta \ge 0$ (the paper gives none; 1 is a mild focus). 0 turns the
        focusing weight off.
    weighting : {"logit", "log_prob"}
        ``"logit"`` is the paper's formula: $w_t$ multiplies the positive's
        logit in the numerator. ``"log_prob"`` multiplies the log-probability
        (DSCL's form).
    denominator : {"decoupled", "full"}
        ``"decoupled"`` is the paper's $\{q_t\} \cup \mathcal{N}_i$;
        ``"full"`` sums over every other view (SupCon's).
    detach_focus : bool
        Treat the focusing weight $(1 - s_{it})^\eta$ as a constant. Without
        it, $(1-s)^\eta s$ peaks at $s = 1/(1+\eta)$ and the numerator
        would push easier positives apart. In the ``"logit"`` form the unweighted
        denominator still pushes a positive apart whenever its weight $w_t$ is
        below its softmax share $p_t$; ``"log_prob"`` pulls every positive.
    reduction : {"mean", "sum", "none"}
        ``"none"`` returns ``(N, 2)``: one loss per anchor (sample, view).

    Notes
    -----
    A label of ``-1`` means "no pseudo-label yet": the sample is its own class,
    with only its other view as positive. When $\mathcal{P}_i$ is empty
    the whole positive weight goes to $q_i^+$ ($w_r = 1$, DSCL's
    normalisation, where the paper's first case would give $\alpha$ and its
    second is undefined).
    ``weighting="log_prob"``, ``denominator="full"``, ``focusing=0`` is the DSCL
    loss. Everything is computed in log space, in float32 (float64 stays
    float64), also under autocast.

    Examples
    --------
    >>> loss_fn = FDCLLoss()
    >>> features = torch.randn(16, 2, 32, requires_grad=True)
    >>> labels = torch.randint(-1, 5, (16,))
    >>> loss_fn(features, labels).backward()
    """

    def __init__(
        self,
        *,
        temperature: float = 0.1,
        alpha: float = 1 / 7,
        focusing: float = 1.0,
        weighting: str = "logit",
        denominator: str = "decoupled",
        detach_focus: bool = True,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        self.temperature = check_positive("temperature", temperature)
        self.alpha = check_real("alpha", alpha)
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
        self.focusing = check_non_negative("focusing", focusing)
        self.weighting = check_choice("weighting", weighting, WEIGHTINGS)
        self.denominator = check_choice("denominator", denominator, DENOMINATORS)
        self.detach_focus = bool(detach_focus)
        self.reduction = check_choice("reduction", reduction, REDUCTIONS)

    def forward(self, features: Tensor, labels: Tensor, *, valid: Tensor | None = None) -> Tensor:
        """FDCL loss of two views per sample.

        Parameters
        ----------
        features : Tensor
            ``(N, 2, D)`` embeddings of two views of each sample.
        labels : Tensor
            ``(N,)`` integer pseudo-labels, ``-1`` for "none yet".
        valid : Tensor, optional
            ``(N,)`` bool, True = valid. Invalid samples take no part at all.

        Returns
        -------
        Tensor
            Scalar, or ``(N, 2)`` for ``reduction="none"`` (0 where invalid).
        """
        check_features("features", features, "(N, 2, D)", 3)
        if features.shape[1] != 2:
            raise ValueError(
                f"features must be (N, 2, D) with two views, got {tuple(features.shape)}"
            )
        n = features.shape[0]
        check_labels("labels", labels, n)
        if bool((labels < -1).any()):
            raise ValueError("labels must be >= 0, or -1 for 'no pseudo-label'")
        keep = check_valid("valid", valid, (n,), features.device)

        with torch.autocast(device_type=features.device.type, enabled=False):
            views = unit_vectors(features.to(compute_dtype(features)), dim=2)
            if valid is not None:
                views, labels = views[keep], labels[keep]
            count = views.shape[0]
            stacked = torch.cat([views[:, 0], views[:, 1]], dim=0)  # view-major (2N', D)
            per_anchor = _fdcl_from_similarity(
                stacked @ stacked.T,
                labels,
                temperature=self.temperature,
                alpha=self.alpha,
                focusing=self.focusing,
                weighting=self.weighting,
                denominator=self.denominator,
                detach_focus=self.detach_focus,
            )
            per_anchor = per_anchor.view(2, count).T
            if valid is not None:
                per_anchor = per_anchor.new_zeros(n, 2).masked_scatter(
                    keep.unsqueeze(1).expand(n, 2), per_anchor
                )
        per_anchor = per_anchor + connected_zero(features)  # even when nothing is valid
        return reduce_loss(per_anchor, keep.unsqueeze(1).expand(n, 2), self.reduction, features)

    def extra_repr(self) -> str:
        return (
            f"temperature={self.temperature}, alpha={self.alpha}, focusing={self.focusing}, "
            f"weighting={self.weighting!r}, denominator={self.denominator!r}, "
            f"detach_focus={self.detach_focus}, reduction={self.reduction!r}"
        )


def _fdcl_from_similarity(
    similarity: Tensor,
    labels: Tensor,
    *,
    temperature: float,
    alpha: float,
    focusing: float,
    weighting: str,
    denominator: str,
    detach_focus: bool,
) -> Tensor:
    r"""Per-anchor FDCL losses from the cosine-similarity matrix of all views.

    $$
    L_i = \frac{-1}{|\mathcal{P}_i| + 1} \sum_{q_t \in \{q_i^+\} \cup \mathcal{P}_i}
        \Big[ w_r(q_t) (1 - s_{it})^{\eta} \frac{s_{it}}{\tau_f}
              - \operatorname{LSE}_{q_m \in \{q_t\} \cup \mathcal{N}_i}
                \frac{s_{im}}{\tau_f} \Big]
    $$

    (``weighting="logit"``, ``denominator="decoupled"``; the other options
    change the bracket as described in `FDCLLoss`).

    Parameters
    ----------
    similarity : Tensor
        ``(2N, 2N)`` cosine similarities; row ``a`` is view ``a // N`` of sample ``a % N``.
    labels : Tensor
        ``(N,)`` labels, ``-1`` = own class.

    Returns
    -------
    Tensor
        ``(2N,)`` loss of each anchor, in the row order of ``similarity``.
    """
    n = labels.shape[0]
    eye = torch.eye(n, dtype=torch.bool, device=similarity.device)
    same_label = (labels.unsqueeze(1) == labels.unsqueeze(0)) & (labels >= 0).unsqueeze(1)
    positive_set = same_label & ~eye  # P_i at sample level: both views of each member count
    num_positives = 2 * positive_set.sum(dim=1).to(similarity.dtype)  # |P_i|, (N,)
    other_view_weight = torch.where(num_positives > 0, alpha * (num_positives + 1), 1.0)
    positive_set_weight = (1 - alpha) * (num_positives + 1) / num_positives.clamp(min=1)

    # (view, sample, view, sample) layout: the sample-level sets broadcast over both views
    logits = (similarity / temperature).view(2, n, 2, n)
    focus_source = (similarity.detach() if detach_focus else similarity).view(2, n, 2, n)
    # q_i^+ of view v of sample i is view 1 - v of sample i
    other_logit = _other_view(logits)  # (2, N)
    other_focus = _focusing_weight(_other_view(focus_source), focusing)

    if denominator == "decoupled":
        # N_i at sample level, as a (N, N) bias that both views of each sample share: 0 on
        # the negatives, -inf elsewhere, 0 in a row without any (its lse is masked below)
        zeros = torch.zeros(n, n, dtype=logits.dtype, device=logits.device)
        bias, has_negatives = masked_logits(zeros, ~(same_label | eye), dim=1)
        negative_lse = torch.logsumexp(logits + bias[None, :, None, :], dim=(2, 3))
        negative_lse = negative_lse.masked_fill(~has_negatives.view(1, n), float("-inf"))  # (2, N)
        other_log_denominator = torch.logaddexp(other_logit, negative_lse)  # (2, N)
    else:
        self_mask = torch.eye(2 * n, dtype=torch.bool, device=similarity.device).view(2, n, 2, n)
        all_lse = torch.logsumexp(logits.masked_fill(self_mask, float("-inf")), dim=(2, 3))
        other_log_denominator = all_lse

    other_weight = other_view_weight * other_focus  # w_fdcl(q_i^+), (2, N)
    if weighting == "logit":
        total = other_weight * other_logit - other_log_denominator
    else:
        total = other_weight * (other_logit - other_log_denominator)

    if bool(positive_set.any()):
        focus = _focusing_weight(focus_source, focusing)
        if denominator == "decoupled":
            set_log_denominator = torch.logaddexp(logits, negative_lse[:, :, None, None])
        else:
            set_log_denominator = all_lse[:, :, None, None].expand_as(logits)
        if weighting == "logit":
            weighted = _sum_over_set(focus * logits, positive_set)
            unweighted = _sum_over_set(set_log_denominator, positive_set)
            total = total + positive_set_weight * weighted - unweighted
        else:
            weighted = _sum_over_set(focus * (logits - set_log_denominator), positive_set)
            total = total + positive_set_weight * weighted
    return (-total / (num_positives + 1)).reshape(2 * n)


def _other_view(matrix: Tensor) -> Tensor:
    """``(2, N)`` entries ``matrix[v, i, 1 - v, i]`` of a ``(2, N, 2, N)`` tensor."""
    return torch.stack([matrix[0, :, 1].diagonal(), matrix[1, :, 0].diagonal()])


def _sum_over_set(values: Tensor, members: Tensor) -> Tensor:
    """``(2, N)`` sums of ``values (2, N, 2, N)`` over both views of the ``members (N, N)``."""
    return (values.sum(dim=2) * members.to(values.dtype)).sum(dim=2)


def _focusing_weight(similarity: Tensor, focusing: float) -> Tensor:
    r"""The focusing weight $w_f = \max(1 - s, 0)^\eta$.

    Rounding can put a cosine similarity a hair above 1; the clamp keeps the
    base non-negative. For $\eta < 1$ the slope of $x^\eta$ is infinite at 0,
    so a base of 0 goes through ``where`` and gets weight 0 with a zero
    gradient instead of a NaN.
    """
    if focusing == 0:
        return similarity.new_ones(())
    distance = (1 - similarity).clamp(min=0)
    if focusing == 1:
        return distance
    if focusing > 1:
        return distance.pow(focusing)
    nonzero = distance > 0
    return torch.where(nonzero, torch.where(nonzero, distance, 1.0).pow(focusing), 0.0)
