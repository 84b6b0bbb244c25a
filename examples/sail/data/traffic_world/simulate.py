"""`simulate_scene` and `simulate_world`: a scene or a whole world from its seed."""

from __future__ import annotations

import math

import numpy as np

from .roads import HALF_BOX, LANE_WIDTH, RoadNetwork, build_network
from .scenes import (
    MINI_SCENES,
    MINI_TRAIN,
    MINI_VAL,
    SAMPLE_PERIOD_US,
    SimulatedAgent,
    SimulatedScene,
    SimulatedWorld,
    WorldOptions,
)
from .vehicles import BASE_TIMESTAMP_US, SceneSimulator, Vehicle


def _to_agent(vehicle: Vehicle, timestamps: np.ndarray) -> SimulatedAgent:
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
    simulator = SceneSimulator(network, options, rng)
    vehicles = simulator.run()
    n_samples = simulator.n_samples
    # Scenes a day apart on one clock, like separate nuScenes logs.
    timestamps = (
        BASE_TIMESTAMP_US
        + index * 86_400_000_000
        + SAMPLE_PERIOD_US * np.arange(n_samples, dtype=np.int64)
    )
    agents = tuple(_to_agent(v, timestamps) for v in vehicles if v.records)
    arm_dir = network.lanes["arm0-out-0"].start_yaw
    corner = np.array(network.centre) + (HALF_BOX + 5.0) * np.array(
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
