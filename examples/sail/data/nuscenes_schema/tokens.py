"""The database's constants and deterministic tokens (lanes, samples, instances)."""

from __future__ import annotations

import hashlib
import math
from typing import Any

VERSION = "v1.0-mini"
FORMAT_VERSION = 1
STAMP_NAME = "synthetic_world.json"
MAP_RESOLUTION = 0.1  # m per pixel, the devkit's native map resolution
MOVING_SPEED = 0.5  # m/s
STRAIGHT_RADIUS = 999.0  # unused by the devkit for straight paths, but it must not be 0
POLYGON_STEP = 1.0  # m between boundary nodes on arcs
Record = dict[str, Any]


def make_token(*parts: object) -> str:
    """A deterministic 32-hex token for the record identified by ``parts``."""
    return hashlib.md5("|".join(str(p) for p in parts).encode()).hexdigest()


def lane_token(location: str, lane_id: str) -> str:
    """The map-expansion token of the simulated lane ``lane_id`` of ``location``."""
    return make_token("lane", location, lane_id)


def sample_token(seed: int, scene_name: str, index: int) -> str:
    """The token of sample ``index`` of scene ``scene_name`` in the database of world ``seed``."""
    return make_token("sample", f"seed{seed}/{scene_name}", index)


def instance_token(seed: int, scene_name: str, agent_id: int) -> str:
    """The instance token of agent ``agent_id`` of scene ``scene_name`` in world ``seed``."""
    return make_token("instance", f"seed{seed}/{scene_name}", agent_id)


def quaternion(yaw: float) -> list[float]:
    """The rotation about +z by ``yaw`` (rad) as [w, x, y, z]."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def linked(tokens: list[str]) -> list[tuple[str, str]]:
    """(prev, next) token of each element of a chain, '' at the ends."""
    return [
        (tokens[i - 1] if i > 0 else "", tokens[i + 1] if i + 1 < len(tokens) else "")
        for i in range(len(tokens))
    ]
