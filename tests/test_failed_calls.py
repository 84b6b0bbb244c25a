"""A call that raises changes nothing: for every stateful class, a valid call with one argument
corrupted (NaN, inf, a row too few, a column too many, an integer or meta tensor, an index out
of range, a mask of the wrong type) must raise, and the ``state_dict`` afterwards must equal the
one before, bit for bit.

Each property starts from a state reached by random valid calls, so the failed call meets full,
wrapped and empty queues, seen and unseen bank rows, fitted and unfitted normalisers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor, nn

from longtail_contrast import (
    AgentIndexMap,
    AMCLLoss,
    AttributeGuidedAugmenter,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    LongTailObjective,
    MomentumEncoder,
    NegativeQueue,
    PseudoLabelBalancedSampler,
)
from longtail_contrast.attributes import AttributeNormalizer

D = 4
FLOAT_CORRUPTIONS = ("nan", "inf", "row too few", "column too many", "integer", "meta")
INDEX_CORRUPTIONS = ("below -1", "floating", "row too few", "meta")
MASK_CORRUPTIONS = ("integer", "row too few")
BAD_COUNTS = (math.nan, -1, 1.5, "3", None, True)
BAD_PROGRESS = (math.nan, "3", None, True)
REFUSALS = (ValueError, TypeError, RuntimeError)


def corrupt(value: Tensor, how: str, data: st.DataObject) -> Any:
    """``value`` broken in one way: each result is invalid for the argument it replaces."""
    if how in ("nan", "inf"):
        broken = value.clone()
        position = data.draw(st.integers(0, broken.numel() - 1), label="position")
        broken.view(-1)[position] = math.nan if how == "nan" else -math.inf
        return broken
    if how == "row too few":
        return value[:-1]
    if how == "column too many":
        return torch.cat([value, value[:, :1]], dim=1)
    if how == "integer":
        return value.long()
    if how == "floating":
        return value.double()
    if how == "meta":
        return value.to("meta")
    if how == "below -1":
        broken = value.clone()
        broken[data.draw(st.integers(0, broken.numel() - 1), label="position")] = -5
        return broken
    if how == "out of range":
        broken = value.clone()
        broken[0] = 10**6
        return broken
    raise AssertionError(how)


def snapshot(module: nn.Module) -> dict[str, Tensor]:
    return {name: value.clone() for name, value in module.state_dict().items()}


def assert_unchanged(module: nn.Module, before: dict[str, Tensor]) -> None:
    after = module.state_dict()
    assert after.keys() == before.keys()
    for name, value in after.items():
        assert value.dtype == before[name].dtype and torch.equal(value, before[name]), name


def fails_cleanly(module: nn.Module, call: Callable[[], object]) -> None:
    before = snapshot(module)
    with pytest.raises(REFUSALS):
        call()
    assert_unchanged(module, before)


def keys(data: st.DataObject, rows: int) -> Tensor:
    seed = data.draw(st.integers(0, 2**16), label="seed")
    return torch.randn(rows, D, generator=torch.Generator().manual_seed(seed))


def bad_argument(data: st.DataObject, kinds: dict[str, tuple[str, ...]]) -> tuple[str, str]:
    name = data.draw(st.sampled_from(sorted(kinds)), label="argument")
    return name, data.draw(st.sampled_from(kinds[name]), label="corruption")


@given(data=st.data())
def test_a_failed_enqueue_leaves_the_queue_as_it_was(data: st.DataObject) -> None:
    queue = NegativeQueue(8, D)
    for rows in data.draw(st.lists(st.integers(0, 11), max_size=3), label="history"):
        queue.enqueue(keys(data, rows), torch.arange(rows))
    rows = data.draw(st.integers(2, 6), label="rows")
    arguments = {"keys": keys(data, rows), "indices": torch.arange(rows)}
    name, how = bad_argument(data, {"keys": FLOAT_CORRUPTIONS, "indices": INDEX_CORRUPTIONS})
    arguments[name] = corrupt(arguments[name], how, data)
    fails_cleanly(queue, lambda: queue.enqueue(arguments["keys"], arguments["indices"]))


@given(data=st.data())
def test_a_failed_amcl_step_leaves_the_queue_as_it_was(data: st.DataObject) -> None:
    loss = AMCLLoss(D, queue_size=8, num_negatives=4)
    for rows in data.draw(st.lists(st.integers(1, 6), max_size=3), label="history"):
        loss(keys(data, rows), keys(data, rows), indices=torch.arange(rows))
    rows = data.draw(st.integers(2, 6), label="rows")
    arguments = {
        "query": keys(data, rows),
        "key": keys(data, rows),
        "indices": torch.arange(rows),
        "valid": torch.ones(rows, dtype=torch.bool),
    }
    name, how = bad_argument(
        data,
        {"query": FLOAT_CORRUPTIONS, "key": FLOAT_CORRUPTIONS, "indices": INDEX_CORRUPTIONS,
         "valid": MASK_CORRUPTIONS},
    )  # fmt: skip
    arguments[name] = corrupt(arguments[name], how, data)
    query, key = arguments.pop("query"), arguments.pop("key")
    fails_cleanly(loss, lambda: loss(query, key, **arguments))


def clustering(data: st.DataObject, backend: str = "torch") -> EvolvingFeatureClustering:
    efc = EvolvingFeatureClustering(12, D, num_clusters=3, warmup_epochs=1, recluster_every=1,
                                    backend=backend)  # fmt: skip
    for epoch in range(data.draw(st.integers(0, 3), label="epochs")):
        rows = data.draw(st.integers(1, 12), label="rows")
        efc.update(keys(data, rows), torch.randperm(12)[:rows])
        efc.recluster_if_due(epoch + 1)
    return efc


@given(data=st.data())
def test_a_failed_bank_update_leaves_the_bank_as_it_was(data: st.DataObject) -> None:
    efc = clustering(data)
    rows = data.draw(st.integers(2, 6), label="rows")
    arguments = {"features": keys(data, rows), "indices": torch.arange(rows)}
    corruptions = {"features": FLOAT_CORRUPTIONS, "indices": (*INDEX_CORRUPTIONS, "out of range")}
    name, how = bad_argument(data, corruptions)
    arguments[name] = corrupt(arguments[name], how, data)
    fails_cleanly(efc, lambda: efc.update(**arguments))


@given(data=st.data(), epoch=st.sampled_from(BAD_COUNTS))
def test_a_failed_schedule_step_leaves_the_clustering_as_it_was(
    data: st.DataObject, epoch: object
) -> None:
    efc = clustering(data)
    fails_cleanly(efc, lambda: efc.recluster_if_due(epoch))  # type: ignore[arg-type]
    if epoch is not None:  # recluster(None) records the clustering at last_epoch
        fails_cleanly(efc, lambda: efc.recluster(epoch))  # type: ignore[arg-type]


def test_clustering_an_empty_bank_raises_and_records_nothing() -> None:
    efc = EvolvingFeatureClustering(12, D, num_clusters=3, warmup_epochs=0)
    fails_cleanly(efc, lambda: efc.recluster(0))


@pytest.mark.parametrize("backend", ["torch", "faiss"])
def test_features_near_1e30_cluster_as_the_same_features_near_1(backend: str) -> None:
    """k-means runs on the points scaled by a power of two, so faiss does not fail on
    overflowing distances (after the epoch was recorded) and torch does not collapse."""
    generator = torch.Generator().manual_seed(0)
    features = torch.cat([torch.randn(7, D, generator=generator) + 10 * i for i in range(3)])
    labels = {}
    for scale in (1.0, 1e30, 1e-30):
        efc = EvolvingFeatureClustering(21, D, num_clusters=3, warmup_epochs=0, backend=backend)
        efc.update(features * scale, torch.arange(21))
        bank = efc.bank.clone()
        assert efc.recluster_if_due(0)
        assert torch.equal(efc.bank, bank)  # the points are scaled as read, not in the bank
        labels[scale] = efc.assignments
        torch.testing.assert_close(efc.centroids / scale, features.view(3, 7, D).mean(1)[
            efc.assignments[::7].long().argsort()], rtol=1e-4, atol=1e-4)  # fmt: skip
    assert torch.equal(labels[1.0], labels[1e30]) and torch.equal(labels[1.0], labels[1e-30])
    assert sorted(torch.bincount(labels[1e30].long()).tolist()) == [7, 7, 7]


@given(data=st.data())
def test_a_failed_fit_leaves_the_normaliser_as_it_was(data: st.DataObject) -> None:
    method = data.draw(st.sampled_from(["log1p_standard", "quantile"]), label="method")
    normaliser = AttributeNormalizer(3, method=method)
    if data.draw(st.booleans(), label="fitted"):
        normaliser.fit(keys(data, 10)[:, :3].abs())
    rows = data.draw(st.integers(2, 8), label="rows")
    arguments: dict[str, Any] = {"values": keys(data, rows)[:, :3].abs(), "valid": None}
    # without a mask, a row fewer is still a valid input
    corruptions = [how for how in FLOAT_CORRUPTIONS if how != "row too few"]
    how = data.draw(st.sampled_from([*corruptions, "attribute never valid"]), label="corruption")
    if how == "attribute never valid":
        valid = torch.ones(rows, 3, dtype=torch.bool)
        valid[:, data.draw(st.integers(0, 2), label="attribute")] = False
        arguments["valid"] = valid
    else:
        arguments["values"] = corrupt(arguments["values"], how, data)
    fails_cleanly(normaliser, lambda: normaliser.fit(**arguments))


def objective(data: st.DataObject) -> tuple[nn.Module, LongTailObjective]:
    encoder = nn.Linear(3, D)
    goal = LongTailObjective(encoder, D, 12, num_clusters=2, warmup_epochs=1, recluster_every=1,
                             queue_size=8, num_negatives=4, efc_backend="torch")  # fmt: skip
    for epoch in range(data.draw(st.integers(0, 2), label="epochs")):
        ids = torch.arange(6) + 6 * (epoch % 2)
        x = keys(data, 6)[:, :3]
        goal(encoder(x), ids, key=goal.key(x), view=encoder(x), attributes=keys(data, 6)[:, :3])
        goal.step(epoch + 1)
        goal.on_epoch_end(epoch + 1)
    return encoder, goal


@given(data=st.data())
def test_a_failed_objective_step_leaves_queue_bank_and_heads_as_they_were(
    data: st.DataObject,
) -> None:
    encoder, goal = objective(data)
    rows = data.draw(st.integers(2, 6), label="rows")
    x = keys(data, rows)[:, :3]
    arguments: dict[str, Any] = {
        "embedding": encoder(x).detach(),
        "indices": torch.arange(rows),
        "key": goal.key(x),
        "view": encoder(x).detach(),
        "attributes": keys(data, rows)[:, :3],
        "valid": torch.ones(rows, dtype=torch.bool),
    }
    corruptions = {"embedding": FLOAT_CORRUPTIONS, "key": FLOAT_CORRUPTIONS,
                   "view": FLOAT_CORRUPTIONS, "attributes": FLOAT_CORRUPTIONS,
                   "indices": (*INDEX_CORRUPTIONS, "out of range"),
                   "valid": MASK_CORRUPTIONS}  # fmt: skip
    name, how = bad_argument(data, corruptions)
    arguments[name] = corrupt(arguments[name], how, data)
    embedding, indices = arguments.pop("embedding"), arguments.pop("indices")
    fails_cleanly(goal, lambda: goal(embedding, indices, **arguments))


@given(data=st.data(), epoch=st.sampled_from(BAD_COUNTS), progress=st.sampled_from(BAD_PROGRESS))
def test_failed_schedule_calls_leave_the_objective_as_it_was(
    data: st.DataObject, epoch: object, progress: object
) -> None:
    _, goal = objective(data)
    fails_cleanly(goal, lambda: goal.on_epoch_end(epoch))  # type: ignore[arg-type]
    fails_cleanly(goal, lambda: goal.step(progress))  # type: ignore[arg-type]


def test_a_failed_momentum_update_leaves_the_copy_as_it_was() -> None:
    online = nn.Linear(3, 2)
    key_encoder = MomentumEncoder(online, CosineMomentumSchedule(total=10))
    fails_cleanly(key_encoder, lambda: key_encoder.update(math.nan))
    online.weight = nn.Parameter(torch.zeros(3, 3))
    fails_cleanly(key_encoder, lambda: key_encoder.update(0.5))


@given(data=st.data())
def test_a_failed_policy_loss_leaves_the_baseline_as_it_was(data: st.DataObject) -> None:
    augmenter = AttributeGuidedAugmenter()
    rows = data.draw(st.integers(2, 6), label="rows")
    traj, attributes = keys(data, rows * 5).view(rows, 5, 4)[..., :2], keys(data, rows)[:, :3]
    view = augmenter(traj.cumsum(1), None, attributes)
    if data.draw(st.booleans(), label="baseline started"):
        augmenter.policy_loss(view, torch.rand(rows))
    how = data.draw(st.sampled_from((*FLOAT_CORRUPTIONS[:3], "integer", "meta")))
    reward = corrupt(torch.rand(rows), how, data)
    fails_cleanly(augmenter, lambda: augmenter.policy_loss(view, reward))
    fails_cleanly(augmenter, lambda: augmenter.policy_loss(view, torch.rand(rows),
                                                           entropy_weight=math.nan))  # fmt: skip


@pytest.mark.parametrize("epoch", BAD_COUNTS)
def test_a_failed_set_epoch_keeps_the_samplers_epoch(epoch: object) -> None:
    sampler = PseudoLabelBalancedSampler(lambda: torch.tensor([0, 1, -1]), 3)
    sampler.set_epoch(4)
    with pytest.raises(REFUSALS):
        sampler.set_epoch(epoch)  # type: ignore[arg-type]
    assert sampler.epoch == 4


def stateful_components(data: st.DataObject) -> dict[str, nn.Module]:
    queue = NegativeQueue(8, D)
    queue.enqueue(keys(data, 5), torch.arange(5))
    augmenter = AttributeGuidedAugmenter()
    augmenter.policy_loss(augmenter(keys(data, 10).view(2, 5, 4)[..., :2], None,
                                    keys(data, 2)[:, :3]), torch.rand(2))  # fmt: skip
    return {
        "NegativeQueue": queue,
        "EvolvingFeatureClustering": clustering(data),
        "AttributeNormalizer": AttributeNormalizer().fit(keys(data, 10)[:, :3].abs()),
        "AgentIndexMap": AgentIndexMap([2, 3, 1]),
        "AttributeGuidedAugmenter": augmenter,
    }


@given(data=st.data())
def test_a_checkpoint_that_does_not_fit_loads_nothing(data: st.DataObject) -> None:
    """``nn.Module.load_state_dict`` copies what fits and raises for the rest; the components
    check their own entries first, so a bad checkpoint leaves their buffers as they were."""
    name = data.draw(st.sampled_from(sorted(stateful_components(data))), label="component")
    component = stateful_components(data)[name]
    state = {key: value.clone() + 1 for key, value in component.state_dict().items()}
    own = sorted(key for key in state if "." not in key)
    broken = data.draw(st.sampled_from(own), label="entry")
    how = data.draw(st.sampled_from(["longer", "missing", "not a tensor"]), label="corruption")
    if how == "longer":
        value = state[broken]
        state[broken] = torch.cat([value, value[:1]]) if value.dim() else value.reshape(1)
    elif how == "missing":
        del state[broken]
    else:
        state[broken] = 1.0  # type: ignore[assignment]
    if name == "EvolvingFeatureClustering" and (broken, how) in (
        ("stability_history", "longer"),
        ("cluster_epochs", "longer"),
        ("shard_layout", "missing"),
    ):
        return  # the histories take the checkpoint's length; no layout is an unsharded bank
    before = snapshot(component)
    with pytest.raises(RuntimeError):
        component.load_state_dict(state)
    for key in own:  # a submodule (the augmenter's policy network) loads as PyTorch loads it
        assert torch.equal(component.state_dict()[key], before[key]), key
