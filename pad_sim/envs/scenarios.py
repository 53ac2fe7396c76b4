"""Scenario families on highway-env's own road networks and drivers, deterministic from a seed.

Each family reproduces the ``_make_road`` / ``_make_vehicles`` logic of the matching highway-env
env (``HighwayEnv``, ``MergeEnv``, ``RoundaboutEnv``, ``IntersectionEnv``) with PAD's knobs
(density, vehicle count, driver mix) and PAD's ego (:class:`EgoVehicle`). All randomness comes
from the one ``np.random.Generator`` passed to :func:`build` (it becomes ``road.np_random``);
nothing reads global random state.

Driver isolation: highway-env's intersection env sets ``DISTANCE_WANTED`` etc. on the driver
CLASS, which leaks into every later env of the process. Here each family gets its own driver
subclasses (created once, :func:`family_drivers`) carrying the family's parameters, so families
never affect each other and highway-env's classes are never modified.

World frame here is highway-env's (y right); :mod:`pad_sim.envs.bridge` converts.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, SineLane, StraightLane
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import AggressiveVehicle, DefensiveVehicle, IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from pad_sim.envs.config import EnvConfig
from pad_sim.envs.expert_driver import YieldingIDMVehicle
from pad_sim.envs.road import PadRegulatedRoad, PadRoad

DRIVER_NAMES = ("idm", "aggressive", "defensive")
_DRIVER_BASES = {
    "idm": IDMVehicle,
    "aggressive": AggressiveVehicle,
    "defensive": DefensiveVehicle,
    "expert": YieldingIDMVehicle,
}
FAMILY_DRIVER_ATTRS: dict[str, dict[str, float]] = {
    # IntersectionEnv._make_vehicles: "Low jam distance" and stronger comfort limits.
    "intersection": {"DISTANCE_WANTED": 7.0, "COMFORT_ACC_MAX": 6.0, "COMFORT_ACC_MIN": -3.0},
}
"""Class attributes highway-env sets globally for a family; PAD sets them on subclasses."""


class EgoVehicle(ControlledVehicle):
    """The ego: highway-env's kinematic bicycle driven by low-level commands.

    ``act({"acceleration": a [m/s^2], "steering": delta [rad]})`` stores the command (the
    tracker computes it); ``act(None)`` (what ``Road.act`` calls) keeps it. A
    ``ControlledVehicle`` so that highway-env drivers and the intersection regulation treat it
    like any other car (lane, route, target lane). It takes no part in highway-env's collision
    physics (PAD detects collisions itself, :mod:`pad_sim.envs.events`), so its motion is a pure
    function of its commands, which makes log replay exact.
    """

    def __init__(self, road: Road, position, heading: float = 0.0, speed: float = 0.0,
                 route: list | None = None) -> None:
        super().__init__(road, position, heading, speed, route=route)
        self.collidable = False
        self.check_collisions = False
        self.solid = False
        self.expert_memory = None  # the expert driver's decision state between plans

    def act(self, action: dict | None = None) -> None:
        if action is not None:
            self.action = {"steering": float(action["steering"]),
                           "acceleration": float(action["acceleration"])}

    def on_state_update(self) -> None:
        super().on_state_update()
        if self.road is not None:
            self.target_lane_index = self.lane_index


@functools.cache
def family_drivers(family: str) -> dict[str, type]:
    """Driver classes of ``family``: subclasses of highway-env's, one set per family, cached."""
    attrs = FAMILY_DRIVER_ATTRS.get(family, {})
    out = {"expert": YieldingIDMVehicle}  # its IDM parameters are its own (see expert_driver)
    for name, base in _DRIVER_BASES.items():
        if name == "expert":
            continue
        cls_name = f"{family.title()}{base.__name__}"
        cls = type(cls_name, (base,), dict(attrs, __module__=__name__, __qualname__=cls_name))
        globals()[cls_name] = cls  # picklable by name
        out[name] = cls
    return out


@dataclass
class Scenario:
    """A built episode: the highway-env road (vehicles included), the ego and its route."""

    family: str
    road: Road
    ego: EgoVehicle
    route: list[LaneIndex]
    """Ego route: concrete lane indices, in driving order."""
    route_end_m: float
    """Arc length along the route's centre line at which the route is complete [m]."""
    drivers: dict[str, type]
    cfg: EnvConfig
    spawned: int = field(default=0)

    def on_plan_step(self) -> None:
        """Traffic bookkeeping highway-env does once per policy step (intersection only)."""
        if self.family == "intersection":
            _clear_intersection(self)
            _spawn_intersection(self, spawn_probability=self.cfg.spawn_probability)


def build(cfg: EnvConfig, rng: np.random.Generator, with_traffic: bool = True) -> Scenario:
    """Build ``cfg.scenario``'s road, ego and (``with_traffic``) other vehicles from ``rng``."""
    builder = {"highway": _highway, "merge": _merge, "roundabout": _roundabout,
               "intersection": _intersection}[cfg.scenario]
    return builder(cfg, rng, with_traffic)


def _pick_driver(sc: Scenario) -> type:
    w = np.asarray(sc.cfg.drivers.weights)
    return sc.drivers[DRIVER_NAMES[int(sc.road.np_random.choice(3, p=w))]]


def resolve_route(network: RoadNetwork, route: list) -> list[LaneIndex]:
    """Concrete lanes for a highway-env route (``None`` lane ids -> the lane that continues the
    previous one, as ``RoadNetwork.next_lane_given_next_road`` picks it)."""
    out: list[LaneIndex] = []
    for _from, _to, _id in route:
        if _id is None:
            lanes = network.graph[_from][_to]
            if len(lanes) == 1 or not out:
                _id = 0
            else:
                prev = network.get_lane(out[-1])
                end = prev.position(prev.length, 0)
                if len(network.graph[out[-1][0]][out[-1][1]]) == len(lanes):
                    _id = out[-1][2]
                else:
                    _id = int(np.argmin([lane.distance(end) for lane in lanes]))
        out.append((_from, _to, int(_id)))
    return out


def route_length(network: RoadNetwork, route: list[LaneIndex]) -> float:
    return float(sum(network.get_lane(i).length for i in route))


# --- highway -----------------------------------------------------------------------------------
@functools.cache
def _highway_network(lanes_count: int, length_m: float) -> RoadNetwork:
    return RoadNetwork.straight_road_network(lanes_count, length=length_m, speed_limit=30)


def _highway(cfg: EnvConfig, rng: np.random.Generator, with_traffic: bool) -> Scenario:
    road = PadRoad(network=_highway_network(cfg.lanes_count, cfg.road_length_m), np_random=rng)
    ref = Vehicle.create_random(road, speed=cfg.ego_speed_mps, lane_id=None, spacing=2)
    ego = EgoVehicle(road, ref.position, ref.heading, ref.speed)
    ego.route = [ego.lane_index]
    road.vehicles.append(ego)
    sc = Scenario("highway", road, ego, list(ego.route), 0.0, family_drivers("highway"), cfg)
    sc.route_end_m = cfg.route_end_m or cfg.road_length_m - 100.0
    if with_traffic:
        for _ in range(cfg.vehicles_count):
            v = _pick_driver(sc).create_random(road, spacing=1 / cfg.density)
            v.randomize_behavior()
            road.vehicles.append(v)
    return sc


# --- merge -------------------------------------------------------------------------------------
MERGE_END_X_M = 370.0
"""MergeEnv terminates once the ego passes x = 370 m."""


@functools.cache
def _merge_network() -> RoadNetwork:
    """Built once per process; networks are static (vehicles never modify them)."""
    net = RoadNetwork()
    ends = [150, 80, 80, 150]  # Before, converging, merge, after
    c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
    y = [0, StraightLane.DEFAULT_WIDTH]
    line_type = [[c, s], [n, c]]
    line_type_merge = [[c, s], [n, s]]
    for i in range(2):
        net.add_lane("a", "b", StraightLane([0, y[i]], [sum(ends[:2]), y[i]],
                                            line_types=line_type[i]))
        net.add_lane("b", "c", StraightLane([sum(ends[:2]), y[i]], [sum(ends[:3]), y[i]],
                                            line_types=line_type_merge[i]))
        net.add_lane("c", "d", StraightLane([sum(ends[:3]), y[i]], [sum(ends), y[i]],
                                            line_types=line_type[i]))
    amplitude = 3.25
    ljk = StraightLane([0, 6.5 + 4 + 4], [ends[0], 6.5 + 4 + 4], line_types=[c, c],
                       forbidden=True)
    lkb = SineLane(ljk.position(ends[0], -amplitude), ljk.position(sum(ends[:2]), -amplitude),
                   amplitude, 2 * np.pi / (2 * ends[1]), np.pi / 2, line_types=[c, c],
                   forbidden=True)
    lbc = StraightLane(lkb.position(ends[1], 0), lkb.position(ends[1], 0) + [ends[2], 0],
                       line_types=[n, c], forbidden=True)
    net.add_lane("j", "k", ljk)
    net.add_lane("k", "b", lkb)
    net.add_lane("b", "c", lbc)
    return net


def _merge(cfg: EnvConfig, rng: np.random.Generator, with_traffic: bool) -> Scenario:
    # The obstacle highway-env puts at the end of the ramp is left out: the ramp's end is the
    # end of the drivable area, which PAD's off-road event covers.
    road = PadRoad(network=_merge_network(), np_random=rng)
    ego_lane = ("a", "b", 1)
    ego = EgoVehicle(road, road.network.get_lane(ego_lane).position(30.0, 0.0),
                     speed=cfg.ego_speed_mps)
    ego.route = [ego_lane, ("b", "c", 1), ("c", "d", 1)]
    road.vehicles.append(ego)
    sc = Scenario("merge", road, ego, list(ego.route), cfg.route_end_m or MERGE_END_X_M,
                  family_drivers("merge"), cfg)
    if not with_traffic:
        return sc
    placed = 0
    for position, speed in [(90.0, 29.0), (70.0, 31.0), (5.0, 31.5)]:
        if placed >= max(cfg.vehicles_count - 1, 0):
            break
        lane = road.network.get_lane(("a", "b", int(rng.integers(2))))
        position = lane.position(position + rng.uniform(-5.0, 5.0), 0.0)
        speed += rng.uniform(-1.0, 1.0)
        road.vehicles.append(_pick_driver(sc)(road, position, speed=speed))
        placed += 1
    if cfg.vehicles_count >= 1:
        merging = _pick_driver(sc)(road, road.network.get_lane(("j", "k", 0)).position(110.0, 0.0),
                                   speed=20.0)
        merging.target_speed = 30.0
        road.vehicles.append(merging)
    extra = cfg.vehicles_count - placed - 1
    for _ in range(100):  # extras: more highway / ramp traffic, 15 m apart, 40 m from the ego
        if extra <= 0:
            break
        lane_index = [("a", "b", 0), ("a", "b", 1), ("j", "k", 0)][int(rng.integers(3))]
        lane = road.network.get_lane(lane_index)
        pos = lane.position(float(rng.uniform(0.0, 140.0)), 0.0)
        if np.linalg.norm(pos - ego.position) > 40.0 and all(
                np.linalg.norm(v.position - pos) > 15.0 for v in road.vehicles):
            v = _pick_driver(sc)(road, pos, lane.heading_at(0.0), speed=float(rng.uniform(22, 30)))
            v.randomize_behavior()
            road.vehicles.append(v)
            extra -= 1
    return sc


# --- roundabout --------------------------------------------------------------------------------
@functools.cache
def _roundabout_network() -> RoadNetwork:
    """Built once per process; networks are static (vehicles never modify them)."""
    center = [0, 0]  # [m]
    radius = 20  # [m]
    alpha = 24  # [deg]
    net = RoadNetwork()
    radii = [radius, radius + 4]
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    line = [[c, s], [n, c]]
    arcs = [("se", "ex", 90 - alpha, alpha), ("ex", "ee", alpha, -alpha),
            ("ee", "nx", -alpha, -90 + alpha), ("nx", "ne", -90 + alpha, -90 - alpha),
            ("ne", "wx", -90 - alpha, -180 + alpha), ("wx", "we", -180 + alpha, -180 - alpha),
            ("we", "sx", 180 - alpha, 90 + alpha), ("sx", "se", 90 + alpha, 90 - alpha)]
    for lane in [0, 1]:
        for a, b, p0, p1 in arcs:
            net.add_lane(a, b, CircularLane(center, radii[lane], np.deg2rad(p0), np.deg2rad(p1),
                                            clockwise=False, line_types=line[lane]))
    access = 170  # [m]
    dev = 85  # [m]
    a = 5  # [m]
    delta_st = 0.2 * dev  # [m]
    delta_en = dev - delta_st
    w = 2 * np.pi / dev
    net.add_lane("ser", "ses", StraightLane([2, access], [2, dev / 2], line_types=(s, c)))
    net.add_lane("ses", "se", SineLane([2 + a, dev / 2], [2 + a, dev / 2 - delta_st], a, w,
                                       -np.pi / 2, line_types=(c, c)))
    net.add_lane("sx", "sxs", SineLane([-2 - a, -dev / 2 + delta_en], [-2 - a, dev / 2], a, w,
                                       -np.pi / 2 + w * delta_en, line_types=(c, c)))
    net.add_lane("sxs", "sxr", StraightLane([-2, dev / 2], [-2, access], line_types=(n, c)))
    net.add_lane("eer", "ees", StraightLane([access, -2], [dev / 2, -2], line_types=(s, c)))
    net.add_lane("ees", "ee", SineLane([dev / 2, -2 - a], [dev / 2 - delta_st, -2 - a], a, w,
                                       -np.pi / 2, line_types=(c, c)))
    net.add_lane("ex", "exs", SineLane([-dev / 2 + delta_en, 2 + a], [dev / 2, 2 + a], a, w,
                                       -np.pi / 2 + w * delta_en, line_types=(c, c)))
    net.add_lane("exs", "exr", StraightLane([dev / 2, 2], [access, 2], line_types=(n, c)))
    net.add_lane("ner", "nes", StraightLane([-2, -access], [-2, -dev / 2], line_types=(s, c)))
    net.add_lane("nes", "ne", SineLane([-2 - a, -dev / 2], [-2 - a, -dev / 2 + delta_st], a, w,
                                       -np.pi / 2, line_types=(c, c)))
    net.add_lane("nx", "nxs", SineLane([2 + a, dev / 2 - delta_en], [2 + a, -dev / 2], a, w,
                                       -np.pi / 2 + w * delta_en, line_types=(c, c)))
    net.add_lane("nxs", "nxr", StraightLane([2, -dev / 2], [2, -access], line_types=(n, c)))
    net.add_lane("wer", "wes", StraightLane([-access, 2], [-dev / 2, 2], line_types=(s, c)))
    net.add_lane("wes", "we", SineLane([-dev / 2, 2 + a], [-dev / 2 + delta_st, 2 + a], a, w,
                                       -np.pi / 2, line_types=(c, c)))
    net.add_lane("wx", "wxs", SineLane([dev / 2 - delta_en, -2 - a], [-dev / 2, -2 - a], a, w,
                                       -np.pi / 2 + w * delta_en, line_types=(c, c)))
    net.add_lane("wxs", "wxr", StraightLane([-dev / 2, -2], [-access, -2], line_types=(n, c)))
    return net


def _roundabout(cfg: EnvConfig, rng: np.random.Generator, with_traffic: bool) -> Scenario:
    road = PadRoad(network=_roundabout_network(), np_random=rng)
    position_deviation = 2.0
    speed_deviation = 2.0
    ego_lane = road.network.get_lane(("ser", "ses", 0))
    ego = EgoVehicle(road, ego_lane.position(125.0, 0.0), speed=cfg.ego_speed_mps,
                     heading=ego_lane.heading_at(140.0))
    ego.plan_route_to("nxs")
    road.vehicles.append(ego)
    route = resolve_route(road.network, ego.route)
    ego.route = list(route)
    sc = Scenario("roundabout", road, ego, route, 0.0, family_drivers("roundabout"), cfg)
    sc.route_end_m = cfg.route_end_m or route_length(road.network, route) - 1.0
    if not with_traffic:
        return sc
    destinations = ["exr", "sxr", "nxr"]
    n = cfg.vehicles_count
    specs = [(("we", "sx", 1), 5.0), (("we", "sx", 0), 20.0), (("we", "sx", 0), -20.0),
             (("eer", "ees", 0), 50.0)]
    for lane_index, longitudinal in specs[:n]:
        v = _pick_driver(sc).make_on_lane(
            road, lane_index, longitudinal=longitudinal + rng.normal() * position_deviation,
            speed=16.0 + rng.normal() * speed_deviation)
        v.plan_route_to(str(rng.choice(destinations)))
        v.randomize_behavior()
        road.vehicles.append(v)
    extra = n - len(specs)
    entries = [("eer", "ees", 0), ("ner", "nes", 0), ("wer", "wes", 0), ("ne", "wx", 0),
               ("ex", "ee", 1)]
    for _ in range(100):
        if extra <= 0:
            break
        lane_index = entries[int(rng.integers(len(entries)))]
        lane = road.network.get_lane(lane_index)
        longitudinal = float(rng.uniform(0.0, min(lane.length, 80.0)))
        pos = lane.position(longitudinal, 0.0)
        if all(np.linalg.norm(v.position - pos) > 15.0 for v in road.vehicles):
            v = _pick_driver(sc).make_on_lane(road, lane_index, longitudinal,
                                              speed=12.0 + rng.normal() * speed_deviation)
            v.plan_route_to(str(rng.choice(destinations)))
            v.randomize_behavior()
            road.vehicles.append(v)
            extra -= 1
    return sc


# --- intersection ------------------------------------------------------------------------------
INTERSECTION_EXIT_M = 25.0
"""IntersectionEnv.has_arrived: 25 m into the exit lane."""


@functools.cache
def _intersection_network() -> RoadNetwork:
    """Built once per process; networks are static (vehicles never modify them)."""
    lane_width = AbstractLane.DEFAULT_WIDTH
    right_turn_radius = lane_width + 5  # [m}
    left_turn_radius = right_turn_radius + lane_width  # [m}
    outer_distance = right_turn_radius + lane_width / 2
    access_length = 50 + 50  # [m]
    net = RoadNetwork()
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    for corner in range(4):
        angle = np.radians(90 * corner)
        is_horizontal = corner % 2
        priority = 3 if is_horizontal else 1
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        start = rotation @ np.array([lane_width / 2, access_length + outer_distance])
        end = rotation @ np.array([lane_width / 2, outer_distance])
        net.add_lane("o" + str(corner), "ir" + str(corner),
                     StraightLane(start, end, line_types=[s, c], priority=priority,
                                  speed_limit=10.0))
        r_center = rotation @ (np.array([outer_distance, outer_distance]))
        net.add_lane("ir" + str(corner), "il" + str((corner - 1) % 4),
                     CircularLane(r_center, right_turn_radius, angle + np.radians(180),
                                  angle + np.radians(270), line_types=[n, c], priority=priority,
                                  speed_limit=10.0))
        l_center = rotation @ (np.array([-left_turn_radius + lane_width / 2,
                                         left_turn_radius - lane_width / 2]))
        net.add_lane("ir" + str(corner), "il" + str((corner + 1) % 4),
                     CircularLane(l_center, left_turn_radius, angle + np.radians(0),
                                  angle + np.radians(-90), clockwise=False, line_types=[n, n],
                                  priority=priority - 1, speed_limit=10.0))
        start = rotation @ np.array([lane_width / 2, outer_distance])
        end = rotation @ np.array([lane_width / 2, -outer_distance])
        net.add_lane("ir" + str(corner), "il" + str((corner + 2) % 4),
                     StraightLane(start, end, line_types=[s, n], priority=priority,
                                  speed_limit=10.0))
        start = rotation @ np.flip([lane_width / 2, access_length + outer_distance], axis=0)
        end = rotation @ np.flip([lane_width / 2, outer_distance], axis=0)
        net.add_lane("il" + str((corner - 1) % 4), "o" + str((corner - 1) % 4),
                     StraightLane(end, start, line_types=[n, c], priority=priority,
                                  speed_limit=10.0))
    return net


def _spawn_intersection(sc: Scenario, longitudinal: float = 0, position_deviation: float = 1.0,
                        speed_deviation: float = 1.0, spawn_probability: float = 0.6,
                        go_straight: bool = False) -> None:
    """IntersectionEnv._spawn_vehicle with the family's drivers."""
    rng = sc.road.np_random
    if rng.uniform() > spawn_probability:
        return
    route = rng.choice(range(4), size=2, replace=False)
    route[1] = (route[0] + 2) % 4 if go_straight else route[1]
    cls = _pick_driver(sc)
    vehicle = cls.make_on_lane(
        sc.road, ("o" + str(route[0]), "ir" + str(route[0]), 0),
        longitudinal=longitudinal + 5.0 + rng.normal() * position_deviation,
        speed=8.0 + rng.normal() * speed_deviation)
    for v in sc.road.vehicles:
        if np.linalg.norm(v.position - vehicle.position) < 15:
            return
    vehicle.plan_route_to("o" + str(route[1]))
    vehicle.randomize_behavior()
    sc.road.vehicles.append(vehicle)


def _clear_intersection(sc: Scenario) -> None:
    """IntersectionEnv._clear_vehicles (the ego is never removed)."""
    def is_leaving(v) -> bool:
        return ("il" in v.lane_index[0] and "o" in v.lane_index[1]
                and v.lane.local_coordinates(v.position)[0] >= v.lane.length - 4 * v.LENGTH)

    sc.road.vehicles = [v for v in sc.road.vehicles
                        if v is sc.ego or not (is_leaving(v) or v.route is None)]


def _intersection(cfg: EnvConfig, rng: np.random.Generator, with_traffic: bool) -> Scenario:
    road = PadRegulatedRoad(network=_intersection_network(), np_random=rng)
    drivers = family_drivers("intersection")
    sc = Scenario("intersection", road, None, [], 0.0, drivers, cfg)  # type: ignore[arg-type]
    n_vehicles = cfg.vehicles_count
    if with_traffic and n_vehicles > 0:
        for t in range(n_vehicles - 1):
            _spawn_intersection(sc, float(np.linspace(0, 80, n_vehicles)[t]))
        dt = cfg.sim_dt_s
        for _ in range(3 * cfg.sim_hz):  # 3 s of warm-up, as highway-env
            road.act()
            road.step(dt)
        _spawn_intersection(sc, 60, spawn_probability=1.0, go_straight=True,
                            position_deviation=0.1, speed_deviation=0.0)
    ego_lane = road.network.get_lane(("o0", "ir0", 0))
    destination = (cfg.destination if cfg.destination != "random"
                   else "o" + str(int(rng.integers(1, 4))))
    ego = EgoVehicle(road, ego_lane.position(60.0 + 5.0 * rng.normal(1.0), 0.0),
                     speed=cfg.ego_speed_mps, heading=ego_lane.heading_at(60.0))
    ego.plan_route_to(destination)
    route = resolve_route(road.network, ego.route)
    ego.route = list(route)
    road.vehicles.append(ego)
    for v in road.vehicles.copy():  # Prevent early collisions
        if v is not ego and np.linalg.norm(v.position - ego.position) < 20:
            road.vehicles.remove(v)
    sc.ego = ego
    sc.route = route
    sc.route_end_m = cfg.route_end_m or (
        route_length(road.network, route[:-1]) + INTERSECTION_EXIT_M)
    return sc
