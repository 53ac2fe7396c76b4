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
from pad_sim.envs import scenarios
from pad_sim.envs.road import PadRegulatedRoad, PadRoad

FAMILIES = {"highway": 30, "merge": 8, "roundabout": 8, "intersection": 12}


def _cruise(speed: float) -> np.ndarray:
    a = np.zeros((PLAN_STEPS, 3), np.float32)
    a[:, 0] = max(speed, 3.0) * PLAN_TIMES_S
    return a


def _drive(family: str, seed: int, small, plans: int = 12) -> list[np.ndarray]:
    """Every road user's position, heading and speed after each simulation step."""
    env = gym.make("PAD-v0", scenario=family, traffic="reactive",
                   **small(vehicles_count=FAMILIES[family]))
    obs, info = env.reset(seed=seed)
    road = env.unwrapped._scenario.road
    out = []
    for _ in range(plans):
        obs, _, term, trunc, info = env.step(_cruise(info["ego_speed_mps"]))
        out.append(np.array([[*v.position, v.heading, v.speed] for v in road.vehicles]))
        if term or trunc:
            break
    env.close()
    return out


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_every_query_of_an_episode_is_highway_envs_answer(family, small, monkeypatch):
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
    # the episodes asked many questions inside act, most of them with an answer
    assert asked["n"] > 100 and asked["with_neighbours"] > asked["n"] // 4


def test_whole_episodes_equal_highway_envs_plain_roads(small, monkeypatch):
    pad = {f: _drive(f, 3, small) for f in FAMILIES}
    monkeypatch.setattr(scenarios, "PadRoad", Road)
    monkeypatch.setattr(scenarios, "PadRegulatedRoad", RegulatedRoad)
    plain = {f: _drive(f, 3, small) for f in FAMILIES}
    for f in FAMILIES:
        assert len(pad[f]) == len(plain[f]) and len(pad[f]) >= 3, f
        for a, b in zip(pad[f], plain[f], strict=True):
            assert np.array_equal(a, b), f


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
