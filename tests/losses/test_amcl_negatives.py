"""AMCLLoss negatives: hard-negative weighting, same-index keys, the empty queue, enqueueing."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from _amcl_cases import EXACT, F64, TOL, batch, fill_queue, make_loss, oracle_for, unit
from hypothesis import given
from hypothesis import strategies as st
from oracles import amcl_oracle

from longtail_contrast import AMCLLoss

# ---------------------------------------------------------------------------- hard negatives


def _single_anchor_loss(queue_keys: torch.Tensor, **kwargs: Any) -> float:
    loss = make_loss(dim=queue_keys.shape[1], queue_size=queue_keys.shape[0], **kwargs)
    fill_queue(loss, queue_keys)
    query = torch.tensor([[1.0, 0.0, 0.0]], dtype=F64)
    key = torch.tensor([[0.6, 0.8, 0.0]], dtype=F64)
    return float(loss(query, key, enqueue=False))


def _at_similarity(s: float, axis: int) -> list[float]:
    """A unit vector with cosine similarity s to e_1, in the (e_1, e_axis) plane."""
    v = [s, 0.0, 0.0]
    v[axis] = math.sqrt(1.0 - s * s)
    return v


@given(seed=st.integers(0, 2**31 - 1), count=st.integers(1, 8), step=st.floats(0.05, 0.95))
def test_raising_the_hardest_negative_similarity_raises_the_loss(
    seed: int, count: int, step: float
) -> None:
    # With softmax weights the negative term is sum_j w_j E_j, E_j = exp(s_j/tau). Its derivative
    # in s_k is w_k E_k / tau + w_k (E_k - sum_j w_j E_j) / tau_w: the second part is >= 0 only
    # for the hardest negative (E_k is the maximum, the weighted mean is below it). So the loss
    # is monotone in the top-1 similarity, not in every negative (see the next test).
    g = torch.Generator().manual_seed(seed)
    d = 4
    query = torch.randn(1, d, generator=g, dtype=F64)
    key = torch.randn(1, d, generator=g, dtype=F64)
    queue_keys = unit(torch.randn(count, d, generator=g, dtype=F64))
    hardest = int((queue_keys @ unit(query)[0]).argmax())
    harder = queue_keys.clone()
    harder[hardest] = unit(queue_keys[hardest] + step * (unit(query)[0] - queue_keys[hardest]))

    def value(keys: torch.Tensor) -> float:
        loss = make_loss(dim=d, queue_size=count, num_negatives=count)
        fill_queue(loss, keys)
        return float(loss(query, key, enqueue=False))

    assert value(harder) > value(queue_keys)


def test_raising_a_non_hardest_negative_can_lower_the_loss() -> None:
    # The hardest negative (s = 0.9) holds almost all the weight; raising the other one from 0.5
    # to 0.55 moves weight onto a much smaller exp(s/tau), so the weighted mean goes down.
    base = torch.tensor([_at_similarity(0.9, 1), _at_similarity(0.5, 2)], dtype=F64)
    raised = torch.tensor([_at_similarity(0.9, 1), _at_similarity(0.55, 2)], dtype=F64)
    assert _single_anchor_loss(raised, num_negatives=2) < _single_anchor_loss(base, num_negatives=2)


def test_num_negatives_keeps_only_the_most_similar_queue_entries() -> None:
    sims = [0.1, 0.8, -0.3, 0.6, 0.2]
    all_keys = torch.tensor([_at_similarity(s, 1 + i % 2) for i, s in enumerate(sims)], dtype=F64)
    top_two = all_keys[[1, 3]]
    got = _single_anchor_loss(all_keys, num_negatives=2)
    assert got == pytest.approx(_single_anchor_loss(top_two, num_negatives=2), rel=1e-12)
    assert got != pytest.approx(_single_anchor_loss(all_keys, num_negatives=5), rel=1e-6)


def test_weights_are_a_softmax_of_the_selected_similarities() -> None:
    sims = [0.7, 0.2, -0.4]
    queue_keys = torch.tensor([_at_similarity(s, 1 + i % 2) for i, s in enumerate(sims)], dtype=F64)
    tau, tau_w, s_pos = 0.07, 0.1, 0.6
    weights = [math.exp(s / tau_w) for s in sims]
    weights = [w / sum(weights) for w in weights]
    negative = sum(w * math.exp(s / tau) for w, s in zip(weights, sims, strict=True))
    expected = -math.log(math.exp(s_pos / tau) / (math.exp(s_pos / tau) + negative))
    got = _single_anchor_loss(
        queue_keys, num_negatives=3, temperature=tau, weight_temperature=tau_w
    )
    assert got == pytest.approx(expected, rel=1e-12)
    mean_norm = _single_anchor_loss(
        queue_keys, num_negatives=3, temperature=tau, weight_temperature=tau_w, weight_norm="mean"
    )
    expected_mean = -math.log(math.exp(s_pos / tau) / (math.exp(s_pos / tau) + 3 * negative))
    assert mean_norm == pytest.approx(expected_mean, rel=1e-12)


# ---------------------------------------------------------------------------- same-index keys


def test_same_index_keys_are_never_negatives() -> None:
    d = 4
    g = torch.Generator().manual_seed(3)
    query, key = batch(2, d, seed=4)
    others = unit(torch.randn(4, d, generator=g, dtype=F64))
    stale = unit(query[0:1])  # a stale key of sample 7: the most similar entry for anchor 0
    queue_keys = torch.cat([others[:2], stale, others[2:]])
    queue_indices = torch.tensor([1, 2, 7, 3, -1])
    indices = torch.tensor([7, 9])

    excluding = make_loss(dim=d, queue_size=5)
    fill_queue(excluding, queue_keys, queue_indices)
    including = make_loss(dim=d, queue_size=5, exclude_same_index=False)
    fill_queue(including, queue_keys, queue_indices)
    without_stale = make_loss(dim=d, queue_size=5)
    fill_queue(without_stale, others, torch.tensor([1, 2, 3, -1]))

    expected = oracle_for(excluding, query, key, indices=indices)
    expected_with_stale = oracle_for(including, query, key, indices=indices)
    got = excluding(query, key, indices=indices)
    torch.testing.assert_close(got, expected, **TOL)
    torch.testing.assert_close(got, without_stale(query, key, indices=indices), **TOL)
    with_stale = including(query, key, indices=indices)
    torch.testing.assert_close(with_stale, expected_with_stale, **TOL)
    assert float(with_stale[0]) > float(got[0]) + 1e-3
    torch.testing.assert_close(with_stale[1], got[1], **TOL)  # sample 9 has no stale key


def test_without_indices_nothing_is_excluded() -> None:
    d = 4
    query, key = batch(2, d, seed=5)
    queue_keys = torch.cat([unit(query[0:1]), unit(torch.randn(3, d, dtype=F64))])
    excluding = make_loss(dim=d, queue_size=4)
    fill_queue(excluding, queue_keys, torch.tensor([0, 1, 2, 3]))
    including = make_loss(dim=d, queue_size=4, exclude_same_index=False)
    fill_queue(including, queue_keys, torch.tensor([0, 1, 2, 3]))
    torch.testing.assert_close(excluding(query, key), including(query, key), **EXACT)


def test_batch_duplicates_are_not_negatives_of_each_other_with_an_empty_queue() -> None:
    tau, tau_w = 0.07, 0.1
    query, key = batch(3, 4, seed=6)
    loss = make_loss(dim=4, queue_size=8, temperature=tau, weight_temperature=tau_w)
    got = loss(query, key, indices=torch.tensor([5, 5, 6]))
    q, k = unit(query), unit(key)
    s_pos = float(q[0] @ k[0])
    s_neg = float(q[0] @ k[2])  # k_1 shares index 5 with anchor 0: it is not a negative
    expected = -math.log(math.exp(s_pos / tau) / (math.exp(s_pos / tau) + math.exp(s_neg / tau)))
    assert float(got[0]) == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- empty queue


def test_empty_queue_uses_the_other_batch_keys_as_negatives() -> None:
    tau, tau_w = 0.07, 0.1
    query, key = batch(3, 4, seed=7)
    loss = make_loss(dim=4, queue_size=8, temperature=tau, weight_temperature=tau_w)
    got = loss(query, key)
    assert torch.isfinite(got).all()
    q, k = unit(query), unit(key)
    for i in range(3):
        sims = [float(q[i] @ k[j]) for j in range(3) if j != i]
        weights = [math.exp(s / tau_w) for s in sims]
        negative = sum(w * math.exp(s / tau) for w, s in zip(weights, sims, strict=True))
        negative /= sum(weights)
        s_pos = float(q[i] @ k[i])
        expected = -math.log(math.exp(s_pos / tau) / (math.exp(s_pos / tau) + negative))
        assert float(got[i]) == pytest.approx(expected, rel=1e-12), i


def test_single_sample_with_empty_queue_gives_exactly_zero() -> None:
    loss = AMCLLoss(dim=3)
    query = torch.randn(1, 3, requires_grad=True)
    key = torch.randn(1, 3)
    value = loss(query, key)
    assert value.item() == 0.0
    value.backward()
    assert torch.equal(query.grad, torch.zeros_like(query))


def test_queue_is_read_before_this_batch_is_enqueued() -> None:
    query, key = batch(4, 3, seed=8)
    enqueuing, not_enqueuing = make_loss(dim=3, queue_size=6), make_loss(dim=3, queue_size=6)
    torch.testing.assert_close(
        enqueuing(query, key, enqueue=True), not_enqueuing(query, key, enqueue=False), **EXACT
    )


def test_next_batch_uses_the_keys_enqueued_by_the_previous_one() -> None:
    loss = make_loss(dim=3, queue_size=10)
    first_q, first_k = batch(4, 3, seed=9)
    second_q, second_k = batch(3, 3, seed=10)
    loss(first_q, first_k, indices=torch.arange(4))
    expected = amcl_oracle(
        second_q,
        second_k,
        queue_keys=unit(first_k),
        queue_indices=torch.arange(4),
        indices=torch.tensor([2, 7, 8]),
        num_negatives=256,
        temperature=0.07,
        weight_temperature=0.1,
    )
    torch.testing.assert_close(
        loss(second_q, second_k, indices=torch.tensor([2, 7, 8])), expected, **TOL
    )


# ---------------------------------------------------------------------------- enqueue


def test_training_forward_enqueues_normalised_valid_keys_with_their_indices() -> None:
    loss = make_loss(dim=3, queue_size=10)
    query, key = batch(4, 3, seed=11)
    mask = torch.tensor([True, False, True, True])
    loss(query, key, indices=torch.tensor([3, 4, 5, 6]), valid=mask)
    keys, indices = loss.queue.contents()
    torch.testing.assert_close(keys, unit(key)[mask], **EXACT)
    assert not keys.requires_grad
    assert torch.equal(indices, torch.tensor([3, 5, 6]))


def test_keys_enqueued_without_indices_get_minus_one() -> None:
    loss = make_loss(dim=3, queue_size=10)
    loss(*batch(2, 3, seed=12))
    assert torch.equal(loss.queue.contents()[1], torch.tensor([-1, -1]))


def test_eval_mode_does_not_enqueue() -> None:
    loss = make_loss(dim=3, queue_size=10).eval()
    loss(*batch(2, 3, seed=13))
    assert len(loss.queue) == 0


def test_enqueue_false_does_not_enqueue() -> None:
    loss = make_loss(dim=3, queue_size=10)
    loss(*batch(2, 3, seed=14), enqueue=False)
    assert len(loss.queue) == 0


def test_key_requiring_grad_is_enqueued_detached() -> None:
    loss = make_loss(dim=3, queue_size=10)
    query, key = batch(2, 3, seed=15)
    loss(query.requires_grad_(), key.requires_grad_())
    assert not loss.queue.keys.requires_grad
