"""The ego-history channel: the ego's own recent footprints, known answers on a hand-built log."""

import numpy as np

from pad_sim.conventions import PLAN_STEPS, STATE_DIM, State
from pad_sim.envs.frames import ego_history
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.grid import GridSpec
from pad_sim.scene import MapGeometry


def _straight_log(speed_mps: float, steps: int = 12, dt: float = 0.1) -> EpisodeLog:
    states = np.zeros((steps, 1, STATE_DIM))
    states[:, 0, State.X] = speed_mps * dt * np.arange(steps)
    states[:, 0, State.SPEED] = speed_mps
    states[:, 0, State.LENGTH], states[:, 0, State.WIDTH] = 4.0, 2.0
    return EpisodeLog(
        states=states, valid=np.ones((steps, 1), bool), plans=np.zeros((0, PLAN_STEPS, 3)),
        plan_steps=np.zeros(0, np.int64), events=np.zeros((steps, len(EVENT_NAMES))),
        collided_with=-np.ones(steps, np.int64),
        map=MapGeometry(centerlines=(), solid_lines=(), dashed_lines=(), lane_polygons=()),
        meta={"sim_dt_s": dt},
    )


def test_current_footprint_is_one_and_older_poses_trail_behind():
    grid = GridSpec(x_min_m=-16.0, x_max_m=16.0, y_half_m=8.0, resolution_m=0.5)
    h = ego_history(_straight_log(10.0), step=11, sweeps=10, grid=grid)
    # Current 4 x 2 m box: rows for x in [-2, 2] (32 + [-4, 4) px), columns for y in [-1, 1].
    assert (h[28:36, 14:18] == 1.0).all()
    assert h[:, :14].max() == 0.0 and h[:, 18:].max() == 0.0
    # The ego moves 1 m (2 rows) per step and newer poses are drawn on top, so the pose k steps
    # ago shows as its last 2 rows: rows 34 + 2k, 35 + 2k with value 1 - k / 10.
    for k in range(1, 10):
        assert (h[34 + 2 * k : 36 + 2 * k, 14:18] == np.float32(1 - k / 10)).all()
    assert h[54:, :].max() == 0.0  # nothing older than 9 steps
    # Faster ego -> longer trail.
    slow = ego_history(_straight_log(2.0), step=11, sweeps=10, grid=grid)
    assert (slow > 0).sum() < (h > 0).sum()


def test_first_step_shows_only_the_current_pose():
    grid = GridSpec(x_min_m=-8.0, x_max_m=8.0, y_half_m=4.0, resolution_m=0.5)
    h = ego_history(_straight_log(10.0), step=0, sweeps=10, grid=grid)
    assert set(np.unique(h)) == {0.0, 1.0} and (h == 1.0).sum() == 8 * 4
