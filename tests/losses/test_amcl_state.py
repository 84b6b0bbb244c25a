"""AMCLLoss precision (autocast, low-precision inputs), state and validation of bad input."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from _amcl_cases import EXACT, batch, make_loss, prefilled, unit

from longtail_contrast import AMCLLoss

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
