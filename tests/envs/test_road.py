"""PAD's roads answer highway-env's neighbour queries from one projection per lane and act: every
query of whole reactive episodes equals ``Road.neighbour_vehicles``'s answer, and whole episodes
on PAD's roads equal the same episodes on highway-env's plain roads, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road

import pad_sim  # noqa: F401
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.envs import road as pad_road
from pad_sim.envs import scenarios
from pad_sim.envs.road import PadRegulatedRoad, PadRoad

FAMILIES = {"highway": 30, "merge": 8, "roundabout": 8, "intersection": 12}


def _cruise(speed: float) -> np.ndarray:
    a = np.zeros((PLAN_STEPS, 3), np.float32)
    a[:, 0] = max(speed, 3.0) * PLAN_TIMES_S
    return a


def _drive(family: str, seed: int, small, plans: int = 12) -> list[np.ndarray]:
    """Every road user's position, heading, speed, crash flag and impact after each PAD step."""
    env = gym.make("PAD-v0", scenario=family, traffic="reactive",
                   **small(vehicles_count=FAMILIES[family]))
    obs, info = env.reset(seed=seed)
    road = env.unwrapped._scenario.road
    out = []
    for _ in range(plans):
        obs, _, term, trunc, info = env.step(_cruise(info["ego_speed_mps"]))
        out.append(np.array([[*v.position, v.heading, v.speed, v.crashed, *v.impact]
                             if v.impact is not None else
                             [*v.position, v.heading, v.speed, v.crashed, np.nan, np.nan]
                             for v in road.vehicles]))
        if term or trunc:
            break
    env.close()
    return out


@pytest.fixture(params=[0, pad_road.MIN_USERS], ids=["shortcuts-always", "shortcuts-default"])
def min_users(request, monkeypatch):
    """The shortcuts at every road size (0), and from the default size on."""
    monkeypatch.setattr(pad_road, "MIN_USERS", request.param)
    return request.param


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_every_query_of_an_episode_is_highway_envs_answer(family, small, monkeypatch, min_users):
    asked = {"n": 0, "with_neighbours": 0}
    mine = PadRoad.neighbour_vehicles

    def checked(self, vehicle, lane_index=None):
        got = mine(self, vehicle, lane_index)
        want = Road.neighbour_vehicles(self, vehicle, lane_index)  # highway-env's loop
        assert got[0] is want[0] and got[1] is want[1], (family, vehicle, lane_index)
        asked["n"] += self._lane_tables is not None
        asked["with_neighbours"] += got != (None, None)
        return got

    monkeypatch.setattr(PadRoad, "neighbour_vehicles", checked)
    monkeypatch.setattr(PadRegulatedRoad, "neighbour_vehicles", checked)
    for seed in (0, 1):
        _drive(family, seed, small)
    # the episodes asked many questions from the table, most of them with an answer
    if min_users == 0:
        assert asked["n"] > 100 and asked["with_neighbours"] > asked["n"] // 4


def test_whole_episodes_equal_highway_envs_plain_roads(small, monkeypatch, min_users):
    pad = {f: _drive(f, 3, small) for f in FAMILIES}
    monkeypatch.setattr(scenarios, "PadRoad", Road)
    monkeypatch.setattr(scenarios, "PadRegulatedRoad", RegulatedRoad)
    plain = {f: _drive(f, 3, small) for f in FAMILIES}
    for f in FAMILIES:
        assert len(pad[f]) == len(plain[f]) and len(pad[f]) >= 3, f
        for a, b in zip(pad[f], plain[f], strict=True):
            assert np.array_equal(a, b, equal_nan=True), f


@pytest.mark.parametrize("family", ["highway", "intersection"])
def test_the_collision_pairs_left_out_are_those_highway_env_leaves_untouched(family, small,
                                                                             monkeypatch):
    """Every pair step() does not check fails highway-env's own pre-check (the check would have
    returned at once): the shortcut forced at every road size."""
    monkeypatch.setattr(pad_road, "MIN_USERS", 0)
    from highway_env.vehicle.objects import RoadObject
    checked: set[tuple[int, int]] = set()
    inner = RoadObject.handle_collisions

    def spy(self, other, dt=0):
        checked.add((id(self), id(other)))
        return inner(self, other, dt)

    monkeypatch.setattr(RoadObject, "handle_collisions", spy)
    env = gym.make("PAD-v0", scenario=family, traffic="reactive",
                   **small(vehicles_count=FAMILIES[family]))
    obs, info = env.reset(seed=5)
    road = env.unwrapped._scenario.road
    skipped = 0
    for _ in range(10):
        checked.clear()
        obs, _, term, trunc, info = env.step(_cruise(info["ego_speed_mps"]))
        vs = road.vehicles
        for i, a in enumerate(vs):  # the pre-check of highway-env's _is_colliding, pair by pair
            for b in vs[i + 1:]:
                if (id(a), id(b)) not in checked:
                    skipped += 1
                    assert np.linalg.norm(b.position - a.position) > \
                        (a.diagonal + b.diagonal) / 2 + a.speed * 0.1
        if term or trunc:
            break
    env.close()
    assert skipped > 0


def _rear_end(road_class) -> list[tuple]:
    """A fast car behind a slow one, a parked obstacle ahead, and two far-off cars: what
    ``step`` does to each, 30 steps of 0.1 s."""
    from highway_env.road.road import RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import Obstacle

    road = road_class(network=RoadNetwork.straight_road_network(2),
                      np_random=np.random.RandomState(0))
    cars = [Vehicle(road, [0.0, 0.0], 0.0, 20.0), Vehicle(road, [12.0, 0.0], 0.0, 5.0),
            Vehicle(road, [200.0, 4.0], 0.0, 25.0), Vehicle(road, [300.0, 4.0], 0.0, 25.0),
            Vehicle(road, [30.0, 4.0], 0.0, 30.0)]
    road.vehicles.extend(cars)
    road.objects.append(Obstacle(road, [45.0, 4.0]))
    out = []
    for _ in range(30):
        road.step(0.1)
        out.append(tuple((*v.position, v.speed, v.crashed,
                          *(v.impact if v.impact is not None else (np.nan, np.nan)))
                         for v in [*cars, *road.objects]))
    return out


def test_collisions_are_highway_envs_on_a_built_scene(min_users):
    """A rear end and a car into an obstacle: the same crashes, at the same steps, with the same
    impacts, as on highway-env's plain road (6 road users: the shortcut runs when forced)."""
    pad, plain = _rear_end(PadRoad), _rear_end(Road)
    assert np.array_equal(np.array(pad, float), np.array(plain, float), equal_nan=True)
    crashed = np.array(pad, float)[:, :, 3]
    assert crashed[-1, :2].all() and crashed[-1, 4] and crashed[-1, 5]  # both crashes happened
    assert not crashed[:, 2:4].any()  # the far-off cars never crash
    assert not crashed[0].any()  # and nothing had crashed at the first step


def test_outside_act_and_with_connected_lanes_the_query_is_highway_envs(small):
    env = gym.make("PAD-v0", scenario="highway", traffic="reactive", **small(vehicles_count=20))
    env.reset(seed=0)
    road = env.unwrapped._scenario.road
    assert isinstance(road, PadRoad) and road._lane_tables is None
    for v in road.vehicles:  # outside act: no table, highway-env's own loop
        assert road.neighbour_vehicles(v) == Road.neighbour_vehicles(road, v)
    road.neighbour_vehicles_connected_lanes = True
    road.act()  # inside act with the option on: highway-env's own answer, no table made
    assert road._lane_tables is None
    env.close()
