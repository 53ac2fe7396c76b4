"""Replaying a recorded expert log through PAD-v0, for the tests that check a replay."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pad_sim.episode_log import EpisodeLog


def replay_plans(log: EpisodeLog, scenario: str, *, reset_seed: int | None = None,
                 **env_kwargs: Any) -> tuple[gym.Env, EpisodeLog]:
    """Drive the log's own plans in non-reactive traffic replayed from the log (``reset_seed``:
    the seed given to ``reset``, which a replay ignores); return the env and its episode log
    (which must equal ``log`` over its steps)."""
    env = gym.make("PAD-v0", scenario=scenario, traffic="nonreactive", log=log, **env_kwargs)
    env.reset(seed=reset_seed)
    for plan in log.plans:
        _, _, term, trunc, _ = env.step(plan.astype(np.float32))
        if term or trunc:
            break
    return env, env.unwrapped.episode_log()
