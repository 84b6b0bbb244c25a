"""The predictor's scene input: every agent once, in its own frame; exact against a literal
re-derivation from world coordinates, invariant to the world's frame, and predictions that do
not depend on which targets share a batch."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import torch

from examples.sail.data.eth_ucy import read_windows
from examples.sail.data.samples import AgentSamples, LaneGraph
from examples.sail.data.scenes import Scenes
from examples.sail.model.predictor import SAILConfig, SAILPredictor

STEPS = 30  # annotation steps of the fixture


def crowd_file(
    folder: Path,
    angle: float = 0.0,
    shift: tuple[float, float] = (0.0, 0.0),
    standing: bool = True,
) -> Path:
    """Nine pedestrians with different speeds, headings and entry times, one standing still
    (unless not ``standing``), written in ETH/UCY's format after rotating the world by
    ``angle`` and shifting it."""
    generator = torch.Generator().manual_seed(0)
    cos, sin = math.cos(angle), math.sin(angle)
    lines = []
    for person in range(9):
        heading = float(torch.rand(1, generator=generator)) * 2 * math.pi
        speed = 0.0 if person == 4 and standing else 0.4 + 0.15 * person
        start = torch.randn(2, generator=generator) * 3
        first = 0 if person < 6 else 3 * (person - 5)  # some enter late
        for step in range(first, STEPS):
            x = float(start[0]) + speed * step * math.cos(heading + 0.02 * step)
            y = float(start[1]) + speed * step * math.sin(heading + 0.02 * step)
            wx, wy = cos * x - sin * y + shift[0], sin * x + cos * y + shift[1]
            lines.append(f"{10 * step}\t{person}.0\t{wx:.6f}\t{wy:.6f}")
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "crowd.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def crowd(tmp_path: Path, **kwargs: Any) -> AgentSamples:
    return read_windows(crowd_file(tmp_path, **kwargs)).to_samples(max_neighbours=5)


def _rotate(points: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    cos, sin = torch.cos(angle), torch.sin(angle)
    return torch.stack(
        [cos * points[..., 0] + sin * points[..., 1], -sin * points[..., 0] + cos * points[..., 1]],
        dim=-1,
    )


def test_each_agent_once_exactly_as_read_from_the_world(tmp_path: Path) -> None:
    """Every distinct agent's own-frame track and every neighbour's pose (origin, heading and
    last step in the target's frame), re-derived in float64 from world coordinates with a
    loop over targets and slots."""
    samples = crowd(tmp_path)
    scenes = Scenes.from_samples(samples)
    keys = samples.agent_keys
    observed = torch.cat(
        [torch.ones(len(samples), 1, dtype=torch.bool), samples.observed_neighbours[1].any(-1)], 1
    )
    assert scenes.agents.shape[0] == len(torch.unique(keys[observed & (keys >= 0)]))
    assert scenes.agents.shape[0] < observed.sum()  # agents are shared between targets

    def world(i: int, slot: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A slot's observed track and validity in world coordinates (float64)."""
        if slot == 0:
            local, valid = samples.history[i], samples.history_valid[i]
        else:
            local = samples.neighbours[i, slot - 1, :8]
            valid = samples.neighbours_valid[i, slot - 1, :8]
        heading = samples.heading[i].double()
        back = _rotate(local.double(), -heading) + samples.origin[i].double()
        return back, valid

    headings: dict[int, float] = {}
    for i in range(len(samples)):  # targets: their sample's frame
        headings[int(keys[i, 0])] = float(samples.heading[i])
    for i in range(len(samples)):
        for slot in range(keys.shape[1]):
            if not observed[i, slot] or keys[i, slot] < 0:
                continue
            track, valid = world(i, slot)
            last = int(torch.nonzero(valid).max())
            origin = track[last]
            key = int(keys[i, slot])
            if key not in headings:  # not a target: its last observed step, else world +x
                step = track[last] - track[last - 1] if last and valid[last - 1] else None
                moving = step is not None and float(step.norm()) > 1e-6
                headings[key] = math.atan2(float(step[1]), float(step[0])) if moving else 0.0
            heading = torch.tensor(headings[key], dtype=torch.float64)
            own = _rotate(track - origin, heading) * valid.unsqueeze(-1)
            agent = scenes.targets[i] if slot == 0 else scenes.neighbours[i, slot - 1]
            torch.testing.assert_close(scenes.agents[agent].double(), own, atol=2e-4, rtol=0)
            assert torch.equal(scenes.agents_valid[agent], valid)
            if slot == 0:
                continue
            target_heading = samples.heading[i].double()
            position = _rotate(origin - samples.origin[i].double(), target_heading)
            relative = heading - target_heading
            both = last > 0 and bool(valid[last - 1])
            step = _rotate(track[last] - track[last - 1], target_heading) if both else None
            expected = torch.cat(
                [
                    position,
                    torch.stack([relative.cos(), relative.sin()]),
                    torch.zeros(2, dtype=torch.float64) if step is None else step,
                ]
            )
            torch.testing.assert_close(
                scenes.pose[i, slot - 1].double(), expected, atol=2e-4, rtol=0
            )


def test_a_target_is_predicted_the_same_whoever_shares_its_batch(tmp_path: Path) -> None:
    """Encoding a window's agents once gives each target what it gets alone: the tokens do
    not depend on which targets read them."""
    samples = crowd(tmp_path)
    scenes = Scenes.from_samples(samples)
    torch.manual_seed(0)
    model = SAILPredictor(SAILConfig(num_modes=4)).eval()
    together = model(scenes.batch())
    for i in torch.randperm(len(samples))[:12].tolist():
        alone = model(scenes.batch(torch.tensor([i])))
        torch.testing.assert_close(alone.loc[0], together.loc[i], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(alone.logits[0], together.logits[i], atol=1e-5, rtol=1e-5)
    whole_batch = scenes.batch()
    assert whole_batch.agents.shape[0] == scenes.agents.shape[0]


def test_predictions_do_not_depend_on_the_world_frame(tmp_path: Path) -> None:
    """Rotating and shifting the whole world changes no prediction (each in its target's
    frame): every input is a track in its own frame or a relative pose. Only an agent with
    no last step (standing still, or seen once) takes the world's +x as its heading, so
    targets beside one are left out of the comparison."""
    torch.manual_seed(0)
    model = SAILPredictor(SAILConfig(num_modes=4)).eval()
    samples = crowd(tmp_path / "a", standing=False)
    base = model(Scenes.from_samples(samples).batch())
    moved = crowd(tmp_path / "b", angle=2.1, shift=(-40.0, 17.0), standing=False)
    turned = model(Scenes.from_samples(moved).batch())
    valid = samples.observed_neighbours[1]
    seen = valid.any(-1)
    last_two = valid[..., -1] & valid[..., -2]  # the fixture's tracks never have gaps
    steady = (~seen | last_two).all(dim=1)
    assert 10 < int(steady.sum()) < len(samples)
    torch.testing.assert_close(turned.loc[steady], base.loc[steady], atol=2e-3, rtol=0)
    torch.testing.assert_close(turned.embedding[steady], base.embedding[steady], atol=2e-3, rtol=0)


def test_only_the_observed_steps_are_read(tmp_path: Path) -> None:
    samples = crowd(tmp_path)
    later = samples.neighbours.clone()
    later[:, :, 8:] += 50.0
    moved = Scenes.from_samples(replace(samples, neighbours=later))
    scenes = Scenes.from_samples(samples)
    assert torch.equal(moved.agents, scenes.agents) and torch.equal(moved.pose, scenes.pose)


def test_without_keys_every_slot_is_an_agent_of_its_own(tmp_path: Path) -> None:
    samples = crowd(tmp_path)
    bare = replace(samples, agent_keys=None, scene=None)
    scenes = Scenes.from_samples(bare)
    observed = samples.observed_neighbours[1].any(-1)
    assert scenes.agents.shape[0] == len(samples) + int(observed.sum())
    assert torch.equal(scenes.neighbours >= 0, observed)
    torch.testing.assert_close(scenes.agents[scenes.targets], samples.history)
    assert torch.equal(scenes.scene, torch.arange(len(samples)))
    # the same predictions as with the agents shared
    torch.manual_seed(0)
    model = SAILPredictor(SAILConfig(num_modes=4)).eval()
    shared = model(Scenes.from_samples(samples).batch())
    torch.testing.assert_close(model(scenes.batch()).loc, shared.loc, atol=1e-4, rtol=0)


def test_batches_hold_only_the_agents_their_targets_see(tmp_path: Path) -> None:
    samples = crowd(tmp_path)
    scenes = Scenes.from_samples(samples)
    indices = torch.tensor([5, 0, 7])
    batch = scenes.batch(indices)
    seen = torch.cat([scenes.targets[indices], scenes.neighbours[indices].flatten()])
    assert batch.agents.shape[0] == len(torch.unique(seen[seen >= 0]))
    torch.testing.assert_close(batch.history, scenes.agents[scenes.targets[indices]])
    for row, i in enumerate(indices.tolist()):
        for slot in range(scenes.neighbours.shape[1]):
            agent = scenes.neighbours[i, slot]
            local = batch.neighbours[row, slot]
            assert (local < 0) == (agent < 0)
            if agent >= 0:
                assert torch.equal(batch.agents[local], scenes.agents[agent])


def _runs(scene: torch.Tensor) -> list[tuple[int, int]]:
    """``(scene, length)`` of each run of equal consecutive entries."""
    runs: list[tuple[int, int]] = []
    for value in scene.tolist():
        if runs and runs[-1][0] == value:
            runs[-1] = (value, runs[-1][1] + 1)
        else:
            runs.append((value, 1))
    return runs


@pytest.mark.parametrize("scene_targets", [None, 1, 2, 4])
def test_order_keeps_a_scenes_targets_in_runs(tmp_path: Path, scene_targets: int | None) -> None:
    samples = crowd(tmp_path)
    scenes = Scenes.from_samples(samples)
    assert torch.equal(scenes.order(), torch.arange(len(samples)))  # already by scene
    shuffled = scenes.order(torch.Generator().manual_seed(3), scene_targets=scene_targets)
    assert sorted(shuffled.tolist()) == list(range(len(samples)))
    sizes = torch.bincount(samples.scene)
    runs = _runs(samples.scene[shuffled])
    limit = scene_targets or int(sizes.max())
    # a scene's targets stay together in runs of the limit: at most ceil(size / limit)
    # stretches per scene (two of its runs may also meet by chance, making fewer)
    for scene, size in enumerate(sizes.tolist()):
        lengths = [length for value, length in runs if value == scene]
        assert sum(lengths) == size and len(lengths) <= -(-size // limit)
    if scene_targets is None:
        assert len(runs) == len(sizes)  # whole scenes
    else:  # the runs are cut: many more stretches than scenes
        assert len(runs) > len(sizes)
    again = scenes.order(torch.Generator().manual_seed(3), scene_targets=scene_targets)
    assert torch.equal(shuffled, again)
    other = scenes.order(torch.Generator().manual_seed(4), scene_targets=scene_targets)
    assert not torch.equal(shuffled, other)


def test_order_refuses_a_bad_run_length(tmp_path: Path) -> None:
    scenes = Scenes.from_samples(crowd(tmp_path))
    for bad in (0, -1, 1.5, True):
        with pytest.raises((TypeError, ValueError), match="scene_targets"):
            scenes.order(torch.Generator().manual_seed(0), scene_targets=bad)


def _lane_samples() -> AgentSamples:
    """Two targets beside the same three-node lane (a straight line along world +x), each
    seeing it in its own frame, and one target beside another lane."""
    origins = torch.tensor([[0.0, 0.0], [4.0, 1.0], [50.0, 0.0]])
    headings = torch.tensor([0.0, math.pi / 2, 0.3])
    world = torch.tensor([[[0.0, 2.0], [2.0, 2.0], [4.0, 2.0]]] * 2 + [[[50, 5], [52, 5], [54, 5]]])
    nodes = torch.zeros(3, 3, 4)
    for i in range(3):
        gap = world[i] - origins[i]
        nodes[i, :, :2] = _rotate(gap, headings[i])
        nodes[i, :, 2], nodes[i, :, 3] = torch.cos(-headings[i]), torch.sin(-headings[i])
    chain = torch.tensor([[False, True, False], [True, False, True], [False, True, False]])
    keys = torch.tensor([[0, 1, 2], [0, 1, 2], [10, 11, 12]])
    n = 3
    return AgentSamples(
        torch.zeros(n, 8, 2),
        torch.ones(n, 8, dtype=torch.bool),
        torch.zeros(n, 12, 2),
        torch.ones(n, 12, dtype=torch.bool),
        torch.zeros(n, 0, 20, 2),
        torch.zeros(n, 0, 20, dtype=torch.bool),
        origins,
        headings,
        0.5,
        ("a", "b", "c"),
        LaneGraph(nodes, chain.expand(n, 3, 3).clone(), torch.ones(n, 3, dtype=torch.bool), keys),
    )


def test_lane_nodes_once_with_their_edges_in_each_receivers_frame() -> None:
    samples = _lane_samples()
    lanes = Scenes.from_samples(samples).lanes
    assert lanes.nodes == 6  # the shared lane once
    assert lanes.tokens[0].tolist() == lanes.tokens[1].tolist()
    assert lanes.edges.shape[1] == 8  # two chains of three nodes, both directions
    for (sender, receiver), pose in zip(lanes.edges.t().tolist(), lanes.edge_pose, strict=True):
        gap = 2.0 if sender > receiver else -2.0  # along the lane, which points along +x
        torch.testing.assert_close(pose, torch.tensor([gap, 0.0, 1.0, 0.0]), atol=1e-5, rtol=0)
    torch.testing.assert_close(lanes.pose, samples.lanes.nodes)
    batch = Scenes.from_samples(samples).batch(torch.tensor([2]))
    assert batch.lanes.nodes == 3 and batch.lanes.edges.shape[1] == 4
    assert int(batch.lanes.edges.max()) == 2 and batch.lanes.tokens.tolist() == [[0, 1, 2]]


def test_a_batch_of_lanes_predicts_as_each_target_alone() -> None:
    samples = _lane_samples()
    scenes = Scenes.from_samples(samples)
    torch.manual_seed(0)
    model = SAILPredictor(SAILConfig(num_modes=3, history_steps=8)).eval()
    together = model(scenes.batch())
    for i in range(3):
        alone = model(scenes.batch(torch.tensor([i])))
        torch.testing.assert_close(alone.loc[0], together.loc[i], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("field", ["agent_keys", "scene"])
def test_keys_must_be_int64(tmp_path: Path, field: str) -> None:
    samples = crowd(tmp_path)
    with pytest.raises(ValueError, match=f"{field} must be an int64"):
        replace(samples, **{field: getattr(samples, field).float()})
