"""Every agent PAD knows, by name: the one source of agent names, factories and descriptions.

:data:`AGENTS` maps a name to its factory (``"module:callable"``, imported on first use by
:func:`pad_sim.agents.factory.make_agent`, so importing this module never imports torch) and its
one-line description (``--help``, the README's agent table). :data:`LEARNED` is the single place a
learned network is named: the agent factory, the agent card check (``[model]`` mask / backbone),
the training task (:mod:`pad_sim.train.tasks`) and the training recipe read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["AGENTS", "LEARNED", "LEARNED_FACTORY", "SHIPPED_LEARNED", "AgentEntry",
           "LearnedSpec", "agent_description", "agent_names", "register_agent"]

LEARNED_FACTORY = "pad_sim.agents.learned:make_learned"
"""The one factory of the learned agents (bound with ``name=``)."""


@dataclass(frozen=True)
class AgentEntry:
    """A registered agent: how to build it and what it is."""

    target: str
    """``"module:callable"``: the factory."""
    description: str = ""
    """One line: what the agent is."""
    bound: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments passed to every call of the factory (e.g. ``name=``)."""


AGENTS: dict[str, AgentEntry] = {}
"""Name -> :class:`AgentEntry` of every agent (reference, privileged and learned)."""


def register_agent(name: str, target: str, /, description: str = "", **bound: Any) -> None:
    """Register ``target`` ("module:callable") under ``name``; ``bound`` keyword arguments are
    passed to every call (e.g. ``name=`` for the one factory of the learned agents)."""
    AGENTS[name] = AgentEntry(target, description, dict(bound))


def agent_names() -> list[str]:
    """Every registered agent's name, sorted."""
    return sorted(AGENTS)


def agent_description(name: str) -> str:
    """The one-line description of a registered agent ("" for an unknown name)."""
    entry = AGENTS.get(name)
    return entry.description if entry is not None else ""


@dataclass(frozen=True, kw_only=True)
class LearnedSpec:
    """One trainable network: what it is, how it trains, how it ships."""

    name: str
    """Registry / training name (``python -m pad_sim.train --agent NAME``)."""
    model: tuple[tuple[str, str], ...]
    """ModelConfig keys the agent fixes (its card must have them; ``--model`` cannot override)."""
    fast_paths: tuple[bool, bool]
    """(bf16 autocast, channels_last) when training with ``auto``: on for the networks whose
    steps they make faster (the measurement: docs/training.md, "What a training step costs");
    bf16 only on a CPU with native bf16 (``pad_sim.train.loop.cpu_has_native_bf16``)."""
    description: str
    """One line: what the agent is (``--help``, README, the card a recipe exports); how it was
    trained is the card's ``[training]``, not this line."""
    task: str = "planner"
    """Training task kind (:data:`pad_sim.train.tasks.TASKS`): planner, attention (Gumbel noise
    annealed per step) or segmentation."""
    shipped: bool = True
    """A PAD agent with a card ``agents/<name>.toml`` (False: a training-only network)."""
    needs_seg_checkpoint: bool = False
    """Training needs ``--seg-checkpoint`` (a trained ``vehicle-seg``)."""

    @property
    def model_keys(self) -> dict[str, str]:
        return dict(self.model)


_CROSS = ("backbone", "cross-scale")
LEARNED: dict[str, LearnedSpec] = {s.name: s for s in (
    LearnedSpec(name="dense", model=(("mask", "none"), _CROSS), fast_paths=(True, True),
                description="SA-NMP backbone without a mask (dense)"),
    LearnedSpec(name="nmp", model=(("mask", "none"), ("backbone", "nmp")), fast_paths=(True, True),
                description="the original NMP backbone (5 blocks, multi-scale concatenation at "
                            "1/4), CPU-sized"),
    LearnedSpec(name="road-mask", model=(("mask", "road"), _CROSS), fast_paths=(True, True),
                description="SA-NMP backbone gated by the drivable-area mask"),
    LearnedSpec(name="vehicle-mask", model=(("mask", "vehicle"), _CROSS),
                fast_paths=(True, True), needs_seg_checkpoint=True,
                description="SA-NMP backbone gated by a vehicle mask (dilated 3 m) from a "
                            "separately trained LiDAR segmentation net"),
    LearnedSpec(name="sa-nmp", model=(("mask", "learned"), _CROSS), fast_paths=(True, True),
                task="attention",
                description="SA-NMP: learned Gumbel-sigmoid attention gating the backbone"),
    LearnedSpec(name="proximity-mask", model=(("mask", "proximity"), _CROSS),
                fast_paths=(True, True),
                description="SA-NMP backbone gated by a disc around the ego sized to SA-NMP's "
                            "sparsity"),
    LearnedSpec(name="vehicle-seg", model=(("mask", "none"),), fast_paths=(False, True),
                shipped=False, task="segmentation",
                description="vehicle occupancy segmentation from the LiDAR channels (the mask "
                            "of vehicle-mask)"),
)}
"""Every learned network by name, in export order."""

SHIPPED_LEARNED: tuple[str, ...] = tuple(n for n, s in LEARNED.items() if s.shipped)
"""The learned PAD agents (each has a card ``agents/<name>.toml``)."""

register_agent("expert", "pad_sim.agents.reference:ExpertAgent",
               description="the yielding IDM/MOBIL expert's plan (privileged)")
register_agent("constant-velocity", "pad_sim.agents.reference:ConstantVelocityAgent",
               description="keeps its speed and heading")
register_agent("pdm-closed", "pad_sim.agents.pdm_closed:PdmClosedAgent",
               description="PDM-Closed on PAD: samples trajectories, scores them on the current "
                           "boxes and the map, cars at constant speed along their lanes")
register_agent("privileged-cost", "pad_sim.agents.oracle:PrivilegedCostAgent",
               description="samples trajectories, scores them on ground-truth costs "
                           "(PDM-Closed-like, privileged)")
for _name in SHIPPED_LEARNED:
    register_agent(_name, LEARNED_FACTORY, description=LEARNED[_name].description, name=_name)
