"""`AgentIndexMap`: compact ids for flat agents, so that padding slots take no bank row."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from longtail_contrast import AgentIndexMap, LongTailObjective


def literal_ids(counts: list[int], batch: list[int], scenes: list[int], valid: list[bool]) -> list:
    """Agent j (among the valid agents of its graph, in order) of scene s: sum(counts[:s]) + j."""
    seen_in_graph: dict[int, int] = {}
    ids = []
    for graph, ok in zip(batch, valid, strict=True):
        if not ok:
            ids.append(-1)
            continue
        j = seen_in_graph.get(graph, 0)
        seen_in_graph[graph] = j + 1
        ids.append(sum(counts[: scenes[graph]]) + j)
    return ids


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_ids_equal_the_literal_running_sum_and_fill_the_bank_exactly(data: st.DataObject) -> None:
    counts = data.draw(st.lists(st.integers(0, 5), min_size=1, max_size=8))
    if sum(counts) == 0:
        counts[0] = 1
    mapping = AgentIndexMap(counts)
    scenes = data.draw(st.permutations(range(len(counts))))  # every scene once, shuffled
    batch, valid = [], []
    for graph, scene in enumerate(scenes):
        padding = data.draw(st.integers(0, 2))  # invalid slots anywhere among the valid agents
        slots = [True] * counts[scene] + [False] * padding
        slots = data.draw(st.permutations(slots))
        batch += [graph] * len(slots)
        valid += slots
    ids = mapping(torch.tensor(batch, dtype=torch.long), torch.tensor(scenes), torch.tensor(valid))
    assert ids.tolist() == literal_ids(counts, batch, list(scenes), valid)
    assert sorted(i for i in ids.tolist() if i >= 0) == list(range(mapping.num_samples))
    assert mapping.num_samples == sum(counts)


def test_the_docstring_example_and_a_bank_without_padding_rows() -> None:
    mapping = AgentIndexMap(torch.tensor([3, 1, 2]))
    assert mapping(torch.tensor([0, 0, 1]), torch.tensor([2, 0])).tolist() == [4, 5, 0]
    encoder = torch.nn.Linear(4, 8)
    objective = LongTailObjective(encoder, 8, mapping.num_samples, efc_backend="torch")
    assert objective.efc.bank.shape == (6, 8)  # 3 scenes x max 3 agents would be 9 rows


def test_the_map_is_in_the_state_dict_and_restored() -> None:
    saved = AgentIndexMap([2, 2, 5]).state_dict()
    assert torch.equal(saved["offsets"], torch.tensor([0, 2, 4, 9]))
    restored = AgentIndexMap([1, 1, 1])
    restored.load_state_dict(saved)
    assert restored.num_samples == 9
    with pytest.raises(RuntimeError, match="size mismatch"):
        AgentIndexMap([1, 1]).load_state_dict(saved)


@pytest.mark.parametrize(
    ("counts", "error", "message"),
    [([], ValueError, "at least one scene"), ([[1, 2]], ValueError, r"must be \(N,\)"),
     ([1.5, 2.0], TypeError, "integer tensor"), ([2, -1], ValueError, ">= 0"),
     ([0, 0], ValueError, "at least one agent")],
)  # fmt: skip
def test_bad_counts_are_refused(counts: list, error: type, message: str) -> None:
    with pytest.raises(error, match=message):
        AgentIndexMap(counts)


def test_bad_batches_are_refused() -> None:
    mapping = AgentIndexMap([2, 1])
    batch = torch.tensor([0, 0, 1])
    with pytest.raises(ValueError, match="more valid agents"):
        mapping(batch, torch.tensor([1, 0]))  # scene 1 has one agent, the batch gives it two
    with pytest.raises(ValueError, match=r"scene_indices must lie in \[0, 2\)"):
        mapping(batch, torch.tensor([0, 2]))
    with pytest.raises(ValueError, match=r"batch must lie in \[0, 2\)"):
        mapping(torch.tensor([0, 2]), torch.tensor([0, 1]))
    with pytest.raises(TypeError, match="valid"):
        mapping(batch, torch.tensor([0, 1]), valid=torch.ones(3))
    assert mapping(batch, torch.tensor([0, 1]), torch.tensor([True, False, True])).tolist() == [
        0, -1, 2,
    ]  # fmt: skip
