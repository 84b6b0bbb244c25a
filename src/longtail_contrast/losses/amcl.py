"""Adaptive Momentum Contrastive Learning (AMCL), SAIL §3.6 and Algorithm 1."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .. import distributed
from .._state import LoadsWhole
from ..checks import (
    REDUCTIONS,
    check_choice,
    check_count,
    check_features,
    check_labels,
    check_positive,
    check_valid,
    compute_dtype,
    connected_zero,
    reduce_loss,
)
from ._masked import masked_logits
from ._mining import Workspace, hardest_similarities, selected_similarity
from ._unit import unit_vectors

__all__ = ["AMCLLoss", "NegativeQueue", "amcl_loss"]


class NegativeQueue(LoadsWhole):
    """A FIFO queue of keys (and their dataset indices) kept in persistent buffers.

    Writes wrap around modulo ``size``; any batch size is accepted (a batch
    larger than the queue keeps its last ``size`` rows). The pointer and the
    fill count are buffers too, so ``state_dict()`` resumes the queue exactly.

    Parameters
    ----------
    size : int
        Capacity $Q_{\\max}$.
    dim : int
        Key dimension ``D``.

    Attributes
    ----------
    keys : Tensor
        ``(size, D)`` storage; rows ``[0, len(self))`` are filled.
    indices : Tensor
        ``(size,)`` int64 dataset index of each key, ``-1`` when unknown.
    ptr : Tensor
        ``()`` int64 next write position.
    count : Tensor
        ``()`` int64 number of stored keys.
    """

    keys: Tensor
    indices: Tensor
    ptr: Tensor
    count: Tensor

    def __init__(self, size: int, dim: int) -> None:
        super().__init__()
        self.size = check_count("size", size)
        self.dim = check_count("dim", dim)
        self.register_buffer("keys", torch.zeros(self.size, self.dim))
        self.register_buffer("indices", torch.full((self.size,), -1, dtype=torch.long))
        self.register_buffer("ptr", torch.zeros((), dtype=torch.long))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    def __len__(self) -> int:
        return int(self.count)

    @torch.no_grad()
    def enqueue(self, keys: Tensor, indices: Tensor | None = None) -> None:
        """Append ``keys`` ``(B, D)`` and their ``indices`` ``(B,)`` (``None``: unknown, ``-1``)."""
        check_features("keys", keys, f"(B, {self.dim})", 2, width=self.dim)
        batch = keys.shape[0]
        if indices is None:
            indices = torch.full((batch,), -1, dtype=torch.long, device=self.indices.device)
        else:
            check_labels("indices", indices, batch)
            if batch and int(indices.min()) < -1:
                raise ValueError("indices must be dataset indices >= 0, or -1 for unknown")
        if batch == 0:
            return
        skipped = max(batch - self.size, 0)
        keys, indices = keys[skipped:], indices[skipped:]
        start = (int(self.ptr) + skipped) % self.size
        positions = torch.arange(start, start + keys.shape[0], device=self.keys.device) % self.size
        self.keys.index_copy_(0, positions, keys.detach().to(self.keys))
        self.indices.index_copy_(0, positions, indices.to(self.indices))
        self.ptr.fill_((start + keys.shape[0]) % self.size)
        self.count.fill_(min(int(self.count) + batch, self.size))

    def contents(self) -> tuple[Tensor, Tensor]:
        """A copy of the stored ``(keys (L, D), indices (L,))`` in FIFO order, oldest first."""
        count, ptr = int(self.count), int(self.ptr)
        if count < self.size:
            return self.keys[:count].clone(), self.indices[:count].clone()
        order = torch.cat([torch.arange(ptr, self.size), torch.arange(0, ptr)]).to(self.keys.device)
        return self.keys[order], self.indices[order]

    @torch.no_grad()
    def reset(self) -> None:
        """Empty the queue."""
        self.keys.zero_()
        self.indices.fill_(-1)
        self.ptr.zero_()
        self.count.zero_()

    def extra_repr(self) -> str:
        return f"size={self.size}, dim={self.dim}"


class AMCLLoss(nn.Module):
    r"""Momentum contrast with similarity-weighted hard negatives from a queue.

    For a query $q$ with positive key $k^+$ and its top-$N_{neg}$
    hardest queue negatives $s_1^-, \dots, s_{N_{neg}}^-$ (cosine
    similarities),

    $$
    w_i = \frac{\exp(s_i^-/\tau_w)}{\sum_j \exp(s_j^-/\tau_w)}, \qquad
    L_{amcl} = -\log \frac{\exp(s^+/\tau_a)}
                      {\exp(s^+/\tau_a) + \sum_i w_i \exp(s_i^-/\tau_a)} .
    $$

    The keys of the batch are enqueued after the loss is computed (training
    mode only), as in Algorithm 1.

    Parameters
    ----------
    dim : int
        Embedding dimension ``D``.
    queue_size : int
        Queue capacity $Q_{\max}$.
    num_negatives : int
        $N_{neg}$, hard negatives per query (fewer while the queue holds fewer).
    temperature : float
        $\tau_a$.
    weight_temperature : float
        $\tau_w$ of the negative weights.
    weight_norm : {"sum", "mean"}
        ``"sum"`` is the paper's softmax (weights sum to 1). ``"mean"`` multiplies
        the weights by the number of selected negatives (HCL's convention), so
        that $\tau_w \to \infty$ with every queue entry selected is MoCo's
        InfoNCE.
    detach_weights : bool
        Treat $w_i$ as constants (importance weights). The value is the same.
    exclude_same_index : bool
        Never use a queue entry with the query's dataset index as a negative
        (a stale key of the same sample). Needs ``indices`` in `forward`.
    reduction : {"mean", "sum", "none"}
        As in ``torch.nn`` losses; ``"none"`` returns ``(N,)``.

    Notes
    -----
    Similarities are computed once without grad, the negatives are selected
    exactly, and only the selected ones get a gradient (w.r.t. the query). The
    negatives carry no gradient. When the queue is empty, the other keys of the
    batch serve as negatives. Computation is in float32 (float64 inputs stay
    float64), also under autocast. Under ``torch.distributed`` the keys (and
    indices) of every rank are gathered in rank order before enqueue, so all
    queues stay identical, and the empty-queue negatives are the global batch;
    the loss itself covers the local queries (see the docs' "Distributed
    training" page for the gradient convention).

    Examples
    --------
    >>> loss_fn = AMCLLoss(dim=32, queue_size=1024, num_negatives=64)
    >>> q = torch.randn(8, 32, requires_grad=True)
    >>> k = torch.randn(8, 32)
    >>> loss = loss_fn(q, k, indices=torch.arange(8))
    >>> loss.backward()
    >>> len(loss_fn.queue)
    8
    """

    def __init__(
        self,
        dim: int,
        *,
        queue_size: int = 4096,
        num_negatives: int = 256,
        temperature: float = 0.07,
        weight_temperature: float = 0.1,
        weight_norm: str = "sum",
        detach_weights: bool = True,
        exclude_same_index: bool = True,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        check_count("queue_size", queue_size)
        self.dim = check_count("dim", dim)
        self.num_negatives = check_count("num_negatives", num_negatives)
        self.temperature = check_positive("temperature", temperature)
        self.weight_temperature = check_positive("weight_temperature", weight_temperature)
        self.weight_norm = check_choice("weight_norm", weight_norm, ("sum", "mean"))
        self.detach_weights = bool(detach_weights)
        self.exclude_same_index = bool(exclude_same_index)
        self.reduction = check_choice("reduction", reduction, REDUCTIONS)
        self.queue = NegativeQueue(queue_size, self.dim)
        self._workspace = Workspace()

    def forward(
        self,
        query: Tensor,
        key: Tensor,
        *,
        indices: Tensor | None = None,
        valid: Tensor | None = None,
        enqueue: bool = True,
    ) -> Tensor:
        """AMCL loss of ``query`` ``(N, D)`` against ``key`` ``(N, D)`` and the queue.

        Parameters
        ----------
        query : Tensor
            ``(N, D)`` embeddings of the online encoder.
        key : Tensor
            ``(N, D)`` embeddings of the positive view (momentum encoder).
        indices : Tensor, optional
            ``(N,)`` int64 dataset index of each sample (>= 0); stored with the
            keys and used by ``exclude_same_index``.
        valid : Tensor, optional
            ``(N,)`` bool, True = valid. Invalid samples are neither anchors nor enqueued.
        enqueue : bool
            Enqueue the valid keys after the loss (only in training mode).

        Returns
        -------
        Tensor
            Scalar, or ``(N,)`` for ``reduction="none"`` (0 where invalid).
        """
        check_features("query", query, f"(N, {self.dim})", 2, width=self.dim)
        check_features("key", key, f"(N, {self.dim})", 2)
        if key.shape != query.shape:
            raise ValueError(f"key must match query {tuple(query.shape)}, got {tuple(key.shape)}")
        n = query.shape[0]
        keep = check_valid("valid", valid, (n,), query.device)
        if indices is not None:
            check_labels("indices", indices, n)
            if bool((indices < 0).any()):
                raise ValueError("indices must be >= 0 (dataset indices)")

        with torch.autocast(device_type=query.device.type, enabled=False):
            dtype = compute_dtype(query)
            q = unit_vectors(query.to(dtype), dim=1)
            k = unit_vectors(key.to(dtype), dim=1)
            if valid is not None:
                q, k = q[keep], k[keep]
            valid_indices = indices[keep] if indices is not None else None
            per_query = self._per_query_loss(q, k, valid_indices)
            if valid is not None:
                per_query = per_query.new_zeros(n).masked_scatter(keep, per_query)
        per_query = per_query + connected_zero(query)  # even when nothing is valid
        loss = reduce_loss(per_query, keep, self.reduction, query)

        if enqueue and self.training:
            self.queue.enqueue(
                distributed.gather_concat(k.detach()),
                distributed.gather_concat(_indices_or_unknown(valid_indices, k.shape[0], k.device)),
            )
        return loss

    def _per_query_loss(self, q: Tensor, k: Tensor, indices: Tensor | None) -> Tensor:
        n = q.shape[0]
        if n == 0 and distributed.world_size() == 1:
            return q.new_zeros(0)
        positive = (q * k).sum(dim=1)
        if len(self.queue) > 0:
            count = len(self.queue)
            candidates = self.queue.keys[:count].to(q.dtype)
            candidate_indices = self.queue.indices[:count]
            excluded_rows, excluded_cols = self._same_index_pairs(indices, candidate_indices)
        else:  # the other keys of the batch, gathered over all ranks
            candidates = distributed.gather_concat(k.detach())
            candidate_indices = distributed.gather_concat(_indices_or_unknown(indices, n, q.device))
            excluded_rows, excluded_cols = self._same_index_pairs(indices, candidate_indices)
            rows = torch.arange(n, device=q.device)
            own = rows + distributed.local_offset(n, q.device)
            excluded_rows = rows if excluded_rows is None else torch.cat([rows, excluded_rows])
            excluded_cols = own if excluded_cols is None else torch.cat([own, excluded_cols])
        if n == 0 or candidates.shape[0] == 0:
            return q.new_zeros(n)
        num = min(self.num_negatives, candidates.shape[0])
        values, positions = hardest_similarities(
            q.detach(), candidates, num, excluded_rows, excluded_cols, self._workspace
        )
        selected = torch.isfinite(values)
        positions = positions.masked_fill(~selected, 0)
        negative = selected_similarity(q, candidates, values.masked_fill(~selected, 0), positions)
        return amcl_loss(
            positive,
            negative,
            selected,
            self.temperature,
            self.weight_temperature,
            self.weight_norm,
            self.detach_weights,
        )

    def _same_index_pairs(
        self, indices: Tensor | None, candidate_indices: Tensor | None
    ) -> tuple[Tensor | None, Tensor | None]:
        """``(query row, candidate column)`` pairs that share a dataset index."""
        if not self.exclude_same_index or indices is None or candidate_indices is None:
            return None, None
        order = candidate_indices.argsort()
        sorted_indices = candidate_indices[order]
        lower = torch.searchsorted(sorted_indices, indices, right=False)
        upper = torch.searchsorted(sorted_indices, indices, right=True)
        matches = upper - lower
        total = int(matches.sum())
        if total == 0:
            return None, None
        rows = torch.repeat_interleave(
            torch.arange(indices.shape[0], device=indices.device), matches
        )
        first = torch.repeat_interleave(lower, matches)
        offset = torch.arange(total, device=indices.device) - torch.repeat_interleave(
            matches.cumsum(0) - matches, matches
        )
        return rows, order[first + offset]

    def extra_repr(self) -> str:
        return (
            f"dim={self.dim}, num_negatives={self.num_negatives}, "
            f"temperature={self.temperature}, weight_temperature={self.weight_temperature}, "
            f"weight_norm={self.weight_norm!r}, detach_weights={self.detach_weights}, "
            f"exclude_same_index={self.exclude_same_index}, reduction={self.reduction!r}"
        )


def _indices_or_unknown(indices: Tensor | None, n: int, device: torch.device) -> Tensor:
    """``indices``, or ``-1`` ("no dataset index") for each of ``n`` rows."""
    if indices is None:
        return torch.full((n,), -1, dtype=torch.long, device=device)
    return indices


def amcl_loss(
    positive: Tensor,
    negative: Tensor,
    selected: Tensor,
    temperature: float,
    weight_temperature: float,
    weight_norm: str = "sum",
    detach_weights: bool = True,
) -> Tensor:
    r"""The AMCL loss of each query from its positive and selected negative similarities.

    $$
    w_i = \frac{\exp(s_i^-/\tau_w)}{\sum_{j=1}^{N_{neg}} \exp(s_j^-/\tau_w)}, \qquad
    L = -\log \frac{e^{s^+/\tau_a}}{e^{s^+/\tau_a} + \sum_i w_i e^{s_i^-/\tau_a}}
      = \operatorname{LSE}\big(s^+/\tau_a,\; s_i^-/\tau_a + \log w_i\big) - s^+/\tau_a
    $$

    Parameters
    ----------
    positive : Tensor
        ``(N,)`` $s^+$.
    negative : Tensor
        ``(N, K)`` $s_i^-$ of the selected negatives.
    selected : Tensor
        ``(N, K)`` bool, False for padding (rows with fewer than ``K`` negatives).
    temperature, weight_temperature : float
        $\tau_a$, $\tau_w$.
    weight_norm : {"sum", "mean"}
        ``"mean"`` multiplies $w$ by the number of selected negatives.
    detach_weights : bool
        Stop the gradient through $w$.

    Returns
    -------
    Tensor
        ``(N,)`` losses; 0 for a query without negatives.
    """
    num_selected = selected.sum(dim=1, keepdim=True)
    weight_logits = (negative.detach() if detach_weights else negative) / weight_temperature
    # a query without negatives: its weights are masked below, whatever log_softmax gives
    log_weights = masked_logits(weight_logits, selected, dim=1)[0].log_softmax(dim=1)
    if weight_norm == "mean":
        log_weights = log_weights + num_selected.clamp(min=1).to(negative.dtype).log()
    log_weights = log_weights.masked_fill(~selected, float("-inf"))
    positive_logit = positive / temperature
    logits = torch.cat([positive_logit.unsqueeze(1), negative / temperature + log_weights], dim=1)
    return torch.logsumexp(logits, dim=1) - positive_logit
