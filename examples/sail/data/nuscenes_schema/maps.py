"""A road network as nuScenes map data: the map expansion (lanes as arcline paths, lane
connectors, polygons) and the drivable-area raster."""

from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import numpy as np

from ..traffic_world import (
    LANE_WIDTH,
    Lane,
    RoadNetwork,
)
from .tokens import MAP_RESOLUTION, POLYGON_STEP, STRAIGHT_RADIUS, Record, lane_token, make_token


def _boundary(lane: Lane) -> tuple[np.ndarray, np.ndarray]:
    """Left and right lane edges, ``(n, 2)`` each (m), from start to end."""
    count = 2 if lane.curvature == 0.0 else max(2, math.ceil(lane.length / POLYGON_STEP) + 1)
    xy, yaw = lane.pose_at(np.linspace(0.0, lane.length, count))
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1) * (LANE_WIDTH / 2.0)
    return xy + normal, xy - normal


def _arcline_path(lane: Lane) -> Record:
    """One arcline path that is exactly the lane's centreline."""
    (end,), (end_yaw,) = lane.pose_at(lane.length)
    start_pose = [lane.start[0], lane.start[1], math.remainder(lane.start_yaw, 2 * math.pi)]
    if lane.curvature == 0.0:
        shape, radius, lengths = "LSL", STRAIGHT_RADIUS, [0.0, lane.length, 0.0]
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


def expansion(network: RoadNetwork) -> Record:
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
        ring_tokens = [make_token("node", loc, lane_id, i) for i in range(len(ring))]
        nodes += [
            {"token": t, "x": float(p[0]), "y": float(p[1])}
            for t, p in zip(ring_tokens, ring, strict=True)
        ]
        polygon_token = make_token("polygon", loc, lane_id)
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
        from_edge, to_edge = (
            make_token("from_edge", loc, lane_id),
            make_token("to_edge", loc, lane_id),
        )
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
        "token": make_token("drivable_area", loc),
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


def rasterize(network: RoadNetwork) -> np.ndarray:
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


def write_png(path: Path, mask: np.ndarray) -> None:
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
