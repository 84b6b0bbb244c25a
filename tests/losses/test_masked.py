"""The masked logits that AMCL's weights and FDCL's denominator reduce over."""

from __future__ import annotations

import math

import torch

from longtail_contrast.losses._masked import masked_logits


def test_entries_outside_the_set_are_minus_inf_and_an_empty_row_is_finite() -> None:
    logits = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], requires_grad=True)
    keep = torch.tensor([[True, False, True], [False, False, False]])
    masked, has = masked_logits(logits, keep, dim=1)
    assert has.tolist() == [[True], [False]]
    assert masked.tolist() == [[1.0, -math.inf, 3.0], [0.0, 0.0, 0.0]]
    lse = torch.logsumexp(masked, dim=1).masked_fill(~has.squeeze(1), -math.inf)
    assert lse[0].item() == torch.logsumexp(torch.tensor([1.0, 3.0]), 0).item()
    assert lse[1].item() == -math.inf
    (gradient,) = torch.autograd.grad(lse[0], logits)
    assert bool(torch.isfinite(gradient).all()) and gradient[1].tolist() == [0.0, 0.0, 0.0]
    assert gradient[0, 1].item() == 0.0


def test_a_set_over_several_dimensions() -> None:
    logits = torch.randn(2, 3, 2, 3)
    keep = torch.zeros(2, 3, 2, 3, dtype=torch.bool)
    keep[0, 1, 1, 2] = True
    masked, has = masked_logits(logits, keep, dim=(2, 3))
    assert has.shape == (2, 3, 1, 1) and has.view(-1).tolist() == [False, True, False] + [False] * 3
    assert masked[0, 1, 1, 2] == logits[0, 1, 1, 2]
    assert int(torch.isinf(masked[0, 1]).sum()) == 5 and bool((masked[0, 0] == 0).all())


def test_the_logits_dtype_is_kept() -> None:
    keep = torch.tensor([[True, False], [False, False]])
    for dtype in (torch.float16, torch.bfloat16, torch.float32, torch.float64):
        masked, _ = masked_logits(torch.ones(2, 2, dtype=dtype), keep, dim=1)
        assert masked.dtype == dtype
        assert masked.tolist() == [[1.0, -math.inf], [0.0, 0.0]]
