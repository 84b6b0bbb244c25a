"""nuScenes prediction-challenge samples through nuscenes-devkit, in the example's batch format.

`NuScenesSource` reads a dataroot with the devkit's own classes: `NuScenes` for the tables,
`PredictHelper` for the tracks, `get_prediction_challenge_split` for the sample tokens and,
when ``maps/expansion/{location}.json`` exists, `NuScenesMap` for the lanes. It works the same
on a real nuScenes dataroot and on the database `nuscenes_schema.ensure_database` generates.

Per sample (one target vehicle at one keyframe): 2 s of history at 2 Hz (4 past annotations
and the current one, ``T_h = 5``), 6 s of future (``T_f = 12``), every other agent annotated at
that keyframe as a neighbour over the same 17 steps, and the lane centreline nodes around the
target. Everything is put in the target's agent frame: origin at its current position, +x
along its annotated heading (yaw), +y to its left. The devkit's own agent frame
(``in_agent_frame=True``) has the heading along +y instead and returns the history newest
first; this module works from world coordinates and never uses that frame. A keyframe is a
scene: its targets share their agents and lane nodes (`AgentSamples.scene`, `agent_keys`,
`LaneGraph.keys`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .samples import AgentSamples, LaneGraph, keep_nearest, to_frame

__all__ = ["FUTURE_SECONDS", "HISTORY_SECONDS", "NuScenesSource", "quaternion_yaw"]

HISTORY_SECONDS, FUTURE_SECONDS, DT = 2.0, 6.0, 0.5
PAST = int(HISTORY_SECONDS / DT)  # 4 annotations before the current one
FUTURE = int(FUTURE_SECONDS / DT)  # 12
_AGENTS = 2**20  # an agent's key is its keyframe * _AGENTS + its index among the keyframe's
_NODES = 2**32  # a lane node's key is its map * _NODES + its index in the map


def _devkit() -> tuple[Any, Any, Any, Any]:
    try:
        from nuscenes.eval.prediction.splits import get_prediction_challenge_split
        from nuscenes.map_expansion.map_api import NuScenesMap
        from nuscenes.nuscenes import NuScenes
        from nuscenes.prediction import PredictHelper
    except ImportError as error:
        raise ImportError(
            "NuScenesSource needs nuscenes-devkit: pip install -e '.[nuscenes]'"
        ) from error
    return NuScenes, PredictHelper, get_prediction_challenge_split, NuScenesMap


def quaternion_yaw(rotation: list[float]) -> float:
    """The rotation about +z of a ``[w, x, y, z]`` quaternion, radians."""
    w, x, y, z = rotation
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class _LaneNodes:
    """Every lane and lane connector of one map, discretised once, with a k-d tree over it."""

    def __init__(self, nusc_map: Any, resolution: float) -> None:
        from scipy.sparse import coo_matrix
        from scipy.spatial import cKDTree

        tokens = [record["token"] for record in nusc_map.lane + nusc_map.lane_connector]
        poses = nusc_map.discretize_lanes(tokens, resolution)
        points, first, last, rows, cols = [], {}, {}, [], []
        for token in tokens:
            lane = poses[token]
            if not lane:
                continue
            start = len(points)
            points.extend(lane)
            first[token], last[token] = start, len(points) - 1
            rows.extend(range(start, len(points) - 1))
            cols.extend(range(start + 1, len(points)))
        for token in first:
            for successor in nusc_map.get_outgoing_lane_ids(token):
                if successor in first:
                    rows.append(last[token])
                    cols.append(first[successor])
        self.poses = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        size = len(self.poses)
        edges = coo_matrix((np.ones(len(rows), dtype=bool), (rows, cols)), shape=(size, size))
        # messages flow both ways along a lane: a node learns about what lies ahead and behind
        self.adjacency = (edges + edges.T).tocsr().astype(bool)
        self.tree = cKDTree(self.poses[:, :2]) if size else None

    def around(self, x: float, y: float, radius: float, count: int) -> np.ndarray:
        """Indices of the (at most ``count``) nodes nearest to ``(x, y)`` within ``radius``."""
        if self.tree is None:
            return np.zeros(0, dtype=np.int64)
        distance, index = self.tree.query([x, y], k=count, distance_upper_bound=radius)
        return np.atleast_1d(index)[np.isfinite(np.atleast_1d(distance))]


class NuScenesSource:
    """The samples of one nuScenes prediction-challenge split.

    Parameters
    ----------
    dataroot : str or Path
        The nuScenes folder (holding ``{version}/`` and ``maps/``).
    version : str
        ``"v1.0-mini"`` or ``"v1.0-trainval"``.
    split : str
        ``"mini_train"``, ``"mini_val"``, ``"train"``, ``"train_val"`` or ``"val"``.
    max_neighbours : int
        The nearest neighbours kept per sample (see `data.keep_nearest`).
    lane_radius : float
        Metres around the target within which lane nodes are kept.
    max_lane_nodes : int
        The nearest lane nodes kept per sample.
    lane_resolution : float
        Metres between the discretised lane nodes.
    use_map : bool
        Read the map expansion when present; ``False`` gives samples without lanes.

    Examples
    --------
    >>> source = NuScenesSource("data/nuscenes", "v1.0-mini", "mini_train")  # doctest: +SKIP
    >>> samples = source.samples()  # doctest: +SKIP
    """

    def __init__(
        self,
        dataroot: str | Path,
        version: str = "v1.0-mini",
        split: str = "mini_train",
        *,
        max_neighbours: int = 16,
        lane_radius: float = 50.0,
        max_lane_nodes: int = 64,
        lane_resolution: float = 2.0,
        use_map: bool = True,
    ) -> None:
        NuScenes, PredictHelper, challenge_split, NuScenesMap = _devkit()
        self.dataroot = Path(dataroot)
        if not (self.dataroot / version).is_dir():
            raise FileNotFoundError(f"no nuScenes tables at {self.dataroot / version}")
        for name, value in (("max_neighbours", max_neighbours), ("max_lane_nodes", max_lane_nodes)):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not lane_radius > 0 or not lane_resolution > 0:
            raise ValueError("lane_radius and lane_resolution must be > 0")
        self.split = split
        self.max_neighbours = int(max_neighbours)
        self.lane_radius = float(lane_radius)
        self.max_lane_nodes = int(max_lane_nodes)
        self.nusc = NuScenes(version=version, dataroot=str(self.dataroot), verbose=False)
        self.helper = PredictHelper(self.nusc)
        self.tokens = challenge_split(split, dataroot=str(self.dataroot))
        if not self.tokens:
            raise ValueError(f"the {split!r} split of {self.dataroot} holds no prediction tokens")
        self.lanes: dict[str, _LaneNodes] = {}
        locations = {log["location"] for log in self.nusc.log}
        for location in sorted(locations) if use_map and self.max_lane_nodes else ():
            if (self.dataroot / "maps" / "expansion" / f"{location}.json").exists():
                nusc_map = NuScenesMap(dataroot=str(self.dataroot), map_name=location)
                self.lanes[location] = _LaneNodes(nusc_map, lane_resolution)

    @property
    def has_map(self) -> bool:
        return bool(self.lanes)

    def samples(self) -> AgentSamples:
        """Every sample of the split, in the order of the split's tokens."""
        by_sample: dict[str, list[int]] = defaultdict(list)
        pairs = [token.split("_") for token in self.tokens]
        for position, (_, sample_token) in enumerate(pairs):
            by_sample[sample_token].append(position)
        parts: list[AgentSamples | None] = [None] * len(pairs)
        for index, (sample_token, positions) in enumerate(
            tqdm(by_sample.items(), desc=f"nuScenes {self.split}", leave=False)
        ):
            scene = self._scene(sample_token)
            scene["index"] = index
            for position in positions:
                parts[position] = self._sample(scene, pairs[position][0], self.tokens[position])
        return AgentSamples.concatenate(parts)

    def _scene(self, sample_token: str) -> dict[str, Any]:
        """World tracks of every agent annotated at the keyframe, and its map location."""
        helper = self.helper
        past = helper.get_past_for_sample(sample_token, HISTORY_SECONDS, in_agent_frame=False)
        future = helper.get_future_for_sample(sample_token, FUTURE_SECONDS, in_agent_frame=False)
        tracks, valid, yaws = {}, {}, {}
        for annotation in helper.get_annotations_for_sample(sample_token):
            instance = annotation["instance_token"]
            track = np.zeros((PAST + 1 + FUTURE, 2))
            mask = np.zeros(PAST + 1 + FUTURE, dtype=bool)
            before = np.asarray(past[instance]).reshape(-1, 2)[::-1]  # devkit: newest first
            after = np.asarray(future[instance]).reshape(-1, 2)
            track[PAST - len(before) : PAST] = before
            track[PAST] = annotation["translation"][:2]
            track[PAST + 1 : PAST + 1 + len(after)] = after
            mask[PAST - len(before) : PAST + 1 + len(after)] = True
            tracks[instance], valid[instance] = track, mask
            yaws[instance] = quaternion_yaw(annotation["rotation"])
        location = self.helper.get_map_name_from_sample_token(sample_token)
        return {"tracks": tracks, "valid": valid, "yaws": yaws, "location": location}

    def _sample(self, scene: dict[str, Any], instance: str, token: str) -> AgentSamples:
        tracks, valid = scene["tracks"], scene["valid"]
        others = [other for other in tracks if other != instance]
        origin = torch.tensor(tracks[instance][PAST], dtype=torch.float64).view(1, 2)
        heading = torch.tensor([scene["yaws"][instance]], dtype=torch.float64)
        track = to_frame(torch.from_numpy(tracks[instance]).view(1, -1, 2), origin, heading)
        track_valid = torch.from_numpy(valid[instance]).view(1, -1)
        world = np.stack([tracks[o] for o in others]) if others else np.zeros((0, 17, 2))
        neighbours = to_frame(torch.from_numpy(world).unsqueeze(0), origin, heading)
        neighbours_valid = torch.from_numpy(
            np.stack([valid[o] for o in others]) if others else np.zeros((0, 17), dtype=bool)
        ).unsqueeze(0)
        neighbours, neighbours_valid, kept = keep_nearest(
            track, track_valid, neighbours, neighbours_valid, self.max_neighbours, PAST + 1
        )
        slot = {other: i for i, other in enumerate(tracks)}
        ids = torch.tensor([slot[instance]] + [slot[others[i]] for i in kept[0].tolist()])
        keys = (scene["index"] * _AGENTS + ids).view(1, -1)
        float32 = torch.float32
        return AgentSamples(
            (track[:, : PAST + 1] * track_valid[:, : PAST + 1, None]).to(float32),
            track_valid[:, : PAST + 1],
            (track[:, PAST + 1 :] * track_valid[:, PAST + 1 :, None]).to(float32),
            track_valid[:, PAST + 1 :],
            (neighbours * neighbours_valid[..., None]).to(float32),
            neighbours_valid,
            origin.to(float32),
            heading.to(float32),
            DT,
            (token,),
            self._lanes(scene["location"], origin, heading),
            scene=torch.tensor([scene["index"]]),
            agent_keys=keys,
        )

    def _lanes(
        self, location: str, origin: torch.Tensor, heading: torch.Tensor
    ) -> LaneGraph | None:
        if not self.lanes:
            return None
        width = self.max_lane_nodes
        nodes = torch.zeros(1, width, 4)
        adjacency = torch.zeros(1, width, width, dtype=torch.bool)
        valid = torch.zeros(1, width, dtype=torch.bool)
        keys = torch.full((1, width), -1, dtype=torch.long)
        lanes = self.lanes.get(location)
        if lanes is not None:
            x, y = origin[0].tolist()
            index = lanes.around(x, y, self.lane_radius, width)
            count = len(index)
            poses = torch.from_numpy(lanes.poses[index]).unsqueeze(0)
            direction = poses[..., 2] - heading.view(1, 1)
            nodes[0, :count, :2] = to_frame(poses[..., :2], origin, heading)[0].float()
            nodes[0, :count, 2] = torch.cos(direction)[0].float()
            nodes[0, :count, 3] = torch.sin(direction)[0].float()
            adjacency[0, :count, :count] = torch.from_numpy(
                lanes.adjacency[index][:, index].toarray()
            )
            valid[0, :count] = True
            keys[0, :count] = sorted(self.lanes).index(location) * _NODES + torch.from_numpy(index)
        return LaneGraph(nodes, adjacency, valid, keys)
