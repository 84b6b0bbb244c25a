"""FDCLLoss inputs: autocast and low-precision features, and validation of bad input."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from _fdcl_cases import two_views

from longtail_contrast import FDCLLoss

# ---------------------------------------------------------------------------- precision


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_autocast_gives_a_float32_result_computed_in_float32(dtype: torch.dtype) -> None:
    torch.manual_seed(0)
    encoder = torch.nn.Linear(6, 8)
    x = torch.randn(12, 2, 6)
    labels = torch.tensor([0, 0, 1, 1, 1, 2, -1, 0, 2, 1, 0, -1])
    loss = FDCLLoss()
    with torch.autocast("cpu", dtype=dtype):
        features = encoder(x)
        assert features.dtype == dtype
        value = loss(features, labels)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    # the same low-precision features upcast: only the loss's own arithmetic differs
    torch.testing.assert_close(value, loss(features.float(), labels), rtol=1e-4, atol=1e-5)
    # and close to a full float32 run
    torch.testing.assert_close(value, loss(encoder(x), labels), rtol=1e-2, atol=1e-2)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_low_precision_inputs_give_a_float32_result(dtype: torch.dtype) -> None:
    features = two_views(6, 4, seed=9).to(dtype)
    labels = torch.tensor([0, 0, 1, -1, 1, 1])
    value = FDCLLoss()(features, labels)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    torch.testing.assert_close(value, FDCLLoss()(features.float(), labels), rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------------------- validation


def _good() -> dict[str, Any]:
    return {"features": torch.randn(4, 2, 3), "labels": torch.tensor([0, 1, 0, -1])}


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"features": torch.randn(4, 3)}, "features"),
        ({"features": torch.randn(4, 2, 3, 1)}, "features"),
        ({"features": torch.randn(4, 3, 3)}, "features"),
        ({"features": torch.randn(4, 1, 3)}, "features"),
        ({"features": torch.full((4, 2, 3), float("nan"))}, "features"),
        ({"features": torch.tensor([[[float("inf"), 0.0, 1.0]] * 2] * 4)}, "features"),
        ({"labels": torch.tensor([[0, 1, 0, -1]])}, "labels"),
        ({"labels": torch.tensor([0, 1, 0])}, "labels"),
        ({"valid": torch.ones(3, dtype=torch.bool)}, "valid"),
    ],
)
def test_bad_forward_input_raises_value_error_naming_it(change: dict[str, Any], name: str) -> None:
    kwargs = {**_good(), **change}
    with pytest.raises(ValueError, match=name):
        FDCLLoss()(kwargs.pop("features"), kwargs.pop("labels"), **kwargs)


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"labels": torch.tensor([0.0, 1.0, 0.0, 1.0])}, "labels"),
        ({"valid": torch.ones(4, dtype=torch.long)}, "valid"),
    ],
)
def test_wrong_dtype_raises_type_error_naming_it(change: dict[str, Any], name: str) -> None:
    kwargs = {**_good(), **change}
    with pytest.raises(TypeError, match=name):
        FDCLLoss()(kwargs.pop("features"), kwargs.pop("labels"), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -0.5}, "temperature"),
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 1.0}, "alpha"),
        ({"alpha": -0.2}, "alpha"),
        ({"alpha": 1.5}, "alpha"),
        ({"focusing": -0.1}, "focusing"),
        ({"weighting": "exp"}, "weighting"),
        ({"denominator": "partial"}, "denominator"),
        ({"reduction": "avg"}, "reduction"),
    ],
)
def test_bad_constructor_argument_raises_value_error_naming_it(
    kwargs: dict[str, Any], name: str
) -> None:
    with pytest.raises(ValueError, match=name):
        FDCLLoss(**kwargs)


def test_labels_below_minus_one_are_refused() -> None:
    """-1 means "no pseudo-label yet"; anything lower is a bug upstream, not a label."""
    features = torch.randn(3, 2, 4)
    FDCLLoss()(features, torch.tensor([0, -1, 1]))
    with pytest.raises(ValueError, match=r"labels must be >= 0, or -1"):
        FDCLLoss()(features, torch.tensor([0, -2, 1]))
