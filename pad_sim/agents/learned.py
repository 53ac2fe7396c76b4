"""Learned planners (SA-NMP and its baselines) as PAD agents, and their agent cards.

``LearnedAgent`` runs an :class:`~pad_sim.agents.sanmp.SANMP` on the observation (eval mode,
``torch.inference_mode``), samples candidate trajectories with :mod:`pad_sim.sampler` at the ego's
speed and curvature and returns the one of lowest cost in the predicted cost volume
(:func:`pad_sim.cost_volume.select`, bilinear lookup). It exposes ``last_attention`` (the
``(H/2, W/2)`` float32 0/1 mask actually used; None when dense), ``last_cost_volume``
(``(T, H, W)``, the one it planned on), ``last_learned_cost_volume`` (the network's; the same
unless the forecasts or the map are added: ``[forecast_cost]``, :mod:`pad_sim.agents.forecast_cost`;
``[map_cost]``, :mod:`pad_sim.agents.map_cost`) and
``stats()`` = ``{"backbone_gflops", "sparsity"}`` for the mask of the last plan
(:mod:`pad_sim.agents.flops` convention).

The registry factory ``make_learned(name=...)`` (one per :data:`pad_sim.agents.registry.LEARNED`
entry) loads the shipped weights named by the agent card
``agents/<name>.toml`` (or ``version=K``: ``agents/<name>/v<K>.toml``, or ``card=PATH``;
:mod:`pad_sim.agents.versions`), verifying the sha256; or wrap an in-memory model
(``model=..., config=...``, e.g. during training).

Raster contract: the card's ``[model]`` records the grid (``[model.grid]``) and the channel names
(``channel_names``) the weights were trained on. At its first plan of an episode an agent checks
the observation's shape and, when ``info`` names them (``info["grid"]``,
``info["channel_names"]``), the env's grid and channel names against the card; a mismatch is a
:class:`RasterContractError` naming both (:meth:`LearnedAgent.check_observation`, which a caller
holding the env can also call with ``env.cfg.grid`` and ``env.channel_names``).

Planning (:func:`plan_from_cost_volume`) is shared with training's validation metric
(:mod:`pad_sim.train.tasks`): the sampler's candidates for the frame's (speed, curvature) and the
argmin of the cost volume, with nothing else among the candidates.

Agent card schema (TOML; for the TRAIN helper's ``pad_sim.train.export``). Unknown keys anywhere
are errors; ``*`` = required::

    name = "sa-nmp"                 # * registry name; must match the factory
    agent = "sa-nmp"                #   training task that produced it
    description = "..."             #   one line
    weights = "sa-nmp/v2.pt"        # * path relative to the card: a state dict (str -> tensor;
                                    #   float16 tensors are cast back to float32); weights_only
    sha256 = "64 hex digits"        # * of the weights file, verified at every load

    [model]                         # * ModelConfig fields (strict), [model.grid] = GridSpec fields
    in_channels = 36
    channel_names = ["lidar_t0_z0", "...", "route"]  # the trained-on channels (checked at plan)
    mask = "learned"                #   must be the factory's mask (sa-nmp: learned, dense: none,
                                    #   road-mask: road, vehicle-mask: vehicle,
                                    #   proximity-mask: proximity, nmp: none + backbone "nmp")

    [training]                      # * how to reproduce the weights
    data_command = "python -m pad_sim.envs.record ..."   # * exact command(s) for the expert logs
    train_command = "python -m pad_sim.train ..."        # * exact command(s), with the --init chain
    seed = 0                        # * training seed
    data_seeds = "highway 0:20"     #   seed range(s) of the logs
    val_every_nth_seed = 5
    train_steps = 600
    batch_size = 4
    lr = 1e-3
    init = "runs/dense/last.pt"
    loss_overrides = ["lambda_attention=0.05"]

    [metrics]                       #   optional: name -> number (e.g. val_plan)

    [planner]                       #   optional: SamplerConfig overrides for planning
    num_samples = 2000              #   (pad_sim.sampler.SamplerConfig fields, strict)
    seed = 0                        #   the sampler's seed (not a SamplerConfig field)

    [forecast_cost]                 #   optional: the model's forecasts added to its cost
    weight = 10.0                   #   (pad_sim.agents.forecast_cost.ForecastCost fields,
                                    #   strict; absent or weight = 0: the paper's planner)
    [map_cost]                      #   optional: the drivable area added to its cost
    weight = 10.0                   #   (pad_sim.agents.map_cost.MapCost fields, strict;
                                    #   absent or weight = 0: the paper's planner)

    version = 2                     #   the weights' version (pad_sim.agents.versions: cards
                                    #   live at agents/<name>/v<k>.toml, the current one is
                                    #   copied to agents/<name>.toml)
    [provenance]                    #   optional: where the weights come from
    commit = "40 hex digits"        #   the code commit that trained and exported them
    dirty = false                   #   that tree had uncommitted edits
    source = "..."                  #   how the card was made (export, recovered from git)
    [provenance.versions]           #   package versions at export (pad-sim, torch, ...)
"""

from __future__ import annotations

import hashlib
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pad_sim.agents import versions
from pad_sim.agents.base import Agent
from pad_sim.agents.flops import backbone_flops, mask_net_flops, sparsity
from pad_sim.agents.forecast_cost import ForecastCost, decode_detections, slice_spread
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.registry import LEARNED, SHIPPED_LEARNED
from pad_sim.agents.sanmp import SANMP
from pad_sim.config import from_mapping, load_toml

AGENTS_DIR = versions.AGENTS_DIR  # cards and weights (pad_sim.config.data_dir)

EXPECTED: dict[str, dict[str, str]] = {n: LEARNED[n].model_keys for n in SHIPPED_LEARNED}
"""Registry name -> the ModelConfig.mask / backbone its card must have (from the registry)."""


class CardError(ValueError):
    """An agent card or its weights file is missing, malformed or does not match."""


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
    from pad_sim.cost_volume import select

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


def _train_hint(name: str) -> str:
    return (
        f"train them with `python -m pad_sim.train --agent {name} --logs data/logs "
        f"--out runs/{name}` (record logs first: `python -m pad_sim.envs.record ...`), then "
        f"export with `python -m pad_sim.train.export --checkpoint runs/{name}/last.pt "
        f"--name {name}`"
    )


@dataclass(frozen=True, kw_only=True)
class TrainingRecord:
    """The ``[training]`` table of an agent card: how the weights were made."""

    data_command: str
    train_command: str
    seed: int
    data_seeds: str = ""
    val_every_nth_seed: int | None = None
    train_steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    init: str = ""
    loss_overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("data_command", "train_command"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name).strip():
                raise ValueError(
                    f"[training].{name} must be a non-empty string (the exact command)"
                )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"[training].seed must be an int, got {self.seed!r}")


@dataclass(frozen=True, kw_only=True)
class AgentCard:
    """A parsed, validated agent card (schema: module docstring)."""

    name: str
    weights: str
    sha256: str
    model: ModelConfig
    training: TrainingRecord
    agent: str = ""
    description: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    planner: dict[str, Any] = field(default_factory=dict)
    forecast_cost: ForecastCost = field(default_factory=ForecastCost)
    """How the planner adds the model's forecasts to its cost (default: off, the paper's)."""
    map_cost: MapCost = field(default_factory=MapCost)
    """How the planner adds the drivable area to its cost (default: off, the paper's)."""
    version: int | None = None
    """Version of the weights (None: a card from before versions)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """``commit`` (that trained and exported the weights), ``dirty``, ``source``, ``versions``."""

    def __post_init__(self) -> None:
        if self.name not in EXPECTED:
            raise ValueError(f"card name {self.name!r} is not a learned agent ({sorted(EXPECTED)})")
        if not re.fullmatch(r"[0-9a-f]{64}", str(self.sha256)):
            raise ValueError(f"card sha256 must be 64 lowercase hex digits, got {self.sha256!r}")
        if not self.weights or Path(self.weights).is_absolute() or ".." in Path(self.weights).parts:
            raise ValueError(
                f"card weights must be a file name next to the card, got {self.weights!r}"
            )
        want = EXPECTED[self.name]
        got = {"mask": self.model.mask, "backbone": self.model.backbone}
        if got != want:
            raise ValueError(f"card {self.name!r}: [model] must have {want}, got {got}")
        for k, v in self.metrics.items():
            if not isinstance(v, int | float) or isinstance(v, bool):
                raise ValueError(f"[metrics].{k} must be a number, got {v!r}")


def parse_card(data: Mapping[str, Any], where: str = "agent card") -> AgentCard:
    """Strictly validate a card mapping (unknown / missing keys, types) -> :class:`AgentCard`."""
    allowed = {
        "name",
        "agent",
        "description",
        "weights",
        "sha256",
        "model",
        "training",
        "metrics",
        "planner",
        "forecast_cost",
        "map_cost",
        "version",
        "provenance",
    }
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise CardError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(allowed)}")
    missing = sorted({"name", "weights", "sha256", "model", "training"} - set(data))
    if missing:
        raise CardError(f"{where}: missing key(s) {missing}")
    try:
        model = from_mapping(ModelConfig, data["model"], f"{where} [model]")
        training = from_mapping(TrainingRecord, data["training"], f"{where} [training]")
        planner = dict(data.get("planner", {}))
        if planner:
            from pad_sim.sampler import SamplerConfig

            from_mapping(
                SamplerConfig,
                {k: v for k, v in planner.items() if k != "seed"},
                f"{where} [planner]",
            )
        return AgentCard(
            name=data["name"],
            weights=data["weights"],
            sha256=data["sha256"],
            model=model,
            training=training,
            agent=data.get("agent", ""),
            description=data.get("description", ""),
            metrics=dict(data.get("metrics", {})),
            planner=planner,
            forecast_cost=from_mapping(ForecastCost, data.get("forecast_cost", {}),
                                       f"{where} [forecast_cost]"),
            map_cost=from_mapping(MapCost, data.get("map_cost", {}), f"{where} [map_cost]"),
            version=_version(data.get("version")),
            provenance=_provenance(data.get("provenance", {})),
        )
    except CardError:
        raise
    except (ValueError, TypeError) as e:
        raise CardError(f"{where}: {e}") from None


def _version(v: Any) -> int | None:
    if v is None:
        return None
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ValueError(f"version must be an int >= 1, got {v!r}")
    return v


def _provenance(p: Any) -> dict[str, Any]:
    if not isinstance(p, Mapping):
        raise ValueError("[provenance] must be a table")
    unknown = sorted(set(p) - {"commit", "dirty", "source", "versions"})
    if unknown:
        raise ValueError(f"[provenance]: unknown key(s) {unknown}; valid keys are "
                         "['commit', 'dirty', 'source', 'versions']")
    if "commit" in p and not re.fullmatch(r"[0-9a-f]{40}", str(p["commit"])):
        raise ValueError(f"[provenance].commit must be 40 hex digits, got {p['commit']!r}")
    return dict(p)


def load_card(path: str | Path) -> AgentCard:
    """Read and validate an agent card TOML file."""
    path = Path(path)
    if not path.is_file():
        raise CardError(f"agent card not found: {path}")
    try:
        data = load_toml(path)
    except ValueError as e:
        raise CardError(str(e)) from None
    return parse_card(data, str(path))


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    from pad_sim.raster import MAP_CHANNELS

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
        super().__init__()
        if model.config != config:
            raise ValueError("LearnedAgent: model.config differs from config")
        from pad_sim.sampler import TrajectorySampler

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
        self.last_off_road: np.ndarray | None = None
        self._anchors: np.ndarray | None = None
        # Inference runs the gated blocks block-sparsely where the mask is sparse enough
        # (pad_sim.agents.sparse: same numbers as the dense masked blocks, chosen per block by
        # the measured break-even); dense models and the NMP backbone have nothing to skip.
        self.blocks_runner = None
        if sparse and config.backbone == "cross-scale" and config.mask != "none":
            from pad_sim.agents.sparse import SparseBackbone

            self.blocks_runner = SparseBackbone(self.model.backbone.blocks)
        self.last_backbone_latency_s = float("nan")
        self._checked = False
        self._mask: torch.Tensor | None = None
        self._stats: dict[str, float] = {}
        self._mask_net_gflops: float | None = None

    @torch.inference_mode()
    def forward(self, obs: np.ndarray, ego_state: tuple[float, float], *,
                occupancy: bool = True) -> dict[str, torch.Tensor | None]:
        """Model outputs for one observation ``(C, H, W)`` (batch of 1) and the ego's
        ``(speed [m/s], curvature [1/m])`` (used by models with ``plan_ego``);
        ``occupancy=False`` skips the occupancy header (:meth:`SANMP.heads`)."""
        obs = np.asarray(obs, dtype=np.float32)
        want = (self.config.in_channels, *self.config.grid.shape)
        if obs.shape != want:
            raise ValueError(f"agent {self.name!r}: observation must be {want}, got {obs.shape}")
        x = torch.from_numpy(np.ascontiguousarray(obs))[None]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        self.model.eval()
        t0 = time.perf_counter()
        feats, mask, logits = self.model.features(x, blocks_runner=self.blocks_runner)
        self.last_backbone_latency_s = time.perf_counter() - t0
        ego = torch.tensor([ego_state], dtype=torch.float32)
        return self.model.heads(feats, mask, logits, ego_state=ego, occupancy=occupancy)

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

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        from pad_sim.sampler import ego_motion

        if not self._checked:  # the first plan of an episode checks the raster contract
            self.check_observation(np.shape(obs), grid=info.get("grid"),
                                   channel_names=info.get("channel_names"))
            self._checked = True
        ego = ego_motion(info)
        # the occupancy header only where the cost adds its probabilities (v7's: ~3 ms a plan)
        out = self.forward(obs, ego, occupancy=self.forecast_cost.uses_probabilities)
        cv = out["cost_volume"][0].float().numpy()  # (T, H, W)
        self.last_learned_cost_volume = cv
        self.last_occupancy = self.last_off_road = None
        if self.forecast_cost.enabled or self.map_cost.enabled:
            spread = slice_spread(cv)  # the learned cost's: both added terms are in its units
        if self.forecast_cost.enabled:
            cv, self.last_occupancy = self.add_forecasts(cv, out, spread)
        if self.map_cost.enabled:
            cv, self.last_off_road = self.map_cost.apply(
                cv, np.asarray(obs)[self._drivable_channel], self.config.grid, spread)
        best, _trajs, _costs = plan_from_cost_volume(cv, ego, self.sampler, self.config.grid)
        mask = out["mask"]
        self._mask = None if mask is None else mask.detach()
        self.last_cost_volume = cv
        self.last_attention = None if mask is None else mask[0, 0].float().numpy()
        backbone = backbone_flops(self.model, self._mask) / 1e9
        self._stats = {
            "backbone_gflops": backbone,
            "mask_net_gflops": self.mask_net_gflops,
            "total_gflops": backbone + self.mask_net_gflops,
            "sparsity": sparsity(self._mask),
            "backbone_latency_ms": 1e3 * self.last_backbone_latency_s,
            "forecast_cost_weight": self.forecast_cost.weight,
            "forecast_growth_mps": self.forecast_cost.growth_mps,
            "forecast_occupancy_weight": self.forecast_cost.occupancy_weight,
            "map_cost_weight": self.map_cost.weight,
        }
        return best

    def add_forecasts(self, cost_volume: np.ndarray, out: Mapping[str, Any],
                      spread: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(cost volume with the forecasts, occupancy)`` (:class:`ForecastCost`): the
        detection header's boxes at the plan times (t = 1 .. T) rendered into ``cost_volume``."""
        from pad_sim.agents.boxes import anchor_boxes

        if self._anchors is None:
            self._anchors = anchor_boxes(self.config)
        boxes, scores = decode_detections(out["cls_logits"][0].float().numpy(),
                                          out["reg"][0].float().numpy(), self._anchors,
                                          self.forecast_cost.score_threshold)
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

    def stats(self) -> dict[str, float]:
        """``backbone_gflops`` (per plan, mask-aware), ``mask_net_gflops`` (the mask network's,
        counted separately) and their sum ``total_gflops``, ``sparsity`` of the last plan's mask and
        ``backbone_latency_ms`` (measured wall time of stem + mask + blocks + down conv, with
        block-sparse execution where chosen), ``forecast_cost_weight`` (0: the paper's
        planner), ``forecast_growth_mps`` and ``map_cost_weight`` (0: the paper's). Before any
        plan: the dense count and 0."""
        if not self._stats:
            dense = backbone_flops(self.model, None) / 1e9
            return {"backbone_gflops": dense, "mask_net_gflops": self.mask_net_gflops,
                    "total_gflops": dense + self.mask_net_gflops, "sparsity": 0.0,
                    "forecast_cost_weight": self.forecast_cost.weight,
                    "forecast_growth_mps": self.forecast_cost.growth_mps,
                    "forecast_occupancy_weight": self.forecast_cost.occupancy_weight,
                    "map_cost_weight": self.map_cost.weight}
        return dict(self._stats)


def make_learned(
    *,
    name: str,
    card: str | Path | None = None,
    model: SANMP | None = None,
    config: ModelConfig | None = None,
    sampler_config: Any = None,
    sampler_seed: int | None = None,
    channels_last: bool = False,
    version: int | None = None,
    forecast_cost: ForecastCost | None = None,
    map_cost: MapCost | None = None,
) -> LearnedAgent:
    """The learned agent ``name`` (a :data:`~pad_sim.agents.registry.LEARNED` entry): from its
    card, or around an in-memory ``model`` (``config`` defaults to ``model.config``).
    ``forecast_cost`` / ``map_cost`` replace the card's ``[forecast_cost]`` / ``[map_cost]``
    (None: the card's; off without a card)."""
    if name not in EXPECTED:
        raise ValueError(f"{name!r} is not a learned agent ({sorted(EXPECTED)})")
    if card is not None and version is not None:
        raise ValueError("give card= or version=, not both")
    if model is not None:
        if config is None:
            config = model.config
        want = EXPECTED[name]
        if {"mask": config.mask, "backbone": config.backbone} != want:
            raise ValueError(f"agent {name!r} needs a model with {want}")
        return LearnedAgent(
            model=model,
            config=config,
            name=name,
            sampler_config=sampler_config,
            sampler_seed=sampler_seed or 0,
            channels_last=channels_last,
            forecast_cost=forecast_cost,
            map_cost=map_cost,
        )
    card_path = Path(card) if card is not None else versions.card_path(name, version)
    if not card_path.is_file():
        raise CardError(
            f"no trained weights for agent {name!r}: agent card {card_path} not found; "
            + _train_hint(name)
        )
    c = load_card(card_path)
    if c.name != name:
        raise CardError(f"{card_path} is the card of {c.name!r}, not {name!r}")
    net = load_weights(c, card_path)
    planner = dict(c.planner)
    seed = int(planner.pop("seed", 0))
    if sampler_config is None and planner:
        from pad_sim.sampler import SamplerConfig

        sampler_config = from_mapping(SamplerConfig, planner, f"{card_path} [planner]")
    return LearnedAgent(
        model=net,
        config=c.model,
        name=name,
        sampler_config=sampler_config,
        sampler_seed=seed if sampler_seed is None else sampler_seed,
        channels_last=channels_last,
        forecast_cost=c.forecast_cost if forecast_cost is None else forecast_cost,
        map_cost=c.map_cost if map_cost is None else map_cost,
    )
