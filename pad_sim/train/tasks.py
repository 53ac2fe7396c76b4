"""What each trainable agent is: its network, its mask, its targets and its loss.

========================  ===========================================================
agent                     network (``pad_sim.agents.sanmp``)
========================  ===========================================================
``dense``                 SANMP, ``mask="none"`` (pre-training for the masked variants)
``sa-nmp``                SANMP, ``mask="learned"`` (attention U-Net + Gumbel-sigmoid ST)
``road-mask``             SANMP, ``mask="road"`` (drivable area from the map channels)
``vehicle-mask``          SANMP, ``mask="vehicle"`` (a frozen, separately trained VehicleSegNet)
``proximity-mask``        SANMP, ``mask="proximity"`` (a disc of ``proximity_radius_m``)
``nmp``                   SANMP, ``backbone="nmp"`` (the original NMP backbone, no mask)
``vehicle-seg``           VehicleSegNet alone (vehicle occupancy from the LiDAR channels)
========================  ===========================================================

The planners share one loss, ``pad_sim.train.losses.total_loss`` (max-margin planning over the
sampled negatives, attention-reweighted detection BCE + SmoothL1, L1 attention sparsity).
Validation adds the open-loop planning metric: the argmin-cost trajectory among the sample's
candidates (its negatives and the expert) vs the expert, L2 at 3 s (``plan_l2_3s_m``), the same
for the constant-velocity anchor of the sampler (``cv_l2_3s_m``, a reference), and the mask's
sparsity.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from pad_sim.config import from_mapping, merge, to_dict

AGENT_MODEL = {
    "dense": {"mask": "none"},
    "sa-nmp": {"mask": "learned"},
    "road-mask": {"mask": "road"},
    "vehicle-mask": {"mask": "vehicle"},
    "proximity-mask": {"mask": "proximity"},
    "nmp": {"mask": "none", "backbone": "nmp"},
    "vehicle-seg": {"mask": "none"},
}
"""ModelConfig keys each agent fixes (the CLI's --model overrides the rest)."""

FAST_PATHS = {
    # measured on the 2-core CPU, batch 4, default grid (s/step fp32 / +channels_last / +both):
    # dense 0.18 / 0.11 / 0.106; learned 0.32 / 1.5 / 12 (mask broadcasts break the layout).
    "dense": (True, True),
    "nmp": (True, True),
    "proximity-mask": (False, False),
    "road-mask": (False, False),
    "vehicle-mask": (False, False),
    "sa-nmp": (False, False),
    "vehicle-seg": (False, True),
}
"""agent -> (bf16 autocast, channels_last) used when the CLI says ``auto``."""


def model_config_for(args: Any, in_channels: int, grid: Any) -> Any:
    """The ``ModelConfig`` of ``args.agent`` for rasters of ``in_channels`` on ``grid``."""
    from pad_sim.agents.sanmp import ModelConfig
    from pad_sim.train.loop import parse_overrides

    base = {"in_channels": int(in_channels), "grid": to_dict(grid), **AGENT_MODEL[args.agent]}
    overrides = parse_overrides(args.model)
    fixed = set(AGENT_MODEL[args.agent]) & set(overrides)
    if fixed:
        raise ValueError(f"--model cannot override {sorted(fixed)} for agent {args.agent!r}")
    return from_mapping(ModelConfig, merge(base, overrides), "ModelConfig")


def _cast_outputs(out: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in out.items()}


def _autocast(enabled: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


def _raster(batch: dict[str, torch.Tensor], channels_last: bool) -> torch.Tensor:
    x = batch["raster"]
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def candidate_costs(cost_volume: torch.Tensor, trajs: torch.Tensor, grid: Any, *,
                    out_of_grid_cost: float | None = None) -> torch.Tensor:
    """Total cost of each candidate: ``(B, T, H, W)``, ``(B, N, T, 3)`` ego frame -> ``(B, N)``.

    Bilinear lookup as the planning loss (:func:`pad_sim.train.losses.lookup_costs`, off-grid
    points read the border, as :class:`~pad_sim.agents.learned.LearnedAgent` plans); with
    ``out_of_grid_cost`` every off-grid waypoint costs that instead (the default of
    :func:`pad_sim.cost_volume.select`, :data:`pad_sim.cost_volume.OUT_OF_GRID_COST`).
    """
    from pad_sim.train.losses import lookup_costs

    per_step = lookup_costs(cost_volume.float(), trajs[..., :2].float(), grid)  # (B, N, T)
    if out_of_grid_cost is not None:
        h, w = grid.shape
        r = (grid.x_max_m - trajs[..., 0]) / grid.resolution_m
        c = (grid.y_half_m - trajs[..., 1]) / grid.resolution_m
        outside = (r < -0.5) | (r > h - 0.5) | (c < -0.5) | (c > w - 0.5)
        per_step = torch.where(outside, torch.full_like(per_step, out_of_grid_cost), per_step)
    return per_step.sum(-1)


@dataclass
class Task:
    """A trainable network with its per-frame targets, training step and validation metrics."""

    agent: str
    model: nn.Module
    model_config: Any
    loss_config: Any
    targets: Callable[[dict[str, Any], np.ndarray, dict[str, Any]], dict[str, np.ndarray]] | None
    find_unused_parameters: bool = False
    fast_paths: tuple[bool, bool] = (False, False)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def model_config_dict(self) -> dict[str, Any]:
        return to_dict(self.model_config)

    # --- planners ----------------------------------------------------------------------------
    def forward(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
                channels_last: bool) -> dict[str, Any]:
        x = _raster(batch, channels_last)
        with _autocast(autocast):
            if self.agent == "vehicle-seg":
                out = {"logits": model(x[:, : self.model_config.lidar_channels])}
            else:
                out = model(x, ego_state=batch["ego_state"])
        return _cast_outputs(out)

    def step(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
             channels_last: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward + loss on one batch: ``(total loss, {part: value})``."""
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=autocast, channels_last=channels_last)
        if self.agent == "vehicle-seg":
            loss = losses.vehicle_seg_loss(out["logits"], batch["vehicle_occupancy"])
            return loss, {"seg_bce": loss}
        return losses.total_loss(out, batch, self.loss_config, grid=self.model_config.grid)

    def evaluate(self, model: nn.Module, batch: dict[str, torch.Tensor], *, autocast: bool,
                 channels_last: bool) -> dict[str, float]:
        """Validation losses and metrics of one batch (model in eval mode, no grad)."""
        from pad_sim.train import losses

        out = self.forward(model, batch, autocast=autocast, channels_last=channels_last)
        if self.agent == "vehicle-seg":
            logits, target = out["logits"], batch["vehicle_occupancy"]
            pred = logits >= 0
            tgt = target >= 0.5
            inter = (pred & tgt).sum().item()
            union = (pred | tgt).sum().item()
            return {
                "seg_bce": float(losses.vehicle_seg_loss(logits, target)),
                "seg_iou": inter / union if union else 1.0,
                "seg_recall": inter / max(tgt.sum().item(), 1),
                "mask_density": pred.float().mean().item(),
            }
        loss, parts = losses.total_loss(out, batch, self.loss_config,
                                         grid=self.model_config.grid)
        metrics = {"loss": float(loss), **{k: float(v) for k, v in parts.items()}}
        # open-loop planning: argmin over the candidates (negatives + expert) vs the expert, with
        # the lookup of the training loss and of LearnedAgent.plan (off-grid points read the border)
        cands = torch.cat([batch["negatives"], batch["expert"][:, None]], 1)
        rows = torch.arange(len(cands))
        costs = candidate_costs(out["cost_volume"], cands, self.model_config.grid)
        best = cands[rows, costs.argmin(1)]
        err = torch.linalg.vector_norm(best[..., :2] - batch["expert"][..., :2], dim=-1)
        metrics["plan_l2_3s_m"] = float(err[:, -1].mean())
        metrics["plan_l2_mean_m"] = float(err.mean())
        # share of candidates the model prefers to the expert (0 = the expert is cheapest)
        metrics["expert_rank_frac"] = float((costs < costs[:, -1:]).float().mean())
        # reference: the sampler's anchor 0 (straight at constant speed = constant velocity)
        cv = torch.linalg.vector_norm(batch["negatives"][:, 0, -1, :2] - batch["expert"][:, -1, :2],
                                      dim=-1)
        metrics["cv_l2_3s_m"] = float(cv.mean())
        mask = out.get("mask")
        metrics["sparsity"] = 0.0 if mask is None else float(1 - mask.float().mean())
        return metrics


def build_task(args: Any, *, in_channels: int, grid: Any) -> Task:
    """The :class:`Task` of ``args.agent`` (``args``: a :class:`~pad_sim.train.loop.TrainArgs`)."""
    from pad_sim.agents.sanmp import SANMP, VehicleSegNet
    from pad_sim.train import losses
    from pad_sim.train.checkpoint import load_checkpoint, restore_model
    from pad_sim.train.loop import parse_overrides

    mcfg = model_config_for(args, in_channels, grid)
    lcfg = from_mapping(losses.LossConfig, parse_overrides(args.loss), "LossConfig")
    if args.agent == "vehicle-seg":
        model: nn.Module = VehicleSegNet(in_channels=mcfg.lidar_channels,
                                         width=mcfg.vehicle_seg_width)
        targets = _SegTargets(mcfg)
    else:
        model = SANMP(config=mcfg)
        targets = _DetTargets(mcfg)
        if args.agent == "vehicle-mask":
            seg = load_checkpoint(args.seg_checkpoint, agent="vehicle-seg")
            restore_model(model.vehicle_net, seg["model"], args.seg_checkpoint)
            model.vehicle_net.requires_grad_(False)
        if args.agent == "sa-nmp":
            model.generator = torch.Generator().manual_seed(int(args.seed))
    return Task(
        agent=args.agent, model=model, model_config=mcfg, loss_config=lcfg, targets=targets,
        find_unused_parameters=args.agent != "vehicle-seg",
        fast_paths=FAST_PATHS[args.agent],
    )


class _DetTargets:
    """Picklable per-frame target function: detection / forecasting targets from the labels."""

    def __init__(self, config: Any) -> None:
        self.config = config

    def __call__(self, labels: dict[str, Any], obs: np.ndarray, info: dict[str, Any]
                 ) -> dict[str, np.ndarray]:
        from pad_sim.train import losses

        return losses.frame_detection_targets(labels, self.config)


class _SegTargets:
    """Picklable per-frame target function: vehicle occupancy at 1/2 resolution."""

    def __init__(self, config: Any) -> None:
        self.config = config

    def __call__(self, labels: dict[str, Any], obs: np.ndarray, info: dict[str, Any]
                 ) -> dict[str, np.ndarray]:
        from pad_sim.train import losses

        return {"vehicle_occupancy": np.asarray(
            losses.vehicle_seg_targets(labels, self.config.grid), dtype=np.float32)}
