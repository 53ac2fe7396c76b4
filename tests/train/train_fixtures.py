"""Helpers of the training tests: hand-built tiny logs and a tiny network configuration."""

from __future__ import annotations

import numpy as np

from pad_sim.conventions import STATE_DIM
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.scene import MapGeometry

LANE_W = 4.0
TINY_GRID = {"x_min_m": -8.0, "x_max_m": 24.0, "y_half_m": 8.0, "resolution_m": 0.5}
"""A 64 x 32 raster: small enough for fast tests, divisible by 16 for the NMP backbone."""
TINY_MODEL = ("width=8", "branch_width=8", "depth=1", "feature_width=16", "head_width=8",
              "attention_width=4")
"""--model overrides of a tiny network."""
TINY_LOSS = ("num_negatives=8",)


def synthetic_log(seed: int, *, steps: int = 60, collide: bool = False,
                  grid: dict | None = None) -> EpisodeLog:
    """A straight 3-lane road (lanes centred at y = 0, 4, 8 m), ego in lane 0 at 20 m/s and three
    actors at constant speed. ``collide`` marks an expert collision at the last step."""
    from pad_sim.envs.config import make_config

    rng = np.random.default_rng(seed)
    dt = 0.1
    t = np.arange(steps) * dt
    v = 4
    states = np.full((steps, v, STATE_DIM), np.nan)
    starts = [(0.0, 0.0, 20.0), (25.0 + 10 * rng.random(), 0.0, 18.0),
              (10.0 * rng.random(), LANE_W, 22.0), (-12.0, 2 * LANE_W, 21.0)]
    for i, (x0, y0, sp) in enumerate(starts):
        states[:, i, 0] = x0 + sp * t
        states[:, i, 1] = y0
        states[:, i, 2] = 0.0
        states[:, i, 3] = sp
        states[:, i, 4:7] = (4.8, 2.0, 1.5)
    length = 2000.0
    xs = np.linspace(-100.0, length, 60)
    line = lambda y: np.stack([xs, np.full_like(xs, y)], 1)  # noqa: E731
    road = MapGeometry(
        centerlines=tuple(line(k * LANE_W) for k in range(3)),
        solid_lines=(line(-LANE_W / 2), line(2.5 * LANE_W)),
        dashed_lines=(line(LANE_W / 2), line(1.5 * LANE_W)),
        lane_polygons=tuple(
            np.array([[-100.0, (k - 0.5) * LANE_W], [length, (k - 0.5) * LANE_W],
                      [length, (k + 0.5) * LANE_W], [-100.0, (k + 0.5) * LANE_W]])
            for k in range(3)
        ),
        route=line(0.0),
    )
    events = np.zeros((steps, len(EVENT_NAMES)))
    collided = np.full(steps, -1, np.int64)
    if collide:
        events[-1, EVENT_NAMES.index("collision")] = 1.0
        collided[-1] = 1
    cfg = make_config("highway", duration_s=steps * dt, grid=grid or TINY_GRID)
    plan_steps = np.arange(0, steps, 5)
    return EpisodeLog(
        states=states, valid=np.ones((steps, v), bool),
        plans=np.zeros((len(plan_steps), 6, 3)), plan_steps=plan_steps, events=events,
        collided_with=collided, map=road,
        meta={"scenario": "highway", "seed": seed, "sim_dt_s": dt, "plan_every": 5,
              "config": cfg.to_dict(), "summary": {"collision": collide}},
    )
