"""NuScenesSource on a generated database: devkit conventions, frames, neighbours, lanes, and
one end-to-end train → evaluate → report run through the command-line entry points."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("nuscenes")

from examples.sail.data.nuscenes_schema import ensure_database
from examples.sail.data.nuscenes_source import NuScenesSource, quaternion_yaw
from examples.sail.data.prepared import prepare
from examples.sail.data.samples import to_frame
from examples.sail.report.evaluate import evaluate_run
from examples.sail.training.checkpoints import CHECKPOINT
from examples.sail.training.cli import main as train_main
from examples.sail.training.config import TrainConfig
from examples.sail.training.trainer import Trainer

TINY = {"scene_seconds": 10.0, "vehicles_per_scene": 6}


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ensure_database(
        tmp_path_factory.mktemp("nuscenes") / "db", seed=1, progress=False, **TINY
    )


@pytest.fixture(scope="module")
def source(dataroot: Path) -> NuScenesSource:
    return NuScenesSource(dataroot, "v1.0-mini", "mini_train", max_neighbours=4)


@pytest.fixture(scope="module")
def samples(source: NuScenesSource):
    return source.samples()


def devkit_to_ours(points: np.ndarray) -> np.ndarray:
    """The devkit's agent frame (+y forward, +x right) → ours (+x forward, +y left)."""
    return np.stack([points[:, 1], -points[:, 0]], axis=1)


def test_one_sample_per_challenge_token_in_split_order(source, samples) -> None:
    assert samples.tokens == tuple(source.tokens)
    assert samples.history.shape == (len(source.tokens), 5, 2)
    assert samples.future.shape == (len(source.tokens), 12, 2)
    assert samples.dt == 0.5
    # the challenge keeps agents with 2 s of history and 6 s of future: everything is valid
    assert samples.history_valid.all() and samples.future_valid.all()
    assert torch.equal(samples.history[:, -1], torch.zeros(len(samples), 2))


def test_tracks_equal_the_devkit_agent_frame_after_conversion(source, samples) -> None:
    helper = source.helper
    for position in range(0, len(samples), max(1, len(samples) // 15)):
        instance, sample = samples.tokens[position].split("_")
        past = helper.get_past_for_agent(instance, sample, 2.0, in_agent_frame=True)
        future = helper.get_future_for_agent(instance, sample, 6.0, in_agent_frame=True)
        expected_history = np.concatenate([devkit_to_ours(past)[::-1], np.zeros((1, 2))])
        np.testing.assert_allclose(samples.history[position], expected_history, atol=1e-4)
        np.testing.assert_allclose(samples.future[position], devkit_to_ours(future), atol=1e-4)
        annotation = helper.get_sample_annotation(instance, sample)
        np.testing.assert_allclose(
            samples.origin[position], annotation["translation"][:2], atol=1e-3
        )
        assert math.isclose(
            float(samples.heading[position]), quaternion_yaw(annotation["rotation"]), abs_tol=1e-6
        )


def test_neighbours_are_the_nearest_other_agents_in_the_target_frame(source, samples) -> None:
    helper = source.helper
    position = len(samples) // 2
    instance, sample = samples.tokens[position].split("_")
    others = [
        a for a in helper.get_annotations_for_sample(sample) if a["instance_token"] != instance
    ]
    world = torch.tensor([a["translation"][:2] for a in others], dtype=torch.float64)
    local = to_frame(
        world.unsqueeze(0),
        samples.origin[position : position + 1].double(),
        samples.heading[position : position + 1].double(),
    )[0]
    current = samples.neighbours[position, :, 4]  # step 4 = the current keyframe
    current_valid = samples.neighbours_valid[position, :, 4]
    assert samples.neighbours.shape[1] == min(4, len(others))
    for point in current[current_valid]:
        assert torch.cdist(point.double().view(1, 2), local).min() < 1e-3
    # padding is zero and flagged invalid, never NaN
    assert torch.isfinite(samples.neighbours).all()
    assert (samples.neighbours[~samples.neighbours_valid] == 0).all()


def test_lanes_come_from_the_map_expansion(source, samples) -> None:
    assert source.has_map and samples.lanes is not None
    nodes, adjacency, valid, keys = samples.lanes
    assert nodes.shape == (len(samples), 64, 4) and valid.any(dim=1).all()
    assert torch.equal(keys >= 0, valid)
    assert torch.equal(adjacency, adjacency.transpose(1, 2))  # messages flow both ways
    assert not adjacency[~valid].any()
    within = torch.linalg.vector_norm(nodes[..., :2], dim=-1)[valid]
    assert within.max() <= 50.0 + 1e-3
    direction = nodes[..., 2:][valid]
    torch.testing.assert_close(direction.norm(dim=-1), torch.ones(len(direction)))
    # a vehicle drives along a lane: the node nearest to it points (mostly) forward
    distance = torch.where(valid, torch.linalg.vector_norm(nodes[..., :2], dim=-1), torch.inf)
    nearest = distance.argmin(dim=1)
    forward = nodes[torch.arange(len(samples)), nearest, 2]
    assert (forward > 0.7).float().mean() > 0.8


def _world(samples, i: int, points: torch.Tensor) -> torch.Tensor:
    """Points in target ``i``'s frame back in world coordinates (float64)."""
    heading = samples.heading[i].double()
    cos, sin = torch.cos(heading), torch.sin(heading)
    x, y = points[..., 0].double(), points[..., 1].double()
    return torch.stack([cos * x - sin * y, sin * x + cos * y], -1) + samples.origin[i].double()


def test_a_keyframe_is_a_scene_and_keys_name_the_same_agent_and_node(samples) -> None:
    """Targets of one keyframe share a scene id; an agent's key names the same world position
    in every target's frame that holds it, and so does a lane node's."""
    keyframes = [token.split("_")[1] for token in samples.tokens]
    for i in range(0, len(samples), 7):
        for j in range(len(samples)):
            assert (samples.scene[i] == samples.scene[j]) == (keyframes[i] == keyframes[j])
    current: dict[int, torch.Tensor] = {}
    for i in range(len(samples)):
        keys = samples.agent_keys[i]
        tracks = torch.cat([samples.history[i, -1:], samples.neighbours[i, :, 4]])
        present = torch.cat([torch.ones(1, dtype=torch.bool), samples.neighbours_valid[i, :, 4]])
        for key, point in zip(
            keys[present].tolist(), _world(samples, i, tracks[present]), strict=True
        ):
            torch.testing.assert_close(current.setdefault(key, point), point, atol=1e-3, rtol=0)
    assert len(current) < int((samples.agent_keys >= 0).sum())  # shared between targets
    lanes = samples.lanes
    nodes: dict[int, torch.Tensor] = {}
    for i in range(len(samples)):
        valid = lanes.valid[i]
        for key, point in zip(
            lanes.keys[i][valid].tolist(), _world(samples, i, lanes.nodes[i][valid]), strict=True
        ):
            torch.testing.assert_close(nodes.setdefault(key, point), point, atol=1e-3, rtol=0)


def test_bad_arguments(dataroot: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no nuScenes tables"):
        NuScenesSource(tmp_path, "v1.0-mini", "mini_train")
    with pytest.raises(ValueError, match="max_neighbours"):
        NuScenesSource(dataroot, "v1.0-mini", "mini_train", max_neighbours=-1)
    assert NuScenesSource(dataroot, "v1.0-mini", "mini_val", use_map=False).samples().lanes is None


def test_a_short_training_run_lowers_the_loss(samples) -> None:
    config = TrainConfig(epochs=4, batch_size=16, lr=2e-3, warmup_epochs=1, recluster_every=1,
                         queue_size=64, num_negatives=16)  # fmt: skip
    config.model = type(config.model)(num_modes=3, history_steps=5, future_steps=12)
    trainer = Trainer(config, prepare(samples))
    first = trainer.train_epoch()
    for _ in range(3):
        last = trainer.train_epoch()
    assert last["task"] < first["task"]
    assert trainer.objective.efc.num_clusterings == 4


def test_train_then_evaluate_writes_the_report(dataroot: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    flags = ["--dataroot", str(dataroot), "--out", str(out), "--epochs", "2", "--modes", "3"]
    train_main([*flags, "--warmup-epochs", "1", "--recluster-every", "1", "--no-amcl"])
    assert (out / CHECKPOINT).exists() and (out / "run.json").exists()
    report = evaluate_run(out)
    text = report.read_text()
    assert "SAIL w/o AMCL" in text and "Constant velocity" in text
    for name in ("error_vs_tail", "risk_horizon_heatmap", "worst_cases"):
        assert (out / "report" / "plots" / f"{name}.png").stat().st_size > 1000
    assert (out / "predictions.pt").exists()
    # resuming a finished run trains nothing more and leaves the checkpoint as it was
    before = (out / CHECKPOINT).read_bytes()
    train_main([*flags, "--warmup-epochs", "1", "--recluster-every", "1", "--no-amcl", "--resume"])
    assert (out / CHECKPOINT).read_bytes() == before
