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

from .roads import LANE_WIDTH, LOCATIONS, Lane, RoadNetwork, build_network
from .scenes import (
    BEHAVIOURS,
    FUTURE_SAMPLES,
    MINI_SCENES,
    MINI_TRAIN,
    MINI_VAL,
    PAST_SAMPLES,
    SAMPLE_PERIOD_US,
    SimulatedAgent,
    SimulatedScene,
    SimulatedWorld,
    WorldOptions,
    sample_behaviour,
)
from .simulate import simulate_scene, simulate_world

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
