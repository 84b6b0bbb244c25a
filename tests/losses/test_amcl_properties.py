"""AMCLLoss properties: gradients, invariances, reductions and batches with nothing valid."""

from __future__ import annotations

import pytest
import torch
from _amcl_cases import (
    EXACT,
    F64,
    TOL,
    AmclCase,
    amcl_cases,
    batch,
    fill_queue,
    make_loss,
    prefilled,
    unit,
)
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast import AMCLLoss

# ---------------------------------------------------------------------------- gradients


def test_batch_negatives_carry_no_gradient() -> None:
    loss = make_loss(dim=4, queue_size=8)  # empty queue: the other batch keys are the negatives
    query, key = batch(3, 4, seed=16)
    key.requires_grad_()
    loss(query, key)[0].backward()
    assert key.grad[0].abs().sum() > 0  # through s+
    assert torch.equal(key.grad[1:], torch.zeros_like(key.grad[1:]))


def test_gradient_reaches_query_and_key_with_a_filled_queue() -> None:
    loss = prefilled(d=4, count=6)
    query, key = batch(3, 4, seed=17)
    query.requires_grad_()
    key.requires_grad_()
    loss(query, key).sum().backward()
    assert query.grad.abs().sum(1).gt(0).all()
    assert key.grad.abs().sum(1).gt(0).all()
    assert not loss.queue.keys.requires_grad


def test_detach_weights_changes_the_gradient_not_the_value() -> None:
    query, key = batch(3, 4, seed=18)
    grads, values = [], []
    for detach in (True, False):
        loss = prefilled(d=4, count=6, detach_weights=detach)
        q = query.clone().requires_grad_()
        value = loss(q, key)
        value.sum().backward()
        values.append(value.detach())
        grads.append(q.grad)
    torch.testing.assert_close(values[0], values[1], **EXACT)
    assert not torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------------------- invariances


@pytest.mark.parametrize("queue_count", [0, 6])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5))
def test_positive_rescaling_of_query_and_key_changes_nothing(
    queue_count: int, seed: int, n: int
) -> None:
    loss = prefilled(d=4, count=queue_count, seed=seed)
    query, key = batch(n, 4, seed=seed + 1)
    g = torch.Generator().manual_seed(seed + 2)
    q_scale = torch.exp(2 * torch.rand(n, 1, generator=g, dtype=F64) - 1) * 3
    k_scale = torch.exp(2 * torch.rand(n, 1, generator=g, dtype=F64) - 1) * 0.3
    indices = torch.arange(n)
    torch.testing.assert_close(
        loss(query * q_scale, key * k_scale, indices=indices, enqueue=False),
        loss(query, key, indices=indices, enqueue=False),
        **EXACT,
    )


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), count=st.integers(0, 8))
def test_one_rotation_of_every_vector_changes_nothing(seed: int, n: int, count: int) -> None:
    d = 4
    g = torch.Generator().manual_seed(seed)
    rotation, _ = torch.linalg.qr(torch.randn(d, d, generator=g, dtype=F64))
    queue_keys = unit(torch.randn(count, d, generator=g, dtype=F64))
    queue_indices = torch.randint(-1, 4, (count,), generator=g)
    query, key = batch(n, d, seed=seed + 1)
    indices = torch.randint(0, 4, (n,), generator=g)
    plain = make_loss(dim=d, queue_size=8, num_negatives=3)
    rotated = make_loss(dim=d, queue_size=8, num_negatives=3)
    fill_queue(plain, queue_keys, queue_indices)
    fill_queue(rotated, queue_keys @ rotation.T, queue_indices)
    torch.testing.assert_close(
        rotated(query @ rotation.T, key @ rotation.T, indices=indices),
        plain(query, key, indices=indices),
        **EXACT,
    )


@pytest.mark.parametrize("queue_count", [0, 6])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 6))
def test_permuting_the_batch_permutes_the_per_sample_loss(
    queue_count: int, seed: int, n: int
) -> None:
    loss = prefilled(d=4, count=queue_count, seed=seed, num_negatives=4)
    query, key = batch(n, 4, seed=seed + 1)
    g = torch.Generator().manual_seed(seed + 2)
    perm = torch.randperm(n, generator=g)
    indices = torch.randint(0, 6, (n,), generator=g)
    mask = torch.rand(n, generator=g) < 0.8
    plain = loss(query, key, indices=indices, valid=mask, enqueue=False)
    permuted = loss(query[perm], key[perm], indices=indices[perm], valid=mask[perm], enqueue=False)
    torch.testing.assert_close(permuted, plain[perm], **EXACT)


# ---------------------------------------------------------------------------- reduction


@given(case=amcl_cases())
def test_sum_and_mean_reductions_agree_with_none(case: AmclCase) -> None:
    per_sample = case.module(reduction="none")(case.query, case.key, **case.kwargs())
    n_valid = case.query.shape[0] if case.mask is None else int(case.mask.sum())
    total = case.module(reduction="sum")(case.query, case.key, **case.kwargs())
    mean = case.module(reduction="mean")(case.query, case.key, **case.kwargs())
    assert per_sample.shape == (case.query.shape[0],)
    assert total.shape == mean.shape == ()
    torch.testing.assert_close(total, per_sample.sum(), **TOL)
    torch.testing.assert_close(mean, per_sample.sum() / max(n_valid, 1), **TOL)
    if case.mask is not None:
        assert torch.equal(per_sample[~case.mask], torch.zeros_like(per_sample[~case.mask]))


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_reduction_is_a_constructor_argument(reduction: str) -> None:
    loss = AMCLLoss(dim=3, reduction=reduction)
    query, key = batch(4, 3, seed=19, dtype=torch.float32)
    assert loss(query, key).shape == ((4,) if reduction == "none" else ())


def test_default_reduction_is_the_mean_over_valid_anchors() -> None:
    query, key = batch(4, 3, seed=20)
    mask = torch.tensor([True, True, False, True])
    per_sample = make_loss(dim=3)(query, key, valid=mask)
    mean = AMCLLoss(dim=3).double()(query, key, valid=mask)
    torch.testing.assert_close(mean, per_sample.sum() / 3, **TOL)


# ---------------------------------------------------------------------------- nothing valid


@pytest.mark.parametrize("reduction", ["mean", "sum"])
@pytest.mark.parametrize("empty", ["no_samples", "all_masked"])
def test_nothing_valid_gives_a_graph_connected_zero(reduction: str, empty: str) -> None:
    loss = AMCLLoss(dim=3, reduction=reduction)
    n = 0 if empty == "no_samples" else 3
    query = torch.randn(n, 3, requires_grad=True)
    key = torch.randn(n, 3, requires_grad=True)
    mask = torch.zeros(n, dtype=torch.bool)
    value = loss(query, key, valid=mask)
    assert value.shape == ()
    assert value.item() == 0.0
    assert value.requires_grad
    value.backward()
    assert torch.equal(query.grad, torch.zeros_like(query))
    assert len(loss.queue) == 0


def test_nothing_valid_with_no_reduction_gives_zeros() -> None:
    loss = AMCLLoss(dim=3, reduction="none")
    value = loss(torch.randn(3, 3), torch.randn(3, 3), valid=torch.zeros(3, dtype=torch.bool))
    assert torch.equal(value, torch.zeros(3))
