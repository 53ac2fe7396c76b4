"""The drivable area added to a learned cost volume: known answers on hand-built rasters, the real
sampler and argmin kept on a curved road, the agent and the planner specs that use it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.agents.learned import make_learned, plan_from_cost_volume
from pad_sim.agents.map_cost import MapCost, off_road_map
from pad_sim.agents.sanmp import SANMP
from pad_sim.agents.spec import PlannerSpec, spec_from_mapping
from pad_sim.grid import GridSpec
from pad_sim.sampler import SamplerConfig, TrajectorySampler
from tests.agents.conftest import tiny_config
from tests.agents.test_learned import INFO, SMALL, _card, _obs

GRID = GridSpec(x_min_m=-10.0, x_max_m=30.0, y_half_m=10.0, resolution_m=0.5)


def _strip(y_lo: float, y_hi: float) -> np.ndarray:
    """Drivable where the pixel centre's y is in [y_lo, y_hi]."""
    y = GRID.pixel_centres()[..., 1]
    return ((y >= y_lo) & (y <= y_hi)).astype(np.float32)


def test_off_road_map_of_a_straight_road_with_and_without_a_margin():
    road = _strip(-2.0, 2.0)  # 4 m wide: centres at |y| <= 1.75
    y = GRID.pixel_centres()[..., 1]
    np.testing.assert_array_equal(off_road_map(road, GRID), 1.0 - road)
    # the rasterised edge lies half a pixel beyond the outermost drivable centre (|y| = 2.0):
    # a 1 m margin leaves the centres with |y| <= 1.0 on the road
    np.testing.assert_array_equal(off_road_map(road, GRID, margin_m=1.0), np.abs(y) > 1.0)
    assert off_road_map(np.ones(GRID.shape), GRID, margin_m=5.0).sum() == 0  # no edge: all on
    assert off_road_map(np.zeros(GRID.shape), GRID).min() == 1.0


def test_apply_adds_weight_times_the_learned_spread_off_the_road_only():
    road = _strip(-2.0, 2.0)
    cost = np.zeros((2, *GRID.shape), np.float32)
    cost[0] = np.linspace(0.0, 10.0, cost[0].size).reshape(GRID.shape)  # spread 0.9 * 10 = 9
    out, off = MapCost(weight=2.0, margin_m=0.0).apply(cost, road, GRID)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(off, 1.0 - road)
    np.testing.assert_allclose(out[0] - cost[0], 18.0 * off, rtol=1e-5)
    np.testing.assert_allclose(out[1] - cost[1], 2e-6 * off, atol=1e-9)  # a flat slice: 1e-6
    given, _ = MapCost(weight=2.0, margin_m=0.0).apply(cost, road, GRID, spread=np.array([1, 3]))
    np.testing.assert_allclose(given[1] - cost[1], 6.0 * off, rtol=1e-6)
    for bad, match in (({"weight": -1.0}, "weight"), ({"margin_m": np.nan}, "margin_m"),
                       ({"threshold": 0.0}, "threshold")):
        with pytest.raises(ValueError, match=match):
            MapCost(**bad)
    with pytest.raises(ValueError, match="must match"):
        MapCost(weight=1.0).apply(cost, road[:-1], GRID)


def test_the_real_planner_stays_on_a_curved_road_with_the_map_and_leaves_it_without():
    # a left-hand ring road of radius 15 m round (0, 15), 4 m wide, and a learned cost that only
    # rewards going far along x: the argmin without the map drives straight off the ring
    xy = GRID.pixel_centres()
    r = np.hypot(xy[..., 0], xy[..., 1] - 15.0)
    road = (np.abs(r - 15.0) <= 2.0).astype(np.float32)
    steps = 6
    cost = np.broadcast_to(-xy[..., 0], (steps, *GRID.shape)).astype(np.float32)
    sampler = TrajectorySampler(SamplerConfig(num_samples=400), seed=0)
    ego = (8.0, 1.0 / 15.0)

    def on_road_share(plan: np.ndarray) -> float:
        rows, cols = np.floor(GRID.to_pixel(plan[:, :2])).astype(int).T
        return float(road[rows, cols].mean())

    plain, _, _ = plan_from_cost_volume(cost, ego, sampler, GRID)
    mapped_cost, _ = MapCost(weight=3.0, margin_m=1.0).apply(cost, road, GRID)
    mapped, trajs, costs = plan_from_cost_volume(mapped_cost, ego, sampler, GRID)
    assert on_road_share(plain) < 1.0
    assert on_road_share(mapped) == 1.0
    assert np.all(np.abs(np.hypot(mapped[:, 0], mapped[:, 1] - 15.0) - 15.0) <= 1.25)
    assert mapped[-1, 0] > 5.0  # it still drives on, along the ring


def _spec(**terms) -> PlannerSpec:
    return PlannerSpec(name="sa-nmp-test", network="sa-nmp", **terms)


def test_learned_agent_adds_the_map_from_its_drivable_channel(tmp_path: Path):
    names = ("lidar_a", "ego_history", "drivable", "centerline", "solid", "dashed", "route")
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(channel_names=names))
    obs = _obs()
    obs[2] = 0.0
    obs[3, :, 8:24] = 1.0  # a road down the middle columns
    plain = make_learned(name="sa-nmp", model=model, sampler_config=SMALL)
    plan0 = plain.act(obs, INFO)
    assert plan0.off_road is None and plan0.stats["map_cost_weight"] == 0.0
    agent = make_learned(name="sa-nmp", spec=_spec(map=MapCost(weight=4.0, margin_m=0.0)),
                         model=model, sampler_config=SMALL)
    plan = agent.act(obs, INFO)
    np.testing.assert_array_equal(plan.off_road, 1.0 - obs[2])
    np.testing.assert_array_equal(plan.learned_cost_volume, plan0.learned_cost_volume)
    added = plan.cost_volume - plan.learned_cost_volume
    np.testing.assert_array_equal(added > 0, np.broadcast_to(obs[2] == 0, added.shape))
    assert plan.stats["map_cost_weight"] == 4.0 and plan.occupancy is None
    # weights whose channels name no drivable area cannot use it
    bare = tiny_config(num_map_channels=4)  # no names, and not the env's map layout
    with pytest.raises(ValueError, match="'drivable' channel; the card records no channel names"):
        make_learned(name="sa-nmp", spec=_spec(map=MapCost(1.0)), model=SANMP(config=bare))
    # cards from before channel names were recorded: the layout's (map channels last)
    unnamed = make_learned(name="sa-nmp", spec=_spec(map=MapCost(weight=4.0, margin_m=0.0)),
                           model=SANMP(config=tiny_config()), sampler_config=SMALL)
    np.testing.assert_array_equal(unnamed.act(obs, INFO).off_road, 1.0 - obs[2])
    # a spec's [map] table (strict) on a card's weights
    spec = spec_from_mapping({"name": "sa-nmp-test", "network": "sa-nmp",
                              "map": {"weight": 2.0}})
    assert spec.map == MapCost(weight=2.0) and spec.forecast == ForecastCost()
    assert make_learned(name="sa-nmp", spec=spec, card=_card(tmp_path)).map_cost.weight == 2.0
    with pytest.raises(ValueError, match=r"\[map\].*wieght"):
        spec_from_mapping({"name": "x", "network": "sa-nmp", "map": {"wieght": 2.0}})


def test_specs_with_the_map_build_agents_on_the_shipped_weights():
    from pad_sim.agents import agent_weights, make_agent

    spec = PlannerSpec(name="dense-map", network="dense", map=MapCost(weight=1.5, margin_m=1.0))
    agent = make_agent(spec)
    assert agent.name == "dense-map" and agent.map_cost == MapCost(weight=1.5, margin_m=1.0)
    assert agent.forecast_cost == ForecastCost() and not agent.forecast_cost.enabled
    assert agent_weights(spec) == agent_weights("dense")
    # the map term needs weights: a reference agent is no spec's network
    with pytest.raises(ValueError, match="'constant-velocity' is not a learned agent"):
        PlannerSpec(name="cv-map", network="constant-velocity", map=MapCost(weight=1.0))
