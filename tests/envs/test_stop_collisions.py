"""An ego that stops in its lane: reactive followers brake; a non-reactive (replayed) follower
drives into it, and that collision is not the ego's fault (intersection seed 1: a car follows
the ego on its single-lane approach; on multi-lane roads the logged followers overtake)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pad_sim  # noqa: F401
from pad_sim.conventions import PLAN_STEPS
from pad_sim.envs import recorder as record
from pad_sim.geometry import world_to_ego

SCENARIO = dict(scenario="intersection", vehicles_count=8, duration_s=8.0)
SEED = 1
STOP = np.zeros((PLAN_STEPS, 3), np.float32)
"""Every waypoint at the ego's own position: the tracker brakes to a stop (a point a fixed
distance ahead moves with each re-plan, and the ego creeps after it at ~2 m/s)."""


def _drive_stopping(env) -> tuple[dict, int]:
    env.reset(seed=SEED)
    info, steps = {}, 0
    for _ in range(16):
        _, _, term, trunc, info = env.step(STOP)
        steps += 1
        if term or trunc:
            break
    return info, steps


@pytest.fixture(scope="module")
def follower_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    record.record("intersection", [SEED], out, vehicles_count=8, duration_s=8.0)
    from pad_sim.episode_log import load

    return load(out / f"intersection_{SEED:05d}.npz")


def test_reactive_followers_brake_for_a_stopped_ego():
    env = gym.make("PAD-v0", **SCENARIO)
    _drive_stopping(env)
    log = env.unwrapped.episode_log()
    assert log.states[-1, 0, 3] < 0.5  # the ego did stop
    assert not log.event("collision").any()


def test_replayed_follower_rear_ends_the_stopped_ego_not_its_fault(follower_log):
    env = gym.make("PAD-v0", scenario="intersection", traffic="nonreactive", log=follower_log)
    _drive_stopping(env)
    log = env.unwrapped.episode_log()
    hit = log.event("collision").astype(bool)
    assert hit.any()
    k = int(np.flatnonzero(hit)[0])
    other = int(log.collided_with[k])
    rel = world_to_ego(log.states[k, other, :2], log.states[k, 0, :2], log.states[k, 0, 2])
    assert rel[0] < 0 and abs(rel[1]) < 1.0  # the follower, from behind
    assert log.states[k, 0, 3] < 5.0  # the ego was (nearly) stopped
    assert not log.event("collision_at_fault")[k]
