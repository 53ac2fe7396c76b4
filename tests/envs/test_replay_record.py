"""Non-reactive replay and expert recording."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from replay_helpers import replay_plans

import pad_sim  # noqa: F401
from pad_sim.conventions import PLAN_STEPS
from pad_sim.envs import record as record_cli
from pad_sim.envs import recorder as record
from pad_sim.episode_log import load


@pytest.fixture(scope="module")
def merge_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    summary = record.record("merge", [0], out, duration_s=4.0, vehicles_count=6)
    assert summary["written"] == 1
    return load(out / "merge_00000.npz")


def test_replay_with_logged_plans_reproduces_the_log(merge_log):
    log = merge_log
    _, rep = replay_plans(log, "merge", reset_seed=123)  # the seed is the log's: ignored
    assert rep.num_steps == log.num_steps
    assert np.array_equal(rep.states, log.states, equal_nan=True)
    assert np.array_equal(rep.valid, log.valid)
    assert np.array_equal(rep.events, log.events)


def test_logged_vehicles_keep_their_paths_when_the_ego_brakes(merge_log):
    log = merge_log
    env = gym.make("PAD-v0", scenario="merge", traffic="nonreactive", log=log, privileged=True)
    _, info = env.reset()
    assert np.isfinite(info["expert_plan"]).all()  # the logged future of the expert
    brake = np.zeros((PLAN_STEPS, 3), np.float32)  # stop where you are
    done = False
    while not done:
        _, _, term, trunc, info = env.step(brake)
        done = term or trunc
    rep = env.unwrapped.episode_log()
    s = rep.num_steps
    assert np.array_equal(rep.states[:, 1:], log.states[:s, 1:], equal_nan=True)
    assert np.array_equal(rep.valid[:, 1:], log.valid[:s, 1:])
    ego_gap = np.abs(rep.states[-1, 0, 0] - log.states[s - 1, 0, 0])
    assert ego_gap > 10.0  # the ego really did something else
    # labels in replay know the actors' logged futures
    labels = info["labels"]
    if len(labels["actor_ids"]) and s + 5 < log.num_steps:
        assert labels["actor_future_valid"][:, 0].any()


def test_record_cli_writes_logs_and_reports(tmp_path, capsys):
    record_cli.main(["--scenario", "highway", "--seeds", "0:2", "--out", str(tmp_path),
                 "--set", "duration_s=1.0", "--set", "vehicles_count=4"])
    printed = capsys.readouterr().out
    assert "highway: 2/2 logs written" in printed and "collision rate 0.000" in printed
    summary = json.loads((tmp_path / "record_highway.json").read_text())
    assert summary["left_out_expert_collided"] == 0
    log = load(tmp_path / "highway_00001.npz")
    assert log.meta["seed"] == 1 and log.meta["scenario"] == "highway"
    assert log.num_steps == 11 and log.plans.shape == (2, PLAN_STEPS, 3)


def test_parse_seeds():
    assert record.parse_seeds("0:3") == [0, 1, 2]
    assert record.parse_seeds("4,9") == [4, 9]
    with pytest.raises(ValueError, match="seeds"):
        record.parse_seeds("a-b")


def test_intersection_replay_survives_priority_rules(tmp_path):
    """highway-env's intersection regulation reads the lane priority of two vehicles that may
    conflict; a replayed vehicle must answer with its nearest lane (seed 102 used to crash with
    "'NoneType' object has no attribute 'priority'") and the replay must still match the log."""
    record.record("intersection", [102], tmp_path, duration_s=8.0)
    log = load(tmp_path / "intersection_00102.npz")
    env, rep = replay_plans(log, "intersection")
    assert np.array_equal(rep.states, log.states[: rep.num_steps], equal_nan=True)
    road = env.unwrapped._scenario.road
    other = next(v for v in road.vehicles if v is not road.vehicles[0])
    index = road.network.get_closest_lane_index(other.position, other.heading)
    assert other.lane is road.network.get_lane(index)
