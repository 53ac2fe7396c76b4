from __future__ import annotations

import gymnasium as gym
import pytest

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.envs.config import SCENARIOS, EnvConfig, config_from_dict, make_config


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_presets_load_and_round_trip(scenario):
    cfg = make_config(scenario)
    assert cfg.scenario == scenario
    assert config_from_dict(cfg.to_dict()) == cfg
    assert cfg.sim_dt_s == pytest.approx(0.1) and cfg.plan_every == 5


def test_unknown_key_is_named():
    with pytest.raises(ValueError, match="vehicle_count"):
        make_config("highway", vehicle_count=3)
    with pytest.raises(ValueError, match="azimuth_beam"):
        make_config("highway", lidar={"azimuth_beam": 3})
    with pytest.raises(ValueError, match="vehicle_count"):
        gym.make("PAD-v0", scenario="highway", vehicle_count=3)


def test_unknown_scenario_is_named():
    with pytest.raises(ValueError, match="racetrak"):
        make_config("racetrak")
    with pytest.raises(ValueError, match="racetrak"):
        gym.make("PAD-v0", scenario="racetrak")
    with pytest.raises(ValueError, match="traffic"):
        EnvConfig(traffic="live")


def test_rates_validated():
    with pytest.raises(ValueError, match="plan_hz"):
        make_config("highway", sim_hz=10, plan_hz=3)
    with pytest.raises(ValueError, match="nonreactive"):
        gym.make("PAD-v0", scenario="highway", traffic="nonreactive")
