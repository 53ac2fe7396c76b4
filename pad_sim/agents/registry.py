"""Every agent PAD knows, by name, and the one entry per learned network.

Factories are imported lazily (:mod:`pad_sim.agents.base`), so importing this module never
imports torch. :data:`LEARNED` is the single place a learned agent is named: the agent factory,
the agent card check (``[model]`` mask / backbone), the training task
(:mod:`pad_sim.train.tasks`), the training recipe (:mod:`pad_sim.train.recipes`: the run it is
exported from, the card's description) and the shipped-agent tests all read it.
"""

from __future__ import annotations

from dataclasses import dataclass

from pad_sim.agents.base import LEARNED_FACTORY, register_agent
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.versions import FORECAST_SUFFIX, MAP_SUFFIX


@dataclass(frozen=True, kw_only=True)
class LearnedSpec:
    """One trainable network: what it is, how it trains, how it ships."""

    name: str
    """Registry / training name (``python -m pad_sim.train --agent NAME``)."""
    model: tuple[tuple[str, str], ...]
    """ModelConfig keys the agent fixes (its card must have them; ``--model`` cannot override)."""
    fast_paths: tuple[bool, bool]
    """(bf16 autocast, channels_last) when training with ``auto``: measured on the 2-core CPU,
    batch 4, default grid (s/step fp32 / +channels_last / +both): dense 0.18 / 0.11 / 0.106;
    learned 0.32 / 1.5 / 12 (mask broadcasts break the layout)."""
    description: str
    """One line (the agent card's ``description``)."""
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
                description="SA-NMP backbone without a mask (dense pre-training of every masked "
                            "variant)"),
    LearnedSpec(name="nmp", model=(("mask", "none"), ("backbone", "nmp")), fast_paths=(True, True),
                description="the original NMP backbone (5 blocks, multi-scale concatenation at "
                            "1/4), CPU-sized"),
    LearnedSpec(name="road-mask", model=(("mask", "road"), _CROSS), fast_paths=(False, False),
                description="SA-NMP backbone gated by the drivable-area mask, fine-tuned from "
                            "dense"),
    LearnedSpec(name="vehicle-mask", model=(("mask", "vehicle"), _CROSS),
                fast_paths=(False, False), needs_seg_checkpoint=True,
                description="SA-NMP backbone gated by a vehicle mask (dilated 3 m) from a "
                            "separately trained LiDAR segmentation net, fine-tuned from dense"),
    LearnedSpec(name="sa-nmp", model=(("mask", "learned"), _CROSS), fast_paths=(False, False),
                task="attention",
                description="SA-NMP: learned Gumbel-sigmoid attention gating the backbone, "
                            "fine-tuned from dense"),
    LearnedSpec(name="proximity-mask", model=(("mask", "proximity"), _CROSS),
                fast_paths=(False, False),
                description="SA-NMP backbone gated by a disc around the ego sized to SA-NMP's "
                            "sparsity, fine-tuned from dense"),
    LearnedSpec(name="vehicle-seg", model=(("mask", "none"),), fast_paths=(False, True),
                shipped=False, task="segmentation",
                description="vehicle occupancy segmentation from the LiDAR channels (the mask "
                            "of vehicle-mask)"),
)}
"""Every learned network by name, in export order."""

SHIPPED_LEARNED: tuple[str, ...] = tuple(n for n, s in LEARNED.items() if s.shipped)
"""The learned PAD agents (each has a card ``agents/<name>.toml``)."""

register_agent("expert", "pad_sim.agents.reference:ExpertAgent")
register_agent("constant-velocity", "pad_sim.agents.reference:ConstantVelocityAgent")
register_agent("privileged-cost", "pad_sim.agents.oracle:PrivilegedCostAgent")
FORECAST_VARIANT = ForecastCost(weight=10.0)
"""The forecast cost of the ``NAME+forecast`` variants of the shipped weights
(:mod:`pad_sim.agents.forecast_cost`; a deviation from the paper)."""
MAP_VARIANT = MapCost(weight=10.0)
"""The map cost of the ``NAME+map`` variants (:mod:`pad_sim.agents.map_cost`; a deviation from
the paper): chosen on dev together with the forecasts at weight 10, their boxes growing by
1.5 m/s (``NAME+forecast10g1.5+map10m0.5``) and then 0.75 m/s (``NAME+forecast10g0.75+map10m0.5``,
docs/results/map-cost.md)."""

for _name in SHIPPED_LEARNED:
    register_agent(_name, LEARNED_FACTORY, name=_name)
    register_agent(_name + FORECAST_SUFFIX, LEARNED_FACTORY, name=_name,
                   forecast_cost=FORECAST_VARIANT)
    register_agent(_name + MAP_SUFFIX, LEARNED_FACTORY, name=_name, map_cost=MAP_VARIANT)
