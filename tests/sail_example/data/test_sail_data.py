"""The SAIL example's batch format: frames, the neighbour cap, selection, concatenation."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from examples.sail.data.samples import (
    AgentSamples,
    LaneGraph,
    keep_nearest,
    long_tail_attributes,
    to_frame,
)


def samples(n: int = 3, neighbours: int = 2, lanes: int | None = None) -> AgentSamples:
    generator = torch.Generator().manual_seed(n * 10 + neighbours)
    history = torch.randn(n, 5, 2, generator=generator).cumsum(1)
    history = history - history[:, -1:]
    graph = None
    if lanes is not None:
        graph = LaneGraph(
            torch.randn(n, lanes, 4, generator=generator),
            torch.ones(n, lanes, lanes, dtype=torch.bool),
            torch.ones(n, lanes, dtype=torch.bool),
        )
    return AgentSamples(
        history,
        torch.ones(n, 5, dtype=torch.bool),
        torch.randn(n, 12, 2, generator=generator).cumsum(1),
        torch.ones(n, 12, dtype=torch.bool),
        torch.randn(n, neighbours, 17, 2, generator=generator) * 5,
        torch.ones(n, neighbours, 17, dtype=torch.bool),
        torch.randn(n, 2, generator=generator),
        torch.rand(n, generator=generator) * 6,
        0.5,
        tuple(f"s{i}" for i in range(n)),
        graph,
    )


def test_to_frame_puts_the_origin_at_zero_and_the_heading_on_plus_x() -> None:
    origin = torch.tensor([[3.0, -2.0]])
    heading = torch.tensor([math.pi / 3])
    ahead = origin + torch.tensor([[math.cos(math.pi / 3), math.sin(math.pi / 3)]])
    left = origin + torch.tensor([[-math.sin(math.pi / 3), math.cos(math.pi / 3)]])
    local = to_frame(torch.stack([origin, ahead, left], dim=1), origin, heading)
    torch.testing.assert_close(local[0], torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))


def test_keep_nearest_ranks_by_the_history_only() -> None:
    track = torch.zeros(1, 6, 2)
    valid = torch.ones(1, 6, dtype=torch.bool)
    # three neighbours: far in the history but close in the future, near, medium
    others = torch.tensor([[[9.0, 0.0]] * 3 + [[0.1, 0.0]] * 3, [[1.0, 0.0]] * 6, [[4.0, 0]] * 6])
    others = others.unsqueeze(0)
    others_valid = torch.ones(1, 3, 6, dtype=torch.bool)
    kept, _, slots = keep_nearest(track, valid, others, others_valid, 2, observed=3)
    assert slots.tolist() == [[1, 2]]
    torch.testing.assert_close(kept[0, :, 0, 0], torch.tensor([1.0, 4.0]))
    # moving the future never changes the choice
    moved = others.clone()
    moved[:, :, 3:] = 100.0
    again, _, _ = keep_nearest(track, valid, moved, others_valid, 2, observed=3)
    torch.testing.assert_close(again[:, :, :3], kept[:, :, :3])
    # a neighbour seen only in the future comes after every seen one
    late = others_valid.clone()
    late[0, 1, :3] = False
    order, _, slots = keep_nearest(track, valid, others, late, 3, observed=3)
    assert slots.tolist() == [[2, 0, 1]]
    torch.testing.assert_close(order[0, :, 0, 0], torch.tensor([4.0, 9.0, 1.0]))
    assert keep_nearest(track, valid, others, others_valid, 5, 3)[0].shape == others.shape
    with pytest.raises(ValueError, match="count"):
        keep_nearest(track, valid, others, others_valid, -1, 3)


def test_select_and_concatenate_keep_everything_aligned() -> None:
    a, b = samples(3, 2, lanes=4), samples(2, 5, lanes=6)
    both = AgentSamples.concatenate([a, b])
    assert len(both) == 5 and both.neighbours.shape[1] == 5 and both.lanes.nodes.shape[1] == 6
    assert not both.neighbours_valid[:3, 2:].any() and not both.lanes.valid[:3, 4:].any()
    assert not both.lanes.adjacency[:3, 4:].any() and not both.lanes.adjacency[:3, :, 4:].any()
    picked = both.select(torch.tensor([4, 0]))
    assert picked.tokens == ("s1", "s0")
    torch.testing.assert_close(picked.history[1], a.history[0])
    torch.testing.assert_close(picked.lanes.nodes[0], b.lanes.nodes[1])
    torch.testing.assert_close(picked.track, torch.cat([picked.history, picked.future], 1))
    with pytest.raises(ValueError, match="every part or none"):
        AgentSamples.concatenate([a, samples(2, 2)])
    with pytest.raises(ValueError, match="share dt"):
        AgentSamples.concatenate([a, replace(b, dt=0.4)])
    with pytest.raises(ValueError, match="at least one"):
        AgentSamples.concatenate([])


def test_bad_shapes_are_refused() -> None:
    good = samples()
    with pytest.raises(ValueError, match="future_valid"):
        replace(good, future_valid=good.future_valid[:, :5])
    with pytest.raises(ValueError, match="neighbours must be"):
        replace(good, neighbours=good.neighbours[:, :, :12])
    with pytest.raises(ValueError, match="tokens"):
        replace(good, tokens=("only one",))
    with pytest.raises(ValueError, match="dt"):
        replace(good, dt=0.0)
    with pytest.raises(ValueError, match="scene must be an int64"):
        replace(good, scene=torch.zeros(3))
    with pytest.raises(ValueError, match="agent_keys must be an int64"):
        replace(good, agent_keys=torch.zeros(3, 2, dtype=torch.long))  # 1 + A = 3 columns


def test_concatenate_pads_keys_with_minus_one() -> None:
    a, b = samples(3, 2, lanes=4), samples(2, 5, lanes=6)
    a = replace(
        a,
        scene=torch.tensor([0, 0, 1]),
        agent_keys=torch.arange(9).view(3, 3),
        lanes=a.lanes._replace(keys=torch.arange(12).view(3, 4)),
    )
    b = replace(
        b,
        scene=torch.tensor([2, 2]),
        agent_keys=torch.arange(12).view(2, 6) + 100,
        lanes=b.lanes._replace(keys=torch.arange(12).view(2, 6) + 100),
    )
    both = AgentSamples.concatenate([a, b])
    assert both.scene.tolist() == [0, 0, 1, 2, 2]
    assert both.agent_keys.shape == (5, 6) and (both.agent_keys[:3, 3:] == -1).all()
    assert (both.lanes.keys[:3, 4:] == -1).all()
    assert both.select(torch.tensor([4])).agent_keys.tolist() == [list(range(106, 112))]
    with pytest.raises(ValueError, match="every part or none"):
        AgentSamples.concatenate([a, samples(2, 2, lanes=4)])


def test_long_tail_attributes() -> None:
    data = samples(4, 3)
    attributes = long_tail_attributes(data)
    assert attributes.values.shape == (4, 3) and attributes.categories.shape == (4,)
    assert torch.isfinite(attributes.values).all() and (attributes.values >= 0).all()
    given = torch.tensor([0.5, 1.0, 1.5, 2.0])
    torch.testing.assert_close(
        long_tail_attributes(data, given).prediction_error, given.to(attributes.values.dtype)
    )
    with pytest.raises(ValueError, match="baseline_fde"):
        long_tail_attributes(data, torch.ones(3))
