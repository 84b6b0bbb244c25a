"""flat_attributes: the attributes of flat PyG-style agents equal a per-agent loop over the
agents of each scene, and agents of different scenes never interact."""

from __future__ import annotations

import pytest
import torch

from longtail_contrast.attributes import (
    collision_risk,
    constant_velocity,
    flat_attributes,
    prediction_error,
    state_complexity,
)


def scenes(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    batch = torch.tensor([2, 0, 0, 1, 2, 0, 2, 2])  # unsorted, scene 1 has one agent
    start = torch.randn(8, 1, 2, generator=generator) * 5
    velocity = torch.randn(8, 1, 2, generator=generator)
    positions = start + velocity * torch.arange(12.0).view(1, -1, 1) * 0.5
    positions = positions + 0.05 * torch.randn(8, 12, 2, generator=generator)
    valid = torch.rand(8, 12, generator=generator) > 0.15
    return positions, valid, batch


def test_equals_a_loop_over_each_agents_scene_mates() -> None:
    positions, valid, batch = scenes()
    values = flat_attributes(positions, valid, batch, history_steps=5, dt=0.5)
    for i in range(8):
        mates = [j for j in range(8) if batch[j] == batch[i] and j != i]
        others = positions[mates].unsqueeze(0) if mates else torch.zeros(1, 0, 12, 2)
        others_valid = valid[mates].unsqueeze(0) if mates else torch.zeros(1, 0, 12, dtype=bool)
        risk = collision_risk(positions[i : i + 1], others, 0.5, valid[i : i + 1],
                              others_valid=others_valid)  # fmt: skip
        cv = constant_velocity(positions[i : i + 1, :5], 7, valid[i : i + 1, :5])
        error = prediction_error(cv, positions[i : i + 1, 5:], valid[i : i + 1, 5:])
        complexity = state_complexity(positions[i : i + 1], 0.5, valid[i : i + 1])
        expected = torch.stack([error, risk, complexity], 1)[0]
        torch.testing.assert_close(values[i], expected.to(values.dtype), msg=f"agent {i}")
    assert float(values[3, 1]) == 0.0  # alone in scene 1: no collision risk


def test_other_scenes_never_count_and_the_baseline_can_be_given() -> None:
    positions, valid, batch = scenes()
    values = flat_attributes(positions, valid, batch, history_steps=5, dt=0.5)
    apart = batch.clone()
    apart[batch == 2] = 7  # the same agents, scene 2 renumbered: nothing changes
    torch.testing.assert_close(flat_attributes(positions, valid, apart, history_steps=5, dt=0.5),
                               values)  # fmt: skip
    merged = torch.zeros_like(batch)  # every agent in one scene: more mates, more risk
    assert bool((flat_attributes(positions, valid, merged, history_steps=5, dt=0.5)[:, 1]
                 >= values[:, 1]).all())  # fmt: skip
    given = torch.arange(8.0)
    out = flat_attributes(positions, valid, batch, history_steps=5, dt=0.5, baseline_fde=given)
    torch.testing.assert_close(out[:, 0], given)
    torch.testing.assert_close(out[:, 1:], values[:, 1:])


def test_empty_and_bad_input() -> None:
    empty = flat_attributes(torch.zeros(0, 6, 2), torch.zeros(0, 6, dtype=torch.bool),
                            torch.zeros(0, dtype=torch.long), history_steps=2, dt=0.1)  # fmt: skip
    assert empty.shape == (0, 3)
    positions, valid, batch = scenes()
    for kwargs, message in (
        ({"history_steps": 12}, "history_steps must lie in"),
        ({"history_steps": 0}, "history_steps must be an integer >= 1"),
        ({"history_steps": 5, "baseline_fde": torch.zeros(3)}, "baseline_fde must be"),
    ):
        with pytest.raises(ValueError, match=message):
            flat_attributes(positions, valid, batch, dt=0.5, **kwargs)
    with pytest.raises(TypeError, match="history_steps must be an integer >= 1"):
        flat_attributes(positions, valid, batch, history_steps=2.5, dt=0.5)
    with pytest.raises(ValueError, match="batch must hold scene indices"):
        flat_attributes(positions, valid, batch - 1, history_steps=5, dt=0.5)
    with pytest.raises(ValueError, match="valid"):
        flat_attributes(positions, valid[:, :5], batch, history_steps=5, dt=0.5)


def test_a_history_without_its_second_to_last_step_has_no_velocity() -> None:
    """Constant velocity needs the last two observed steps: with step h-2 missing the agent
    is predicted to stand still, so its y_e is the distance it then travels; with every step
    seen, exact constant motion gives y_e = 0."""
    steps, h = 12, 5
    track = torch.tensor([1.0, 0.5]) * torch.arange(float(steps)).view(-1, 1)  # (T, 2)
    positions = torch.stack([track, track + 10.0])  # two agents, same motion, one scene
    valid = torch.ones(2, steps, dtype=torch.bool)
    valid[1, h - 2] = False
    values = flat_attributes(positions, valid, torch.zeros(2, dtype=torch.long),
                             history_steps=h, dt=0.5)  # fmt: skip
    assert float(values[0, 0]) == pytest.approx(0.0, abs=1e-5)
    travelled = float((positions[1, -1] - positions[1, h - 1]).norm())
    assert float(values[1, 0]) == pytest.approx(travelled, rel=1e-5)
