"""attribute_loss (L_attr): reductions, masks, gradients, dtypes, overflow and bad input."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from _heads_cases import EXACT, F64
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast.heads import attribute_loss

# ---------------------------------------------------------------------------- attribute_loss


def loss_inputs(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    values = torch.randn(n, 3, generator=g, dtype=F64, requires_grad=True)
    return values, torch.rand(n, 3, generator=g, dtype=F64)


def test_loss_is_the_squared_l2_norm_per_sample_averaged_over_samples():
    values, targets = loss_inputs(7, 0)
    per_sample = ((values - targets) ** 2).sum(dim=1)
    torch.testing.assert_close(attribute_loss(values, targets, reduction="none"), per_sample)
    torch.testing.assert_close(attribute_loss(values, targets, reduction="sum"), per_sample.sum())
    torch.testing.assert_close(attribute_loss(values, targets), per_sample.mean())
    torch.testing.assert_close(attribute_loss(values, targets), 3 * F.mse_loss(values, targets))


@given(st.integers(0, 8), st.integers(0, 2**16), st.booleans())
def test_reductions_are_consistent_under_any_mask(n, seed, per_entry):
    values, targets = loss_inputs(n, seed)
    g = torch.Generator().manual_seed(seed)
    valid = torch.rand((n, 3) if per_entry else (n,), generator=g) < 0.5
    none = attribute_loss(values, targets, valid, reduction="none")
    total = attribute_loss(values, targets, valid, reduction="sum")
    mean = attribute_loss(values, targets, valid, reduction="mean")
    counted = int((valid.any(dim=1) if per_entry else valid).sum())
    torch.testing.assert_close(total, none.sum(), **EXACT)
    torch.testing.assert_close(mean, total / max(counted, 1), **EXACT)


@given(st.integers(1, 8), st.integers(0, 2**16))
def test_loss_with_a_mask_equals_the_literal_loop(n, seed):
    values, targets = loss_inputs(n, seed)
    valid = torch.rand(n, 3, generator=torch.Generator().manual_seed(seed)) < 0.5
    per_sample = [
        sum((values[i, a] - targets[i, a]) ** 2 for a in range(3) if valid[i, a]) for i in range(n)
    ]
    counted = [bool(valid[i].any()) for i in range(n)]
    expected = sum(p for p, c in zip(per_sample, counted, strict=True) if c) / max(sum(counted), 1)
    torch.testing.assert_close(
        attribute_loss(values, targets, valid), torch.as_tensor(expected, dtype=F64)
    )


def test_per_sample_mask_equals_the_per_entry_mask_it_expands_to():
    values, targets = loss_inputs(6, 1)
    samples = torch.tensor([True, False, True, True, False, True])
    entries = samples.unsqueeze(1).expand(6, 3)
    for reduction in ("mean", "sum", "none"):
        torch.testing.assert_close(
            attribute_loss(values, targets, samples, reduction=reduction),
            attribute_loss(values, targets, entries, reduction=reduction),
        )


def test_masked_entries_ignore_their_targets_and_get_no_gradient():
    values, targets = loss_inputs(5, 2)
    valid = torch.ones(5, 3, dtype=torch.bool)
    valid[[0, 3], 1] = False  # collision risk undefined without neighbours
    loss = attribute_loss(values, targets, valid)
    other = targets.clone()
    other[~valid] = 1e6
    torch.testing.assert_close(attribute_loss(values, other, valid), loss, **EXACT)
    loss.backward()
    assert torch.equal(values.grad[~valid], torch.zeros(2, dtype=F64))
    expected = 2 * (values - targets).detach() * valid / 5
    torch.testing.assert_close(values.grad, expected, **EXACT)


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
@pytest.mark.parametrize("n", [0, 4])
def test_nothing_valid_gives_a_graph_connected_zero(reduction, n):
    values, targets = loss_inputs(n, 3)
    loss = attribute_loss(values, targets, torch.zeros(n, dtype=torch.bool), reduction=reduction)
    assert loss.shape == ((n,) if reduction == "none" else ())
    assert torch.equal(loss, torch.zeros_like(loss))
    loss.sum().backward()
    assert torch.equal(values.grad, torch.zeros_like(values))


def test_loss_is_float32_under_autocast_and_float64_stays_float64():
    values = torch.randn(4, 3, dtype=torch.bfloat16)
    targets = torch.rand(4, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert attribute_loss(values, targets).dtype == torch.float32
    assert attribute_loss(values.double(), targets).dtype == F64
    assert attribute_loss(values, targets.double()).dtype == F64


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
@pytest.mark.parametrize(
    ("values", "dtype"), [(1e20, torch.float32), (1e20, torch.bfloat16), (1e160, F64)]
)
def test_finite_values_whose_squared_error_overflows_raise_naming_values(
    values: float, dtype: torch.dtype, reduction: str
) -> None:
    compute = "torch.float64" if dtype == F64 else "torch.float32"
    with pytest.raises(ValueError, match=rf"^values and targets are too far apart for {compute}"):
        attribute_loss(
            torch.full((4, 3), values, dtype=dtype), torch.zeros(4, 3), reduction=reduction
        )


def test_a_sum_of_squares_that_overflows_raises_though_each_square_is_finite() -> None:
    values = torch.full((4, 3), 1e19)  # 1e38 each, 3e38 per sample, 1.2e39 in the sum
    assert bool(torch.isfinite(attribute_loss(values, torch.zeros(4, 3), reduction="none")).all())
    with pytest.raises(ValueError, match="values and targets are too far apart"):
        attribute_loss(values, torch.zeros(4, 3), reduction="sum")


def test_huge_values_stay_finite_in_float64_and_below_the_float32_limit() -> None:
    values = torch.full((2, 3), 1e20, dtype=F64, requires_grad=True)
    loss = attribute_loss(values, torch.zeros(2, 3))
    torch.testing.assert_close(loss, torch.tensor(3e40, dtype=F64))
    loss.backward()
    assert bool(torch.isfinite(values.grad).all())
    assert bool(torch.isfinite(attribute_loss(torch.full((2, 3), 5e18), torch.zeros(2, 3))))


def test_masked_entries_that_would_overflow_give_a_finite_loss_and_gradient() -> None:
    values = torch.full((4, 3), 3e38, requires_grad=True)
    targets = torch.full((4, 3), -3e38)  # the difference itself overflows float32
    targets[:, 0] = 3e38
    valid = torch.tensor([[True, False, False]] * 4)
    loss = attribute_loss(values, targets, valid)
    loss.backward()
    assert torch.equal(loss.detach(), torch.tensor(0.0))
    assert torch.equal(values.grad, torch.zeros(4, 3))  # no inf * 0 = NaN from the masked


def test_loss_does_not_modify_its_inputs():
    values, targets = loss_inputs(4, 4)
    copies = values.detach().clone(), targets.clone()
    attribute_loss(values, targets, torch.tensor([True, False, True, True]))
    assert torch.equal(values.detach(), copies[0]) and torch.equal(targets, copies[1])


@pytest.mark.parametrize(
    ("arguments", "error", "match"),
    [
        ((torch.zeros(4), torch.zeros(4)), ValueError, r"values must be \(N, 3\), got \(4,\)"),
        ((torch.zeros(4, 2), torch.zeros(4, 2)), ValueError, r"values must be \(N, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(4, 2)), ValueError, r"targets must be \(4, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(3, 3)), ValueError, r"targets must be \(4, 3\)"),
        ((torch.zeros(4, 3), torch.zeros(12)), ValueError, r"targets must be \(N, 3\)"),
        ((torch.full((4, 3), math.nan), torch.zeros(4, 3)), ValueError, "values contains NaN"),
        ((torch.zeros(4, 3), torch.full((4, 3), math.inf)), ValueError, "targets contains NaN"),
        ((torch.zeros(4, 3), torch.zeros(4, 3, dtype=torch.long)), TypeError, "targets must be"),
        ((torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(4)), TypeError, "valid must be a bool"),
        (
            (torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(3, dtype=torch.bool)),
            ValueError,
            r"valid must be \(4,\) or \(4, 3\)",
        ),
        (
            (torch.zeros(4, 3), torch.zeros(4, 3), torch.ones(4, 2, dtype=torch.bool)),
            ValueError,
            r"valid must be \(4,\) or \(4, 3\)",
        ),
    ],
)
def test_bad_loss_input_raises_naming_the_argument(arguments, error, match):
    with pytest.raises(error, match=match):
        attribute_loss(*arguments)


def test_unknown_reduction_raises():
    with pytest.raises(ValueError, match="reduction must be one of"):
        attribute_loss(torch.zeros(2, 3), torch.zeros(2, 3), reduction="max")


def test_nan_in_a_masked_target_still_raises():
    targets = torch.zeros(2, 3)
    targets[0, 1] = math.nan
    valid = torch.tensor([[True, False, True], [True, True, True]])
    with pytest.raises(ValueError, match="targets contains NaN"):
        attribute_loss(torch.zeros(2, 3), targets, valid)
