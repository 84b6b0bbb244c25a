"""The road network of a map location: one signalised four-way intersection, every lane
a straight segment or a circular arc (`Lane`, `RoadNetwork`, `build_network`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LANE_WIDTH = 3.5
LOCATIONS = (
    "singapore-onenorth",
    "singapore-hollandvillage",
    "singapore-queenstown",
    "boston-seaport",
)

# Layout per location: rotation of the whole network (rad) and arm length (m). Non-axis-aligned
# roads make sure downstream code never relies on world-aligned headings.
_LAYOUTS: dict[str, tuple[float, float]] = {
    "singapore-onenorth": (0.0, 150.0),
    "singapore-hollandvillage": (1.1, 140.0),
    "singapore-queenstown": (-0.6, 160.0),
    "boston-seaport": (0.35, 150.0),
}
HALF_BOX = 15.0  # half side of the intersection box (m): right-turn radius 15 - 1.5 * 3.5
_CANVAS_MARGIN = 20.0
SIBLING_OVERLAP = 12.0  # m over which connectors leaving one lane still overlap


@dataclass(frozen=True)
class Lane:
    """One lane or lane connector: a straight segment or a circular arc of constant curvature.

    Attributes
    ----------
    lane_id : str
        Readable id, e.g. ``"arm2-in-1"`` (arm 2, incoming, lane 1 = outer) or ``"arm2-right"``.
    is_connector : bool
        True inside the intersection (nuScenes' ``lane_connector`` layer).
    start : tuple[float, float]
        Start point of the centreline (m, world frame).
    start_yaw : float
        Heading at the start (rad, counter-clockwise from +x).
    length : float
        Centreline length (m).
    curvature : float
        Signed curvature (1/m): 0 for straight, > 0 turning left.
    successors, predecessors : tuple[str, ...]
        Ids of the lanes starting at this lane's end / ending at its start.
    """

    lane_id: str
    is_connector: bool
    start: tuple[float, float]
    start_yaw: float
    length: float
    curvature: float
    successors: tuple[str, ...]
    predecessors: tuple[str, ...]

    def pose_at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Centreline points and headings at arc lengths ``s``.

        Parameters
        ----------
        s : np.ndarray or float
            ``(n,)`` distances along the lane (m), 0 at the start.

        Returns
        -------
        xy : np.ndarray
            ``(n, 2)`` points (m).
        yaw : np.ndarray
            ``(n,)`` headings (rad).
        """
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        yaw = self.start_yaw + self.curvature * s
        if self.curvature == 0.0:
            dx, dy = s * math.cos(self.start_yaw), s * math.sin(self.start_yaw)
        else:
            dx = (np.sin(yaw) - math.sin(self.start_yaw)) / self.curvature
            dy = (math.cos(self.start_yaw) - np.cos(yaw)) / self.curvature
        return np.stack([self.start[0] + dx, self.start[1] + dy], axis=-1), yaw

    def centreline(self, resolution: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """The centreline sampled at most ``resolution`` apart, both ends included.

        Returns
        -------
        xy : np.ndarray
            ``(n, 2)`` points (m).
        yaw : np.ndarray
            ``(n,)`` headings (rad).
        """
        if resolution <= 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        count = max(2, math.ceil(self.length / resolution) + 1)
        return self.pose_at(np.linspace(0.0, self.length, count))


@dataclass(frozen=True)
class RoadNetwork:
    """The road layout of one map location.

    Attributes
    ----------
    location : str
        nuScenes map name.
    lanes : dict[str, Lane]
        Every lane and connector by id.
    canvas : tuple[float, float]
        Width and height of the map (m); every lane lies inside ``[0, w] x [0, h]``.
    centre : tuple[float, float]
        Centre of the intersection (m).
    neighbours : dict[str, str]
        For each arm lane, the parallel lane of the same direction (the lane-change target);
        both share the arc-length parameterisation.
    signal_group : dict[str, int]
        For each incoming lane, the signal phase (0 or 1) that gives it green.
    """

    location: str
    lanes: dict[str, Lane]
    canvas: tuple[float, float]
    centre: tuple[float, float]
    neighbours: dict[str, str]
    signal_group: dict[str, int]


def build_network(location: str) -> RoadNetwork:
    """The fixed road layout of ``location`` (independent of any seed).

    Arm ``k`` points outwards along ``rotation + k * pi / 2``; its incoming lanes lie to the left
    of that outward direction, its outgoing lanes to the right (right-hand traffic). Lane 0 is
    the inner lane, next to the road's centre line.
    """
    if location not in _LAYOUTS:
        raise ValueError(f"unknown location {location!r}; expected one of {LOCATIONS}")
    rotation, arm = _LAYOUTS[location]
    side = 2.0 * (HALF_BOX + arm + 2.0 * LANE_WIDTH + _CANVAS_MARGIN)
    centre = np.array([side / 2.0, side / 2.0])
    specs: dict[str, tuple[bool, np.ndarray, float, float, float]] = {}
    links: list[tuple[str, str]] = []
    neighbours: dict[str, str] = {}
    signal_group: dict[str, int] = {}
    for k in range(4):
        theta = rotation + k * math.pi / 2.0
        out_dir = np.array([math.cos(theta), math.sin(theta)])
        left = np.array([-math.sin(theta), math.cos(theta)])
        for i in range(2):
            offset = (i + 0.5) * LANE_WIDTH
            specs[f"arm{k}-out-{i}"] = (
                False,
                centre + HALF_BOX * out_dir - offset * left,
                theta,
                arm,
                0.0,
            )
            specs[f"arm{k}-in-{i}"] = (
                False,
                centre + (HALF_BOX + arm) * out_dir + offset * left,
                theta + math.pi,
                arm,
                0.0,
            )
            stop_point = centre + HALF_BOX * out_dir + offset * left
            specs[f"arm{k}-straight-{i}"] = (True, stop_point, theta + math.pi, 2 * HALF_BOX, 0.0)
            links += [
                (f"arm{k}-in-{i}", f"arm{k}-straight-{i}"),
                (f"arm{k}-straight-{i}", f"arm{(k + 2) % 4}-out-{i}"),
            ]
            signal_group[f"arm{k}-in-{i}"] = k % 2
        for direction in ("in", "out"):
            neighbours[f"arm{k}-{direction}-0"] = f"arm{k}-{direction}-1"
            neighbours[f"arm{k}-{direction}-1"] = f"arm{k}-{direction}-0"
        outer, inner = 1.5 * LANE_WIDTH, 0.5 * LANE_WIDTH
        right_radius, left_radius = HALF_BOX - outer, HALF_BOX + inner
        specs[f"arm{k}-right"] = (
            True,
            centre + HALF_BOX * out_dir + outer * left,
            theta + math.pi,
            right_radius * math.pi / 2.0,
            -1.0 / right_radius,
        )
        specs[f"arm{k}-left"] = (
            True,
            centre + HALF_BOX * out_dir + inner * left,
            theta + math.pi,
            left_radius * math.pi / 2.0,
            1.0 / left_radius,
        )
        links += [
            (f"arm{k}-in-1", f"arm{k}-right"),
            (f"arm{k}-right", f"arm{(k + 1) % 4}-out-1"),
            (f"arm{k}-in-0", f"arm{k}-left"),
            (f"arm{k}-left", f"arm{(k + 3) % 4}-out-0"),
        ]
    lanes = {}
    for lane_id, (is_connector, start, yaw, length, curvature) in specs.items():
        lanes[lane_id] = Lane(
            lane_id=lane_id,
            is_connector=is_connector,
            start=(float(start[0]), float(start[1])),
            start_yaw=float(math.remainder(yaw, 2 * math.pi)),
            length=float(length),
            curvature=float(curvature),
            successors=tuple(b for a, b in links if a == lane_id),
            predecessors=tuple(a for a, b in links if b == lane_id),
        )
    return RoadNetwork(
        location=location,
        lanes=lanes,
        canvas=(side, side),
        centre=(float(centre[0]), float(centre[1])),
        neighbours=neighbours,
        signal_group=signal_group,
    )
