"""FDCLLoss properties: large class weights, invariances, masking, reductions, nothing valid."""

from __future__ import annotations

import pytest
import torch
from _fdcl_cases import DEFAULTS, EXACT, TOL, FdclCase, fdcl_cases, two_views
from hypothesis import given
from hypothesis import strategies as st
from oracles import fdcl_oracle

from longtail_contrast import FDCLLoss

# ---------------------------------------------------------------------------- large weights


def test_large_class_weights_stay_finite_and_exact() -> None:
    # alpha = 0.999 with |P_i| = 37: w_r(q_i+) = 0.999 * 38 ~ 38, so w s / tau reaches ~380 at
    # tau = 0.1, beyond exp's float32 range (88): only a log-space computation stays finite.
    labels = torch.tensor([0] * 38 + [1, 2])
    features = two_views(40, 4, seed=4, noise=0.05)
    loss = FDCLLoss(alpha=0.999, focusing=0.0, reduction="none")
    expected = fdcl_oracle(features, labels, **{**DEFAULTS, "alpha": 0.999, "focusing": 0.0})
    f32 = features.float().requires_grad_()
    value = loss(f32, labels)
    value.sum().backward()
    assert torch.isfinite(value).all()
    assert torch.isfinite(f32.grad).all()
    torch.testing.assert_close(value, expected.float(), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("weighting", ["logit", "log_prob"])
@pytest.mark.parametrize("denominator", ["decoupled", "full"])
def test_tiny_temperature_stays_finite(weighting: str, denominator: str) -> None:
    labels = torch.tensor([0, 0, 0, 1, 1, -1, 2, 0])
    features = two_views(8, 4, seed=5).float().requires_grad_()
    loss = FDCLLoss(temperature=1e-3, alpha=0.9, weighting=weighting, denominator=denominator)
    value = loss(features, labels)
    value.backward()
    assert torch.isfinite(value)
    assert torch.isfinite(features.grad).all()


def test_hundreds_of_same_class_positives_stay_finite() -> None:
    labels = torch.zeros(300, dtype=torch.long)
    labels[:5] = 1
    features = two_views(300, 8, seed=6, noise=0.1).float().requires_grad_()
    value = FDCLLoss(alpha=0.999, focusing=0.0, temperature=0.05)(features, labels)
    value.backward()
    assert torch.isfinite(value)
    assert torch.isfinite(features.grad).all()


# ---------------------------------------------------------------------------- structure


@given(case=fdcl_cases(), data=st.data())
def test_permuting_the_batch_permutes_the_per_anchor_loss(
    case: FdclCase, data: st.DataObject
) -> None:
    n = case.features.shape[0]
    perm = torch.tensor(data.draw(st.permutations(range(n)), label="perm"))
    loss = case.module()
    plain = loss(case.features, case.labels, valid=case.mask)
    mask = None if case.mask is None else case.mask[perm]
    permuted = loss(case.features[perm], case.labels[perm], valid=mask)
    torch.testing.assert_close(permuted, plain[perm], **EXACT)


@given(case=fdcl_cases())
def test_swapping_the_two_views_swaps_the_output_columns(case: FdclCase) -> None:
    loss = case.module()
    plain = loss(case.features, case.labels, valid=case.mask)
    swapped = loss(case.features.flip(1), case.labels, valid=case.mask)
    torch.testing.assert_close(swapped, plain.flip(1), **EXACT)


@given(case=fdcl_cases(with_masks=False), data=st.data())
def test_masked_samples_are_left_out_entirely(case: FdclCase, data: st.DataObject) -> None:
    n = case.features.shape[0]
    mask = torch.tensor(data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="mask"))
    loss = case.module()
    masked = loss(case.features, case.labels, valid=mask)
    assert torch.equal(masked[~mask], torch.zeros_like(masked[~mask]))
    if mask.any():
        subset = loss(case.features[mask], case.labels[mask])
        torch.testing.assert_close(masked[mask], subset, **EXACT)


@given(case=fdcl_cases())
def test_sum_and_mean_reductions_agree_with_none(case: FdclCase) -> None:
    per_anchor = case.module(reduction="none")(case.features, case.labels, valid=case.mask)
    n = case.features.shape[0]
    n_valid = n if case.mask is None else int(case.mask.sum())
    total = case.module(reduction="sum")(case.features, case.labels, valid=case.mask)
    mean = case.module(reduction="mean")(case.features, case.labels, valid=case.mask)
    assert per_anchor.shape == (n, 2)
    assert total.shape == mean.shape == ()
    torch.testing.assert_close(total, per_anchor.sum(), **TOL)
    torch.testing.assert_close(mean, per_anchor.sum() / max(2 * n_valid, 1), **TOL)


@pytest.mark.parametrize("reduction", ["mean", "sum"])
@pytest.mark.parametrize("empty", ["no_samples", "all_masked"])
def test_nothing_valid_gives_a_graph_connected_zero(reduction: str, empty: str) -> None:
    n = 0 if empty == "no_samples" else 3
    features = torch.randn(n, 2, 4, requires_grad=True)
    value = FDCLLoss(reduction=reduction)(
        features, torch.zeros(n, dtype=torch.long), valid=torch.zeros(n, dtype=torch.bool)
    )
    assert value.shape == ()
    assert value.item() == 0.0
    assert value.requires_grad
    value.backward()
    assert torch.equal(features.grad, torch.zeros_like(features))


def test_nothing_valid_with_no_reduction_gives_zeros() -> None:
    value = FDCLLoss(reduction="none")(
        torch.randn(3, 2, 4), torch.tensor([0, 1, 0]), valid=torch.zeros(3, dtype=torch.bool)
    )
    assert torch.equal(value, torch.zeros(3, 2))


def test_inputs_are_not_mutated() -> None:
    features = two_views(5, 4, seed=8).requires_grad_()
    labels = torch.tensor([0, -1, 0, 1, 1])
    mask = torch.tensor([True, True, False, True, True])
    before = [t.detach().clone() for t in (features, labels, mask)]
    FDCLLoss()(features, labels, valid=mask).backward()
    for tensor, snapshot in zip((features, labels, mask), before, strict=True):
        assert torch.equal(tensor.detach(), snapshot)
