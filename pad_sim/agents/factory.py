"""Building agents from what a user names: an agent, a planner spec, a spec file, a version.

:func:`make_agent` takes

- a registered agent's name (``"expert"``, ``"sa-nmp"``: :mod:`pad_sim.agents.registry`);
- a named planner spec (``"sa-nmp-driving"``: ``pad_sim/planners/<name>.toml``);
- a path to a planner spec TOML file (``"my_planner.toml"``);
- a :class:`~pad_sim.agents.spec.PlannerSpec`;

each optionally with ``@vK`` for version K of the weights (``"sa-nmp@v4"``). Factories are
imported on first use, so importing this module never imports torch.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any

from pad_sim.agents.base import Agent
from pad_sim.agents.cards import AGENTS_DIR, card_info
from pad_sim.agents.registry import AGENTS, LEARNED_FACTORY, agent_names
from pad_sim.agents.spec import (
    PlannerSpec,
    default_spec,
    load_planner_spec,
    named_planner_spec,
    planner_spec_names,
)
from pad_sim.config import load_toml
from pad_sim.provenance import NO_WEIGHTS, with_weights

__all__ = ["UnknownAgentError", "agent_label", "agent_provenance", "agent_weights", "make_agent",
           "resolve_planner", "split_version"]

_VERSION = re.compile(r"(?P<name>.+)@v(?P<version>[1-9][0-9]*)")


class UnknownAgentError(ValueError):
    """A name that is no agent, no named planner spec and no spec file (the message lists the
    valid ones)."""


def split_version(text: str) -> tuple[str, int | None]:
    """``"sa-nmp@v2"`` -> ``("sa-nmp", 2)``; ``"sa-nmp"`` -> ``("sa-nmp", None)``."""
    if "@" not in text:
        return text, None
    m = _VERSION.fullmatch(text)
    if m is None:
        raise ValueError(f"bad agent {text!r}: write NAME or NAME@vK (e.g. sa-nmp@v4)")
    return m["name"], int(m["version"])


def _is_spec_file(text: str) -> bool:
    return text.endswith(".toml")


def resolve_planner(agent: str | Path | PlannerSpec) -> tuple[str, PlannerSpec | None]:
    """``(registered name, spec)`` that ``agent`` builds: the spec of a learned planner, None
    for a reference or privileged agent. Unknown names are :class:`UnknownAgentError`; a known
    name with an impossible option (a version of an agent without weights) a ``ValueError``."""
    if isinstance(agent, PlannerSpec):
        return agent.network, agent
    if isinstance(agent, Path):
        agent = str(agent)
    if not isinstance(agent, str):
        raise TypeError(f"an agent is a name, a spec file or a PlannerSpec, "
                        f"got {type(agent).__name__}")
    if _is_spec_file(agent):
        spec = load_planner_spec(agent)
        return spec.network, spec
    name, version = split_version(agent)
    if name in AGENTS:
        if AGENTS[name].target != LEARNED_FACTORY:
            if version is not None:
                raise ValueError(f"agent {name!r} has no weights, so no version {version}")
            return name, None
        return name, default_spec(name).with_version(version)
    if name in planner_spec_names():
        spec = named_planner_spec(name).with_version(version)
        return spec.network, spec
    raise UnknownAgentError(
        f"unknown agent {agent!r}; agents: {agent_names()}; planner specs: "
        f"{planner_spec_names()} (or a path to a spec .toml file, :mod:`pad_sim.agents.spec`)")


def agent_label(agent: str | Path | PlannerSpec) -> str:
    """The name records and reports key on: the agent's name, or its planner spec's
    (``NAME@vK`` for another weights version)."""
    name, spec = resolve_planner(agent)
    return name if spec is None else spec.name


def make_agent(agent: str | Path | PlannerSpec, /, **kwargs: Any) -> Agent:
    """Build the agent ``agent`` names (module docstring); ``kwargs`` go to its factory (e.g.
    ``card=`` or ``model=`` for a learned agent)."""
    name, spec = resolve_planner(agent)
    entry = AGENTS[name]
    module, attr = entry.target.split(":")
    factory = getattr(importlib.import_module(module), attr)  # lazy: torch for learned agents
    if spec is not None:
        kwargs = {"spec": spec, **kwargs}
    return factory(**entry.bound, **kwargs)



_WEIGHTS: dict[tuple[str, int | None, int], dict[str, Any]] = {}
"""(network, version, the shipped card's mtime) -> its weights: a record reads its card once
per process, and a re-exported card is read again."""


def _weights(network: str, version: int | None) -> dict[str, Any]:
    current = AGENTS_DIR / f"{network}.toml"
    key = (network, version, current.stat().st_mtime_ns if current.is_file() else 0)
    if key not in _WEIGHTS:
        info = card_info(network, version)
        if info is None:
            return dict(NO_WEIGHTS)  # not remembered: the card may appear (an export, history)
        _WEIGHTS[key] = {"weights_sha256": info["sha256"], "weights_version": info["version"]}
    return dict(_WEIGHTS[key])


def agent_weights(agent: str | PlannerSpec, card: str | Path | None = None) -> dict[str, Any]:
    """``{"weights_sha256", "weights_version"}`` of the weights ``agent`` loads, from its card
    (read without torch; None for both without weights); with ``card`` (a card outside
    ``agents/``, or the spec's own ``card``) that card's, and ``card`` names its path."""
    if card is not None:
        data = load_toml(card)
        return {"card": str(card), "weights_sha256": data.get("sha256"),
                "weights_version": data.get("version")}
    _, spec = resolve_planner(agent)
    if spec is None:
        return dict(NO_WEIGHTS)
    if spec.card is not None:
        return agent_weights(agent, spec.card)
    return _weights(spec.network, spec.version)


def agent_provenance(agent: str | PlannerSpec, card: str | Path | None = None) -> dict[str, Any]:
    """The provenance a record of ``agent`` carries: the code state, package versions and its
    weights (:func:`pad_sim.provenance.with_weights`, :func:`agent_weights`)."""
    return with_weights(agent_weights(agent, card))
