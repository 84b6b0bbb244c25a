"""AMCLLoss: similarity-weighted hard-negative InfoNCE over a queue (paper Algorithm 1).
Each loss value is re-derived by the literal loop in ``oracles.amcl_oracle``."""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import amcl_oracle, moco_infonce_oracle
from torch.nn.functional import normalize

from longtail_contrast import AMCLLoss

F64 = torch.float64
TOL = {"rtol": 1e-6, "atol": 1e-6}
EXACT = {"rtol": 1e-9, "atol": 1e-9}  # for invariances that hold exactly in float64


# ---------------------------------------------------------------------------- helpers


def unit(x: torch.Tensor) -> torch.Tensor:
    return normalize(x, dim=-1)


def fill_queue(
    loss: AMCLLoss, keys: torch.Tensor, indices: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Enqueue (already normalised) keys the way the loss itself would, return the contents."""
    loss.queue.enqueue(keys, indices)
    return loss.queue.contents()


def oracle_for(
    loss: AMCLLoss, query: torch.Tensor, key: torch.Tensor, **kwargs: Any
) -> torch.Tensor:
    """The oracle with the module's hyper-parameters and its current queue contents."""
    queue_keys, queue_indices = loss.queue.contents()
    options = _OPTIONS[loss]
    return amcl_oracle(
        query,
        key,
        queue_keys=queue_keys,
        queue_indices=queue_indices,
        **{name: options[name] for name in _ORACLE_OPTIONS},
        **kwargs,
    )


_DEFAULTS: dict[str, Any] = {
    "num_negatives": 256,
    "temperature": 0.07,
    "weight_temperature": 0.1,
    "weight_norm": "sum",
    "detach_weights": True,
    "exclude_same_index": True,
}
_ORACLE_OPTIONS = tuple(_DEFAULTS)
_OPTIONS: weakref.WeakKeyDictionary[AMCLLoss, dict[str, Any]] = weakref.WeakKeyDictionary()


def make_loss(**kwargs: Any) -> AMCLLoss:
    """A float64 AMCLLoss (queue in float64 too) that remembers its options for the oracle."""
    kwargs.setdefault("reduction", "none")
    loss = AMCLLoss(**kwargs).double()
    _OPTIONS[loss] = {**_DEFAULTS, **kwargs}
    return loss


@dataclass
class AmclCase:
    """One hypothesis-drawn scenario: module options, a queue pre-fill and a batch."""

    options: dict[str, Any]
    queue_keys: torch.Tensor
    queue_indices: torch.Tensor
    query: torch.Tensor
    key: torch.Tensor
    indices: torch.Tensor | None
    mask: torch.Tensor | None

    def module(self, **overrides: Any) -> AMCLLoss:
        """A fresh module with the case's options (and overrides) and the pre-filled queue."""
        loss = make_loss(**{**self.options, **overrides})
        fill_queue(loss, self.queue_keys, self.queue_indices)
        return loss

    def kwargs(self) -> dict[str, Any]:
        return {"indices": self.indices, "valid": self.mask}


@st.composite
def amcl_cases(draw: st.DrawFn, *, min_prefill: str = "empty") -> AmclCase:
    fills = ["empty", "partial", "full", "wrapped"]
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 6))
    d = draw(st.integers(2, 5))
    size = draw(st.integers(1, 8))
    fill = draw(st.sampled_from(fills[fills.index(min_prefill) :]))
    if fill == "empty":
        count = 0
    elif fill == "partial":
        count = draw(st.integers(1, max(size - 1, 1)))
    elif fill == "full":
        count = size
    else:
        count = size + draw(st.integers(1, 5))
    options = {
        "dim": d,
        "queue_size": size,
        "num_negatives": draw(st.integers(1, 10)),
        "temperature": draw(st.sampled_from([0.05, 0.07, 0.2, 1.0])),
        "weight_temperature": draw(st.sampled_from([0.05, 0.1, 1.0, 10.0])),
        "weight_norm": draw(st.sampled_from(["sum", "mean"])),
        "detach_weights": draw(st.booleans()),
        "exclude_same_index": draw(st.booleans()),
    }
    with_indices = draw(st.booleans())
    with_mask = draw(st.booleans())
    g = torch.Generator().manual_seed(seed)
    queue_keys = unit(torch.randn(count, d, generator=g, dtype=F64))
    queue_indices = torch.randint(-1, 5, (count,), generator=g)
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = query + 0.7 * torch.randn(n, d, generator=g, dtype=F64)
    indices = torch.randint(0, 5, (n,), generator=g) if with_indices else None
    mask = torch.rand(n, generator=g) < 0.75 if with_mask else None
    return AmclCase(options, queue_keys, queue_indices, query, key, indices, mask)


def prefilled(d: int = 4, count: int = 6, seed: int = 0, **kwargs: Any) -> AMCLLoss:
    g = torch.Generator().manual_seed(seed)
    loss = make_loss(dim=d, queue_size=max(count, 1), **kwargs)
    fill_queue(loss, unit(torch.randn(count, d, generator=g, dtype=F64)), torch.arange(count))
    return loss


def batch(n: int, d: int, seed: int = 1, dtype: torch.dtype = F64) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = query + 0.5 * torch.randn(n, d, generator=g, dtype=F64)
    return query.to(dtype), key.to(dtype)


# ---------------------------------------------------------------------------- the oracle


@given(case=amcl_cases())
def test_per_sample_loss_matches_the_literal_oracle(case: AmclCase) -> None:
    loss = case.module()
    expected = oracle_for(loss, case.query, case.key, **case.kwargs())
    got = loss(case.query, case.key, **case.kwargs())
    torch.testing.assert_close(got, expected, **TOL)


@given(case=amcl_cases())
def test_gradients_match_the_literal_oracle(case: AmclCase) -> None:
    loss = case.module()
    coefficients = torch.linspace(0.5, 1.5, case.query.shape[0], dtype=F64)
    q_lib, k_lib = (t.clone().requires_grad_() for t in (case.query, case.key))
    q_ref, k_ref = (t.clone().requires_grad_() for t in (case.query, case.key))
    expected = oracle_for(loss, q_ref, k_ref, **case.kwargs())
    got = loss(q_lib, k_lib, **case.kwargs())
    if not expected.requires_grad:  # no anchor has a negative: every loss is the constant 0
        torch.testing.assert_close(got.detach(), expected)
        return
    (got * coefficients).sum().backward()
    (expected * coefficients).sum().backward()
    torch.testing.assert_close(q_lib.grad, q_ref.grad, **TOL)
    torch.testing.assert_close(k_lib.grad, k_ref.grad, **TOL)


@st.composite
def large_queue_cases(draw: st.DrawFn) -> AmclCase:
    """Queues of thousands of keys (the size where exact top-k mining must stay exact)."""
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 4))
    d = draw(st.integers(3, 5))
    size = draw(st.integers(2048, 5000))
    count = draw(st.integers(2048, size + 300))
    indexing = draw(st.sampled_from(["random", "mostly_same"]))
    options = {
        "dim": d,
        "queue_size": size,
        "num_negatives": draw(st.sampled_from([1, 3, 8, 40])),
        "temperature": 0.07,
        "weight_temperature": draw(st.sampled_from([0.1, 1.0])),
        "weight_norm": draw(st.sampled_from(["sum", "mean"])),
        "detach_weights": draw(st.booleans()),
        "exclude_same_index": draw(st.booleans()),
    }
    g = torch.Generator().manual_seed(seed)
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = query + 0.7 * torch.randn(n, d, generator=g, dtype=F64)
    queue_keys = unit(torch.randn(count, d, generator=g, dtype=F64))
    # plant near-copies of the queries at random places: they are the hardest candidates
    planted = torch.randint(0, count, (3 * n,), generator=g)
    queue_keys[planted] = unit(query.repeat(3, 1) + 0.01 * torch.randn(3 * n, d, generator=g))
    if indexing == "random":
        queue_indices = torch.randint(-1, 4, (count,), generator=g)
        indices = torch.randint(0, 4, (n,), generator=g)
    else:  # every entry but a few shares the batch's index: fewer admissible than num_negatives
        queue_indices = torch.zeros(count, dtype=torch.long)
        queue_indices[torch.randint(0, count, (3,), generator=g)] = 1
        indices = torch.zeros(n, dtype=torch.long)
    return AmclCase(options, queue_keys, queue_indices, query, key, indices, None)


@settings(max_examples=8)
@given(case=large_queue_cases())
def test_large_queue_loss_matches_the_literal_oracle(case: AmclCase) -> None:
    loss = case.module()
    expected = oracle_for(loss, case.query, case.key, indices=case.indices)
    got = loss(case.query, case.key, indices=case.indices)
    torch.testing.assert_close(got, expected, **TOL)


@settings(max_examples=8)
@given(case=large_queue_cases())
def test_large_queue_gradients_match_the_literal_oracle(case: AmclCase) -> None:
    loss = case.module()
    q_lib, q_ref = case.query.clone().requires_grad_(), case.query.clone().requires_grad_()
    expected = oracle_for(loss, q_ref, case.key, indices=case.indices)
    got = loss(q_lib, case.key, indices=case.indices)
    if not expected.requires_grad:  # no anchor has a negative: every loss is the constant 0
        torch.testing.assert_close(got.detach(), expected)
        return
    coefficients = torch.linspace(0.5, 1.5, case.query.shape[0], dtype=F64)
    (got * coefficients).sum().backward()
    (expected * coefficients).sum().backward()
    torch.testing.assert_close(q_lib.grad, q_ref.grad, **TOL)


@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 5),
    d=st.integers(2, 6),
    size=st.integers(1, 12),
    fraction=st.floats(0.01, 1.0),
    detach=st.booleans(),
)
def test_mean_weights_and_infinite_weight_temperature_give_mocos_infonce(
    seed: int, n: int, d: int, size: int, fraction: float, detach: bool
) -> None:
    count = max(1, round(fraction * size))
    loss = make_loss(
        dim=d,
        queue_size=size,
        num_negatives=size + 3,  # >= queue length: every queue entry is selected
        weight_temperature=1e9,
        weight_norm="mean",
        detach_weights=detach,
    )
    g = torch.Generator().manual_seed(seed)
    queue_keys, _ = fill_queue(loss, unit(torch.randn(count, d, generator=g, dtype=F64)))
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = torch.randn(n, d, generator=g, dtype=F64)
    expected = moco_infonce_oracle(query, key, queue_keys, temperature=0.07)
    torch.testing.assert_close(loss(query, key), expected, **TOL)


@given(case=amcl_cases(min_prefill="partial"))
def test_loss_is_positive_when_there_are_negatives(case: AmclCase) -> None:
    # exp(s+/tau) / (exp(s+/tau) + sum_j w_j exp(s_j/tau)) < 1 as every w_j > 0. With tau = 0.07
    # the ratio is at least exp(-2/0.07) ~ 4e-13, which float64 resolves next to s+/tau <= 14.3.
    loss = case.module(temperature=0.07)
    got = loss(case.query, case.key, valid=case.mask)  # no indices: nothing is excluded
    valid = torch.ones_like(got, dtype=torch.bool) if case.mask is None else case.mask
    assert (got[valid] > 0).all()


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


# ---------------------------------------------------------------------------- precision


def _linear_pair(d_in: int, d: int) -> tuple[torch.nn.Linear, torch.nn.Linear]:
    torch.manual_seed(0)
    return torch.nn.Linear(d_in, d), torch.nn.Linear(d_in, d)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_autocast_gives_a_float32_result_computed_in_float32(dtype: torch.dtype) -> None:
    d = 8
    enc_q, enc_k = _linear_pair(6, d)
    x = torch.randn(16, 6)
    loss = AMCLLoss(dim=d, queue_size=32, num_negatives=8)
    loss.queue.enqueue(unit(torch.randn(20, d)))
    with torch.autocast("cpu", dtype=dtype):
        query, key = enc_q(x), enc_k(x + 0.1)
        assert query.dtype == dtype
        value = loss(query, key, enqueue=False)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    # the same low-precision features upcast: only the loss's own arithmetic differs
    same_features = loss(query.float(), key.float(), enqueue=False)
    torch.testing.assert_close(value, same_features, rtol=1e-4, atol=1e-5)
    # and close to a full float32 run
    full = loss(enc_q(x), enc_k(x + 0.1), enqueue=False)
    torch.testing.assert_close(value, full, rtol=1e-2, atol=1e-2)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_low_precision_inputs_give_a_float32_result(dtype: torch.dtype) -> None:
    query, key = batch(6, 4, seed=21, dtype=dtype)
    loss = AMCLLoss(dim=4)
    value = loss(query, key, enqueue=False)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    torch.testing.assert_close(value, loss(query.float(), key.float()), rtol=1e-4, atol=1e-5)


def test_low_precision_keys_are_enqueued_as_float32() -> None:
    loss = AMCLLoss(dim=4)
    loss(*batch(3, 4, seed=22, dtype=torch.bfloat16))
    assert loss.queue.contents()[0].dtype == torch.float32


# ---------------------------------------------------------------------------- state


def test_state_dict_round_trip_gives_the_same_next_loss() -> None:
    trained = make_loss(dim=4, queue_size=7, num_negatives=3)
    for seed in range(3):
        query, key = batch(3, 4, seed=seed)
        trained(query, key, indices=torch.arange(3 * seed, 3 * seed + 3))
    resumed = make_loss(dim=4, queue_size=7, num_negatives=3)
    resumed.load_state_dict(trained.state_dict())
    query, key = batch(3, 4, seed=23)
    indices = torch.tensor([1, 4, 30])
    torch.testing.assert_close(
        resumed(query, key, indices=indices), trained(query, key, indices=indices), **EXACT
    )
    for mine, theirs in zip(resumed.queue.contents(), trained.queue.contents(), strict=True):
        assert torch.equal(mine, theirs)


def test_queue_is_an_attribute_sized_by_the_constructor() -> None:
    loss = AMCLLoss(dim=5, queue_size=17)
    assert loss.queue.size == 17
    assert loss.queue.dim == 5
    assert any(name.startswith("queue.") for name in loss.state_dict())


def test_inputs_are_not_mutated() -> None:
    loss = prefilled(d=4, count=5)
    query, key = batch(4, 4, seed=24)
    query.requires_grad_()
    key.requires_grad_()
    indices = torch.tensor([0, 3, 3, 9])
    mask = torch.tensor([True, False, True, True])
    before = [t.detach().clone() for t in (query, key, indices, mask)]
    loss(query, key, indices=indices, valid=mask).sum().backward()
    for tensor, snapshot in zip((query, key, indices, mask), before, strict=True):
        assert torch.equal(tensor.detach(), snapshot)


# ---------------------------------------------------------------------------- validation


def _good() -> dict[str, Any]:
    return {"query": torch.randn(4, 3), "key": torch.randn(4, 3)}


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"query": torch.randn(4)}, "query"),
        ({"query": torch.randn(4, 3, 1)}, "query"),
        ({"key": torch.randn(4)}, "key"),
        ({"key": torch.randn(5, 3)}, "key"),
        ({"query": torch.randn(4, 5), "key": torch.randn(4, 5)}, "query|dim"),
        ({"query": torch.tensor([[float("nan"), 0.0, 1.0]] * 4)}, "query"),
        ({"query": torch.tensor([[float("inf"), 0.0, 1.0]] * 4)}, "query"),
        ({"key": torch.tensor([[1.0, float("-inf"), 1.0]] * 4)}, "key"),
        ({"key": torch.tensor([[1.0, float("nan"), 1.0]] * 4)}, "key"),
        ({"indices": torch.arange(3)}, "indices"),
        ({"indices": torch.arange(4)[:, None]}, "indices"),
        ({"indices": torch.tensor([0, -1, 2, 3])}, "indices"),
        ({"valid": torch.ones(3, dtype=torch.bool)}, "valid"),
    ],
)
def test_bad_forward_input_raises_value_error_naming_it(change: dict[str, Any], name: str) -> None:
    loss = AMCLLoss(dim=3)
    kwargs = {**_good(), **change}
    with pytest.raises(ValueError, match=name):
        loss(kwargs.pop("query"), kwargs.pop("key"), **kwargs)
    assert len(loss.queue) == 0


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"indices": torch.tensor([0.0, 1.0, 2.0, 3.0])}, "indices"),
        ({"valid": torch.ones(4, dtype=torch.long)}, "valid"),
    ],
)
def test_wrong_dtype_raises_type_error_naming_it(change: dict[str, Any], name: str) -> None:
    kwargs = {**_good(), **change}
    with pytest.raises(TypeError, match=name):
        AMCLLoss(dim=3)(kwargs.pop("query"), kwargs.pop("key"), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -0.1}, "temperature"),
        ({"weight_temperature": 0.0}, "weight_temperature"),
        ({"weight_temperature": -1.0}, "weight_temperature"),
        ({"num_negatives": 0}, "num_negatives"),
        ({"queue_size": 0}, "queue_size"),
        ({"weight_norm": "max"}, "weight_norm"),
        ({"reduction": "avg"}, "reduction"),
    ],
)
def test_bad_constructor_argument_raises_value_error_naming_it(
    kwargs: dict[str, Any], name: str
) -> None:
    with pytest.raises(ValueError, match=name):
        AMCLLoss(dim=3, **kwargs)
