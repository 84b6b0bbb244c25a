"""Slow, literal float64 re-implementations of the losses, for the tests to compare against.

Every oracle loops over anchors (and over candidates / positives) in Python and writes the
formula exactly as the SAIL paper and the project's design contract state it,
with plain ``exp`` / ``log`` (float64 has the range for the temperatures the tests use). They are
built from differentiable torch scalar ops, so the tests can compare gradients too.

Nothing here imports ``longtail_contrast``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

F64 = torch.float64


def _zero() -> Tensor:
    return torch.zeros((), dtype=F64)


def _normalise(v: Tensor) -> Tensor:
    """v / ||v|| written out, for a 1-D tensor."""
    return v / torch.sqrt((v * v).sum())


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum()


# --------------------------------------------------------------------------------------------
# AMCL
# --------------------------------------------------------------------------------------------


def amcl_oracle(
    query: Tensor,
    key: Tensor,
    *,
    queue_keys: Tensor,
    queue_indices: Tensor,
    indices: Tensor | None = None,
    valid: Tensor | None = None,
    num_negatives: int,
    temperature: float,
    weight_temperature: float,
    weight_norm: str = "sum",
    detach_weights: bool = True,
    exclude_same_index: bool = True,
) -> Tensor:
    """Per-sample AMCL loss, shape (N,), 0 for samples that are not anchors.

    ``queue_keys`` / ``queue_indices`` are the queue contents read before this call (already
    L2-normalised keys, oldest first; may be empty). When the queue is empty the other valid
    keys of the batch are the candidate negatives.
    """
    n_samples = query.shape[0]
    valid = [True] * n_samples if valid is None else [bool(m) for m in valid.tolist()]
    idx = None if indices is None else [int(i) for i in indices.tolist()]
    q_hat = [_normalise(query[i].to(F64)) for i in range(n_samples)]
    k_hat = [_normalise(key[i].to(F64)) for i in range(n_samples)]
    queue_rows = [queue_keys[j].detach().to(F64).clone() for j in range(queue_keys.shape[0])]
    queue_idx = [int(i) for i in queue_indices.tolist()]

    losses: list[Tensor] = []
    for i in range(n_samples):
        if not valid[i]:
            losses.append(_zero())
            continue
        # candidate negatives: (vector, dataset index or None); negatives carry no gradient
        if queue_rows:
            candidates = list(zip(queue_rows, queue_idx, strict=True))
        else:
            candidates = [
                (k_hat[j].detach(), None if idx is None else idx[j])
                for j in range(n_samples)
                if j != i and valid[j]
            ]
        if exclude_same_index and idx is not None:
            candidates = [(c, ci) for c, ci in candidates if ci != idx[i]]

        sims = [_dot(q_hat[i], c) for c, _ in candidates]
        order = sorted(range(len(sims)), key=lambda j: float(sims[j].detach()), reverse=True)
        n = min(num_negatives, len(sims))
        selected = [sims[j] for j in order[:n]]
        if n == 0:
            losses.append(_zero())
            continue

        w_src = [s.detach() if detach_weights else s for s in selected]
        w_den = sum(torch.exp(s / weight_temperature) for s in w_src)
        weights = [torch.exp(s / weight_temperature) / w_den for s in w_src]
        if weight_norm == "mean":
            weights = [w * n for w in weights]

        s_pos = _dot(q_hat[i], k_hat[i])
        numerator = torch.exp(s_pos / temperature)
        negative_term = sum(
            w * torch.exp(s / temperature) for w, s in zip(weights, selected, strict=True)
        )
        losses.append(-torch.log(numerator / (numerator + negative_term)))
    if not losses:
        return torch.zeros(0, dtype=F64)
    return torch.stack(losses)


def moco_infonce_oracle(
    query: Tensor, key: Tensor, queue_keys: Tensor, *, temperature: float
) -> Tensor:
    """MoCo's InfoNCE per sample: cross-entropy of [s+, q . queue^T] / tau with label 0."""
    q = torch.nn.functional.normalize(query.to(F64), dim=1)
    k = torch.nn.functional.normalize(key.to(F64), dim=1)
    l_pos = (q * k).sum(1, keepdim=True)
    l_neg = q @ queue_keys.to(F64).T
    logits = torch.cat([l_pos, l_neg], dim=1) / temperature
    target = torch.zeros(q.shape[0], dtype=torch.long)
    return torch.nn.functional.cross_entropy(logits, target, reduction="none")


# --------------------------------------------------------------------------------------------
# FDCL
# --------------------------------------------------------------------------------------------


def _same_class(label_a: int, label_b: int) -> bool:
    """Two different samples share a class; label -1 is a class of its own."""
    return label_a == label_b and label_a != -1


def fdcl_oracle_from_similarity(
    similarity: Tensor,
    labels: list[int],
    valid: list[bool],
    *,
    temperature: float,
    alpha: float,
    focusing: float,
    weighting: str,
    denominator: str,
    detach_focus: bool,
) -> Tensor:
    """Per-anchor FDCL loss from a (2N, 2N) cosine-similarity matrix, view-major order.

    Row ``a`` is view ``a // N`` of sample ``a % N``. Returns (2N,), 0 for anchors of invalid
    samples. Row ``a`` of ``similarity`` holds the anchor's similarities.
    """
    n_samples = len(labels)
    n_views = 2 * n_samples

    def sample(a: int) -> int:
        return a % n_samples

    losses: list[Tensor] = []
    for a in range(n_views):
        n = sample(a)
        if not valid[n]:
            losses.append(_zero())
            continue
        other_view = (a + n_samples) % n_views
        others = [b for b in range(n_views) if sample(b) != n and valid[sample(b)]]
        positives = [b for b in others if _same_class(labels[n], labels[sample(b)])]
        negatives = [b for b in others if not _same_class(labels[n], labels[sample(b)])]
        p = len(positives)

        if p > 0:
            targets = [(other_view, alpha * (p + 1))]
            targets += [(t, (1.0 - alpha) * (p + 1) / p) for t in positives]
        else:
            targets = [(other_view, 1.0)]

        loss = _zero()
        for t, w_r in targets:
            s_t = similarity[a, t]
            if focusing == 0:
                w_f = torch.ones((), dtype=F64)
            else:
                s_focus = s_t.detach() if detach_focus else s_t
                w_f = torch.clamp(1.0 - s_focus, min=0.0) ** focusing
            w = w_r * w_f
            if denominator == "decoupled":
                members = [t, *negatives]
            else:  # "full": every other view of a valid sample
                members = [m for m in range(n_views) if m != a and valid[sample(m)]]
            log_den = torch.log(sum(torch.exp(similarity[a, m] / temperature) for m in members))
            if weighting == "logit":
                term = w * s_t / temperature - log_den
            else:  # "log_prob"
                term = w * (s_t / temperature - log_den)
            loss = loss + term
        losses.append(-loss / (p + 1))
    return torch.stack(losses)


def cosine_similarity_matrix(views: Tensor) -> Tensor:
    """(V, D) -> (V, V) cosine similarities, one dot product at a time."""
    unit = [_normalise(views[a].to(F64)) for a in range(views.shape[0])]
    return torch.stack([torch.stack([_dot(u, v) for v in unit]) for u in unit])


def fdcl_oracle(
    features: Tensor,
    labels: Tensor,
    *,
    valid: Tensor | None = None,
    temperature: float,
    alpha: float,
    focusing: float,
    weighting: str,
    denominator: str,
    detach_focus: bool = True,
) -> Tensor:
    """Per-anchor FDCL loss, shape (N, 2) (sample, view), zeros for invalid samples."""
    n_samples = features.shape[0]
    views = torch.cat([features[:, 0], features[:, 1]], dim=0)  # view-major
    valid = [True] * n_samples if valid is None else [bool(m) for m in valid.tolist()]
    per_anchor = fdcl_oracle_from_similarity(
        cosine_similarity_matrix(views),
        [int(lab) for lab in labels.tolist()],
        valid,
        temperature=temperature,
        alpha=alpha,
        focusing=focusing,
        weighting=weighting,
        denominator=denominator,
        detach_focus=detach_focus,
    )
    return per_anchor.reshape(2, n_samples).T


def dscl_oracle(features: Tensor, labels: Tensor, *, temperature: float, alpha: float) -> Tensor:
    """DSCL loss (Xuan & Zhang, AAAI 2024) written the way SY-Xuan/DSCL's ``DSCLLoss`` does.

    Mask-matrix formulation, independent of :func:`fdcl_oracle`: class weight beta/|P_i| on
    every other same-class view and 1 on the anchor's other view (beta = (1 - alpha)/alpha),
    normalised to sum 1 per anchor, times SupCon's log-probability with the full denominator
    (all other views), averaged over all 2N anchors. Label -1 becomes a class of its own.
    """
    n_samples = features.shape[0]
    beta = (1.0 - alpha) / alpha
    lab = labels.clone()
    next_free = int(lab.max()) + 1 if n_samples else 0
    for n in range(n_samples):
        if int(lab[n]) == -1:
            lab[n] = next_free
            next_free += 1
    lab2 = torch.cat([lab, lab])
    f = torch.nn.functional.normalize(
        torch.cat([features[:, 0], features[:, 1]], dim=0).to(F64), dim=1
    )
    n_views = 2 * n_samples
    eye = torch.eye(n_views, dtype=torch.bool)
    logits = f @ f.T / temperature
    log_prob = logits - torch.logsumexp(logits.masked_fill(eye, -math.inf), dim=1, keepdim=True)
    pos_mask = (lab2[:, None] == lab2[None, :]) & ~eye
    other_view = (torch.arange(n_views) + n_samples) % n_views
    num_other_pos = pos_mask.sum(1, keepdim=True).to(F64) - 1.0  # |P_i|
    class_weight = torch.ones_like(logits) * beta / num_other_pos.clamp(min=1.0)
    class_weight[torch.arange(n_views), other_view] = 1.0
    w = pos_mask.to(F64) * class_weight
    mean_log_prob_pos = (w * log_prob).sum(1) / w.sum(1)
    return -mean_log_prob_pos.mean()
