"""Write a simulated traffic world as a small nuScenes database (``v1.0-mini``).

The result loads with the real nuscenes-devkit (``NuScenes``, ``PredictHelper``,
``get_prediction_challenge_split``, ``NuScenesMap``), so code run on it is the code that runs on
real nuScenes. Layout under ``dataroot``::

    v1.0-mini/*.json                     the 13 tables NuScenes() loads
    maps/<md5 of location>.png           drivable-area mask per location, 0.1 m per pixel
    maps/expansion/<location>.json       map expansion (lanes, connectors, arcline paths)
    maps/prediction/prediction_scenes.json
    synthetic_world.json                 stamp: generator format version, seed and options

Schema choices:

- The ten scenes carry the real mini split names, so ``get_prediction_challenge_split`` with
  ``mini_train`` / ``mini_val`` selects them; each has its own log (at the real scene's map
  location) and calibrated sensor. Samples are exactly 0.5 s apart, so the devkit's 2 s past /
  6 s future queries return exactly 4 / 12 annotations.
- Only keyframes exist: one ``LIDAR_TOP`` sample_data per sample, whose file is not written
  (nothing here reads point clouds). The ego vehicle is parked at a corner of the
  intersection, so all its ego poses are equal.
- Annotations are boxes on the ground (``z`` = half the height), ``size`` = [width, length,
  height], ``rotation`` = the z-yaw quaternion [w, x, y, z] of the agent's heading; the
  attribute is ``vehicle.moving`` or ``vehicle.stopped`` (speed 0.5 m/s), visibility is
  ``"4"`` (80-100 %); visibility tokens are "1"-"4" as in real nuScenes, every other token is
  32 hex digits from an MD5 of the record's identity (and the world's seed for scene data).
- The prediction file lists, per scene, every vehicle and sample with at least 4 earlier and
  12 later annotations, like the real prediction challenge.
- Map expansion: every simulated lane is one exact straight or circular piece, written as one
  arcline path (shape ``LSL`` with lengths ``[0, L, 0]`` for straight, ``LSL`` / ``RSR`` with
  ``[L, 0, 0]`` for left / right arcs), so ``discretize_lanes`` reproduces the simulated
  centrelines to rounding error. Lanes and connectors get boundary polygons (for
  ``get_records_in_radius``), ``connectivity`` and edge lines; one ``drivable_area`` holds all
  lane polygons; the layers the simulation has no counterpart for are empty.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import struct
import tempfile
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from .traffic_world import (
    LANE_WIDTH,
    Lane,
    RoadNetwork,
    SimulatedScene,
    SimulatedWorld,
    WorldOptions,
    simulate_world,
)

__all__ = [
    "FORMAT_VERSION",
    "MAP_RESOLUTION",
    "STAMP_NAME",
    "VERSION",
    "ensure_database",
    "instance_token",
    "lane_token",
    "prediction_tokens",
    "read_stamp",
    "sample_token",
    "write_database",
]

VERSION = "v1.0-mini"
FORMAT_VERSION = 1
STAMP_NAME = "synthetic_world.json"
MAP_RESOLUTION = 0.1  # m per pixel, the devkit's native map resolution
_MOVING_SPEED = 0.5  # m/s
_STRAIGHT_RADIUS = 999.0  # unused by the devkit for straight paths, but it must not be 0
_POLYGON_STEP = 1.0  # m between boundary nodes on arcs
Record = dict[str, Any]


def _token(*parts: object) -> str:
    """A deterministic 32-hex token for the record identified by ``parts``."""
    return hashlib.md5("|".join(str(p) for p in parts).encode()).hexdigest()


def lane_token(location: str, lane_id: str) -> str:
    """The map-expansion token of the simulated lane ``lane_id`` of ``location``."""
    return _token("lane", location, lane_id)


def sample_token(seed: int, scene_name: str, index: int) -> str:
    """The token of sample ``index`` of scene ``scene_name`` in the database of world ``seed``."""
    return _token("sample", f"seed{seed}/{scene_name}", index)


def instance_token(seed: int, scene_name: str, agent_id: int) -> str:
    """The instance token of agent ``agent_id`` of scene ``scene_name`` in world ``seed``."""
    return _token("instance", f"seed{seed}/{scene_name}", agent_id)


def _quaternion(yaw: float) -> list[float]:
    """The rotation about +z by ``yaw`` (rad) as [w, x, y, z]."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def _linked(tokens: list[str]) -> list[tuple[str, str]]:
    """(prev, next) token of each element of a chain, '' at the ends."""
    return [
        (tokens[i - 1] if i > 0 else "", tokens[i + 1] if i + 1 < len(tokens) else "")
        for i in range(len(tokens))
    ]


def _boundary(lane: Lane) -> tuple[np.ndarray, np.ndarray]:
    """Left and right lane edges, ``(n, 2)`` each (m), from start to end."""
    count = 2 if lane.curvature == 0.0 else max(2, math.ceil(lane.length / _POLYGON_STEP) + 1)
    xy, yaw = lane.pose_at(np.linspace(0.0, lane.length, count))
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1) * (LANE_WIDTH / 2.0)
    return xy + normal, xy - normal


def _arcline_path(lane: Lane) -> Record:
    """One arcline path that is exactly the lane's centreline."""
    (end,), (end_yaw,) = lane.pose_at(lane.length)
    start_pose = [lane.start[0], lane.start[1], math.remainder(lane.start_yaw, 2 * math.pi)]
    if lane.curvature == 0.0:
        shape, radius, lengths = "LSL", _STRAIGHT_RADIUS, [0.0, lane.length, 0.0]
    else:
        shape = "LSL" if lane.curvature > 0 else "RSR"
        radius, lengths = 1.0 / abs(lane.curvature), [lane.length, 0.0, 0.0]
    return {
        "start_pose": start_pose,
        "end_pose": [float(end[0]), float(end[1]), math.remainder(float(end_yaw), 2 * math.pi)],
        "shape": shape,
        "radius": radius,
        "segment_length": lengths,
    }


def _expansion(network: RoadNetwork) -> Record:
    """The map-expansion JSON of one location."""
    loc = network.location
    nodes: list[Record] = []
    polygons: list[Record] = []
    lines: list[Record] = []
    lanes: list[Record] = []
    connectors: list[Record] = []
    arclines: dict[str, list[Record]] = {}
    connectivity: dict[str, Record] = {}
    for lane_id, lane in network.lanes.items():
        token = lane_token(loc, lane_id)
        left, right = _boundary(lane)
        # Exterior ring: the right edge forwards, then the left edge backwards.
        ring = [*right, *left[::-1]]
        ring_tokens = [_token("node", loc, lane_id, i) for i in range(len(ring))]
        nodes += [
            {"token": t, "x": float(p[0]), "y": float(p[1])}
            for t, p in zip(ring_tokens, ring, strict=True)
        ]
        polygon_token = _token("polygon", loc, lane_id)
        polygons.append({"token": polygon_token, "exterior_node_tokens": ring_tokens, "holes": []})
        arclines[token] = [_arcline_path(lane)]
        connectivity[token] = {
            "incoming": [lane_token(loc, p) for p in lane.predecessors],
            "outgoing": [lane_token(loc, s) for s in lane.successors],
        }
        if lane.is_connector:
            connectors.append({"token": token, "polygon_token": polygon_token})
            continue
        n = len(right)
        from_edge, to_edge = _token("from_edge", loc, lane_id), _token("to_edge", loc, lane_id)
        lines += [
            {"token": from_edge, "node_tokens": [ring_tokens[-1], ring_tokens[0]]},
            {"token": to_edge, "node_tokens": [ring_tokens[n - 1], ring_tokens[n]]},
        ]
        lanes.append(
            {
                "token": token,
                "polygon_token": polygon_token,
                "lane_type": "CAR",
                "from_edge_line_token": from_edge,
                "to_edge_line_token": to_edge,
                "left_lane_divider_segments": [],
                "right_lane_divider_segments": [],
            }
        )
    drivable = {
        "token": _token("drivable_area", loc),
        "polygon_tokens": [p["token"] for p in polygons],
    }
    empty = ("road_segment", "road_block", "ped_crossing", "walkway", "stop_line", "carpark_area")
    return {
        "version": "1.3",
        "canvas_edge": [network.canvas[0], network.canvas[1]],
        "node": nodes,
        "line": lines,
        "polygon": polygons,
        "drivable_area": [drivable],
        "lane": lanes,
        "lane_connector": connectors,
        "arcline_path_3": arclines,
        "connectivity": connectivity,
        **{name: [] for name in empty},
        "road_divider": [],
        "lane_divider": [],
        "traffic_light": [],
    }


def _rasterize(network: RoadNetwork) -> np.ndarray:
    """The drivable-area mask: ``(rows, cols)`` uint8, 255 on a lane, 0 elsewhere.

    Pixel ``(row, col)`` is centred at ``x = col * res``, ``y = (rows - row) * res``, the
    inverse of the devkit's ``MapMask.to_pixel_coords``.
    """
    cols = round(network.canvas[0] / MAP_RESOLUTION)
    rows = round(network.canvas[1] / MAP_RESOLUTION)
    # Scanline spans of all quads go into one difference image: +1 at a span's first pixel,
    # -1 after its last, so a cumulative sum along the rows paints every span at once.
    edges = np.zeros((rows, cols + 1), dtype=np.int16)
    for lane in network.lanes.values():
        left, right = _boundary(lane)
        # Consecutive boundary points bound convex quads that tile the lane.
        for i in range(len(left) - 1):
            quad = np.array([right[i], right[i + 1], left[i + 1], left[i]])
            spans = _convex_spans(quad[:, 0] / MAP_RESOLUTION, rows - quad[:, 1] / MAP_RESOLUTION)
            row, low, high = spans
            low, high = np.clip(low, 0, cols), np.clip(high + 1, 0, cols)
            keep = (row >= 0) & (row < rows) & (low < high)
            np.add.at(edges, (row[keep], low[keep]), 1)
            np.add.at(edges, (row[keep], high[keep]), -1)
    covered = np.cumsum(edges[:, :cols], axis=1, dtype=np.int16) > 0
    return covered.view(np.uint8) * np.uint8(255)


def _convex_spans(col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel rows and inclusive column ranges whose pixel centres lie in the convex polygon
    with vertex pixel coordinates ``(col, row)``, each ``(k,)``.

    Returns
    -------
    rows, first, last : np.ndarray
        ``(m,)`` int64 each; a span may be empty (``first > last``).
    """
    scan = np.arange(math.ceil(row.min()), math.floor(row.max()) + 1, dtype=np.float64)[:, None]
    r0, r1 = row, np.roll(row, -1)
    c0, c1 = col, np.roll(col, -1)
    spans = r1 - r0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (scan - r0) / spans
    crosses = (spans != 0) & (t >= 0.0) & (t <= 1.0)
    hits = c0 + np.where(crosses, t, 0.0) * (c1 - c0)
    low = np.ceil(np.where(crosses, hits, np.inf).min(axis=1))
    high = np.floor(np.where(crosses, hits, -np.inf).max(axis=1))
    valid = np.isfinite(low) & np.isfinite(high)
    return (
        scan[valid, 0].astype(np.int64),
        low[valid].astype(np.int64),
        high[valid].astype(np.int64),
    )


def _write_png(path: Path, mask: np.ndarray) -> None:
    """Write an 8-bit greyscale PNG with the standard library (no imaging dependency)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    rows, cols = mask.shape
    raw = np.hstack([np.zeros((rows, 1), dtype=np.uint8), mask]).tobytes()  # filter 0 per row
    header = struct.pack(">IIBBBBB", cols, rows, 8, 0, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
    png += chunk(b"IDAT", zlib.compress(raw, 1)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def _scene_tables(scene: SimulatedScene, seed: int, shared: dict[str, str]) -> dict[str, list]:
    """The records of one scene, by table."""
    key = f"seed{seed}/{scene.name}"
    n = len(scene.timestamps)
    tables: dict[str, list] = {t: [] for t in ("log", "calibrated_sensor", "ego_pose", "scene")}
    tables.update({t: [] for t in ("sample", "sample_data", "sample_annotation", "instance")})
    log = _token("log", key)
    tables["log"].append(
        {
            "token": log,
            "logfile": f"synthetic-{scene.name}",
            "vehicle": "synthetic",
            "date_captured": "2018-08-01",
            "location": scene.location,
        }
    )
    calibrated = _token("calibrated_sensor", key)
    tables["calibrated_sensor"].append(
        {
            "token": calibrated,
            "sensor_token": shared["sensor"],
            "translation": [0.943713, 0.0, 1.84023],
            "rotation": _quaternion(-math.pi / 2.0),
            "camera_intrinsic": [],
        }
    )
    samples = [sample_token(seed, scene.name, i) for i in range(n)]
    sample_data = [_token("sample_data", key, i) for i in range(n)]
    ego_x, ego_y, ego_yaw = scene.ego_pose
    for i, (token, (prev, nxt)) in enumerate(zip(samples, _linked(samples), strict=True)):
        stamp = int(scene.timestamps[i])
        tables["sample"].append(
            {
                "token": token,
                "timestamp": stamp,
                "prev": prev,
                "next": nxt,
                "scene_token": _token("scene", key),
            }
        )
        ego = _token("ego_pose", key, i)
        tables["ego_pose"].append(
            {
                "token": ego,
                "timestamp": stamp,
                "rotation": _quaternion(ego_yaw),
                "translation": [ego_x, ego_y, 0.0],
            }
        )
        data_prev, data_next = _linked(sample_data)[i]
        tables["sample_data"].append(
            {
                "token": sample_data[i],
                "sample_token": token,
                "ego_pose_token": ego,
                "calibrated_sensor_token": calibrated,
                "timestamp": stamp,
                "fileformat": "pcd",
                "is_key_frame": True,
                "height": 0,
                "width": 0,
                "filename": f"samples/LIDAR_TOP/{scene.name}__LIDAR_TOP__{stamp}.pcd.bin",
                "prev": data_prev,
                "next": data_next,
            }
        )
    tables["scene"].append(
        {
            "token": _token("scene", key),
            "log_token": log,
            "nbr_samples": n,
            "first_sample_token": samples[0],
            "last_sample_token": samples[-1],
            "name": scene.name,
            "description": f"Synthetic signalised intersection, {scene.location}.",
        }
    )
    for agent in scene.agents:
        instance = instance_token(seed, scene.name, agent.agent_id)
        anns = [_token("sample_annotation", key, agent.agent_id, i) for i in range(len(agent.xy))]
        width, length, height = agent.size
        for i, (token, (prev, nxt)) in enumerate(zip(anns, _linked(anns), strict=True)):
            moving = agent.speed[i] > _MOVING_SPEED
            tables["sample_annotation"].append(
                {
                    "token": token,
                    "sample_token": samples[agent.first_sample + i],
                    "instance_token": instance,
                    "visibility_token": "4",
                    "attribute_tokens": [shared["vehicle.moving" if moving else "vehicle.stopped"]],
                    "translation": [float(agent.xy[i, 0]), float(agent.xy[i, 1]), height / 2.0],
                    "size": [width, length, height],
                    "rotation": _quaternion(float(agent.yaw[i])),
                    "prev": prev,
                    "next": nxt,
                    "num_lidar_pts": 50,
                    "num_radar_pts": 5,
                }
            )
        tables["instance"].append(
            {
                "token": instance,
                "category_token": shared[agent.category],
                "nbr_annotations": len(anns),
                "first_annotation_token": anns[0],
                "last_annotation_token": anns[-1],
            }
        )
    return tables


def prediction_tokens(scene: SimulatedScene, seed: int) -> list[str]:
    """The ``"{instance_token}_{sample_token}"`` strings of the prediction samples of ``scene``
    in the database of world ``seed``, in the order of the prediction file."""
    return [
        f"{instance_token(seed, scene.name, scene.agents[a].agent_id)}_"
        f"{sample_token(seed, scene.name, s)}"
        for a, s in scene.prediction_samples()
    ]


def _stamp(seed: int, options: WorldOptions) -> Record:
    return {"format_version": FORMAT_VERSION, "seed": seed, "options": options.as_dict()}


def read_stamp(dataroot: str | os.PathLike[str]) -> Record | None:
    """The generator stamp of a complete database under ``dataroot``, or None if absent or
    unreadable (a database without a stamp is never trusted)."""
    try:
        stamp = json.loads((Path(dataroot) / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return None
    return stamp if isinstance(stamp, dict) else None


def _dump(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def write_database(
    world: SimulatedWorld, dataroot: str | os.PathLike[str], *, progress: bool = False
) -> Path:
    """Write ``world`` as a nuScenes ``v1.0-mini`` database under ``dataroot``.

    The stamp file is written last, so an interrupted write leaves no stamp and
    :func:`ensure_database` never trusts it.

    Parameters
    ----------
    world : SimulatedWorld
        The simulated scenes and road networks.
    dataroot : path
        Folder to write into (created if missing).
    progress : bool
        Show a tqdm bar over the scenes.

    Returns
    -------
    Path
        ``dataroot``.
    """
    root = Path(dataroot)
    root.mkdir(parents=True, exist_ok=True)
    seed = world.seed
    shared = {name: _token("category", name) for name in ("vehicle.car", "vehicle.truck")} | {
        name: _token("attribute", name) for name in ("vehicle.moving", "vehicle.stopped")
    }
    shared["sensor"] = _token("sensor", "LIDAR_TOP")
    tables: dict[str, list] = {
        "category": [
            {"token": shared[name], "name": name, "description": description, "index": index}
            for index, (name, description) in enumerate(
                [("vehicle.car", "Passenger car or van."), ("vehicle.truck", "Truck or lorry.")]
            )
        ],
        "attribute": [
            {"token": shared[name], "name": name, "description": description}
            for name, description in [
                ("vehicle.moving", "Vehicle is moving."),
                ("vehicle.stopped", "Vehicle is stationary, with a driver, e.g. at a light."),
            ]
        ],
        "visibility": [
            {
                "token": str(i + 1),
                "level": level,
                "description": f"visibility of whole object is {level}",
            }
            for i, level in enumerate(["v0-40", "v40-60", "v60-80", "v80-100"])
        ],
        "sensor": [{"token": shared["sensor"], "channel": "LIDAR_TOP", "modality": "lidar"}],
    }
    for name in ("instance", "calibrated_sensor", "ego_pose", "log", "scene", "sample"):
        tables[name] = []
    tables["sample_data"], tables["sample_annotation"] = [], []
    prediction: dict[str, list[str]] = {}
    scenes: Iterable[SimulatedScene] = world.scenes
    if progress:
        from tqdm import tqdm

        scenes = tqdm(scenes, desc="writing scenes", unit="scene")
    for scene in scenes:
        for name, records in _scene_tables(scene, seed, shared).items():
            tables[name] += records
        prediction[scene.name] = prediction_tokens(scene, seed)
    logs_by_location: dict[str, list[str]] = {}
    for log in tables["log"]:
        logs_by_location.setdefault(log["location"], []).append(log["token"])
    tables["map"] = []
    for location, network in world.networks.items():
        filename = f"maps/{hashlib.md5(location.encode()).hexdigest()}.png"
        tables["map"].append(
            {
                "token": _token("map", location),
                "log_tokens": logs_by_location.get(location, []),
                "category": "semantic_prior",
                "filename": filename,
            }
        )
        (root / "maps").mkdir(parents=True, exist_ok=True)
        _write_png(root / filename, _rasterize(network))
        _dump(root / "maps" / "expansion" / f"{location}.json", _expansion(network))
    for name, records in tables.items():
        _dump(root / VERSION / f"{name}.json", records)
    _dump(root / "maps" / "prediction" / "prediction_scenes.json", prediction)
    _dump(root / STAMP_NAME, _stamp(seed, world.options))
    return root


def ensure_database(
    dataroot: str | os.PathLike[str], *, seed: int = 0, progress: bool = True, **world_options: Any
) -> Path:
    """Generate the database once and reuse it while its parameters stay the same.

    If ``dataroot`` holds a database stamped with this format version, seed and options, it is
    returned untouched. Otherwise the world is simulated and written into a fresh temporary
    sibling folder that is then renamed into place, so an interrupted run never leaves a
    partial database at ``dataroot`` (and leftover temporary folders are never read).

    Parameters
    ----------
    dataroot : path
        Where the database lives. An existing folder is replaced only if it is empty or an
        older generated database (with a stamp).
    seed : int
        World seed.
    progress : bool
        Show tqdm bars over the scenes while simulating and writing.
    **world_options
        Fields of :class:`~examples.sail.traffic_world.WorldOptions`, e.g.
        ``scene_seconds=10.0, vehicles_per_scene=6`` for a tiny database.

    Returns
    -------
    Path
        ``dataroot``.

    Raises
    ------
    ValueError
        On a bad seed or option.
    FileExistsError
        If ``dataroot`` is a non-empty folder that is not a generated database.
    """
    options = WorldOptions.from_kwargs(**world_options)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    root = Path(dataroot)
    wanted = json.loads(json.dumps(_stamp(int(seed), options)))
    current = read_stamp(root)
    if current == wanted:
        return root
    if root.exists() and (not root.is_dir() or (current is None and any(root.iterdir()))):
        raise FileExistsError(f"{root} exists and is not a generated nuScenes database")
    root.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    try:
        world = simulate_world(int(seed), options, progress=progress)
        write_database(world, partial, progress=progress)
        _move_into_place(partial, root, wanted)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return root


def _move_into_place(partial: Path, root: Path, wanted: Record) -> None:
    """Rename the finished ``partial`` folder to ``root``, replacing an outdated database."""
    stale = None
    if root.exists() and any(root.iterdir()):
        stale = Path(tempfile.mkdtemp(prefix=f".{root.name}.stale-", dir=root.parent))
        stale.rmdir()
        root.rename(stale)
    try:
        partial.rename(root)
    except OSError:
        # Another process put a database there meanwhile: fine if it is the one we want.
        if read_stamp(root) != wanted:
            raise
    finally:
        if stale is not None:
            shutil.rmtree(stale, ignore_errors=True)
