"""NegativeQueue: a FIFO of keys and dataset indices kept in persistent buffers."""

from __future__ import annotations

from collections import deque

import pytest
import torch
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    rule,
)

from longtail_contrast import NegativeQueue


def numbered_keys(start: int, batch: int, dim: int) -> torch.Tensor:
    """Rows that are distinct and exactly representable: row b holds (start + b) * dim + d."""
    base = torch.arange(start, start + batch, dtype=torch.float32)[:, None] * dim
    return base + torch.arange(dim, dtype=torch.float32)[None, :]


# ---------------------------------------------------------------------------- construction


def test_new_queue_has_zeroed_buffers_and_no_index() -> None:
    queue = NegativeQueue(5, 3)
    assert queue.size == 5
    assert queue.dim == 3
    assert queue.keys.shape == (5, 3)
    assert queue.keys.dtype == torch.float32
    assert torch.equal(queue.keys, torch.zeros(5, 3))
    assert queue.indices.dtype == torch.int64
    assert torch.equal(queue.indices, torch.full((5,), -1, dtype=torch.int64))
    assert queue.ptr.shape == ()
    assert queue.ptr.dtype == torch.int64
    assert queue.count.shape == ()
    assert queue.count.dtype == torch.int64
    assert int(queue.ptr) == 0
    assert int(queue.count) == 0
    assert len(queue) == 0


def test_new_queue_contents_are_empty_with_the_right_shapes() -> None:
    keys, indices = NegativeQueue(4, 2).contents()
    assert keys.shape == (0, 2)
    assert indices.shape == (0,)


def test_all_state_is_in_persistent_buffers() -> None:
    assert set(NegativeQueue(4, 2).state_dict()) == {"keys", "indices", "ptr", "count"}


@pytest.mark.parametrize(("size", "dim", "name"), [(0, 3, "size"), (-2, 3, "size"), (4, 0, "dim")])
def test_non_positive_size_or_dim_raises(size: int, dim: int, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        NegativeQueue(size, dim)


# ---------------------------------------------------------------------------- enqueue


def test_enqueue_appends_in_fifo_order() -> None:
    queue = NegativeQueue(5, 2)
    queue.enqueue(numbered_keys(0, 2, 2), torch.tensor([10, 11]))
    queue.enqueue(numbered_keys(2, 2, 2), torch.tensor([12, 13]))
    keys, indices = queue.contents()
    assert len(queue) == 4
    assert torch.equal(keys, numbered_keys(0, 4, 2))
    assert torch.equal(indices, torch.tensor([10, 11, 12, 13]))


def test_enqueue_wraps_around_without_divisibility_requirement() -> None:
    queue = NegativeQueue(5, 2)
    for start in (0, 3, 6):  # batches of 3 into a queue of 5
        queue.enqueue(numbered_keys(start, 3, 2), torch.arange(start, start + 3))
    keys, indices = queue.contents()
    assert len(queue) == 5
    assert torch.equal(keys, numbered_keys(4, 5, 2))  # the 5 newest of 0..8, oldest first
    assert torch.equal(indices, torch.arange(4, 9))


def test_batch_larger_than_queue_keeps_only_its_last_rows() -> None:
    queue = NegativeQueue(3, 2)
    queue.enqueue(numbered_keys(0, 1, 2), torch.tensor([0]))
    queue.enqueue(numbered_keys(1, 7, 2), torch.arange(1, 8))
    keys, indices = queue.contents()
    assert torch.equal(keys, numbered_keys(5, 3, 2))
    assert torch.equal(indices, torch.tensor([5, 6, 7]))


def test_empty_batch_changes_nothing() -> None:
    queue = NegativeQueue(4, 2)
    queue.enqueue(numbered_keys(0, 3, 2), torch.tensor([0, 1, 2]))
    before = {k: v.clone() for k, v in queue.state_dict().items()}
    queue.enqueue(torch.zeros(0, 2), torch.zeros(0, dtype=torch.long))
    queue.enqueue(torch.zeros(0, 2))
    after = queue.state_dict()
    for name, value in before.items():
        assert torch.equal(after[name], value), name


def test_missing_indices_are_stored_as_minus_one() -> None:
    queue = NegativeQueue(4, 2)
    queue.enqueue(numbered_keys(0, 2, 2))
    assert torch.equal(queue.contents()[1], torch.tensor([-1, -1]))


def test_enqueued_keys_are_detached_and_cast_to_the_buffer_dtype() -> None:
    queue = NegativeQueue(4, 3)
    source = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    queue.enqueue(source * 2.0)
    keys, _ = queue.contents()
    assert keys.dtype == torch.float32
    assert not keys.requires_grad
    assert not queue.keys.requires_grad
    torch.testing.assert_close(keys, (source.detach() * 2.0).float())


def test_enqueue_does_not_mutate_its_inputs() -> None:
    queue = NegativeQueue(2, 2)
    keys = numbered_keys(0, 3, 2)
    indices = torch.tensor([4, 5, 6])
    keys_before, indices_before = keys.clone(), indices.clone()
    queue.enqueue(keys, indices)
    queue.enqueue(keys, indices)
    assert torch.equal(keys, keys_before)
    assert torch.equal(indices, indices_before)


@pytest.mark.parametrize("stored", [1, 2, 3])  # partially filled, full, wrapped
def test_contents_are_a_snapshot_unaffected_by_later_writes(stored: int) -> None:
    queue = NegativeQueue(2, 1)
    queue.enqueue(torch.arange(stored, dtype=torch.float32)[:, None], torch.arange(stored))
    keys, indices = queue.contents()
    keys_before, indices_before = keys.clone(), indices.clone()
    queue.enqueue(torch.tensor([[7.0], [8.0]]), torch.tensor([7, 8]))
    assert torch.equal(keys, keys_before)
    assert torch.equal(indices, indices_before)
    queue.reset()
    assert torch.equal(keys, keys_before)
    assert torch.equal(indices, indices_before)


def test_reset_empties_the_queue() -> None:
    queue = NegativeQueue(3, 2)
    queue.enqueue(numbered_keys(0, 5, 2), torch.arange(5))
    queue.reset()
    assert len(queue) == 0
    assert queue.contents()[0].shape == (0, 2)
    queue.enqueue(numbered_keys(9, 1, 2), torch.tensor([9]))
    keys, indices = queue.contents()
    assert torch.equal(keys, numbered_keys(9, 1, 2))
    assert torch.equal(indices, torch.tensor([9]))


@pytest.mark.parametrize("bad", [torch.zeros(3), torch.zeros(1, 3, 2), torch.zeros(2, 4)])
def test_keys_of_wrong_rank_or_dim_raise(bad: torch.Tensor) -> None:
    with pytest.raises(ValueError, match="keys"):
        NegativeQueue(4, 3).enqueue(bad)


@pytest.mark.parametrize(
    "bad", [torch.zeros(3, dtype=torch.long), torch.zeros(2, 1, dtype=torch.long)]
)
def test_indices_of_wrong_shape_raise(bad: torch.Tensor) -> None:
    with pytest.raises(ValueError, match="indices"):
        NegativeQueue(4, 3).enqueue(torch.zeros(2, 3), bad)


def test_state_dict_round_trip_restores_pointer_and_count() -> None:
    queue = NegativeQueue(4, 2)
    queue.enqueue(numbered_keys(0, 6, 2), torch.arange(6))
    queue.enqueue(numbered_keys(6, 1, 2), torch.tensor([6]))
    fresh = NegativeQueue(4, 2)
    fresh.load_state_dict(queue.state_dict())
    assert int(fresh.ptr) == int(queue.ptr)
    assert int(fresh.count) == int(queue.count)
    for mine, theirs in zip(fresh.contents(), queue.contents(), strict=True):
        assert torch.equal(mine, theirs)
    fresh.enqueue(numbered_keys(7, 2, 2), torch.tensor([7, 8]))
    queue.enqueue(numbered_keys(7, 2, 2), torch.tensor([7, 8]))
    for mine, theirs in zip(fresh.contents(), queue.contents(), strict=True):
        assert torch.equal(mine, theirs)


# ---------------------------------------------------------------------------- state machine


class QueueAgainstDeque(RuleBasedStateMachine):
    """The queue behaves exactly like ``collections.deque(maxlen=size)`` of (key, index)."""

    def __init__(self) -> None:
        super().__init__()
        self.size = 1
        self.dim = 1
        self.queue = NegativeQueue(1, 1)
        self.model: deque[tuple[tuple[float, ...], int]] = deque(maxlen=1)
        self.counter = 0

    @initialize(size=st.integers(1, 6), dim=st.integers(1, 3))
    def make_queue(self, size: int, dim: int) -> None:
        self.size, self.dim = size, dim
        self.queue = NegativeQueue(size, dim)
        self.model = deque(maxlen=size)

    @rule(data=st.data(), with_indices=st.booleans())
    def enqueue(self, data: st.DataObject, with_indices: bool) -> None:
        batch = data.draw(st.integers(0, 3 * self.size), label="batch")
        keys = numbered_keys(self.counter, batch, self.dim)
        indices = torch.arange(self.counter, self.counter + batch) if with_indices else None
        self.counter += batch
        self.queue.enqueue(keys, indices)
        for b in range(batch):
            index = self.counter - batch + b if with_indices else -1
            self.model.append((tuple(keys[b].tolist()), index))

    @rule()
    def save_and_continue_in_a_fresh_queue(self) -> None:
        fresh = NegativeQueue(self.size, self.dim)
        fresh.load_state_dict(self.queue.state_dict())
        self.queue = fresh

    @rule()
    def reset(self) -> None:
        self.queue.reset()
        self.model.clear()

    @invariant()
    def length_matches(self) -> None:
        assert len(self.queue) == len(self.model)

    @invariant()
    def contents_match_oldest_first(self) -> None:
        keys, indices = self.queue.contents()
        assert keys.shape == (len(self.model), self.dim)
        assert [tuple(row) for row in keys.tolist()] == [key for key, _ in self.model]
        assert indices.tolist() == [index for _, index in self.model]


QueueAgainstDeque.TestCase.settings = settings(
    max_examples=40, stateful_step_count=15, deadline=None
)
TestQueueAgainstDeque = QueueAgainstDeque.TestCase


@pytest.mark.parametrize(
    ("keys", "indices", "match"),
    [
        (torch.tensor([[float("nan"), 0.0]]), None, "keys contains NaN or inf"),
        (torch.tensor([[float("inf"), 0.0]]), None, "keys contains NaN or inf"),
        (torch.ones(1, 2), torch.tensor([-5]), "indices must be dataset indices >= 0, or -1"),
    ],
)
def test_bad_keys_or_indices_are_refused_and_leave_the_queue_unchanged(keys, indices, match):
    queue = NegativeQueue(4, 2)
    queue.enqueue(torch.ones(2, 2), torch.tensor([0, 1]))
    before = {name: value.clone() for name, value in queue.state_dict().items()}
    with pytest.raises(ValueError, match=match):
        queue.enqueue(keys, indices)
    for name, value in queue.state_dict().items():
        assert torch.equal(value, before[name]), name
