"""Hand-built EpisodeLogs with known answers for the benchmark tests.

Road: a straight two-lane road along +x (PAD world frame, y left), x in [-100, 400] m.
Lane 0: y in [-2, 2] (centre y = 0); lane 1: y in [2, 6]. Solid lines at y = -2 and y = 6
(road edges), dashed line at y = 2. The ego is vehicle 0, 4.5 m x 2 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.conventions import PLAN_STEPS, STATE_DIM, State
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.scene import MapGeometry

DT = 0.1
PLAN_EVERY = 5
LENGTH, WIDTH = 4.5, 2.0


def road() -> MapGeometry:
    x = np.array([-100.0, 400.0])

    def line(y: float) -> np.ndarray:
        return np.stack([x, np.full(2, y)], -1)

    def rect(y0: float, y1: float) -> np.ndarray:
        return np.array([[-100, y0], [400, y0], [400, y1], [-100, y1]], dtype=np.float64)

    return MapGeometry(
        centerlines=(line(0.0), line(4.0)), solid_lines=(line(-2.0), line(6.0)),
        dashed_lines=(line(2.0),), lane_polygons=(rect(-2, 2), rect(2, 6)), route=line(0.0),
    )


def vehicle_track(x0: float, y0: float, heading: float, speed: float, steps: int) -> np.ndarray:
    """(S, STATE_DIM) constant-velocity track."""
    t = np.arange(steps) * DT
    s = np.zeros((steps, STATE_DIM))
    s[:, State.X] = x0 + speed * np.cos(heading) * t
    s[:, State.Y] = y0 + speed * np.sin(heading) * t
    s[:, State.HEADING] = heading
    s[:, State.SPEED] = speed
    s[:, State.LENGTH] = LENGTH
    s[:, State.WIDTH] = WIDTH
    s[:, State.HEIGHT] = 1.5
    return s


def build_log(tracks: list[np.ndarray], *, events: dict[str, np.ndarray] | None = None,
              meta: dict | None = None) -> EpisodeLog:
    """EpisodeLog from per-vehicle tracks (vehicle 0 = ego); plans every PLAN_EVERY steps are
    the ego's own logged future (ego frame); events default to zeros, route progress = ego x."""
    states = np.stack(tracks, 1)  # (S, V, 7)
    s = states.shape[0]
    ev = np.zeros((s, len(EVENT_NAMES)))
    ev[:, EVENT_NAMES.index("route_progress_m")] = states[:, 0, State.X] - states[0, 0, State.X]
    for name, col in (events or {}).items():
        ev[:, EVENT_NAMES.index(name)] = col
    steps = np.arange(0, s, PLAN_EVERY)
    plans = np.zeros((len(steps), PLAN_STEPS, 3))
    return EpisodeLog(
        states=states, valid=np.isfinite(states[..., 0]), plans=plans,
        plan_steps=steps.astype(np.int64), events=ev,
        collided_with=np.full(s, -1, dtype=np.int64), map=road(),
        meta={"scenario": "highway", "seed": 0, "sim_dt_s": DT, "plan_every": PLAN_EVERY,
              "config": {}, **(meta or {})},
    )


@pytest.fixture
def make_log():
    return build_log


@pytest.fixture
def track():
    return vehicle_track


@pytest.fixture(autouse=True, scope="session")
def _private_log_cache(tmp_path_factory):
    """Benchmark runs in tests (and the CLI subprocesses they start) share one expert-log
    cache of their own, never the user's ~/.cache/pad-sim."""
    import os

    from pad_sim.config import CACHE_ENV

    old = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = str(tmp_path_factory.mktemp("pad-cache"))
    yield
    if old is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = old
