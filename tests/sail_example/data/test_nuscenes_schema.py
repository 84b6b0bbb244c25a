"""The simulated world written as nuScenes, read back through the real nuscenes-devkit."""

from __future__ import annotations

import itertools
import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

nuscenes = pytest.importorskip("nuscenes")

from nuscenes.eval.common.utils import quaternion_yaw  # noqa: E402
from nuscenes.eval.prediction.splits import get_prediction_challenge_split  # noqa: E402
from nuscenes.map_expansion.map_api import NuScenesMap  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.prediction import PredictHelper  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

from examples.sail.data import nuscenes_schema as schema  # noqa: E402
from examples.sail.data.nuscenes_schema import database as schema_database  # noqa: E402
from examples.sail.data.traffic_world import (  # noqa: E402
    BEHAVIOURS,
    FUTURE_SAMPLES,
    MINI_TRAIN,
    MINI_VAL,
    PAST_SAMPLES,
    SimulatedAgent,
    SimulatedScene,
    SimulatedWorld,
    WorldOptions,
    build_network,
    sample_behaviour,
    simulate_world,
)

TINY = {"scene_seconds": 10.0, "vehicles_per_scene": 6}
SEED = 3
TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimulatedWorld, NuScenes]:
    root = schema.ensure_database(
        tmp_path_factory.mktemp("tiny") / "nuscenes", seed=SEED, progress=False, **TINY
    )
    world = simulate_world(SEED, WorldOptions(**TINY))
    return root, world, NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)


@pytest.fixture(scope="module")
def helper(tiny: tuple[Path, SimulatedWorld, NuScenes]) -> PredictHelper:
    return PredictHelper(tiny[2])


@pytest.fixture(scope="module")
def default_world() -> SimulatedWorld:
    return simulate_world(0)


def agent_frame(points: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """World points in the devkit's agent frame: origin at the agent, its heading along +y."""
    angle = math.pi / 2.0 - yaw
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return (points - origin) @ rotation.T


def test_database_loads_with_every_table(tiny: tuple[Path, SimulatedWorld, NuScenes]) -> None:
    _, world, nusc = tiny
    for table in TABLES:
        assert len(getattr(nusc, table)) > 0, table
    assert {s["name"] for s in nusc.scene} == set(MINI_TRAIN + MINI_VAL)
    for scene, truth in zip(nusc.scene, world.scenes, strict=True):
        token, walked = scene["first_sample_token"], []
        while token:
            walked.append(token)
            token = nusc.get("sample", token)["next"]
        assert walked[-1] == scene["last_sample_token"]
        assert len(walked) == scene["nbr_samples"] == len(truth.timestamps)
        lidar = nusc.get("sample_data", nusc.get("sample", walked[0])["data"]["LIDAR_TOP"])
        assert nusc.get("ego_pose", lidar["ego_pose_token"])["timestamp"] == truth.timestamps[0]
        log = nusc.get("log", scene["log_token"])
        assert log["location"] == truth.location
        assert nusc.get("map", log["map_token"])["category"] == "semantic_prior"
    for instance in nusc.instance:
        token, count = instance["first_annotation_token"], 0
        while token:
            count += 1
            last, token = token, nusc.get("sample_annotation", token)["next"]
        assert last == instance["last_annotation_token"]
        assert count == instance["nbr_annotations"]
    assert len(nusc.sample_annotation) == sum(len(a.xy) for s in world.scenes for a in s.agents)


def test_tokens_are_unique_hex(tiny: tuple[Path, SimulatedWorld, NuScenes]) -> None:
    nusc = tiny[2]
    for table in TABLES:
        tokens = [r["token"] for r in getattr(nusc, table)]
        assert len(set(tokens)) == len(tokens), table
        if table != "visibility":  # real nuScenes numbers its visibility levels "1"-"4"
            assert all(re.fullmatch("[0-9a-f]{32}", t) for t in tokens), table


def test_map_masks_cover_every_agent(tiny: tuple[Path, SimulatedWorld, NuScenes]) -> None:
    _, world, nusc = tiny
    for scene in world.scenes:
        log = next(r for r in nusc.log if r["location"] == scene.location)
        mask = nusc.get("map", log["map_token"])["mask"]
        network = world.networks[scene.location]
        assert mask.mask().shape == (round(network.canvas[1] * 10), round(network.canvas[0] * 10))
        points = np.concatenate([a.xy for a in scene.agents])
        assert mask.is_on_mask(points[:, 0], points[:, 1]).all()
        assert not mask.is_on_mask(*np.array(network.canvas) * 0.02).any()  # a corner


def test_annotations_match_ground_truth(
    tiny: tuple[Path, SimulatedWorld, NuScenes], helper: PredictHelper
) -> None:
    _, world, _ = tiny
    for scene in world.scenes:
        for agent in scene.agents:
            instance = schema.instance_token(SEED, scene.name, agent.agent_id)
            for i in range(len(agent.xy)):
                sample = schema.sample_token(SEED, scene.name, agent.first_sample + i)
                record = helper.get_sample_annotation(instance, sample)
                np.testing.assert_allclose(record["translation"][:2], agent.xy[i], atol=1e-9)
                yaw = quaternion_yaw(Quaternion(record["rotation"]))
                assert abs(math.remainder(yaw - agent.yaw[i], 2 * math.pi)) < 1e-9
                assert record["size"] == list(agent.size)
                assert record["category_name"] == agent.category


def test_past_and_future_match_ground_truth(
    tiny: tuple[Path, SimulatedWorld, NuScenes], helper: PredictHelper
) -> None:
    _, world, _ = tiny
    checked = 0
    for scene in world.scenes:
        for index, sample in scene.prediction_samples():
            agent = scene.agents[index]
            now = sample - agent.first_sample
            instance = schema.instance_token(SEED, scene.name, agent.agent_id)
            token = schema.sample_token(SEED, scene.name, sample)
            past = helper.get_past_for_agent(instance, token, seconds=2, in_agent_frame=False)
            future = helper.get_future_for_agent(instance, token, seconds=6, in_agent_frame=False)
            true_past = agent.xy[now - PAST_SAMPLES : now][::-1]  # the devkit gives newest first
            true_future = agent.xy[now + 1 : now + 1 + FUTURE_SAMPLES]
            np.testing.assert_allclose(past, true_past, atol=1e-9)
            np.testing.assert_allclose(future, true_future, atol=1e-9)
            local_past = helper.get_past_for_agent(instance, token, seconds=2, in_agent_frame=True)
            local_future = helper.get_future_for_agent(
                instance, token, seconds=6, in_agent_frame=True
            )
            origin, yaw = agent.xy[now], float(agent.yaw[now])
            np.testing.assert_allclose(local_past, agent_frame(true_past, origin, yaw), atol=1e-6)
            np.testing.assert_allclose(
                local_future, agent_frame(true_future, origin, yaw), atol=1e-6
            )
            checked += 1
    assert checked > 50


def test_agent_frame_puts_heading_on_plus_y() -> None:
    ahead = agent_frame(
        np.array([[1.0 + math.cos(2.0), 2.0 + math.sin(2.0)]]), np.array([1, 2]), 2.0
    )
    np.testing.assert_allclose(ahead, [[0.0, 1.0]], atol=1e-12)


def test_prediction_split_is_exactly_the_generated_samples(
    tiny: tuple[Path, SimulatedWorld, NuScenes], helper: PredictHelper
) -> None:
    root, world, _ = tiny
    for split, names in (("mini_train", MINI_TRAIN), ("mini_val", MINI_VAL)):
        tokens = get_prediction_challenge_split(split, dataroot=str(root))
        expected = [
            t for s in world.scenes if s.name in names for t in schema.prediction_tokens(s, SEED)
        ]
        assert tokens == expected and len(tokens) > 0
        for token in tokens:
            instance, sample = token.split("_")
            assert len(helper.get_past_for_agent(instance, sample, 2, False)) == PAST_SAMPLES
            assert len(helper.get_future_for_agent(instance, sample, 6, False)) == FUTURE_SAMPLES
    # Every agent and sample with enough history and future is listed.
    listed = json.loads((root / "maps" / "prediction" / "prediction_scenes.json").read_text())
    for scene in world.scenes:
        enough = sum(max(0, len(a.xy) - PAST_SAMPLES - FUTURE_SAMPLES) for a in scene.agents)
        assert len(listed[scene.name]) == enough


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) of each of ``(n, 2)`` points to the ``(k, 2)`` polyline, and the index of
    the vertex starting the nearest segment."""
    start, step = line[:-1], np.diff(line, axis=0)
    t = np.einsum("nkd,kd->nk", points[:, None] - start[None], step) / (step**2).sum(axis=1)
    foot = start[None] + np.clip(t, 0.0, 1.0)[..., None] * step[None]
    distance = np.linalg.norm(points[:, None] - foot, axis=-1)
    return distance.min(axis=1), distance.argmin(axis=1)


def test_map_expansion_lanes_match_the_simulated_network(
    tiny: tuple[Path, SimulatedWorld, NuScenes],
) -> None:
    root, world, _ = tiny
    for location, network in world.networks.items():
        nusc_map = NuScenesMap(dataroot=str(root), map_name=location)
        tokens = {lane_id: schema.lane_token(location, lane_id) for lane_id in network.lanes}
        by_token = {token: lane_id for lane_id, token in tokens.items()}
        assert len(nusc_map.lane) + len(nusc_map.lane_connector) == len(network.lanes)
        poses = nusc_map.discretize_lanes(list(tokens.values()), resolution_meters=1.0)
        for token, lane_poses in poses.items():
            lane = network.lanes[by_token[token]]
            points = np.array(lane_poses)
            dense, headings = lane.centreline(resolution=0.25)  # chords within 1 mm of arcs
            distance, nearest = distance_to_polyline(points[:, :2], dense)
            assert distance.max() < 0.01
            turn = np.remainder(points[:, 2] - headings[nearest] + math.pi, 2 * math.pi) - math.pi
            assert np.abs(turn).max() < 0.03  # one 0.25 m chord of the tightest arc
            np.testing.assert_allclose(points[[0, -1], :2], dense[[0, -1]], atol=1e-6)
            outgoing = nusc_map.get_outgoing_lane_ids(token)
            assert outgoing == [tokens[s] for s in lane.successors]
            assert nusc_map.get_incoming_lane_ids(token) == [tokens[p] for p in lane.predecessors]
        for scene in (s for s in world.scenes if s.location == location):
            for agent in scene.agents[:3]:
                x, y = agent.xy[0]
                near = nusc_map.get_records_in_radius(x, y, 5.0, ["lane", "lane_connector"])
                assert tokens[agent.lane_ids[0]] in near["lane"] + near["lane_connector"]


def test_network_is_connected_end_to_start() -> None:
    for location in ("singapore-onenorth", "boston-seaport"):
        network = build_network(location)
        for lane in network.lanes.values():
            (end,), (end_yaw,) = lane.pose_at(lane.length)
            for successor in (network.lanes[s] for s in lane.successors):
                np.testing.assert_allclose(end, successor.start, atol=1e-9)
                assert abs(math.remainder(end_yaw - successor.start_yaw, 2 * math.pi)) < 1e-9
            assert all(0 < v < c for v, c in zip(end, network.canvas, strict=True))


def behaviour_shares(world: SimulatedWorld, names: tuple[str, ...]) -> tuple[int, Counter]:
    counts: Counter = Counter()
    for scene in (s for s in world.scenes if s.name in names):
        for index, sample in scene.prediction_samples():
            counts[sample_behaviour(scene.agents[index], sample)] += 1
    return sum(counts.values()), counts


def test_default_size_and_rare_long_tail(default_world: SimulatedWorld) -> None:
    train, _ = behaviour_shares(default_world, MINI_TRAIN)
    val, _ = behaviour_shares(default_world, MINI_VAL)
    assert 3000 <= train <= 4000 and 600 <= val <= 1000
    total, counts = behaviour_shares(default_world, MINI_TRAIN + MINI_VAL)
    assert counts["ordinary"] / total > 0.85
    for behaviour in BEHAVIOURS[1:]:
        assert 0.005 <= counts[behaviour] / total <= 0.08, (behaviour, counts)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two rectangles given by their ``(4, 2)`` corners."""
    for corners in (a, b):
        for i in range(4):
            edge = corners[(i + 1) % 4] - corners[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def corners(xy: np.ndarray, yaw: float, width: float, length: float) -> np.ndarray:
    forward = np.array([math.cos(yaw), math.sin(yaw)]) * length / 2.0
    left = np.array([-math.sin(yaw), math.cos(yaw)]) * width / 2.0
    return np.array(
        [xy + forward + left, xy + forward - left, xy - forward - left, xy - forward + left]
    )


def test_vehicles_never_overlap(default_world: SimulatedWorld) -> None:
    nearest = []
    for scene in default_world.scenes:
        for sample in range(len(scene.timestamps)):
            present = [
                (a, sample - a.first_sample)
                for a in scene.agents
                if 0 <= sample - a.first_sample < len(a.xy)
            ]
            xy = np.array([a.xy[i] for a, i in present])
            distance = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
            nearest += list(distance.min(axis=1))
            for i, j in zip(*np.nonzero(np.triu(distance < 10.0)), strict=True):
                (a, ia), (b, ib) = present[i], present[j]
                box_a = corners(a.xy[ia], a.yaw[ia], a.size[0], a.size[1])
                box_b = corners(b.xy[ib], b.yaw[ib], b.size[0], b.size[1])
                assert not boxes_overlap(box_a, box_b), (scene.name, sample, a.agent_id, b.agent_id)
    # Side by side in adjacent lanes is the closest traffic normally gets (3.5 m).
    assert np.percentile(nearest, 1) > 3.0


def closest_follower(
    scene: SimulatedScene, agent: SimulatedAgent, window: bool
) -> tuple[float, float]:
    """Smallest bumper gap (m) to a vehicle behind ``agent`` in its lane or the one it is
    entering, and smallest time to collision (s) of such a vehicle closing in, at the 2 Hz
    samples (only during the event window and 1 s after it if ``window``)."""
    gap_min, ttc_min = math.inf, math.inf
    for i, now in enumerate(agent.timestamps):
        if window and not agent.event_window_us[0] <= now <= agent.event_window_us[1] + 1e6:
            continue
        heading = np.array([math.cos(agent.yaw[i]), math.sin(agent.yaw[i])])
        for other in scene.agents:
            j = agent.first_sample + i - other.first_sample
            if other is agent or not 0 <= j < len(other.xy):
                continue
            offset = other.xy[j] - agent.xy[i]
            along, across = offset @ heading, offset @ np.array([-heading[1], heading[0]])
            if along < 0 and abs(across) < 3.0 and math.cos(other.yaw[j] - agent.yaw[i]) > 0.9:
                gap = -along - (agent.size[1] + other.size[1]) / 2.0
                gap_min = min(gap_min, gap)
                closing = other.speed[j] - agent.speed[i]
                if closing > 0:
                    ttc_min = min(ttc_min, gap / closing)
    return gap_min, ttc_min


def test_near_misses_cut_in_close_in_front(default_world: SimulatedWorld) -> None:
    gaps, ttcs = [], []
    for scene in default_world.scenes:
        for agent in (a for a in scene.agents if a.behaviour == "near_miss"):
            gap, ttc = closest_follower(scene, agent, window=True)
            gaps.append(gap)
            ttcs.append(ttc)
    assert np.mean(np.array(gaps) < 15.0) >= 0.7
    assert np.mean(np.array(ttcs) < 3.0) >= 0.2


def test_events_have_their_kinematics(default_world: SimulatedWorld) -> None:
    seen: Counter = Counter()
    for scene in default_world.scenes:
        network = default_world.networks[scene.location]
        for agent in scene.agents:
            if agent.behaviour == "ordinary":
                assert agent.event_window_us is None
                continue
            seen[agent.behaviour] += 1
            start, end = agent.event_window_us
            assert end > start
            if agent.behaviour == "hard_brake":
                observed = agent.timestamps[0] <= start and end <= agent.timestamps[-1]
                if observed and end - start >= 1_000_000:
                    decel = -np.diff(agent.speed) / 0.5
                    during = (agent.timestamps[1:] >= start) & (agent.timestamps[:-1] <= end)
                    assert decel[during].max() >= 3.5
            elif agent.behaviour == "sharp_turn":
                assert any(lane.endswith("-right") for lane in agent.lane_ids)
            else:
                lanes = [
                    lane
                    for lane in dict.fromkeys(agent.lane_ids)
                    if "-in-" in lane or "-out-" in lane
                ]
                assert any(network.neighbours[a] == b for a, b in itertools.pairwise(lanes)), agent
    assert set(seen) == set(BEHAVIOURS[1:])


def test_headings_follow_the_motion(default_world: SimulatedWorld) -> None:
    for scene in default_world.scenes:
        for agent in scene.agents:
            step = np.diff(agent.xy, axis=0)
            moving = np.linalg.norm(step, axis=1) > 1.0
            motion = np.arctan2(step[:, 1], step[:, 0])
            half_turn = np.remainder(np.diff(agent.yaw) + math.pi, 2 * math.pi) - math.pi
            mean_yaw = agent.yaw[:-1] + half_turn / 2.0
            error = np.remainder(motion - mean_yaw + math.pi, 2 * math.pi) - math.pi
            assert np.abs(error[moving]).max(initial=0.0) < 0.25


def all_files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_same_files_other_seed_other_files(
    tiny: tuple[Path, SimulatedWorld, NuScenes], tmp_path: Path
) -> None:
    root = tiny[0]
    again = schema.write_database(simulate_world(SEED, WorldOptions(**TINY)), tmp_path / "again")
    assert all_files(again) == all_files(root)
    other = schema.write_database(simulate_world(SEED + 1, WorldOptions(**TINY)), tmp_path / "b")
    name = "v1.0-mini/sample_annotation.json"
    assert all_files(other)[name] != all_files(root)[name]


def test_ensure_database_caches_and_regenerates_on_new_parameters(tmp_path: Path) -> None:
    root = tmp_path / "db"
    schema.ensure_database(root, seed=1, progress=False, **TINY)
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}
    assert schema.ensure_database(root, seed=1, progress=False, **TINY) == root
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()} == stamps
    schema.ensure_database(root, seed=1, progress=False, scene_seconds=10.0, vehicles_per_scene=4)
    assert schema.read_stamp(root)["options"]["vehicles_per_scene"] == 4
    assert [p.name for p in tmp_path.iterdir()] == ["db"]  # no temporary folder left behind


def test_interrupted_generation_is_never_trusted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "db"
    # A leftover temporary folder from a killed run, even with a matching stamp, is not read.
    leftover = tmp_path / ".db.partial-killed"
    (leftover / "v1.0-mini").mkdir(parents=True)
    stamp = schema_database._stamp(2, WorldOptions(**TINY))
    (leftover / schema.STAMP_NAME).write_text(json.dumps(stamp))

    def interrupted(world: SimulatedWorld, dataroot: Path, progress: bool = False) -> Path:
        (Path(dataroot) / "v1.0-mini").mkdir(parents=True)
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(schema_database, "write_database", interrupted)
        with pytest.raises(KeyboardInterrupt):
            schema.ensure_database(root, seed=2, progress=False, **TINY)
    assert not root.exists()
    schema.ensure_database(root, seed=2, progress=False, **TINY)
    NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)
    # A half-written database (no stamp) is refused rather than trusted or deleted.
    (root / schema.STAMP_NAME).unlink()
    with pytest.raises(FileExistsError):
        schema.ensure_database(root, seed=2, progress=False, **TINY)


@pytest.mark.parametrize(
    "options",
    [
        {"scene_seconds": 8.0},
        {"scene_seconds": 10.25},
        {"scene_seconds": float("nan")},
        {"vehicles_per_scene": 0},
        {"vehicles_per_scene": 2.5},
        {"hard_brake_rate": -0.1},
        {"near_miss_rate": 1.5},
        {"lane_change_rate": 0.6, "sharp_turn_rate": 0.6},
        {"truck_fraction": "a lot"},
        {"no_such_option": 1},
    ],
)
def test_bad_parameters_raise_value_error(options: dict, tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        schema.ensure_database(tmp_path / "db", progress=False, **options)
    assert not (tmp_path / "db").exists()


def test_bad_seed_and_location_raise_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        schema.ensure_database(tmp_path / "db", seed=-1, progress=False)
    with pytest.raises(ValueError):
        simulate_world(1.5)
    with pytest.raises(ValueError):
        build_network("atlantis")
    with pytest.raises(ValueError):
        build_network("boston-seaport").lanes["arm0-in-0"].centreline(resolution=0.0)
