"""Learned planners (SA-NMP and its baselines) as PAD agents, and their agent cards.

``LearnedAgent`` runs an :class:`~pad_sim.agents.sanmp.SANMP` on the observation (eval mode,
``torch.inference_mode``), samples candidate trajectories with :mod:`pad_sim.sampler` at the ego's
speed and curvature and returns the one of lowest cost in the cost volume
(:func:`pad_sim.cost_volume.select`, bilinear lookup), as a :class:`~pad_sim.agents.base.Plan`
with the cost volume it planned on, the network's own, the attention mask that gated the
backbone (the ``(H/2, W/2)`` float32 0/1 mask; None when dense) and ``stats``
(``backbone_gflops``, ``sparsity``, ...: :mod:`pad_sim.agents.flops` convention). Its planner
spec (:class:`~pad_sim.agents.spec.PlannerSpec`) says which terms it adds to the network's cost
(the forecasts, :mod:`pad_sim.agents.forecast_cost`; the drivable area,
:mod:`pad_sim.agents.map_cost`; neither: the paper's planner).

The registry factory ``make_learned(name=...)`` (one per :data:`pad_sim.agents.registry.LEARNED`
entry) loads the weights named by the agent card (the spec's version, :mod:`pad_sim.agents.cards`,
or ``card=PATH``), verifying the sha256; or wraps an in-memory model (``model=..., config=...``,
e.g. during training).

Raster contract: the card's ``[model]`` records the grid (``[model.grid]``) and the channel names
(``channel_names``) the weights were trained on. At its first plan of an episode an agent checks
the observation's shape and, when ``info`` names them (``info["grid"]``,
``info["channel_names"]``), the env's grid and channel names against the card; a mismatch is a
:class:`RasterContractError` naming both (:meth:`LearnedAgent.check_observation`, which a caller
holding the env can also call with ``env.cfg.grid`` and ``env.channel_names``).

Planning (:func:`plan_from_cost_volume`) is shared with training's validation metric
(:mod:`pad_sim.train.tasks`): the sampler's candidates for the frame's (speed, curvature) and the
argmin of the cost volume, with nothing else among the candidates.

Agent cards (schema, reading, versions): :mod:`pad_sim.agents.cards`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pad_sim.agents.base import Agent, Plan
from pad_sim.agents.boxes import anchor_boxes
from pad_sim.agents.cards import EXPECTED, AgentCard, CardError, card_path, load_card, sha256_of
from pad_sim.agents.cards import train_hint as _train_hint
from pad_sim.agents.flops import backbone_flops, mask_net_flops, sparsity
from pad_sim.agents.forecast_cost import ForecastCost, decode_detections, slice_spread
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sanmp import SANMP
from pad_sim.agents.sparse import SparseBackbone
from pad_sim.agents.spec import PlannerSpec
from pad_sim.config import from_mapping
from pad_sim.cost_volume import select
from pad_sim.raster import MAP_CHANNELS
from pad_sim.sampler import SamplerConfig, TrajectorySampler, ego_motion

__all__ = ["CardError", "LearnedAgent", "RasterContractError", "load_weights", "make_learned",
           "plan_from_cost_volume"]


class RasterContractError(ValueError):
    """The env's observation (shape, grid or channel names) is not what the weights were trained
    on; the message names both."""


def plan_from_cost_volume(cost_volume: np.ndarray, ego: tuple[float, float], sampler: Any,
                          grid: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The learned planners' plan: ``(best (T, 3), candidates (N, T, 3), costs (N,))``.

    ``candidates = sampler.sample(speed, curvature)`` (a :class:`pad_sim.sampler.TrajectorySampler`
    at the ego's motion, :func:`pad_sim.sampler.ego_motion`) and ``best`` their argmin in the
    ``(T, H, W)`` cost volume. Waypoints past the grid (3 s at highway speed reach ~90 m, the grid
    64 m) read the border value, exactly as the training loss looks costs up
    (``losses.lookup_costs``). :meth:`LearnedAgent.plan` and training's validation metric both
    call this, so they are one planner.
    """
    trajs = sampler.sample(*ego)
    best, costs = select(cost_volume, trajs, grid, out_of_grid_cost=None)
    return best, trajs, costs


def _grid_key(grid: Any) -> tuple[float, float, float, float]:
    return (float(grid.x_min_m), float(grid.x_max_m), float(grid.y_half_m),
            float(grid.resolution_m))


def _grid_text(grid: Any) -> str:
    h, w = grid.shape
    return (f"x {grid.x_min_m:g}..{grid.x_max_m:g} m, y +-{grid.y_half_m:g} m at "
            f"{grid.resolution_m:g} m/px ({h} x {w} px)")


def load_weights(card: AgentCard, card_path: str | Path) -> SANMP:
    """Build the card's model and load its verified weights (eval mode)."""
    wpath = Path(card_path).parent / card.weights
    if not wpath.is_file():
        raise CardError(
            f"weights file {wpath} named by {card_path} is missing; " + _train_hint(card.name)
        )
    digest = sha256_of(wpath)
    if digest != card.sha256:
        raise CardError(
            f"{wpath}: sha256 {digest} does not match the card's {card.sha256} "
            "(corrupt, truncated or replaced file); re-export, or " + _train_hint(card.name)
        )
    try:
        state = torch.load(wpath, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise CardError(f"{wpath}: cannot load weights ({type(e).__name__}: {e})") from None
    if isinstance(state, Mapping) and "model" in state and isinstance(state["model"], Mapping):
        state = state["model"]  # a training checkpoint
    if not isinstance(state, Mapping) or not all(
        isinstance(v, torch.Tensor) for v in state.values()
    ):
        raise CardError(f"{wpath}: expected a state dict of tensors")
    model = SANMP(config=card.model)
    try:
        model.load_state_dict(dict(state), strict=True)
    except RuntimeError as e:
        raise CardError(f"{wpath} does not fit the card's [model] config: {e}") from None
    return model.eval()


def _drivable_channel(config: ModelConfig, name: str) -> int:
    """Index of the ``drivable`` map channel in the weights' input: by the recorded channel
    names, or, for cards from before they were recorded, by the observation's layout (the map
    channels last, in :data:`pad_sim.raster.MAP_CHANNELS` order)."""
    names = tuple(config.channel_names)
    if names:
        if "drivable" not in names:
            raise ValueError(f"agent {name!r}: map_cost needs the 'drivable' channel, and the "
                             f"weights' channel names {names} lack it")
        return names.index("drivable")
    if config.num_map_channels != len(MAP_CHANNELS):
        raise ValueError(f"agent {name!r}: map_cost needs the 'drivable' channel; the card "
                         f"records no channel names and {config.num_map_channels} map channels, "
                         f"not the {len(MAP_CHANNELS)} of {MAP_CHANNELS}")
    return config.in_channels - len(MAP_CHANNELS) + MAP_CHANNELS.index("drivable")


class LearnedAgent(Agent):
    """A cost-volume planner around an :class:`SANMP` (module docstring)."""

    privileged = False

    def __init__(
        self,
        *,
        model: SANMP,
        config: ModelConfig,
        name: str = "learned",
        sampler_config: Any = None,
        sampler_seed: int = 0,
        channels_last: bool = False,
        sparse: bool = True,
        forecast_cost: ForecastCost | None = None,
        map_cost: MapCost | None = None,
    ) -> None:
        if model.config != config:
            raise ValueError("LearnedAgent: model.config differs from config")
        self.name = name
        self.config = config
        self.model = model.eval()
        self.channels_last = channels_last
        if channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.sampler = TrajectorySampler(sampler_config, sampler_seed)
        self.forecast_cost = forecast_cost if forecast_cost is not None else ForecastCost()
        if self.forecast_cost.uses_probabilities and not config.occupancy_head:
            raise ValueError(f"agent {name!r}: forecast_cost.occupancy_weight > 0 needs a model "
                             "with an occupancy header (ModelConfig.occupancy_head); these "
                             "weights have none")
        self.map_cost = map_cost if map_cost is not None else MapCost()
        self._drivable_channel = _drivable_channel(config, name) if self.map_cost.enabled else None
        self._anchors: np.ndarray | None = None
        # Inference runs the gated blocks block-sparsely where the mask is sparse enough
        # (pad_sim.agents.sparse: same numbers as the dense masked blocks, chosen per block by
        # the measured break-even); dense models and the NMP backbone have nothing to skip.
        self.blocks_runner = None
        if sparse and config.backbone == "cross-scale" and config.mask != "none":
            self.blocks_runner = SparseBackbone(self.model.backbone.blocks)
        self._checked = False
        self._mask_net_gflops: float | None = None

    @torch.inference_mode()
    def forward(self, obs: np.ndarray, ego_state: tuple[float, float], *,
                occupancy: bool = True, detection: bool = True) -> dict[str, Any]:
        """Model outputs for one observation ``(C, H, W)`` (batch of 1) and the ego's
        ``(speed [m/s], curvature [1/m])`` (used by models with ``plan_ego``);
        ``occupancy=False`` skips the occupancy header (:meth:`SANMP.heads`), ``detection=False``
        the detection header (``"cls_logits"`` and ``"reg"`` are then None; the other outputs
        are the same). ``"backbone_s"`` is the measured wall time of stem, mask and blocks
        [s]."""
        obs = np.asarray(obs, dtype=np.float32)
        want = (self.config.in_channels, *self.config.grid.shape)
        if obs.shape != want:
            raise ValueError(f"agent {self.name!r}: observation must be {want}, got {obs.shape}")
        x = torch.from_numpy(np.ascontiguousarray(obs))[None]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        if any(m.training for m in self.model.modules()):  # e.g. shared with a training loop
            self.model.eval()  # (a no-op otherwise, but a recursive one: ~190 modules)
        t0 = time.perf_counter()
        feats, mask, logits = self.model.features(x, blocks_runner=self.blocks_runner)
        backbone_s = time.perf_counter() - t0
        ego = torch.tensor([ego_state], dtype=torch.float32)
        if detection:
            out = self.model.heads(feats, mask, logits, ego_state=ego, occupancy=occupancy)
        else:  # SANMP.heads without its detection header
            model = self.model
            run_occupancy = occupancy and model.occupancy is not None
            out = {"cls_logits": None, "reg": None,
                   "cost_volume": model.planning(feats, ego if self.config.plan_ego else None,
                                                 mask),
                   "occupancy_logits": model.occupancy(feats) if run_occupancy else None,
                   "attention_logits": logits, "mask": mask}
        return {**out, "backbone_s": backbone_s}

    def check_observation(self, obs_shape: tuple[int, ...], *, grid: Any = None,
                          channel_names: tuple[str, ...] | None = None) -> None:
        """Raise :class:`RasterContractError` if an observation of ``obs_shape`` (and, when
        given, the env's ``grid`` / ``channel_names``: ``PadEnv.cfg.grid``,
        ``PadEnv.channel_names``) is not what the weights were trained on (``self.config``).
        Channel names a card does not record (``channel_names = ()``) are not compared."""
        c = self.config
        trained = (c.in_channels, *c.grid.shape)
        where = f"agent {self.name!r}"
        if tuple(obs_shape) != trained:
            raise RasterContractError(
                f"{where}: the env's observation is {tuple(obs_shape)} but the weights were "
                f"trained on {trained} (grid {_grid_text(c.grid)})")
        if grid is not None and _grid_key(grid) != _grid_key(c.grid):
            raise RasterContractError(
                f"{where}: the env's raster grid is {_grid_text(grid)} but the weights were "
                f"trained on {_grid_text(c.grid)} (the same pixel count is not enough: the "
                "cost volume, the anchors and the masks are in metres)")
        names = None if channel_names is None else tuple(channel_names)
        if names is not None and c.channel_names and names != tuple(c.channel_names):
            first = next((i for i, (a, b) in enumerate(zip(names, c.channel_names, strict=False))
                          if a != b), min(len(names), len(c.channel_names)))
            raise RasterContractError(
                f"{where}: the env's channels differ from the trained ones at index {first}: "
                f"env {names[first:first + 3]} ({len(names)} channels), trained "
                f"{tuple(c.channel_names)[first:first + 3]} ({len(c.channel_names)} channels)")

    def reset(self, info: dict[str, Any]) -> None:
        self._checked = False

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        if not self._checked:  # the first plan of an episode checks the raster contract
            self.check_observation(np.shape(obs), grid=info.get("grid"),
                                   channel_names=info.get("channel_names"))
            self._checked = True
        ego = ego_motion(info)
        # the occupancy header runs only where the cost adds its probabilities, the detection
        # header only where it renders the forecast boxes
        out = self.forward(obs, ego, occupancy=self.forecast_cost.uses_probabilities,
                           detection=self.forecast_cost.weight > 0)
        learned = out["cost_volume"][0].float().numpy()  # (T, H, W)
        cv, occupancy, off_road = learned, None, None
        if self.forecast_cost.enabled or self.map_cost.enabled:
            spread = slice_spread(learned)  # the learned cost's: both added terms are in its units
        if self.forecast_cost.enabled:
            cv, occupancy = self.add_forecasts(cv, out, spread)
        if self.map_cost.enabled:
            cv, off_road = self.map_cost.apply(
                cv, np.asarray(obs)[self._drivable_channel], self.config.grid, spread)
        best, trajs, costs = plan_from_cost_volume(cv, ego, self.sampler, self.config.grid)
        mask = out["mask"]
        mask = None if mask is None else mask.detach()
        return Plan(trajectory=best, cost_volume=cv, learned_cost_volume=learned,
                    attention=None if mask is None else mask[0, 0].float().numpy(),
                    occupancy=occupancy, off_road=off_road, candidates=trajs,
                    candidate_costs=costs, stats=self.plan_stats(mask, out["backbone_s"]))

    def add_forecasts(self, cost_volume: np.ndarray, out: Mapping[str, Any],
                      spread: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(cost volume with the forecasts, occupancy)`` (:class:`ForecastCost`): the
        detection header's boxes at the plan times (t = 1 .. T) rendered into ``cost_volume``
        (none decoded when the boxes' weight is 0: ``out`` may then lack the detections)."""
        if self.forecast_cost.weight > 0:
            if self._anchors is None:
                self._anchors = anchor_boxes(self.config)
            boxes, scores = decode_detections(out["cls_logits"][0].float().numpy(),
                                              out["reg"][0].float().numpy(), self._anchors,
                                              self.forecast_cost.score_threshold)
        else:
            boxes, scores = np.zeros((0, self.config.horizon + 1, 5)), np.zeros(0)
        probs = None
        if self.forecast_cost.uses_probabilities:
            probs = torch.sigmoid(out["occupancy_logits"][0].float()).numpy()
        return self.forecast_cost.apply(cost_volume, boxes[:, 1:], scores, self.config.grid,
                                        spread, probs)

    @property
    def mask_net_gflops(self) -> float:
        """GFLOPs per plan of the network that makes the mask (attention U-Net or vehicle
        segmentation net; 0 for the others): not in ``backbone_gflops`` (computed once)."""
        if self._mask_net_gflops is None:
            self._mask_net_gflops = mask_net_flops(self.model) / 1e9
        return self._mask_net_gflops

    def plan_stats(self, mask: torch.Tensor | None, backbone_s: float = float("nan")
                   ) -> dict[str, float]:
        """A plan's compute statistics: ``backbone_gflops`` (mask-aware), ``mask_net_gflops``
        (the mask network's, counted separately) and their sum ``total_gflops``, ``sparsity``
        of ``mask`` (None: dense), ``backbone_latency_ms`` (stem + mask + blocks + down conv,
        block-sparse where chosen) and the planner spec's term weights
        (``forecast_cost_weight``, ``forecast_growth_mps``, ``forecast_occupancy_weight``,
        ``map_cost_weight``; 0: the paper's planner)."""
        backbone = backbone_flops(self.model, mask) / 1e9
        return {
            "backbone_gflops": backbone,
            "mask_net_gflops": self.mask_net_gflops,
            "total_gflops": backbone + self.mask_net_gflops,
            "sparsity": sparsity(mask),
            "backbone_latency_ms": 1e3 * backbone_s,
            "forecast_cost_weight": self.forecast_cost.weight,
            "forecast_growth_mps": self.forecast_cost.growth_mps,
            "forecast_occupancy_weight": self.forecast_cost.occupancy_weight,
            "map_cost_weight": self.map_cost.weight,
        }


def make_learned(
    *,
    name: str,
    spec: PlannerSpec | None = None,
    card: str | Path | None = None,
    model: SANMP | None = None,
    config: ModelConfig | None = None,
    sampler_config: Any = None,
    sampler_seed: int | None = None,
    channels_last: bool = False,
) -> LearnedAgent:
    """The learned agent ``name`` (a :data:`~pad_sim.agents.registry.LEARNED` entry) planning
    as ``spec`` says (None: the paper's planner, the learned cost alone; the agent is named
    after the spec): on the weights of the spec's version (:func:`pad_sim.agents.cards.card_path`),
    of ``card`` (or the spec's own ``card``), or of an in-memory ``model`` (``config`` defaults
    to ``model.config``)."""
    if name not in EXPECTED:
        raise ValueError(f"{name!r} is not a learned agent ({sorted(EXPECTED)})")
    if spec is not None and spec.network != name:
        raise ValueError(f"planner spec {spec.name!r} runs {spec.network!r}, not {name!r}")
    version = spec.version if spec is not None else None
    if spec is not None and spec.card is not None:
        if card is not None and Path(card).resolve() != Path(spec.card):
            raise ValueError(f"planner spec {spec.name!r} runs the card {spec.card}; "
                             f"card={card} names another")
        card = spec.card
    if card is not None and version is not None:
        raise ValueError(f"give card= or a spec with a version ({spec.name!r}), not both")
    terms = {"name": spec.name if spec is not None else name,
             "forecast_cost": spec.forecast if spec is not None else None,
             "map_cost": spec.map if spec is not None else None,
             "channels_last": channels_last}
    if model is not None:
        if config is None:
            config = model.config
        want = EXPECTED[name]
        if {"mask": config.mask, "backbone": config.backbone} != want:
            raise ValueError(f"agent {name!r} needs a model with {want}")
        return LearnedAgent(model=model, config=config, sampler_config=sampler_config,
                            sampler_seed=sampler_seed or 0, **terms)
    path = Path(card) if card is not None else card_path(name, version)
    if not path.is_file():
        raise CardError(f"no trained weights for agent {name!r}: agent card {path} not found; "
                        + _train_hint(name))
    c = load_card(path)
    if c.name != name:
        raise CardError(f"{path} is the card of {c.name!r}, not {name!r}")
    net = load_weights(c, path)
    planner = dict(c.planner)
    seed = int(planner.pop("seed", 0))
    if sampler_config is None and planner:
        sampler_config = from_mapping(SamplerConfig, planner, f"{path} [planner]")
    return LearnedAgent(model=net, config=c.model, sampler_config=sampler_config,
                        sampler_seed=seed if sampler_seed is None else sampler_seed, **terms)
