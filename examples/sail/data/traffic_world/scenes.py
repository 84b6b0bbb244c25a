"""What a simulation gives: the options of a world, its scenes and agents, and the rare
behaviour of each agent at each sample (`sample_behaviour`)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from .roads import RoadNetwork

SAMPLE_PERIOD_US = 500_000
PAST_SAMPLES, FUTURE_SAMPLES = 4, 12
BEHAVIOURS = ("ordinary", "hard_brake", "lane_change", "sharp_turn", "near_miss")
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
