"""The drivable area added to a learned cost volume: known answers on hand-built rasters, the real
sampler and argmin kept on a curved road, the agent and variant names that use it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents.learned import CardError, load_card, make_learned, plan_from_cost_volume
from pad_sim.agents.map_cost import MapCost, off_road_map
from pad_sim.agents.sanmp import SANMP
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


def test_learned_agent_adds_the_map_from_its_drivable_channel(tmp_path: Path):
    names = ("lidar_a", "ego_history", "drivable", "centerline", "solid", "dashed", "route")
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(channel_names=names))
    obs = _obs()
    obs[2] = 0.0
    obs[3, :, 8:24] = 1.0  # a road down the middle columns
    plain = make_learned(name="sa-nmp", model=model, sampler_config=SMALL)
    plain.act(obs, INFO)
    assert plain.last_off_road is None and plain.stats()["map_cost_weight"] == 0.0
    agent = make_learned(name="sa-nmp", model=model, sampler_config=SMALL,
                         map_cost=MapCost(weight=4.0, margin_m=0.0))
    agent.act(obs, INFO)
    np.testing.assert_array_equal(agent.last_off_road, 1.0 - obs[2])
    added = agent.last_cost_volume - agent.last_learned_cost_volume
    np.testing.assert_array_equal(added > 0, np.broadcast_to(obs[2] == 0, added.shape))
    assert agent.stats()["map_cost_weight"] == 4.0
    # weights whose channels name no drivable area cannot use it
    bare = tiny_config(num_map_channels=4)  # no names, and not the env's map layout
    with pytest.raises(ValueError, match="'drivable' channel; the card records no channel names"):
        make_learned(name="sa-nmp", model=SANMP(config=bare), map_cost=MapCost(1.0))
    # cards from before channel names were recorded: the layout's (map channels last)
    unnamed = make_learned(name="sa-nmp", model=SANMP(config=tiny_config()),
                           sampler_config=SMALL, map_cost=MapCost(weight=4.0, margin_m=0.0))
    unnamed.act(obs, INFO)
    np.testing.assert_array_equal(unnamed.last_off_road, 1.0 - obs[2])
    # from a card's [map_cost] table (strict)
    good, bad = tmp_path / "good", tmp_path / "bad"
    good.mkdir(), bad.mkdir()
    assert load_card(_card(good, map_cost={"weight": 2.0})).map_cost == MapCost(weight=2.0)
    with pytest.raises(CardError, match="map_cost"):
        load_card(_card(bad, map_cost={"wieght": 2.0}))


def test_variant_names_spell_the_terms_and_load_the_same_weights():
    from pad_sim.agents import agent_names, make_agent
    from pad_sim.agents.registry import FORECAST_VARIANT, MAP_VARIANT, SHIPPED_LEARNED
    from pad_sim.agents.versions import card_info, planner_variant

    assert planner_variant("dense+map") == ("dense", {"map_cost": {}})
    assert planner_variant("dense+map2.5") == ("dense", {"map_cost": {"weight": 2.5}})
    assert planner_variant("dense+forecast3+map1") == (
        "dense", {"forecast_cost": {"weight": 3.0, "growth_mps": 0.0}, "map_cost": {"weight": 1.0}})
    assert planner_variant("dense+forecast") == ("dense", {"forecast_cost": {}})
    for other in ("dense", "dense+mapx", "+map3"):
        assert planner_variant(other) is None, other
    for name in SHIPPED_LEARNED:
        assert f"{name}+map" in agent_names()
        assert card_info(f"{name}+forecast10g1.5+map10m0.5") == card_info(name)
    both = make_agent("dense+forecast+map@v1")
    assert both.forecast_cost == FORECAST_VARIANT and both.map_cost == MAP_VARIANT
    assert make_agent("dense+map").map_cost == MAP_VARIANT
    assert make_agent("dense+map").forecast_cost.weight == 0.0
    assert make_agent("dense+map1.5").map_cost == MapCost(weight=1.5, margin_m=0.5)
    assert make_agent("dense+map2m1").map_cost == MapCost(weight=2.0, margin_m=1.0)
    assert planner_variant("dense+map2m") is None
    assert card_info("dense+map1.5@v1") == card_info("dense@v1")
    with pytest.raises(ValueError, match="only learned agents"):
        make_agent("constant-velocity+map")
