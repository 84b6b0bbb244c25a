"""The tables of each scene, and `write_database` / `ensure_database`: a whole world as a
nuScenes ``v1.0-mini`` database, written atomically and regenerated only when it changes."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..traffic_world import (
    SimulatedScene,
    SimulatedWorld,
    WorldOptions,
    simulate_world,
)
from .maps import expansion, rasterize, write_png
from .tokens import (
    FORMAT_VERSION,
    MOVING_SPEED,
    STAMP_NAME,
    VERSION,
    Record,
    instance_token,
    linked,
    make_token,
    quaternion,
    sample_token,
)


def _scene_tables(scene: SimulatedScene, seed: int, shared: dict[str, str]) -> dict[str, list]:
    """The records of one scene, by table."""
    key = f"seed{seed}/{scene.name}"
    n = len(scene.timestamps)
    tables: dict[str, list] = {t: [] for t in ("log", "calibrated_sensor", "ego_pose", "scene")}
    tables.update({t: [] for t in ("sample", "sample_data", "sample_annotation", "instance")})
    log = make_token("log", key)
    tables["log"].append(
        {
            "token": log,
            "logfile": f"synthetic-{scene.name}",
            "vehicle": "synthetic",
            "date_captured": "2018-08-01",
            "location": scene.location,
        }
    )
    calibrated = make_token("calibrated_sensor", key)
    tables["calibrated_sensor"].append(
        {
            "token": calibrated,
            "sensor_token": shared["sensor"],
            "translation": [0.943713, 0.0, 1.84023],
            "rotation": quaternion(-math.pi / 2.0),
            "camera_intrinsic": [],
        }
    )
    samples = [sample_token(seed, scene.name, i) for i in range(n)]
    sample_data = [make_token("sample_data", key, i) for i in range(n)]
    ego_x, ego_y, ego_yaw = scene.ego_pose
    for i, (token, (prev, nxt)) in enumerate(zip(samples, linked(samples), strict=True)):
        stamp = int(scene.timestamps[i])
        tables["sample"].append(
            {
                "token": token,
                "timestamp": stamp,
                "prev": prev,
                "next": nxt,
                "scene_token": make_token("scene", key),
            }
        )
        ego = make_token("ego_pose", key, i)
        tables["ego_pose"].append(
            {
                "token": ego,
                "timestamp": stamp,
                "rotation": quaternion(ego_yaw),
                "translation": [ego_x, ego_y, 0.0],
            }
        )
        data_prev, data_next = linked(sample_data)[i]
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
            "token": make_token("scene", key),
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
        anns = [
            make_token("sample_annotation", key, agent.agent_id, i) for i in range(len(agent.xy))
        ]
        width, length, height = agent.size
        for i, (token, (prev, nxt)) in enumerate(zip(anns, linked(anns), strict=True)):
            moving = agent.speed[i] > MOVING_SPEED
            tables["sample_annotation"].append(
                {
                    "token": token,
                    "sample_token": samples[agent.first_sample + i],
                    "instance_token": instance,
                    "visibility_token": "4",
                    "attribute_tokens": [shared["vehicle.moving" if moving else "vehicle.stopped"]],
                    "translation": [float(agent.xy[i, 0]), float(agent.xy[i, 1]), height / 2.0],
                    "size": [width, length, height],
                    "rotation": quaternion(float(agent.yaw[i])),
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
    shared = {name: make_token("category", name) for name in ("vehicle.car", "vehicle.truck")} | {
        name: make_token("attribute", name) for name in ("vehicle.moving", "vehicle.stopped")
    }
    shared["sensor"] = make_token("sensor", "LIDAR_TOP")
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
                "token": make_token("map", location),
                "log_tokens": logs_by_location.get(location, []),
                "category": "semantic_prior",
                "filename": filename,
            }
        )
        (root / "maps").mkdir(parents=True, exist_ok=True)
        write_png(root / filename, rasterize(network))
        _dump(root / "maps" / "expansion" / f"{location}.json", expansion(network))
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
        Fields of :class:`~examples.sail.data.traffic_world.WorldOptions`, e.g.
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
