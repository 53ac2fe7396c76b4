"""``info["labels"]["actor_lidar_points"]``: each actor's LiDAR returns over the input's sweeps,
known answers on a hand-built log (a truck hides one car for the whole second, another only
after it moves behind the truck)."""

import numpy as np

from pad_sim import lidar
from pad_sim.conventions import PLAN_STEPS, STATE_DIM, State
from pad_sim.envs.config import EnvConfig
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.scene import MapGeometry

STEPS = 16


def _log() -> EpisodeLog:
    states = np.zeros((STEPS, 5, STATE_DIM))
    size = {State.LENGTH: 4.5, State.WIDTH: 1.9, State.HEIGHT: 1.5}
    for slot in range(5):
        for k, v in size.items():
            states[:, slot, k] = v
    states[:, 1, [State.X, State.LENGTH, State.WIDTH, State.HEIGHT]] = 12.0, 8.0, 2.5, 3.2  # truck
    states[:, 2, State.X] = 25.0  # behind the truck at every step
    states[:, 3, [State.X, State.Y]] = 25.0, 8.0  # in the open at every step
    states[:4, 4, [State.X, State.Y]] = 25.0, -8.0  # in the open for steps 0 - 3 ...
    states[4:, 4, State.X] = 40.0  # ... then behind the truck
    road = np.array([[-20.0, -12.0], [70.0, -12.0], [70.0, 12.0], [-20.0, 12.0]])
    return EpisodeLog(
        states=states, valid=np.ones((STEPS, 5), bool), plans=np.zeros((0, PLAN_STEPS, 3)),
        plan_steps=np.zeros(0, np.int64), events=np.zeros((STEPS, len(EVENT_NAMES))),
        collided_with=-np.ones(STEPS, np.int64),
        map=MapGeometry(centerlines=(), solid_lines=(), dashed_lines=(), lane_polygons=(road,)),
        meta={"sim_dt_s": 0.1},
    )


def test_returns_count_every_sweep_of_the_input_against_the_box_of_its_step():
    log, cfg = _log(), EnvConfig()
    cache = FrameCache()
    _, info = observe(log, 11, cfg, cache)  # sweeps of steps 2 .. 11
    labels = info["labels"]
    assert labels["actor_ids"].tolist() == [1, 2, 3, 4]
    seen = labels["actor_lidar_points"]
    assert seen.dtype == np.int64 and seen.shape == (4,)
    # Independent count: each sweep's points near each actor's box at that step.
    expect = np.zeros(4, np.int64)
    for k in range(2, 12):
        pts = lidar.sweep(log.scene(k), cfg.lidar)
        for i, slot in enumerate([1, 2, 3, 4]):
            b = log.states[k, slot]
            d = pts[:, :2] - b[[State.X, State.Y]]
            expect[i] += int(((np.abs(d[:, 0]) <= b[State.LENGTH] / 2 + 0.05)
                              & (np.abs(d[:, 1]) <= b[State.WIDTH] / 2 + 0.05)).sum())
    assert seen.tolist() == expect.tolist()
    assert seen[0] > 0 and seen[2] > 0
    assert seen[1] == 0  # hidden for the whole second
    assert seen[3] > 0  # seen at steps 2 and 3, hidden now: the input still holds it
    _, later = observe(log, 13, cfg, cache)  # sweeps 4 .. 13: hidden in all of them
    assert later["labels"]["actor_lidar_points"][3] == 0
    # The cache gives what a fresh one gives.
    _, fresh = observe(log, 13, cfg, FrameCache())
    assert later["labels"] == fresh["labels"]
