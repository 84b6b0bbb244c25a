"""A small simulated traffic world with a long tail of rare, dangerous behaviours.

Every map location has one signalised four-way intersection of two-lane-per-direction roads
(lanes 3.5 m wide, right-hand traffic), rotated by a location-specific angle. Each lane is a
single exact piece, a straight segment or a circular arc, so the same geometry can be written
losslessly as nuScenes arcline paths: the arms are straight lanes, and the intersection holds
straight connectors and quarter-circle turn connectors (a right turn from the outer lane, a left
turn from the inner lane).

Vehicles follow their lane with the Intelligent Driver Model (IDM) and stop at red lights
(a two-phase signal with an all-red clearance interval long enough to empty the intersection),
which is what most of the samples show. A few vehicles perform one rare event each:

- ``hard_brake``: braking at 4.5-7 m/s² for 1-2 s, with no reason visible in the scene;
- ``lane_change``: an abrupt change to the adjacent lane, completed within about 1.2-2 s;
- ``sharp_turn``: the only turns in the world, right turns on a 9.75 m radius at a speed
  giving 4-5.5 m/s² of lateral acceleration;
- ``near_miss``: a cut-in 3-15 m (at most 1.2 s of headway) in front of a vehicle in the
  adjacent lane, then braking at 3-5 m/s², which leaves the cut-off vehicle a small time to
  collision.

The rates are per-vehicle probabilities of attempting the event; an attempt that finds no
opportunity (too slow, no adjacent vehicle to cut off, never reaching the intersection) leaves
the vehicle ordinary. Everything is drawn from one ``numpy.random.default_rng(seed)``, so a
world is a pure function of its seed and options.

The simulation steps at 0.1 s after a 10 s warm-up (so the first sample already shows settled
traffic) and is sampled at 2 Hz, nuScenes' keyframe rate. Headings follow the motion: a vehicle
faces the tangent of the path it drives, including during lane changes, whose lateral profile is
a quintic in the distance travelled (so a stopped vehicle keeps its heading). Vehicles leaving
the map are replaced by new ones entering an incoming lane, keeping the count constant.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = [
    "BEHAVIOURS",
    "FUTURE_SAMPLES",
    "LANE_WIDTH",
    "LOCATIONS",
    "MINI_SCENES",
    "MINI_TRAIN",
    "MINI_VAL",
    "PAST_SAMPLES",
    "SAMPLE_PERIOD_US",
    "Lane",
    "RoadNetwork",
    "SimulatedAgent",
    "SimulatedScene",
    "SimulatedWorld",
    "WorldOptions",
    "build_network",
    "sample_behaviour",
    "simulate_scene",
    "simulate_world",
]

LANE_WIDTH = 3.5
SAMPLE_PERIOD_US = 500_000
PAST_SAMPLES, FUTURE_SAMPLES = 4, 12
BEHAVIOURS = ("ordinary", "hard_brake", "lane_change", "sharp_turn", "near_miss")
LOCATIONS = (
    "singapore-onenorth",
    "singapore-hollandvillage",
    "singapore-queenstown",
    "boston-seaport",
)
MINI_TRAIN = (
    "scene-0061",
    "scene-0553",
    "scene-0655",
    "scene-0757",
    "scene-0796",
    "scene-1077",
    "scene-1094",
    "scene-1100",
)
MINI_VAL = ("scene-0103", "scene-0916")
# The locations of the real nuScenes mini scenes, so the names keep their usual maps.
MINI_SCENES: dict[str, str] = {
    "scene-0061": "singapore-onenorth",
    "scene-0553": "boston-seaport",
    "scene-0655": "boston-seaport",
    "scene-0757": "boston-seaport",
    "scene-0796": "singapore-queenstown",
    "scene-1077": "singapore-hollandvillage",
    "scene-1094": "singapore-hollandvillage",
    "scene-1100": "singapore-hollandvillage",
    "scene-0103": "boston-seaport",
    "scene-0916": "singapore-queenstown",
}

# Layout per location: rotation of the whole network (rad) and arm length (m). Non-axis-aligned
# roads make sure downstream code never relies on world-aligned headings.
_LAYOUTS: dict[str, tuple[float, float]] = {
    "singapore-onenorth": (0.0, 150.0),
    "singapore-hollandvillage": (1.1, 140.0),
    "singapore-queenstown": (-0.6, 160.0),
    "boston-seaport": (0.35, 150.0),
}
_HALF_BOX = 15.0  # half side of the intersection box (m): right-turn radius 15 - 1.5 * 3.5
_CANVAS_MARGIN = 20.0
_STEP = 0.1  # s
_STEPS_PER_SAMPLE = 5
_WARMUP_STEPS = 100
_GREEN, _ALL_RED = 18.0, 6.0  # s per signal phase
_MAX_DECEL = 9.0  # m/s², tyre limit that caps the IDM
_STOP_DECEL = 4.0  # m/s², the most a driver accepts to stop at a light turning red
_LOOKAHEAD = 120.0  # m
_SIBLING_OVERLAP = 12.0  # m over which connectors leaving one lane still overlap
_BASE_TIMESTAMP_US = 1_533_000_000_000_000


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
    side = 2.0 * (_HALF_BOX + arm + 2.0 * LANE_WIDTH + _CANVAS_MARGIN)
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
                centre + _HALF_BOX * out_dir - offset * left,
                theta,
                arm,
                0.0,
            )
            specs[f"arm{k}-in-{i}"] = (
                False,
                centre + (_HALF_BOX + arm) * out_dir + offset * left,
                theta + math.pi,
                arm,
                0.0,
            )
            stop_point = centre + _HALF_BOX * out_dir + offset * left
            specs[f"arm{k}-straight-{i}"] = (True, stop_point, theta + math.pi, 2 * _HALF_BOX, 0.0)
            links += [
                (f"arm{k}-in-{i}", f"arm{k}-straight-{i}"),
                (f"arm{k}-straight-{i}", f"arm{(k + 2) % 4}-out-{i}"),
            ]
            signal_group[f"arm{k}-in-{i}"] = k % 2
        for direction in ("in", "out"):
            neighbours[f"arm{k}-{direction}-0"] = f"arm{k}-{direction}-1"
            neighbours[f"arm{k}-{direction}-1"] = f"arm{k}-{direction}-0"
        outer, inner = 1.5 * LANE_WIDTH, 0.5 * LANE_WIDTH
        right_radius, left_radius = _HALF_BOX - outer, _HALF_BOX + inner
        specs[f"arm{k}-right"] = (
            True,
            centre + _HALF_BOX * out_dir + outer * left,
            theta + math.pi,
            right_radius * math.pi / 2.0,
            -1.0 / right_radius,
        )
        specs[f"arm{k}-left"] = (
            True,
            centre + _HALF_BOX * out_dir + inner * left,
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


@dataclass(frozen=True)
class WorldOptions:
    """Parameters of a simulated world.

    Attributes
    ----------
    scene_seconds : float
        Length of each scene (s), a multiple of 0.5 and at least 8.5 (room for one prediction
        sample: 2 s past, the present, 6 s future).
    vehicles_per_scene : int
        Vehicles on the road at any time (leavers are replaced), 1 to 60.
    hard_brake_rate, lane_change_rate, sharp_turn_rate, near_miss_rate : float
        Per-vehicle probability of attempting each rare event; at most one per vehicle, so they
        must sum to at most 1.
    truck_fraction : float
        Probability that a vehicle is a truck instead of a car.
    """

    scene_seconds: float = 20.0
    vehicles_per_scene: int = 22
    hard_brake_rate: float = 0.08
    lane_change_rate: float = 0.08
    sharp_turn_rate: float = 0.07
    near_miss_rate: float = 0.35
    truck_fraction: float = 0.08

    def __post_init__(self) -> None:
        seconds = self.scene_seconds
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= 8.5):
            raise ValueError(f"scene_seconds must be a finite number >= 8.5, got {seconds!r}")
        if abs(seconds * 2 - round(seconds * 2)) > 1e-9:
            raise ValueError(f"scene_seconds must be a multiple of 0.5 s (2 Hz), got {seconds}")
        count = self.vehicles_per_scene
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 60:
            raise ValueError(f"vehicles_per_scene must be an int in [1, 60], got {count!r}")
        for name in ("hard_brake_rate", "lane_change_rate", "sharp_turn_rate", "near_miss_rate"):
            self._check_probability(name)
        self._check_probability("truck_fraction")
        if sum(self.event_rates().values()) > 1.0:
            raise ValueError(f"event rates must sum to at most 1, got {self.event_rates()}")

    def _check_probability(self, name: str) -> None:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
            raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")

    def event_rates(self) -> dict[str, float]:
        """Per-vehicle attempt probability of each rare behaviour, by behaviour name."""
        return {
            "hard_brake": self.hard_brake_rate,
            "lane_change": self.lane_change_rate,
            "sharp_turn": self.sharp_turn_rate,
            "near_miss": self.near_miss_rate,
        }

    @classmethod
    def from_kwargs(cls, **options: float) -> WorldOptions:
        """Options from keyword arguments, with a ValueError (not a TypeError) for unknown names."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown world options {unknown}; known: {sorted(known)}")
        return cls(**options)

    def as_dict(self) -> dict[str, float]:
        """The options as a JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class SimulatedAgent:
    """Ground truth of one vehicle in one scene, at the scene's 2 Hz samples where it is present.

    Attributes
    ----------
    agent_id : int
        Stable id, unique within the scene (order of creation).
    category : str
        nuScenes category name, ``"vehicle.car"`` or ``"vehicle.truck"``.
    size : tuple[float, float, float]
        Width, length, height (m), nuScenes' order.
    first_sample : int
        Index of the first scene sample where the agent is present; it is present at the
        ``n`` consecutive samples from there.
    timestamps : np.ndarray
        ``(n,)`` int64 sample times (µs).
    xy : np.ndarray
        ``(n, 2)`` box centre positions (m, world frame).
    yaw : np.ndarray
        ``(n,)`` headings (rad, counter-clockwise from +x), along the velocity.
    speed : np.ndarray
        ``(n,)`` speeds (m/s).
    lane_ids : tuple[str, ...]
        ``n`` ids of the lane the agent is assigned to (the source lane during a lane change).
    behaviour : str
        One of :data:`BEHAVIOURS`: the rare event the agent performs while observed, if any.
    event_window_us : tuple[int, int] or None
        Start and end of the event (µs, same clock as ``timestamps``); None if ordinary.
    """

    agent_id: int
    category: str
    size: tuple[float, float, float]
    first_sample: int
    timestamps: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    lane_ids: tuple[str, ...]
    behaviour: str
    event_window_us: tuple[int, int] | None


@dataclass(frozen=True)
class SimulatedScene:
    """One scene: its samples and every agent observed in it.

    Attributes
    ----------
    name : str
        nuScenes scene name, e.g. ``"scene-0061"``.
    location : str
        Map location.
    timestamps : np.ndarray
        ``(n_samples,)`` int64 sample times (µs), exactly 0.5 s apart.
    agents : tuple[SimulatedAgent, ...]
        Agents in creation order.
    ego_pose : tuple[float, float, float]
        x, y (m) and yaw (rad) of the recording vehicle, parked at a corner of the intersection.
    """

    name: str
    location: str
    timestamps: np.ndarray
    agents: tuple[SimulatedAgent, ...]
    ego_pose: tuple[float, float, float]

    def prediction_samples(self) -> list[tuple[int, int]]:
        """Pairs ``(agent index, sample index)`` with 2 s of past and 6 s of future, i.e. at
        least 4 earlier and 12 later annotations, ordered by sample then agent."""
        pairs = []
        for sample in range(len(self.timestamps)):
            for index, agent in enumerate(self.agents):
                local = sample - agent.first_sample
                if PAST_SAMPLES <= local < len(agent.timestamps) - FUTURE_SAMPLES:
                    pairs.append((index, sample))
        return pairs


@dataclass(frozen=True)
class SimulatedWorld:
    """A simulated world: the road network of each location and every mini scene.

    Attributes
    ----------
    seed : int
        Seed of ``numpy.random.default_rng`` that produced the world.
    options : WorldOptions
        Its parameters.
    networks : dict[str, RoadNetwork]
        Road network by location (the locations used by the scenes).
    scenes : tuple[SimulatedScene, ...]
        The mini_train scenes, then the mini_val scenes.
    """

    seed: int
    options: WorldOptions
    networks: dict[str, RoadNetwork]
    scenes: tuple[SimulatedScene, ...]


def sample_behaviour(agent: SimulatedAgent, sample: int) -> str:
    """The behaviour label of the prediction sample of ``agent`` at scene sample ``sample``: the
    agent's event if it overlaps the 6 s future ``[t, t + 6 s]``, else ``"ordinary"``."""
    if agent.event_window_us is None:
        return "ordinary"
    now = int(agent.timestamps[sample - agent.first_sample])
    start, end = agent.event_window_us
    horizon = now + FUTURE_SAMPLES * SAMPLE_PERIOD_US
    return agent.behaviour if start <= horizon and end >= now else "ordinary"


def _quintic(tau: float) -> tuple[float, float]:
    """Minimum-jerk profile and its derivative at ``tau`` in [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    value = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    slope = 30.0 * tau**2 * (1.0 - tau) ** 2
    return value, slope


class _Vehicle:
    """Mutable state of one simulated vehicle (internal)."""

    def __init__(self, rng: np.random.Generator, options: WorldOptions) -> None:
        self.agent_id = -1  # given when the vehicle enters the scene
        truck = rng.random() < options.truck_fraction
        self.category = "vehicle.truck" if truck else "vehicle.car"
        if truck:
            size = (rng.uniform(2.4, 2.6), rng.uniform(7.0, 9.0), rng.uniform(2.8, 3.4))
        else:
            size = (rng.uniform(1.75, 2.0), rng.uniform(4.2, 4.9), rng.uniform(1.45, 1.7))
        self.size = tuple(float(v) for v in size)
        self.length = self.size[1]
        self.v0 = float(rng.uniform(9.0, 12.0) if truck else rng.uniform(10.0, 14.0))
        self.a_max = float(rng.uniform(1.0, 1.4) if truck else rng.uniform(1.4, 2.0))
        self.b_comf = float(rng.uniform(1.8, 2.5))
        self.headway = float(rng.uniform(1.1, 1.6))
        self.s0 = float(rng.uniform(2.0, 2.5))
        rates = options.event_rates()
        draw, behaviour = rng.random(), "ordinary"
        for name, rate in rates.items():
            if draw < rate:
                behaviour = name
                break
            draw -= rate
        self.planned = behaviour
        self.route: list[str] = []
        self.k = 0
        self.s = 0.0
        self.v = 0.0
        self.trigger = 0.0
        self.deadline = 0.0
        self.turn_speed = 0.0
        self.stop_decision: bool | None = None
        # Lane change: (target lane, start s, manoeuvre length, lateral sign); then braking.
        self.change: tuple[str, float, float, float] | None = None
        self.brake: tuple[float, float] | None = None
        self.window: list[float] | None = None
        self.records: list[tuple[int, float, float, float, float, str]] = []

    @property
    def lane(self) -> str:
        return self.route[self.k]

    def lateral(self) -> tuple[float, float]:
        """Lateral offset (m) from the lane centre and its slope d(offset)/ds."""
        if self.change is None:
            return 0.0, 0.0
        _, start, length, sign = self.change
        value, slope = _quintic((self.s - start) / length)
        return sign * LANE_WIDTH * value, sign * LANE_WIDTH * slope / length


class _SceneSimulator:
    """Steps the vehicles of one scene (internal)."""

    def __init__(
        self, network: RoadNetwork, options: WorldOptions, rng: np.random.Generator
    ) -> None:
        self.net = network
        self.options = options
        self.rng = rng
        self.n_samples = round(options.scene_seconds * 2)
        self.scene_end = options.scene_seconds
        self.signal_offset = float(rng.uniform(0.0, 2 * (_GREEN + _ALL_RED)))
        self.incoming = [lane for lane in network.lanes if "-in-" in lane]
        self.arm_lanes = [lane for lane in network.lanes if not network.lanes[lane].is_connector]
        self.vehicles: list[_Vehicle] = []
        self.finished: list[_Vehicle] = []
        self.next_id = 0

    def route_from(self, lane_id: str, turn: bool) -> list[str]:
        """The route from ``lane_id`` to the map edge: straight on, or right at the intersection."""
        if "-out-" in lane_id:
            return [lane_id]
        arm, _, index = lane_id.split("-")
        connector = f"{arm}-right" if turn else f"{arm}-straight-{index}"
        return [lane_id, connector, self.net.lanes[connector].successors[0]]

    def new_vehicle(self, lane_id: str | None) -> _Vehicle:
        """A vehicle with an event plan; on ``lane_id``, or on a random lane if None."""
        vehicle = _Vehicle(self.rng, self.options)
        turn = vehicle.planned == "sharp_turn"
        if lane_id is None:
            pool = (
                [lane for lane in self.incoming if lane.endswith("-1")] if turn else self.arm_lanes
            )
            lane_id = pool[int(self.rng.integers(len(pool)))]
        elif turn:
            lane_id = lane_id[:-1] + "1"
        vehicle.route = self.route_from(lane_id, turn)
        vehicle.v = vehicle.v0 * float(self.rng.uniform(0.7, 1.0))
        # Events start late enough to lie in some prediction window and early enough to finish.
        # Cut-ins wait for an opportunity, so they look for one from the start.
        latest = 0.5 if vehicle.planned == "near_miss" else max(0.5, self.scene_end - 4.0)
        vehicle.trigger = float(self.rng.uniform(0.5, latest + 1e-9))
        vehicle.deadline = self.scene_end - 2.0
        vehicle.turn_speed = math.sqrt(float(self.rng.uniform(4.0, 5.5)) * (_HALF_BOX - 5.25))
        return vehicle

    def occupancy(self) -> dict[str, list[tuple[float, _Vehicle]]]:
        """Vehicles by lane, a lane-changing vehicle counting in both lanes."""
        lanes: dict[str, list[tuple[float, _Vehicle]]] = {}
        for vehicle in self.vehicles:
            lanes.setdefault(vehicle.lane, []).append((vehicle.s, vehicle))
            if vehicle.change is not None:
                lanes.setdefault(vehicle.change[0], []).append((vehicle.s, vehicle))
        return lanes

    def leader(
        self, vehicle: _Vehicle, lanes: dict[str, list[tuple[float, _Vehicle]]], first: str
    ) -> tuple[float, float]:
        """Bumper gap (m) to and speed (m/s) of the nearest vehicle ahead along the route,
        starting on lane ``first`` (the current lane or a lane-change target); inf if none."""
        route = [first, *vehicle.route[vehicle.k + 1 :]]
        offset = -vehicle.s
        best = (math.inf, 0.0)
        for position, lane_id in enumerate(route):
            candidates = list(lanes.get(lane_id, []))
            lane = self.net.lanes[lane_id]
            if lane.is_connector and position > 0:
                # Connectors leaving the same lane overlap at first: a turner just entering its
                # arc is still in front of a vehicle going straight, and vice versa.
                for sibling in self.net.lanes[route[position - 1]].successors:
                    if sibling != lane_id:
                        candidates += [c for c in lanes.get(sibling, []) if c[0] < _SIBLING_OVERLAP]
            for s, other in candidates:
                if other is vehicle or (position == 0 and s <= vehicle.s):
                    continue
                gap = offset + s - (vehicle.length + other.length) / 2.0
                if gap < best[0]:
                    best = (gap, other.v)
            if best[0] < math.inf:
                return best
            offset += lane.length
            if offset > _LOOKAHEAD:
                break
        return best

    def follower_gap(
        self, vehicle: _Vehicle, lanes: dict[str, list[tuple[float, _Vehicle]]], target: str
    ) -> tuple[float, _Vehicle | None]:
        """Bumper gap (m) to and the nearest vehicle behind on the parallel lane ``target``,
        including the lanes that feed it (a vehicle about to leave the intersection)."""
        best: tuple[float, _Vehicle | None] = (math.inf, None)
        feeding = [(target, 0.0)]
        feeding += [(p, self.net.lanes[p].length) for p in self.net.lanes[target].predecessors]
        for lane_id, back in feeding:
            for s, other in lanes.get(lane_id, []):
                behind = vehicle.s + back - s
                if other is not vehicle and behind >= 0.0:
                    gap = behind - (vehicle.length + other.length) / 2.0
                    if gap < best[0]:
                        best = (gap, other)
        return best

    def green(self, lane_id: str, t: float) -> bool:
        phase = (t + self.signal_offset) % (2 * (_GREEN + _ALL_RED))
        group = self.net.signal_group[lane_id]
        start = group * (_GREEN + _ALL_RED)
        return start <= phase < start + _GREEN

    def idm(self, vehicle: _Vehicle, gap: float, lead_speed: float) -> float:
        """IDM acceleration (m/s²) for a bumper gap (m) to a leader at ``lead_speed`` (m/s)."""
        v = vehicle.v
        free = 1.0 - (v / vehicle.v0) ** 4
        if not math.isfinite(gap):
            return vehicle.a_max * free
        dynamic = v * vehicle.headway + v * (v - lead_speed) / (
            2.0 * math.sqrt(vehicle.a_max * vehicle.b_comf)
        )
        desired = vehicle.s0 + max(0.0, dynamic)
        return vehicle.a_max * (free - (desired / max(gap, 0.1)) ** 2)

    def try_lane_change(
        self, vehicle: _Vehicle, lanes: dict[str, list[tuple[float, _Vehicle]]], t: float
    ) -> None:
        """Start the planned abrupt lane change or cut-in if the situation allows it."""
        lane = self.net.lanes[vehicle.lane]
        if lane.is_connector or vehicle.v < 4.0:
            return
        cut_in = vehicle.planned == "near_miss"
        duration = float(self.rng.uniform(0.9, 1.5) if cut_in else self.rng.uniform(1.2, 2.0))
        manoeuvre = vehicle.v * duration
        if lane.length - vehicle.s < manoeuvre + 15.0:
            return
        target = self.net.neighbours[vehicle.lane]
        ahead, _ = self.leader(vehicle, lanes, target)
        own_ahead, _ = self.leader(vehicle, lanes, vehicle.lane)
        behind, follower = self.follower_gap(vehicle, lanes, target)
        if ahead < max(10.0, vehicle.v) or own_ahead < 8.0:
            return
        if cut_in:
            # Only a cut-in close in front of a vehicle at least as fast makes a near miss.
            if follower is None or follower.v < vehicle.v - 1.0:
                return
            if not 3.0 <= behind <= min(15.0, 1.2 * follower.v):
                return
        elif follower is not None and behind < max(8.0, follower.v):
            return
        # The sign of the lateral move: towards the target lane's side of the current lane.
        here, heading = lane.pose_at(vehicle.s)
        there, _ = self.net.lanes[target].pose_at(vehicle.s)
        normal = np.array([-math.sin(heading[0]), math.cos(heading[0])])
        sign = float(np.sign(normal @ (there[0] - here[0])))
        vehicle.change = (target, vehicle.s, manoeuvre, sign)
        vehicle.window = [t, t + duration]

    def step(self, t: float) -> None:
        """Advance every vehicle from time ``t`` by one step."""
        lanes = self.occupancy()
        active = 0.0 <= t < self.scene_end
        accelerations = []
        for vehicle in self.vehicles:
            gap, lead_speed = self.leader(vehicle, lanes, vehicle.lane)
            if vehicle.change is not None:
                other_gap, other_speed = self.leader(vehicle, lanes, vehicle.change[0])
                if other_gap < gap:
                    gap, lead_speed = other_gap, other_speed
            lane = self.net.lanes[vehicle.lane]
            if vehicle.lane in self.net.signal_group:
                if self.green(vehicle.lane, t):
                    vehicle.stop_decision = None
                else:
                    to_line = lane.length - vehicle.s - vehicle.length / 2.0
                    if vehicle.stop_decision is None:
                        vehicle.stop_decision = to_line > vehicle.v**2 / (2.0 * _STOP_DECEL)
                    if vehicle.stop_decision and to_line < gap:
                        gap, lead_speed = max(to_line, 0.0), 0.0
            a = self.idm(vehicle, gap, lead_speed)
            a = self.apply_events(vehicle, lanes, lane, a, t, active)
            accelerations.append(min(max(a, -_MAX_DECEL), vehicle.a_max))
        for vehicle, a in zip(self.vehicles, accelerations, strict=True):
            v_new = max(0.0, vehicle.v + a * _STEP)
            vehicle.s += 0.5 * (vehicle.v + v_new) * _STEP
            vehicle.v = v_new
            if vehicle.change is not None and vehicle.s >= vehicle.change[1] + vehicle.change[2]:
                # Lane changes happen on arm lanes only, so the new route starts on the target.
                vehicle.route = self.route_from(vehicle.change[0], turn=False)
                vehicle.k = 0
                vehicle.change = None
                if vehicle.planned == "near_miss":
                    brake = float(self.rng.uniform(1.0, 1.5))
                    vehicle.brake = (t + _STEP + brake, float(self.rng.uniform(3.0, 5.0)))
                    vehicle.window = [vehicle.window[0], t + _STEP + brake]
            while (
                vehicle.k < len(vehicle.route) and vehicle.s > self.net.lanes[vehicle.lane].length
            ):
                vehicle.s -= self.net.lanes[vehicle.lane].length
                vehicle.k += 1
        leaving = [v for v in self.vehicles if v.k >= len(v.route)]
        for vehicle in leaving:
            self.vehicles.remove(vehicle)
            self.finished.append(vehicle)

    def apply_events(
        self,
        vehicle: _Vehicle,
        lanes: dict[str, list[tuple[float, _Vehicle]]],
        lane: Lane,
        a: float,
        t: float,
        active: bool,
    ) -> float:
        """The acceleration after the vehicle's planned event, starting the event when due."""
        planned = vehicle.planned
        due = active and vehicle.window is None and vehicle.trigger <= t <= vehicle.deadline
        if planned == "hard_brake" and due and vehicle.v > 6.0:
            duration = float(self.rng.uniform(1.0, 2.0))
            vehicle.brake = (t + duration, float(self.rng.uniform(4.5, 7.0)))
            vehicle.window = [t, t + duration]
        elif planned in ("lane_change", "near_miss") and due:
            self.try_lane_change(vehicle, lanes, t)
        elif planned == "sharp_turn":
            a = self.turn_limit(vehicle, lane, a, t)
        if vehicle.brake is not None:
            end, decel = vehicle.brake
            if t >= end or vehicle.v <= 0.0:
                vehicle.brake = None
                if vehicle.window is not None and vehicle.v <= 0.0 and t < vehicle.window[1]:
                    vehicle.window[1] = t
            else:
                a = min(a, -decel)
        return a

    def turn_limit(self, vehicle: _Vehicle, lane: Lane, a: float, t: float) -> float:
        """Slow a turner down to its (high) turning speed and record when it turns."""
        if lane.is_connector:
            if vehicle.window is None:
                vehicle.window = [t, t]
            else:
                vehicle.window[1] = t
            return min(a, (vehicle.turn_speed - vehicle.v) / _STEP)
        if vehicle.k == 0 and vehicle.v > vehicle.turn_speed:
            distance = max(lane.length - vehicle.s, 0.5)
            needed = (vehicle.turn_speed**2 - vehicle.v**2) / (2.0 * distance)
            if needed < -1.0:
                return min(a, needed)
        return a

    def spawn(self, pending: int) -> int:
        """Enter up to ``pending`` new vehicles at the start of free incoming lanes; returns how
        many are still waiting for room."""
        lanes = self.occupancy()
        for lane_id in self.rng.permutation(self.incoming)[:pending]:
            vehicle = self.new_vehicle(str(lane_id))
            occupied = [s for s, _ in lanes.get(vehicle.lane, [])]
            if not occupied or min(occupied) > 20.0:
                vehicle.s = 5.0
                self.admit(vehicle)
                lanes.setdefault(vehicle.lane, []).append((vehicle.s, vehicle))
                pending -= 1
        return pending

    def admit(self, vehicle: _Vehicle) -> None:
        vehicle.agent_id = self.next_id
        self.next_id += 1
        self.vehicles.append(vehicle)

    def place_initial(self) -> None:
        """Place the initial vehicles on the arm lanes, at least 15 m apart per lane."""
        taken: dict[str, list[float]] = {}
        for _ in range(self.options.vehicles_per_scene):
            vehicle = self.new_vehicle(None)
            length = self.net.lanes[vehicle.lane].length
            for _attempt in range(50):
                s = float(self.rng.uniform(5.0, length - 5.0))
                if all(abs(s - other) > 15.0 for other in taken.get(vehicle.lane, [])):
                    break
            else:
                continue
            taken.setdefault(vehicle.lane, []).append(s)
            vehicle.s = s
            self.admit(vehicle)

    def record(self, sample: int) -> None:
        for vehicle in self.vehicles:
            lane = self.net.lanes[vehicle.lane]
            xy, yaw = lane.pose_at(vehicle.s)
            offset, slope = vehicle.lateral()
            heading = float(yaw[0])
            normal = np.array([-math.sin(heading), math.cos(heading)])
            point = xy[0] + offset * normal
            heading = math.remainder(heading + math.atan(slope), 2 * math.pi)
            vehicle.records.append(
                (sample, float(point[0]), float(point[1]), heading, vehicle.v, vehicle.lane)
            )

    def run(self) -> list[_Vehicle]:
        self.place_initial()
        pending = 0
        total = _WARMUP_STEPS + self.n_samples * _STEPS_PER_SAMPLE
        for step in range(total):
            t = (step - _WARMUP_STEPS) * _STEP
            if step >= _WARMUP_STEPS and (step - _WARMUP_STEPS) % _STEPS_PER_SAMPLE == 0:
                self.record((step - _WARMUP_STEPS) // _STEPS_PER_SAMPLE)
            before = len(self.vehicles)
            self.step(t)
            pending += before - len(self.vehicles)
            if pending:
                pending = self.spawn(pending)
        return sorted(self.finished + self.vehicles, key=lambda v: v.agent_id)


def _to_agent(vehicle: _Vehicle, timestamps: np.ndarray) -> SimulatedAgent:
    """The observed ground truth of a simulated vehicle."""
    records = vehicle.records
    first = records[0][0]
    window = vehicle.window
    # An event counts only if the vehicle is observed during it, at one sample at least.
    seen = window is not None and any(
        window[0] - 1e-9 <= r[0] * 0.5 <= window[1] + 1e-9 for r in records
    )
    base = int(timestamps[0])
    return SimulatedAgent(
        agent_id=vehicle.agent_id,
        category=vehicle.category,
        size=vehicle.size,
        first_sample=first,
        timestamps=timestamps[first : first + len(records)].copy(),
        xy=np.array([[r[1], r[2]] for r in records]),
        yaw=np.array([r[3] for r in records]),
        speed=np.array([r[4] for r in records]),
        lane_ids=tuple(r[5] for r in records),
        behaviour=vehicle.planned if seen else "ordinary",
        event_window_us=(base + round(window[0] * 1e6), base + round(window[1] * 1e6))
        if seen
        else None,
    )


def simulate_scene(
    name: str, network: RoadNetwork, options: WorldOptions, rng: np.random.Generator, index: int
) -> SimulatedScene:
    """Simulate the scene ``name`` on ``network``.

    Parameters
    ----------
    name : str
        Scene name.
    network : RoadNetwork
        Road layout of the scene's location.
    options : WorldOptions
        World parameters.
    rng : np.random.Generator
        The world's generator, advanced by the draws of this scene.
    index : int
        Position of the scene in the world, which places it on the common clock.

    Returns
    -------
    SimulatedScene
        With every vehicle observed at one sample at least.
    """
    simulator = _SceneSimulator(network, options, rng)
    vehicles = simulator.run()
    n_samples = simulator.n_samples
    # Scenes a day apart on one clock, like separate nuScenes logs.
    timestamps = (
        _BASE_TIMESTAMP_US
        + index * 86_400_000_000
        + SAMPLE_PERIOD_US * np.arange(n_samples, dtype=np.int64)
    )
    agents = tuple(_to_agent(v, timestamps) for v in vehicles if v.records)
    arm_dir = network.lanes["arm0-out-0"].start_yaw
    corner = np.array(network.centre) + (_HALF_BOX + 5.0) * np.array(
        [math.cos(arm_dir), math.sin(arm_dir)]
    )
    ego = corner - (2.0 * LANE_WIDTH + 2.5) * np.array([-math.sin(arm_dir), math.cos(arm_dir)])
    return SimulatedScene(
        name=name,
        location=network.location,
        timestamps=timestamps,
        agents=agents,
        ego_pose=(float(ego[0]), float(ego[1]), float(arm_dir)),
    )


def simulate_world(
    seed: int = 0, options: WorldOptions | None = None, *, progress: bool = False
) -> SimulatedWorld:
    """Simulate the ten nuScenes mini scenes (mini_train then mini_val).

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``; the world is a pure function of it and ``options``.
    options : WorldOptions, optional
        Parameters; the defaults give about 3,500 mini_train and 900 mini_val prediction
        samples.
    progress : bool
        Show a tqdm bar over the scenes.

    Returns
    -------
    SimulatedWorld
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    options = WorldOptions() if options is None else options
    rng = np.random.default_rng(int(seed))
    names = MINI_TRAIN + MINI_VAL
    networks = {loc: build_network(loc) for loc in dict.fromkeys(MINI_SCENES[n] for n in names)}
    scenes = []
    iterator = enumerate(names)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=len(names), desc="simulating scenes", unit="scene")
    for index, name in iterator:
        scenes.append(simulate_scene(name, networks[MINI_SCENES[name]], options, rng, index))
    return SimulatedWorld(seed=int(seed), options=options, networks=networks, scenes=tuple(scenes))
