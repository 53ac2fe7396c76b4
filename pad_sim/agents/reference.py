"""Reference planners: the expert and constant velocity (the privileged planner
``privileged-cost`` is :mod:`pad_sim.agents.oracle`).

- :class:`ExpertAgent` (privileged): replays ``info["expert_plan"]`` (the env's yielding
  IDM/MOBIL expert). Needs ``gym.make("PAD-v0", privileged=True)``.
- :class:`ConstantVelocityAgent`: keeps the current speed and heading (a straight line at
  ``info["ego_speed_mps"]``): the naive baseline.

Everything is in the ego frame at planning time (:mod:`pad_sim.conventions`). Plans are
``(T, 3)`` (x, y, heading) at ``PLAN_TIMES_S``. This module imports neither torch nor the env.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pad_sim.agents.base import Agent, Plan
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, Waypoint

__all__ = ["ConstantVelocityAgent", "ExpertAgent", "constant_velocity_plan"]


def _require(info: dict[str, Any], key: str, agent: str) -> Any:
    if key not in info:
        raise ValueError(
            f"agent {agent!r} needs info[{key!r}], which only a privileged env provides: create "
            f"it with gym.make('PAD-v0', ..., privileged=True)"
        )
    return info[key]


class ExpertAgent(Agent):
    """Returns the env's expert plan ``info["expert_plan"]`` (privileged)."""

    name = "expert"
    privileged = True

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        plan = np.asarray(_require(info, "expert_plan", self.name), dtype=np.float64)
        if plan.shape != (PLAN_STEPS, 3):
            raise ValueError(f"info['expert_plan'] must be ({PLAN_STEPS}, 3), got {plan.shape}")
        return Plan(trajectory=plan.copy())


def constant_velocity_plan(speed_mps: float, times_s: np.ndarray = PLAN_TIMES_S) -> np.ndarray:
    """Straight ahead at constant speed: ``x = v t``, ``y = 0``, heading 0; ``(T, 3)``.

    Negative speeds are treated as 0 (plans never reverse).
    """
    v = max(float(speed_mps), 0.0)
    plan = np.zeros((len(times_s), 3))
    plan[:, Waypoint.X] = v * np.asarray(times_s, dtype=np.float64)
    return plan


class ConstantVelocityAgent(Agent):
    """Keeps the current speed and heading: the naive baseline (not privileged)."""

    name = "constant-velocity"
    privileged = False

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        speed = float(info["ego_speed_mps"])
        if not np.isfinite(speed):
            raise ValueError(f"info['ego_speed_mps'] must be finite, got {speed}")
        return Plan(trajectory=constant_velocity_plan(speed))
