"""PAD-v0 contract: spaces, check_env, determinism, action validation, info, termination."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pad_sim  # noqa: F401
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, State
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.envs.labels import Labels
from pad_sim.episode_log import EVENT_NAMES
from pad_sim.geometry import poses_to_world

INFO_KEYS = {"scene", "map", "labels", "events", "ego_speed_mps", "ego_curvature_1pm",
             "ego_accel_mps2", "ego_travel_heading_rad", "sim_step", "time_s", "scenario", "seed"}


def cruise(speed: float) -> np.ndarray:
    a = np.zeros((PLAN_STEPS, 3), np.float32)
    a[:, 0] = speed * PLAN_TIMES_S
    return a


def test_check_env_passes_with_warnings_as_errors(small):
    env = gym.make("PAD-v0", scenario="intersection", render_mode="rgb_array",
                   **small(vehicles_count=4))
    # No warning is left: the action Box is 2-D (T, 3), so Gymnasium's "normalise your 1-D
    # action Box" advice does not apply; labels/scene/map compare by value (NaN == NaN).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_spaces_and_channel_names(small):
    env = gym.make("PAD-v0", scenario="highway", **small(vehicles_count=3))
    names = env.unwrapped.channel_names
    assert names[0] == "lidar_t0_z0" and names[-5:] == ("drivable", "centerline", "solid",
                                                          "dashed", "route")
    assert env.observation_space.shape == (len(names), 32, 24)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (PLAN_STEPS, 3)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert 0.0 <= obs.min() and obs.max() <= 1.0
    assert INFO_KEYS <= set(info) and "expert_plan" not in info
    assert set(EVENT_NAMES) | {"collided_with"} == set(info["events"])
    assert obs[names.index("drivable")].sum() > 0  # the ego stands on a road
    assert obs[names.index("drivable"), 16, 12] == 1.0  # ... at its own pixel (x=0, y=0)


@pytest.mark.parametrize("bad, reason", [
    (np.zeros((5, 3)), "shape"),
    (np.zeros(18), "shape"),
    (np.full((6, 3), np.nan), "NaN"),
    (np.full((6, 3), np.inf), "infinite"),
    ("go", "numeric"),
    (np.array([[1e6, 0.0, 0.0]] * 6), r"waypoint 0 x = 1e\+06 m is outside the action space"),
])
def test_bad_actions_raise_with_the_reason(small, bad, reason):
    env = gym.make("PAD-v0", scenario="highway", **small(vehicles_count=2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=reason):
        env.unwrapped.step(bad)


def _rollout(scenario: str, seed: int, steps: int, **kw) -> list[np.ndarray]:
    env = gym.make("PAD-v0", scenario=scenario, **kw)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(cruise(8.0))
        out.append(obs)
        if term or trunc:
            break
    return out


def test_same_seed_bit_identical_two_envs_and_different_seeds_differ(small):
    kw = small(vehicles_count=6)
    a = _rollout("intersection", 3, 4, **kw)
    b = _rollout("intersection", 3, 4, **kw)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    c = _rollout("intersection", 4, 4, **kw)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=False))


def test_same_seed_bit_identical_across_processes(small):
    kw = small(vehicles_count=6)
    code = (
        "import json, hashlib, numpy as np\n"
        "from tests.envs.test_pad_env import _rollout\n"
        f"obs = _rollout('roundabout', 7, 3, **json.loads({json.dumps(json.dumps(kw))}))\n"
        "print(hashlib.sha256(b''.join(o.tobytes() for o in obs)).hexdigest())\n"
    )
    import hashlib

    here = hashlib.sha256(b"".join(o.tobytes() for o in _rollout("roundabout", 7, 3, **kw)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=_repo_root())
    assert out.stdout.strip().splitlines()[-1] == here.hexdigest()


def _repo_root():
    from pad_sim.config import REPO_ROOT

    return REPO_ROOT


def test_observation_is_observe_of_the_episode_log(small):
    """Closed-loop observations == the pure frame function on the recorded log."""
    env = gym.make("PAD-v0", scenario="merge", **small())
    obs0, info0 = env.reset(seed=2)
    obs1, _, _, _, info1 = env.step(cruise(28.0))
    log = env.unwrapped.episode_log()
    cfg = env.unwrapped.cfg
    cache = FrameCache()
    for step, obs, info in ((0, obs0, info0), (5, obs1, info1)):
        o, i = observe(log, step, cfg, cache)
        assert np.array_equal(o, obs)
        assert i["scene"] == info["scene"] and i["events"] == info["events"]
    # Labels of a recorded frame know the future; the live run at that step did not.
    live = info0["labels"]
    assert not live["actor_future_valid"].any() and np.isnan(live["expert_future"]).all()
    rec = observe(log, 0, cfg, FrameCache())[1]["labels"]
    assert rec["actor_future_valid"][:, 0].all() and np.isfinite(rec["expert_future"][0]).all()
    assert isinstance(rec, Labels) and rec == observe(log, 0, cfg, FrameCache())[1]["labels"]


def test_ego_frame_labels_round_trip_to_world_states(small):
    env = gym.make("PAD-v0", scenario="highway", **small(vehicles_count=8))
    _, info = env.reset(seed=1)
    scene, labels = info["scene"], info["labels"]
    world = poses_to_world(labels["actor_boxes"][:, :3], scene.ego_xy, scene.ego_heading)
    order = np.argsort(scene.actor_ids)
    assert np.array_equal(np.sort(labels["actor_ids"]), scene.actor_ids[order])
    ids = list(scene.actor_ids)
    for i, aid in enumerate(labels["actor_ids"]):
        row = scene.actors[ids.index(aid)]
        assert np.allclose(world[i, :2], row[[State.X, State.Y]], atol=1e-9)
        assert np.isclose(np.cos(world[i, 2] - row[State.HEADING]), 1.0)
        assert np.allclose(labels["actor_boxes"][i, 3:], row[[State.LENGTH, State.WIDTH]])


def test_privileged_expert_plan_and_termination(small):
    env = gym.make("PAD-v0", scenario="merge", privileged=True, **small(duration_s=2.0))
    _, info = env.reset(seed=0)
    plan = info["expert_plan"]
    assert plan.shape == (PLAN_STEPS, 3) and np.isfinite(plan).all()
    assert np.all(np.diff(plan[:, 0]) > 0)  # the expert drives forward along the highway
    steps = 0
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["expert_plan"].astype(np.float32))
        steps += 1
        done = term or trunc
    assert trunc and not term and steps == 4 and info["sim_step"] == 20
    log = env.unwrapped.episode_log()
    assert log.num_steps == 21 and log.plans.shape == (4, PLAN_STEPS, 3)
    assert list(log.plan_steps) == [0, 5, 10, 15]


def test_driving_off_the_road_terminates(small):
    env = gym.make("PAD-v0", scenario="highway", **small(vehicles_count=0, lanes_count=2))
    env.reset(seed=0)
    turn = np.zeros((PLAN_STEPS, 3), np.float32)
    turn[:, 0] = 6.0 * PLAN_TIMES_S
    turn[:, 1] = 6.0 * PLAN_TIMES_S  # 45 degrees to the left: off the 2-lane road in seconds
    for _ in range(10):
        _, _, term, trunc, info = env.step(turn)
        if term:
            break
    assert term and info["events"]["off_road"] == 1.0 and info["events"]["lane_violation"] == 1.0


def test_render_rgb_array(small):
    env = gym.make("PAD-v0", scenario="roundabout", render_mode="rgb_array", **small())
    env.reset(seed=0)
    env.step(cruise(8.0))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


def test_record_video_wrapper_works(small, tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = gym.make("PAD-v0", scenario="highway", render_mode="rgb_array",
                   **small(vehicles_count=2, duration_s=1.0))
    folder = tmp_path / "videos"  # a new folder: RecordVideo warns when it overwrites one
    env = RecordVideo(env, str(folder), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(cruise(20.0))
        done = term or trunc
    env.close()
    assert list(folder.glob("*.mp4"))


def test_privileged_info_names_the_crashed_vehicles(small):
    env = gym.make("PAD-v0", scenario="highway", privileged=True, **small(vehicles_count=4))
    _, info = env.reset(seed=0)
    assert info["actor_crashed"].dtype == np.int64 and info["actor_crashed"].size == 0
    pad = env.unwrapped
    other = next(v for v in pad._scenario.road.vehicles if v is not pad._scenario.ego)
    other.crashed = True  # as highway-env marks two vehicles that collide
    _, _, _, _, info = env.step(info["expert_plan"].astype(np.float32))
    assert info["actor_crashed"].tolist() == [pad._vid(other)]
    assert pad._vid(other) in info["labels"]["actor_ids"]
    assert "actor_crashed" not in gym.make("PAD-v0", scenario="highway",
                                           **small(vehicles_count=4)).reset(seed=0)[1]
