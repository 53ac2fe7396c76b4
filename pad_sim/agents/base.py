"""The planner interface: :class:`Agent` and the :class:`Plan` it returns.

An agent maps ``(obs, info)`` from PAD-v0 to a :class:`Plan`, whose ``trajectory`` is a
``(T, 3)`` float array of (x, y, heading) waypoints in the ego frame at planning time, at
``PLAN_TIMES_S``: the env's action. ``act`` (public) calls ``plan`` (the agent's own method),
validates the trajectory against the action space and times the call.
"""

from __future__ import annotations

import dataclasses
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pad_sim.conventions import PLAN_STEPS, outside_action_space

__all__ = ["FUTURE_LABEL_KEYS", "PRIVILEGED_INFO_KEYS", "Agent", "Plan", "agent_view"]


FUTURE_LABEL_KEYS = ("actor_future_boxes", "actor_future_valid", "expert_future")
"""The ``info["labels"]`` keys that hold the future (:mod:`pad_sim.envs.labels`): known in open
loop and in replayed traffic, where they come from the log."""
PRIVILEGED_INFO_KEYS = ("expert_plan", "actor_crashed")
"""The ``info`` keys a privileged env adds (:mod:`pad_sim.envs.pad_env`)."""


def agent_view(info: Mapping[str, Any], agent: Any) -> Mapping[str, Any]:
    """What ``agent`` is given of a PAD-v0 ``info``: all of it for a privileged agent
    (``agent.privileged``); otherwise ``info`` without :data:`PRIVILEGED_INFO_KEYS` and with
    ``labels`` less :data:`FUTURE_LABEL_KEYS` (the actors now and the map stay).
    :meth:`Agent.act` hands its ``plan`` this, whoever calls it (the benchmark, the DAgger
    recorder, a diagnostic, a user's loop), and the drivers hand ``reset`` the same, so a
    non-privileged planner cannot read the logged future, by mistake or otherwise, in open loop
    or in replayed traffic. ``info`` itself is not changed."""
    if getattr(agent, "privileged", False):
        return info
    view = {k: v for k, v in info.items() if k not in PRIVILEGED_INFO_KEYS}
    labels = info.get("labels")
    if labels is not None:
        view["labels"] = {k: v for k, v in labels.items() if k not in FUTURE_LABEL_KEYS}
    return view


@dataclass(frozen=True, eq=False)
class Plan:
    """One planning step's result. Only ``trajectory`` is required; the rest is what the agent
    computed on the way (None where it has no such thing)."""

    trajectory: np.ndarray
    """``(T, 3)`` (x, y, heading) in the ego frame at ``PLAN_TIMES_S``: the env's action."""
    cost_volume: np.ndarray | None = None
    """``(T, H, W)``: the cost volume the trajectory is the argmin of (cost-volume planners)."""
    learned_cost_volume: np.ndarray | None = None
    """``(T, H, W)``: the network's own cost volume, before any term a planner spec adds."""
    attention: np.ndarray | None = None
    """``(H', W')`` float32 0/1: the attention mask that gated the backbone (masked agents)."""
    occupancy: np.ndarray | None = None
    """``(T, H, W)``: the forecast occupancy the planner added to its cost (planner specs)."""
    off_road: np.ndarray | None = None
    """``(H, W)``: the off-road map the planner added to its cost (planner specs)."""
    candidates: np.ndarray | None = None
    """``(N, T, 3)``: the sampled candidates the trajectory was chosen among."""
    candidate_costs: np.ndarray | None = None
    """``(N,)``: each candidate's cost (the trajectory is the argmin)."""
    cost_terms: Mapping[str, np.ndarray] | None = None
    """Name -> ``(N,)``: the terms ``candidate_costs`` sums (privileged planner)."""
    stats: Mapping[str, float] = field(default_factory=dict)
    """Per-plan numbers for benchmark records (``backbone_gflops``, ``sparsity``, ...)."""
    latency_s: float = float("nan")
    """Wall time of ``Agent.plan`` [s], set by :meth:`Agent.act`."""


class Agent(ABC):
    """Base class of every PAD planner."""

    name: str = "agent"
    privileged: bool = False
    """True if the agent reads ground truth from ``info`` (scene, labels, expert_plan)."""

    def reset(self, info: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        """Called at the start of every episode with the reset ``info``."""

    @abstractmethod
    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        """Return this step's :class:`Plan`."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        """Plan on :func:`agent_view` of ``info`` (no logged future for a non-privileged agent),
        validate the trajectory (shape, finite, within the action space's bounds) and time the
        plan (``Plan.latency_s``). A bad plan is a ``ValueError`` that says what is wrong."""
        seen = agent_view(info, self)
        t0 = time.perf_counter()
        result = self.plan(obs, seen)
        latency = time.perf_counter() - t0
        if not isinstance(result, Plan):
            raise TypeError(f"agent {self.name!r}: plan() must return a Plan, "
                            f"got {type(result).__name__}")
        traj = np.asarray(result.trajectory, dtype=np.float64)
        check_trajectory(traj, self.name)
        return dataclasses.replace(result, trajectory=traj, latency_s=latency)


def check_trajectory(traj: np.ndarray, agent: str) -> None:
    """Raise ``ValueError`` naming the problem unless ``traj`` is a finite ``(T, 3)`` plan within
    the action space's bounds (:data:`pad_sim.conventions.ACTION_LOW` / ``ACTION_HIGH``)."""
    where = f"agent {agent!r} returned an invalid plan"
    if traj.shape != (PLAN_STEPS, 3):
        raise ValueError(f"{where}: shape {traj.shape}, expected ({PLAN_STEPS}, 3)")
    bad = ~np.isfinite(traj)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        raise ValueError(f"{where}: waypoint {t} has a non-finite {'xyh'[k]} ({traj[t, k]})")
    if (why := outside_action_space(traj)) is not None:
        raise ValueError(f"{where}: {why}")
