"""The planner interface and the agent registry.

An agent maps ``(obs, info)`` from PAD-v0 to a plan: a ``(T, 3)`` float array of
(x, y, heading) waypoints in the ego frame at planning time, at ``PLAN_TIMES_S``.
``act`` (public) validates and times ``plan`` (the agent's own method).
"""

from __future__ import annotations

import importlib
import time
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from pad_sim.conventions import PLAN_STEPS


class Agent(ABC):
    """Base class of every PAD planner."""

    name: str = "agent"
    privileged: bool = False
    """True if the agent reads ground truth from ``info`` (scene, labels, expert_plan)."""

    def __init__(self) -> None:
        self.last_latency_s: float = float("nan")
        self.last_attention: np.ndarray | None = None  # (H', W') binary mask, learned agents
        self.last_cost_volume: np.ndarray | None = None  # (T, H, W), cost-volume agents

    def reset(self, info: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        """Called at the start of every episode with the reset ``info``."""

    @abstractmethod
    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Return a ``(T, 3)`` plan in the ego frame."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Plan, validate the plan and time it (``last_latency_s``)."""
        t0 = time.perf_counter()
        traj = np.asarray(self.plan(obs, info), dtype=np.float64)
        self.last_latency_s = time.perf_counter() - t0
        if traj.shape != (PLAN_STEPS, 3) or not np.isfinite(traj).all():
            raise ValueError(f"agent {self.name!r} returned an invalid plan of shape {traj.shape}")
        return traj

    def stats(self) -> dict[str, float]:
        """Per-plan compute statistics for benchmark records (learned agents override):
        ``backbone_gflops`` and ``sparsity``."""
        return {}


# name -> "module:factory". Factories are imported on first use, so importing pad_sim never
# imports torch; learned agents register here too.
AGENT_FACTORIES: dict[str, str] = {}
LEARNED_FACTORY = "pad_sim.agents.learned:make_learned"
"""The one factory of the learned agents (bound with ``name=``)."""
_BOUND: dict[str, dict[str, Any]] = {}


def register_agent(name: str, target: str, /, **bound: Any) -> None:
    """Register ``target`` ("module:callable") under ``name``; ``bound`` keyword arguments are
    passed to every call (e.g. ``name=`` for the one factory of the learned agents)."""
    AGENT_FACTORIES[name] = target
    _BOUND[name] = dict(bound)


def agent_names() -> list[str]:
    return sorted(AGENT_FACTORIES)


class UnknownAgentError(ValueError):
    """An agent spec names no registered agent (the message lists the valid ones)."""


def resolve_agent(spec: str) -> tuple[str, dict[str, Any]]:
    """``(registered name, keyword arguments)`` an agent spec builds: ``"NAME@vK"`` is version K
    of a learned agent's weights (``version=K``; :mod:`pad_sim.agents.versions`), and
    ``"NAME+forecast[W[gG][oO]][+map[W[mM]]]"`` a learned agent with its forecasts and / or the
    drivable area in its cost (:func:`pad_sim.agents.versions.planner_variant`). Unknown names
    fail with the valid choices (:class:`UnknownAgentError`); a known name with an impossible
    option fails with a plain ``ValueError`` saying why."""
    from pad_sim.agents.versions import planner_variant, split_spec

    name, version = split_spec(spec)
    kwargs: dict[str, Any] = {} if version is None else {"version": version}
    variant = planner_variant(name) if name not in AGENT_FACTORIES else None
    if variant is not None and variant[0] in AGENT_FACTORIES:
        base, terms = variant
        if AGENT_FACTORIES[base] != LEARNED_FACTORY or set(terms) & set(_BOUND[base]):
            raise ValueError(f"agent {spec!r}: only learned agents have a cost to add forecasts "
                             f"or the map to, and {base!r} is not one (or has them already)")
        name = base
        kwargs.update(planner_additions(terms))
    if name not in AGENT_FACTORIES:
        raise UnknownAgentError(f"unknown agent {name!r}; valid agents: {agent_names()}")
    return name, kwargs


def planner_additions(terms: dict[str, dict[str, float]]) -> dict[str, Any]:
    """The ``forecast_cost`` / ``map_cost`` objects of parsed variant terms
    (:func:`pad_sim.agents.versions.planner_variant`): the fields given, or the default
    variant's (:data:`pad_sim.agents.registry.FORECAST_VARIANT`, ``MAP_VARIANT``) for a term
    spelled without numbers."""
    from pad_sim.agents.forecast_cost import ForecastCost
    from pad_sim.agents.map_cost import MapCost
    from pad_sim.agents.registry import FORECAST_VARIANT, MAP_VARIANT

    out: dict[str, Any] = {}
    if "forecast_cost" in terms:
        f = terms["forecast_cost"]
        out["forecast_cost"] = ForecastCost(**f) if f else FORECAST_VARIANT
    if "map_cost" in terms:
        f = terms["map_cost"]
        out["map_cost"] = MapCost(**f) if f else MAP_VARIANT
    return out


def make_agent(name: str, /, **kwargs: Any) -> Agent:
    """Build a registered agent from its spec (:func:`resolve_agent`)."""
    name, extra = resolve_agent(name)
    module, attr = AGENT_FACTORIES[name].split(":")
    return getattr(importlib.import_module(module), attr)(**_BOUND.get(name, {}), **extra,
                                                          **kwargs)
