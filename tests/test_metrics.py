"""Trajectory metrics and long-tail tables against literal loops and hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast.attributes import StateCategory
from longtail_contrast.metrics import (
    category_table,
    format_table,
    long_tail_table,
    min_ade,
    min_fde,
    miss_rate,
    worst_case_table,
)

F64 = torch.float64


def loop_metrics(
    pred: Tensor, gt: Tensor, valid: Tensor, keep: list[list[int]], threshold: float
) -> tuple[list[float], list[float], list[float], list[float]]:
    """minADE, minFDE and both miss criteria, one sample and one mode at a time."""
    ades, fdes, miss_final, miss_any = [], [], [], []
    for n in range(pred.shape[0]):
        steps = [t for t in range(gt.shape[1]) if bool(valid[n, t])]
        if not steps:
            ades.append(0.0), fdes.append(0.0), miss_final.append(0.0), miss_any.append(0.0)
            continue
        best_ade, best_fde, all_final_miss, all_any_miss = math.inf, math.inf, True, True
        for m in keep[n]:
            d = [math.dist(pred[n, m, t].tolist(), gt[n, t].tolist()) for t in steps]
            best_ade = min(best_ade, sum(d) / len(d))
            best_fde = min(best_fde, d[-1])
            all_final_miss &= d[-1] > threshold
            all_any_miss &= max(d) > threshold
        ades.append(best_ade), fdes.append(best_fde)
        miss_final.append(float(all_final_miss)), miss_any.append(float(all_any_miss))
    return ades, fdes, miss_final, miss_any


@given(
    n=st.integers(1, 6),
    modes=st.integers(1, 5),
    steps=st.integers(1, 7),
    seed=st.integers(0, 2**16),
    use_k=st.booleans(),
)
def test_metrics_match_the_literal_loop(
    n: int, modes: int, steps: int, seed: int, use_k: bool
) -> None:
    g = torch.Generator().manual_seed(seed)
    pred = 3 * torch.randn(n, modes, steps, 2, generator=g, dtype=F64)
    gt = 3 * torch.randn(n, steps, 2, generator=g, dtype=F64)
    valid = torch.rand(n, steps, generator=g) > 0.3
    probs = torch.rand(n, modes, generator=g, dtype=F64).softmax(1)
    k = max(1, modes // 2) if use_k else None
    keep = [
        sorted(range(modes), key=lambda m, row=row: -float(probs[row, m]))[: k or modes]
        for row in range(n)
    ]
    ades, fdes, miss_final, miss_any = loop_metrics(pred, gt, valid, keep, threshold=2.0)
    kwargs = {"valid": valid, "probs": probs, "k": k}
    torch.testing.assert_close(min_ade(pred, gt, **kwargs), torch.tensor(ades, dtype=F64))
    torch.testing.assert_close(min_fde(pred, gt, **kwargs), torch.tensor(fdes, dtype=F64))
    torch.testing.assert_close(
        miss_rate(pred, gt, **kwargs, criterion="final"), torch.tensor(miss_final, dtype=F64)
    )
    torch.testing.assert_close(
        miss_rate(pred, gt, **kwargs, criterion="any"), torch.tensor(miss_any, dtype=F64)
    )


def test_hand_computed_single_sample() -> None:
    gt = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]], dtype=F64)
    near = gt[0] + torch.tensor([0.0, 1.0], dtype=F64)  # 1 m off everywhere
    far = gt[0] + torch.tensor([[0.0, 0.0], [0.0, 0.0], [3.0, 0.0]], dtype=F64)  # 3 m at the end
    pred = torch.stack([near, far]).unsqueeze(0)
    assert min_ade(pred, gt).item() == pytest.approx(1.0)  # min(1, 1)
    assert min_fde(pred, gt).item() == pytest.approx(1.0)
    assert miss_rate(pred, gt).item() == 0.0
    probs = torch.tensor([[0.2, 0.8]], dtype=F64)
    assert min_fde(pred, gt, probs=probs, k=1).item() == pytest.approx(3.0)
    assert miss_rate(pred, gt, probs=probs, k=1).item() == 1.0


def test_any_step_criterion_is_stricter_than_final_step() -> None:
    gt = torch.zeros(1, 3, 2, dtype=F64)
    detour = torch.tensor([[[0.0, 0.0], [0.0, 5.0], [0.0, 0.0]]], dtype=F64).unsqueeze(1)
    assert miss_rate(detour, gt, criterion="final").item() == 0.0
    assert miss_rate(detour, gt, criterion="any").item() == 1.0


def test_samples_without_valid_steps_give_zero_not_nan() -> None:
    pred, gt = torch.ones(2, 3, 4, 2), torch.zeros(2, 4, 2)
    valid = torch.tensor([[False] * 4, [True] * 4])
    for metric in (min_ade, min_fde, miss_rate):
        out = metric(pred, gt, valid)
        assert torch.isfinite(out).all() and out[0] == 0


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: min_ade(torch.zeros(2, 3, 4), torch.zeros(2, 4, 2)), "pred"),
        (lambda: min_ade(torch.zeros(2, 3, 4, 2), torch.zeros(2, 5, 2)), "gt"),
        (lambda: min_ade(torch.zeros(2, 3, 4, 2), torch.zeros(2, 4, 2), k=2), "probs"),
        (lambda: min_ade(torch.zeros(2, 3, 4, 2), torch.zeros(2, 4, 2), k=4), "k"),
        (lambda: min_fde(torch.full((1, 1, 2, 2), math.nan), torch.zeros(1, 2, 2)), "pred"),
        (
            lambda: miss_rate(torch.zeros(1, 1, 2, 2), torch.zeros(1, 2, 2), criterion="x"),
            "criterion",
        ),
    ],
)
def test_bad_input_raises_value_error_naming_it(call, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()


def test_long_tail_table_by_hand() -> None:
    fde = torch.arange(100, dtype=F64)  # sample i has FDE i
    ade = fde / 2
    table = long_tail_table({"minADE": ade, "minFDE": fde}, rank_by=fde)
    assert list(table) == ["Top 1%", "Top 2%", "Top 3%", "Top 4%", "Top 5%", "Rest", "All"]
    assert table["Top 1%"] == {"minADE": 49.5, "minFDE": 99.0, "count": 1.0}
    assert table["Top 5%"]["minFDE"] == pytest.approx((95 + 96 + 97 + 98 + 99) / 5)
    assert table["Rest"]["minFDE"] == pytest.approx(sum(range(95)) / 95)
    assert table["All"]["minADE"] == pytest.approx(24.75)


def test_tails_are_taken_by_the_ranking_value_not_the_metric() -> None:
    metric = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=F64)
    risk = torch.tensor([9.0, 0.0, 0.0, 0.0], dtype=F64)  # sample 0 is the riskiest
    assert long_tail_table({"m": metric}, risk, percents=(25,))["Top 25%"]["m"] == 1.0


def test_category_table_by_hand() -> None:
    categories = torch.tensor(
        [StateCategory.NORMAL, StateCategory.NORMAL, StateCategory.ABRUPT_DECELERATION]
    )
    table = category_table({"minFDE": torch.tensor([1.0, 3.0, 10.0])}, categories)
    assert table == {
        "Normal": {"minFDE": 2.0, "count": 2.0},
        "Abrupt Deceleration": {"minFDE": 10.0, "count": 1.0},
    }


def test_worst_case_ranks_each_model_by_its_own_error() -> None:
    a = {"minFDE": torch.tensor([5.0, 1.0, 1.0, 1.0])}
    b = {"minFDE": torch.tensor([1.0, 1.0, 1.0, 7.0])}
    table = worst_case_table({"A": a, "B": b}, percents=(25,))
    assert table["A"]["Top 25%"]["minFDE"] == 5.0
    assert table["B"]["Top 25%"]["minFDE"] == 7.0
    with pytest.raises(ValueError, match="minFDE"):
        worst_case_table({"C": {"minADE": torch.zeros(4)}})


def test_format_table_matches_the_papers_layout() -> None:
    fde = torch.arange(100, dtype=F64)
    table = long_tail_table({"minADE": fde / 2, "minFDE": fde}, fde, percents=(1,))
    text = format_table({"SAIL": table})
    assert text.splitlines() == [
        "| Model | Top 1% | Rest | All |",
        "| --- | --- | --- | --- |",
        "| SAIL | 49.50/99.00 | 24.50/49.00 | 24.75/49.50 |",
    ]


def test_empty_subsets_have_only_a_count_and_print_a_dash() -> None:
    valid = torch.zeros(4, dtype=torch.bool)
    table = long_tail_table(
        {"minADE": torch.zeros(4), "minFDE": torch.zeros(4)}, torch.zeros(4), valid=valid
    )
    assert table["All"] == {"count": 0.0}
    assert "| M | - |" in format_table({"M": table})
