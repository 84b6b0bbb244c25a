r"""Trajectory-prediction metrics and the paper's long-tail evaluation tables (SAIL §4.1).

Per-sample metrics take predictions ``(N, K, T, 2)``, ground truth ``(N, T, 2)`` and an
optional validity mask ``(N, T)``; with mode probabilities ``(N, K)`` and ``k`` they keep the
``k`` most probable modes, as nuScenes' ``MinADEK``/``MinFDEK``/``MissRateTopK`` do. They return
one value per sample; the table functions average them over the paper's subsets.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from .attributes._kinematics import last_valid_step
from .attributes.categories import StateCategory
from .attributes.tails import tail_subsets
from .checks import (
    check_choice,
    check_count,
    check_features,
    check_labels,
    check_non_negative,
    check_positions,
    check_result,
    check_valid,
    compute_dtype,
)

__all__ = [
    "adjusted_rand_index",
    "category_table",
    "format_table",
    "long_tail_table",
    "min_ade",
    "min_fde",
    "miss_rate",
    "subset_means",
    "worst_case_table",
]

CRITERIA = ("final", "any")


def min_ade(
    pred: Tensor,
    gt: Tensor,
    valid: Tensor | None = None,
    probs: Tensor | None = None,
    k: int | None = None,
) -> Tensor:
    r"""$\text{minADE}_k = \min_{m \le k} \frac{1}{|V|} \sum_{t \in V} \|\hat c^{\,m}_t - c_t\|$.

    Parameters
    ----------
    pred : Tensor
        ``(N, K, T, 2)`` predicted positions.
    gt : Tensor
        ``(N, T, 2)`` ground truth.
    valid : Tensor, optional
        ``(N, T)`` bool; the average runs over the valid steps $V$.
    probs : Tensor, optional
        ``(N, K)`` mode probabilities; needed when ``k < K``.
    k : int, optional
        Keep the ``k`` most probable modes (all when omitted).

    Returns
    -------
    Tensor
        ``(N,)`` metres; 0 for a sample without valid steps (exclude it with ``valid.any(1)``).
    """
    distances, valid = _distances(pred, gt, valid, probs, k)  # (N, k, T)
    steps = valid.sum(dim=1).clamp(min=1).unsqueeze(1)
    ade = (distances * valid.unsqueeze(1)).sum(dim=2) / steps
    return check_result("min_ade", ade.amin(dim=1))


def min_fde(
    pred: Tensor,
    gt: Tensor,
    valid: Tensor | None = None,
    probs: Tensor | None = None,
    k: int | None = None,
) -> Tensor:
    r"""$\text{minFDE}_k = \min_{m \le k} \|\hat c^{\,m}_{t^*} - c_{t^*}\|$.

    $t^*$ is the last valid step of each sample. Parameters and returns as in `min_ade`.
    """
    distances, valid = _distances(pred, gt, valid, probs, k)
    fde = torch.where(valid.any(dim=1), _at_last_valid(distances, valid).amin(dim=1), 0.0)
    return check_result("min_fde", fde)


def miss_rate(
    pred: Tensor,
    gt: Tensor,
    valid: Tensor | None = None,
    probs: Tensor | None = None,
    k: int | None = None,
    threshold: float = 2.0,
    criterion: str = "final",
) -> Tensor:
    """Per-sample misses: every kept mode is farther than ``threshold`` metres.

    Parameters
    ----------
    pred, gt, valid, probs, k
        As in `min_ade`.
    threshold : float
        Metres (2 m, the nuScenes and Argoverse convention).
    criterion : {"final", "any"}
        ``"final"``: a mode misses when its final displacement exceeds the threshold
        (Argoverse, the paper's MR). ``"any"``: when its largest displacement over the
        valid steps does (nuScenes' ``MissRateTopK``).

    Returns
    -------
    Tensor
        ``(N,)`` float 1.0 for a miss, 0.0 otherwise (a sample without valid steps: 0);
        its mean is the miss rate.
    """
    check_choice("criterion", criterion, CRITERIA)
    threshold = check_non_negative("threshold", threshold, " metres")
    distances, valid = _distances(pred, gt, valid, probs, k)
    check_result("miss_rate", distances)
    if criterion == "final":
        mode_error = _at_last_valid(distances, valid)
    else:
        mode_error = torch.where(valid.unsqueeze(1), distances, 0.0).amax(dim=2)
    missed = (mode_error > threshold).all(dim=1) & valid.any(dim=1)
    return missed.to(distances.dtype)


def _distances(
    pred: Tensor, gt: Tensor, valid: Tensor | None, probs: Tensor | None, k: int | None
) -> tuple[Tensor, Tensor]:
    """Pointwise distances ``(N, k, T)`` of the kept modes, and the ``(N, T)`` mask."""
    check_positions("pred", pred, "(N, K, T, 2)", 4)
    check_positions("gt", gt, "(N, T, 2)", 3)
    n, modes, steps, _ = pred.shape
    if gt.shape != (n, steps, 2):
        raise ValueError(f"gt must be ({n}, {steps}, 2) to match pred, got {tuple(gt.shape)}")
    if modes == 0:
        raise ValueError("pred must hold at least one mode (K >= 1)")
    valid = check_valid("valid", valid, (n, steps), gt.device)
    dtype = compute_dtype(pred)
    if k is not None:
        k = check_count("k", k)
        if k > modes:
            raise ValueError(f"k must lie in [1, {modes}], got {k}")
    if k is not None and k < modes:
        if probs is None:
            raise ValueError("probs (N, K) are needed to keep the k most probable modes")
        check_features("probs", probs, "(N, K)", 2)
        if probs.shape != (n, modes):
            raise ValueError(f"probs must be ({n}, {modes}), got {tuple(probs.shape)}")
        top = probs.topk(k, dim=1).indices  # most probable first
        pred = pred.gather(1, top.view(n, k, 1, 1).expand(n, k, steps, 2))
    difference = pred.to(dtype) - gt.to(dtype).unsqueeze(1)
    return torch.linalg.vector_norm(difference, dim=-1), valid


def _at_last_valid(distances: Tensor, valid: Tensor) -> Tensor:
    """``(N, k)`` distances of each mode at the sample's last valid step (0 for ``T = 0``)."""
    if distances.shape[2] == 0:
        return distances.new_zeros(distances.shape[:2])
    last = last_valid_step(valid).clamp(min=0).view(-1, 1, 1).expand(-1, distances.shape[1], 1)
    return distances.gather(2, last).squeeze(2)


def long_tail_table(
    metrics: Mapping[str, Tensor],
    rank_by: Tensor,
    percents: Sequence[float] = (1, 2, 3, 4, 5),
    valid: Tensor | None = None,
) -> dict[str, dict[str, float]]:
    """Mean of each per-sample metric over Top 1–5 % / Rest / All by ``rank_by``.

    Parameters
    ----------
    metrics : Mapping[str, Tensor]
        Name → ``(N,)`` per-sample values (e.g. ``{"minADE": ..., "minFDE": ...}``).
    rank_by : Tensor
        ``(N,)`` the value that defines the tails (a baseline's minFDE, ``y_r``, ...).
    percents : Sequence[float]
        Tail sizes in percent.
    valid : Tensor, optional
        ``(N,)`` bool; samples to evaluate.

    Returns
    -------
    dict[str, dict[str, float]]
        ``table[subset][metric]``, subsets in the paper's column order, each with
        ``"count"``, the subset's size (an empty subset has only the count).
    """
    subsets = tail_subsets(rank_by, percents, valid)
    return {name: subset_means(metrics, mask) for name, mask in subsets.items()}


def category_table(
    metrics: Mapping[str, Tensor], categories: Tensor, valid: Tensor | None = None
) -> dict[str, dict[str, float]]:
    """Mean of each per-sample metric per `StateCategory` (the paper's Table 4).

    Parameters
    ----------
    metrics : Mapping[str, Tensor]
        Name → ``(N,)`` per-sample values.
    categories : Tensor
        ``(N,)`` int64 `StateCategory` values (`state_category`).
    valid : Tensor, optional
        ``(N,)`` bool.

    Returns
    -------
    dict[str, dict[str, float]]
        ``table[category name][metric]`` plus ``"count"``; categories without samples
        are left out.
    """
    check_labels("categories", categories, None)
    known = [int(category) for category in StateCategory]
    if categories.numel() and (int(categories.min()) < 0 or int(categories.max()) > max(known)):
        raise ValueError(
            f"categories must be StateCategory values in [0, {max(known)}], got values in "
            f"[{int(categories.min())}, {int(categories.max())}]"
        )
    valid = check_valid("valid", valid, tuple(categories.shape), categories.device)
    table = {}
    for category in StateCategory:
        mask = valid & (categories == int(category))
        if bool(mask.any()):
            table[category.name.replace("_", " ").title()] = subset_means(metrics, mask)
    return table


def worst_case_table(
    per_model: Mapping[str, Mapping[str, Tensor]],
    rank_metric: str = "minFDE",
    percents: Sequence[float] = (1, 2, 3, 4, 5),
    valid: Tensor | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """The model-agnostic worst-case protocol: each model ranked by its own ``rank_metric``.

    Parameters
    ----------
    per_model : Mapping[str, Mapping[str, Tensor]]
        Model name → its per-sample metrics (each ``(N,)``), which must include ``rank_metric``.
    rank_metric : str
        The metric each model's own tails are taken by.
    percents, valid
        As in `long_tail_table`.

    Returns
    -------
    dict[str, dict[str, dict[str, float]]]
        ``table[model][subset][metric]``.
    """
    table = {}
    for model, metrics in per_model.items():
        if rank_metric not in metrics:
            raise ValueError(f"model {model!r} has no {rank_metric!r} to rank its samples by")
        table[model] = long_tail_table(metrics, metrics[rank_metric], percents, valid)
    return table


def format_table(
    rows: Mapping[str, Mapping[str, Mapping[str, float]]],
    metrics: Sequence[str] = ("minADE", "minFDE"),
    precision: int = 2,
) -> str:
    """A Markdown table in the paper's layout: one row per model, cells ``"ADE/FDE"``.

    Parameters
    ----------
    rows : Mapping[str, Mapping[str, Mapping[str, float]]]
        Row name (a model) → a table of `long_tail_table` or `category_table`.
    metrics : Sequence[str]
        The metrics joined by ``/`` in each cell.
    precision : int
        Decimals.

    Returns
    -------
    str
        The Markdown table, columns in the order of the first row's table; ``-`` where a
        subset is empty or missing.
    """
    if not rows:
        raise ValueError("rows must hold at least one table")
    precision = check_count("precision", precision, minimum=0)
    columns = list(next(iter(rows.values())).keys())
    lines = [
        "| Model | " + " | ".join(columns) + " |",
        "| --- | " + " | ".join("---" for _ in columns) + " |",
    ]
    for name, table in rows.items():
        cells = [
            "/".join(f"{table[column][metric]:.{precision}f}" for metric in metrics)
            if column in table and all(metric in table[column] for metric in metrics)
            else "-"
            for column in columns
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def subset_means(metrics: Mapping[str, Tensor], mask: Tensor) -> dict[str, float]:
    """The mean of each per-sample metric over a subset, and the subset's ``"count"`` (an
    empty subset has only the count): one row of `long_tail_table` or `category_table`.

    Parameters
    ----------
    metrics : Mapping[str, Tensor]
        Name → ``(N,)`` per-sample values.
    mask : Tensor
        ``(N,)`` bool, the subset.
    """
    count = int(mask.sum())
    row: dict[str, float] = {}
    for name, values in metrics.items():
        check_features(name, values, "(N,)", 1)
        if values.shape != mask.shape:
            raise ValueError(f"{name} must be {tuple(mask.shape)}, got {tuple(values.shape)}")
        if count:
            row[name] = float(values[mask].double().mean())
    row["count"] = float(count)
    return row


def adjusted_rand_index(first: Tensor, second: Tensor) -> float:
    """The adjusted Rand index of two labelings of the same samples (1.0 when there are none),
    from their contingency table in exact integer arithmetic (as scikit-learn computes it)."""
    if first.numel() == 0:
        return 1.0
    a, b = first.long(), second.long()
    a_ids, a = torch.unique(a, return_inverse=True)
    b_ids, b = torch.unique(b, return_inverse=True)
    counts = torch.bincount(a * len(b_ids) + b, minlength=len(a_ids) * len(b_ids))
    table: list[list[int]] = counts.view(len(a_ids), len(b_ids)).tolist()
    n = int(first.numel())
    squares = sum(cell * cell for row in table for cell in row)
    row_sums = [sum(row) for row in table]
    column_sums = [sum(column) for column in zip(*table, strict=True)]
    # pair counts: same cluster in both (tp), in one only (fp, fn), in neither (tn)
    tp = squares - n
    fp = sum(cell * column_sums[j] for row in table for j, cell in enumerate(row)) - squares
    fn = sum(cell * row_sums[i] for i, row in enumerate(table) for cell in row) - squares
    tn = n * n - fp - fn - squares
    if fn == 0 and fp == 0:
        return 1.0
    return 2.0 * (tp * tn - fn * fp) / ((tp + fn) * (fn + tn) + (tp + fp) * (fp + tn))
