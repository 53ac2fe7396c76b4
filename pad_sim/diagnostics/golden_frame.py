"""The golden frame: one fixed planning frame that the golden regression test
(``tests/agents/test_golden.py``) and the plan-time benchmark (``benchmarks/plan_time.py``) plan on.

:data:`LOG` is a recorded 6 s roundabout expert log (seed 7, outside every suite's and the
training seeds: ``python -m pad_sim.envs.record --scenario roundabout --seeds 7 --set
duration_s=6``); its planning step :data:`STEP` (the ego curving at 4.3 m/s among six vehicles)
is the golden frame. The log ships with a checkout's ``tests/data/golden/``, not with the
installed package: :func:`frame` says so when it is missing. The log is read, never re-recorded:
a recording of the same seed by later code need not reproduce it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.config import REPO_ROOT
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import load
from pad_sim.train.dataset import env_config_of

GOLDEN_DIR = REPO_ROOT / "tests" / "data" / "golden"
"""The golden data of a checkout: the log, the stored frame and each agent's golden outputs."""
LOG = GOLDEN_DIR / "frame_log.npz"
"""The golden expert log."""
STEP = 30
"""The golden frame's planning step in :data:`LOG` (simulation steps from the start)."""


def frame(log: str | Path = LOG, step: int = STEP) -> tuple[np.ndarray, dict[str, Any]]:
    """``(obs, info)`` of planning step ``step`` of the expert log ``log`` (default: the golden
    frame), observed now through :func:`pad_sim.envs.frames.observe` with the log's own env
    config. ``FileNotFoundError`` naming the path when the log is not there (an installed package
    without a checkout)."""
    log = Path(log)
    if not log.is_file():
        raise FileNotFoundError(f"no golden log at {log}: it ships with a pad-sim checkout's "
                                "tests/data/golden/, not with the installed package")
    episode = load(log)
    return observe(episode, step, env_config_of(episode), FrameCache())
