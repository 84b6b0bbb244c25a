"""AMCLLoss (paper Algorithm 1) against the literal loop oracles.amcl_oracle, large queues too."""

from __future__ import annotations

import torch
from _amcl_cases import F64, TOL, AmclCase, amcl_cases, fill_queue, make_loss, oracle_for, unit
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import moco_infonce_oracle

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
