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

from .database import ensure_database, prediction_tokens, read_stamp, write_database
from .tokens import (
    FORMAT_VERSION,
    MAP_RESOLUTION,
    STAMP_NAME,
    VERSION,
    instance_token,
    lane_token,
    sample_token,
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
