"""AttributeHeads: a bad context, mode mask or constructor argument raises naming it."""

from __future__ import annotations

import math

import pytest
import torch
from _heads_cases import F64, make_context, make_heads

from longtail_contrast.heads import AttributeHeads

# ---------------------------------------------------------------------------- forward: bad input


@pytest.mark.parametrize(
    ("context", "error", "match"),
    [
        (torch.zeros(4, 8, dtype=F64), ValueError, r"context must be \(N, K, D\)"),
        (torch.zeros(2, 4, 3, 8, dtype=F64), ValueError, r"context must be \(N, K, D\)"),
        (torch.zeros(2, 3, 6, dtype=F64), ValueError, r"context must be \(N, K, 8\)"),
        (torch.zeros(2, 0, 8, dtype=F64), ValueError, r"K >= 1"),
        (torch.full((2, 3, 8), math.nan, dtype=F64), ValueError, "context contains NaN"),
        (torch.full((2, 3, 8), math.inf, dtype=F64), ValueError, "context contains NaN or inf"),
        (torch.zeros(2, 3, 8, dtype=torch.long), TypeError, "context must be a floating"),
        (torch.zeros(2, 3, 8, dtype=torch.float32), TypeError, "context must have the dtype"),
        ([[0.0] * 8], TypeError, "context must be a torch.Tensor"),
    ],
)
def test_bad_context_raises_naming_context(context, error, match):
    with pytest.raises(error, match=match):
        make_heads()(context)


@pytest.mark.parametrize(
    ("mask", "error", "match"),
    [
        (torch.ones(2, 3), TypeError, r"valid must be a bool tensor of shape \(2, 3\)"),
        (torch.ones(2, dtype=torch.bool), ValueError, r"valid must be \(2, 3\)"),
        (torch.ones(3, 2, dtype=torch.bool), ValueError, r"valid must be \(2, 3\)"),
    ],
)
def test_bad_mode_mask_raises_naming_valid(mask, error, match):
    with pytest.raises(error, match=match):
        make_heads()(make_context(2, 3, 8), valid=mask)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dim": 0}, "dim must be an integer >= 1"),
        ({"dim": 10, "num_heads": 4}, "num_heads must divide dim"),
        ({"dim": 8, "num_heads": 0}, "num_heads must be an integer >= 1"),
        ({"dim": 8, "hidden": 0}, "hidden must be an integer >= 1"),
        ({"dim": 8, "dropout": 1.0}, r"dropout must lie in \[0, 1\)"),
    ],
)
def test_bad_constructor_arguments_raise_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AttributeHeads(**kwargs)


def test_a_width_that_is_not_an_integer_is_the_wrong_kind():
    with pytest.raises(TypeError, match=r"dim must be an integer >= 1, got 8\.0"):
        AttributeHeads(dim=8.0)
