"""One scene's simulation: vehicles following their lanes with the IDM, the signals, and the
rare events (hard braking, lane changes, sharp turns, near misses)."""

from __future__ import annotations

import math

import numpy as np

from .roads import HALF_BOX, LANE_WIDTH, SIBLING_OVERLAP, Lane, RoadNetwork
from .scenes import WorldOptions

_STEP = 0.1  # s
_STEPS_PER_SAMPLE = 5
_WARMUP_STEPS = 100
_GREEN, _ALL_RED = 18.0, 6.0  # s per signal phase
_MAX_DECEL = 9.0  # m/s², tyre limit that caps the IDM
_STOP_DECEL = 4.0  # m/s², the most a driver accepts to stop at a light turning red
_LOOKAHEAD = 120.0  # m
BASE_TIMESTAMP_US = 1_533_000_000_000_000


def _quintic(tau: float) -> tuple[float, float]:
    """Minimum-jerk profile and its derivative at ``tau`` in [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    value = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    slope = 30.0 * tau**2 * (1.0 - tau) ** 2
    return value, slope


class Vehicle:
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


class SceneSimulator:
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
        self.vehicles: list[Vehicle] = []
        self.finished: list[Vehicle] = []
        self.next_id = 0

    def route_from(self, lane_id: str, turn: bool) -> list[str]:
        """The route from ``lane_id`` to the map edge: straight on, or right at the intersection."""
        if "-out-" in lane_id:
            return [lane_id]
        arm, _, index = lane_id.split("-")
        connector = f"{arm}-right" if turn else f"{arm}-straight-{index}"
        return [lane_id, connector, self.net.lanes[connector].successors[0]]

    def new_vehicle(self, lane_id: str | None) -> Vehicle:
        """A vehicle with an event plan; on ``lane_id``, or on a random lane if None."""
        vehicle = Vehicle(self.rng, self.options)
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
        vehicle.turn_speed = math.sqrt(float(self.rng.uniform(4.0, 5.5)) * (HALF_BOX - 5.25))
        return vehicle

    def occupancy(self) -> dict[str, list[tuple[float, Vehicle]]]:
        """Vehicles by lane, a lane-changing vehicle counting in both lanes."""
        lanes: dict[str, list[tuple[float, Vehicle]]] = {}
        for vehicle in self.vehicles:
            lanes.setdefault(vehicle.lane, []).append((vehicle.s, vehicle))
            if vehicle.change is not None:
                lanes.setdefault(vehicle.change[0], []).append((vehicle.s, vehicle))
        return lanes

    def leader(
        self, vehicle: Vehicle, lanes: dict[str, list[tuple[float, Vehicle]]], first: str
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
                        candidates += [c for c in lanes.get(sibling, []) if c[0] < SIBLING_OVERLAP]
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
        self, vehicle: Vehicle, lanes: dict[str, list[tuple[float, Vehicle]]], target: str
    ) -> tuple[float, Vehicle | None]:
        """Bumper gap (m) to and the nearest vehicle behind on the parallel lane ``target``,
        including the lanes that feed it (a vehicle about to leave the intersection)."""
        best: tuple[float, Vehicle | None] = (math.inf, None)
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

    def idm(self, vehicle: Vehicle, gap: float, lead_speed: float) -> float:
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
        self, vehicle: Vehicle, lanes: dict[str, list[tuple[float, Vehicle]]], t: float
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
        vehicle: Vehicle,
        lanes: dict[str, list[tuple[float, Vehicle]]],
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

    def turn_limit(self, vehicle: Vehicle, lane: Lane, a: float, t: float) -> float:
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

    def admit(self, vehicle: Vehicle) -> None:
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

    def run(self) -> list[Vehicle]:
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
