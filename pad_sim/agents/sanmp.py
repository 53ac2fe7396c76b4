"""SA-NMP (paper Section III-B): the gated cross-scale backbone, the vehicle segmentation net of
the vehicle-mask baseline, and the model that joins backbone, mask and headers.

Data flow (default grid: raster H=160, W=96 at 0.5 m/px):

    raster (B, C, H, W)
      -> stem: 3x3 conv stride 2 + BN + ReLU                       (B, width, H/2, W/2)
      -> mask A (B, 1, H/2, W/2): learned (U-Net on the stem features + Gumbel-sigmoid ST),
         static (road / vehicle / proximity, :mod:`pad_sim.agents.static_masks`) or None (dense)
      -> ``depth`` CrossScaleBlocks, each ``x + A * F(x * A)``      (B, width, H/2, W/2)
      -> down: 3x3 conv stride 2 + BN + ReLU                       (B, feature_width, H/4, W/4)
      -> detection header: cls_logits (B, A_n, H/4, W/4), reg (B, A_n, T+1, 6, H/4, W/4)
      -> planning header: conv (+ cell position, pooled-scene and ego-motion terms) + 2 deconvs
         + conv -> cost_volume (B, T, H, W); the pooled scene features are pooled over the
         attended cells only (``plan_scene_pool="mask"``) or over the whole grid (``"all"``)

``backbone="nmp"`` replaces stem + blocks + down by :class:`~pad_sim.agents.nmp.NMPBackbone`.
The configuration is :class:`pad_sim.agents.model_config.ModelConfig`, the headers live in
:mod:`pad_sim.agents.headers`, the anchors and box coding in :mod:`pad_sim.agents.boxes`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.attention import (
    AttentionUNet,
    expand_tiles,
    gumbel_sigmoid,
    tile_values,
    top_k_attention,
)
from pad_sim.agents.blocks import CrossScaleBlock
from pad_sim.agents.boxes import head_cell_centres
from pad_sim.agents.headers import DetectionHeader, OccupancyHeader, PlanningHeader
from pad_sim.agents.model_config import STATIC_MASKS, ModelConfig
from pad_sim.agents.nmp import NMPBackbone
from pad_sim.agents.static_masks import dilate, proximity_disc, road_mask


class VehicleSegNet(nn.Module):
    """Small vehicle-occupancy segmentation CNN over the LiDAR channels (the paper's PSPNet role).

    ``(B, lidar_channels, H, W)`` -> logits ``(B, 1, H/2, W/2)``: stride-2 conv, dilated convs
    (rates 2, 4) and a global-pooling context branch (a minimal pyramid pooling), 1x1 output.
    It is trained separately (``pad_sim.train.losses.vehicle_seg_loss`` on
    ``vehicle_seg_targets``) and frozen inside an SA-NMP with ``mask="vehicle"``.
    """

    def __init__(self, *, in_channels: int, width: int = 16) -> None:
        super().__init__()
        w = width
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, w, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
        )
        self.ctx = nn.Sequential(
            nn.Conv2d(w, w, 3, padding=2, dilation=2, bias=False),
            nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
            nn.Conv2d(w, w, 3, padding=4, dilation=4, bias=False),
            nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
        )
        self.pool_proj = nn.Conv2d(w, w, 1)
        self.out = nn.Conv2d(2 * w, 1, 1)

    def forward(self, lidar: torch.Tensor) -> torch.Tensor:
        x = self.ctx(self.stem(lidar))  # (B, w, H/2, W/2)
        g = self.pool_proj(F.adaptive_avg_pool2d(x, 1)).expand_as(x)
        return self.out(torch.cat([x, g], 1))

    @staticmethod
    def mask_from_logits(
        logits: torch.Tensor, *, threshold: float, dilation_px: int
    ) -> torch.Tensor:
        """Threshold ``sigmoid(logits) >= threshold`` and dilate by ``dilation_px`` cells."""
        z = math.log(threshold / (1 - threshold))
        return dilate((logits >= z).to(logits.dtype), dilation_px)




class CrossScaleBackbone(nn.Module):
    """Stem (1/2) -> ``depth`` gated CrossScaleBlocks -> stride-2 conv (1/4). Mask-aware."""

    def __init__(self, *, config: ModelConfig) -> None:
        super().__init__()
        c = config
        self.stem = nn.Sequential(
            nn.Conv2d(c.in_channels, c.width, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(c.width),
            nn.ReLU(inplace=True),
        )
        self.blocks = nn.ModuleList(
            CrossScaleBlock(channels=c.width, branch_channels=c.branch_width)
            for _ in range(c.depth)
        )
        self.down = nn.Sequential(
            nn.Conv2d(c.width, c.feature_width, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(c.feature_width),
            nn.ReLU(inplace=True),
        )

    def gated(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """Stem features ``(B, width, H/2, W/2)`` -> after the gated blocks -> 1/4 features."""
        for blk in self.blocks:
            x = blk(x, mask)
        return self.down(x)

    def forward(self, raster: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.gated(self.stem(raster), mask)


class SANMP(nn.Module):
    """SA-NMP and its baselines (``config.mask``, ``config.backbone``); see the module docstring.

    ``forward(raster, *, ego_state=None, static_mask=None)`` returns a dict (``ego_state``
    ``(B, 2)`` = (speed [m/s], curvature [1/m]) is required with ``config.plan_ego`` and ignored
    without it):
      - ``"cls_logits"`` ``(B, A, H/4, W/4)``: anchor classification logits.
      - ``"reg"`` ``(B, A, T+1, 6, H/4, W/4)``: deltas per step t = 0..T
        (:func:`pad_sim.agents.boxes.encode_boxes`).
      - ``"cost_volume"`` ``(B, T, H, W)``: planning cost of the ego being at each pixel at t=1..T.
      - ``"occupancy_logits"`` ``(B, T, H, W)`` or None (``config.occupancy_head`` only): the
        logit that each pixel lies inside another vehicle's box at t=1..T.
      - ``"attention_logits"`` ``(B, 1, H/2, W/2)`` or None (learned mask only).
      - ``"mask"`` ``(B, 1, H/2, W/2)`` in {0, 1}, or None when dense: the mask actually used.

    The learned mask is stochastic (Gumbel ST) in ``train()`` mode and the threshold ``z >= 0`` in
    ``eval()`` mode. ``mask="vehicle"`` holds a frozen :class:`VehicleSegNet` (always eval, no grad;
    load its separately trained weights into ``model.vehicle_net``) unless ``static_mask`` is given.
    """

    def __init__(self, *, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        if c.backbone == "nmp":
            self.backbone: nn.Module = NMPBackbone(
                in_channels=c.in_channels, widths=tuple(c.nmp_widths), out_channels=c.feature_width
            )
        else:
            self.backbone = CrossScaleBackbone(config=c)
        self.attention = (
            AttentionUNet(
                in_channels=c.width, width=c.attention_width, init_logit=c.attention_init_logit,
                tile=c.attention_tile,
            )
            if c.mask == "learned"
            else None
        )
        self.vehicle_net = (
            VehicleSegNet(in_channels=c.lidar_channels, width=c.vehicle_seg_width)
            if c.mask == "vehicle"
            else None
        )
        if self.vehicle_net is not None:
            self.vehicle_net.requires_grad_(False)
        self.register_buffer(
            "proximity",
            proximity_disc(c) if c.mask == "proximity" else torch.zeros(0),
            persistent=False,
        )
        self.detection = DetectionHeader(
            in_channels=c.feature_width,
            width=c.head_width,
            num_anchors=c.num_anchors,
            horizon=c.horizon,
        )
        self.planning = PlanningHeader(
            in_channels=c.feature_width,
            width=c.head_width,
            horizon=c.horizon,
            cell_xy=head_cell_centres(c) if c.plan_context else None,
            ego_state=c.plan_ego,
            position_scale_m=c.plan_position_scale_m,
            speed_scale_mps=c.plan_speed_scale_mps,
            curvature_scale_m=c.plan_curvature_scale_m,
            offset_scale_m=c.plan_offset_scale_m,
            scene_pool=c.plan_scene_pool,
            upsample=c.plan_upsample,
        )
        self.occupancy = (OccupancyHeader(in_channels=c.feature_width,
                                          width=c.occupancy_width or c.head_width,
                                          horizon=c.horizon, context=c.occupancy_context)
                          if c.occupancy_head else None)
        self.trainable: frozenset[str] | None = None
        """Top-level submodules that train (:meth:`freeze_except`); None: all of them."""
        self.generator: torch.Generator | None = None
        """Optional generator for the Gumbel noise (reproducible training); None = torch default."""
        self.attention_noise = 1.0
        """Scale of the Gumbel noise in train() mode (the training loop anneals it; see
        :func:`~pad_sim.agents.attention.gumbel_sigmoid`). Not part of the state dict."""
        self.attention_keep_now: float | None = None
        """A top-k mask's kept share in train() mode when set (the training loop's budget
        schedule, ``pad_sim.train.tasks.attention_keep``); None, and always in eval mode:
        ``config.attention_keep``. Not part of the state dict."""

    def train(self, mode: bool = True) -> SANMP:
        super().train(mode)
        if self.vehicle_net is not None:
            self.vehicle_net.eval()  # frozen: BN statistics never update
        if self.trainable is not None:  # freeze_except: the rest computes as at inference
            for name, child in self.named_children():
                if name not in self.trainable:
                    child.eval()
        return self

    def freeze_except(self, names: Sequence[str]) -> None:
        """Train only the top-level submodules ``names`` (e.g. ``("occupancy",)``): every other
        parameter stops requiring a gradient, and every other submodule stays in eval mode in
        ``train()`` (batch norms keep their statistics, the learned mask is thresholded without
        noise), so the frozen part computes exactly what it computes at inference."""
        children = dict(self.named_children())
        choices = sorted(n for n, m in children.items() if next(m.parameters(), None) is not None)
        unknown = sorted(set(names) - set(choices))
        if not names or unknown:
            raise ValueError(f"freeze_except: {unknown or 'nothing'} is not a submodule with "
                             f"parameters; choose from {choices}")
        self.trainable = frozenset(names)
        for name, child in children.items():
            child.requires_grad_(name in self.trainable and name != "vehicle_net")
        self.train(self.training)

    def static_mask(self, raster: torch.Tensor) -> torch.Tensor:
        """The configured static mask ``(B, 1, H/2, W/2)`` computed from the raster."""
        c = self.config
        if c.mask == "road":
            return road_mask(raster, c)
        if c.mask == "proximity":
            return self.proximity.to(raster.dtype).expand(raster.shape[0], 1, *c.half_shape)
        if c.mask == "vehicle":
            assert self.vehicle_net is not None
            with torch.no_grad():
                logits = self.vehicle_net(raster[:, : c.lidar_channels])
            return VehicleSegNet.mask_from_logits(
                logits, threshold=c.vehicle_threshold, dilation_px=c.vehicle_dilation_px
            ).to(raster.dtype)
        raise ValueError(f"mask {c.mask!r} is not a static mask")

    def _check_input(self, raster: torch.Tensor, static_mask: torch.Tensor | None) -> None:
        c = self.config
        want = (c.in_channels, *c.grid.shape)
        if raster.ndim != 4 or tuple(raster.shape[1:]) != want:
            raise ValueError(
                f"SANMP: raster must be (B, {want[0]}, {want[1]}, {want[2]}), "
                f"got {tuple(raster.shape)}"
            )
        if static_mask is not None:
            if c.mask not in STATIC_MASKS:
                raise ValueError(f"SANMP: static_mask given but config.mask is {c.mask!r}")
            if tuple(static_mask.shape) != (raster.shape[0], 1, *c.half_shape):
                raise ValueError(
                    f"SANMP: static_mask must be (B, 1, {c.half_shape[0]}, {c.half_shape[1]}), "
                    f"got {tuple(static_mask.shape)}"
                )

    def features(
        self,
        raster: torch.Tensor,
        *,
        static_mask: torch.Tensor | None = None,
        blocks_runner: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Backbone: ``(features (B, Fc, H/4, W/4), mask or None, attention logits or None)``.

        ``blocks_runner(x, mask)`` replaces the gated blocks when a mask is in use (inference
        only): e.g. a :class:`pad_sim.agents.sparse.SparseBackbone` over ``backbone.blocks``,
        which computes the same numbers block-sparsely.
        """
        self._check_input(raster, static_mask)
        c = self.config
        if c.backbone == "nmp":
            return self.backbone(raster), None, None
        bb: CrossScaleBackbone = self.backbone  # type: ignore[assignment]
        x = bb.stem(raster)
        logits = None
        if c.mask == "learned":
            assert self.attention is not None
            # attention_tile > 1: one logit and one noise draw per tile, over all its cells
            logits = expand_tiles(self.attention(x), c.attention_tile)
            if c.attention_keep:  # the top k of each frame's decisions (attention_keep)
                keep = (self.attention_keep_now if self.attention.training
                        and self.attention_keep_now is not None else c.attention_keep)
                mask = expand_tiles(top_k_attention(
                    tile_values(logits, c.attention_tile), keep=keep,
                    temperature=c.temperature,
                    training=self.attention.training, noise_scale=self.attention_noise,
                    generator=self.generator), c.attention_tile).to(x.dtype)
            else:
                mask = gumbel_sigmoid(
                    logits, temperature=c.temperature, generator=self.generator,
                    training=self.attention.training, noise_scale=self.attention_noise,
                    tile=c.attention_tile,
                ).to(x.dtype)
        elif c.mask == "none":
            mask = None
        else:
            mask = static_mask.to(x.dtype) if static_mask is not None else self.static_mask(raster)
        if blocks_runner is not None and mask is not None:
            if self.training:
                raise ValueError("SANMP.features: blocks_runner is for inference (call .eval())")
            return bb.down(blocks_runner(x, mask)), mask, logits
        return bb.gated(x, mask), mask, logits

    def forward(
        self,
        raster: torch.Tensor,
        *,
        ego_state: torch.Tensor | None = None,
        static_mask: torch.Tensor | None = None,
        blocks_runner: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor | None]:
        """raster: ``(B, C, H, W)`` float32 (see the class docstring for the outputs)."""
        feats, mask, logits = self.features(
            raster, static_mask=static_mask, blocks_runner=blocks_runner
        )
        return self.heads(feats, mask, logits, ego_state=ego_state)

    def heads(
        self,
        feats: torch.Tensor,
        mask: torch.Tensor | None,
        logits: torch.Tensor | None,
        *,
        ego_state: torch.Tensor | None = None,
        occupancy: bool = True,
    ) -> dict[str, torch.Tensor | None]:
        """Detection, planning (and occupancy) headers over backbone features (the output dict
        of forward). ``occupancy=False`` skips the occupancy header (``"occupancy_logits"`` is
        then None): a planner that does not add its probabilities need not compute them."""
        cls_logits, reg = self.detection(feats)
        ego = ego_state if self.config.plan_ego else None  # the header checks it is there
        run_occupancy = occupancy and self.occupancy is not None
        return {
            "cls_logits": cls_logits,
            "reg": reg,
            "cost_volume": self.planning(feats, ego, mask),
            "occupancy_logits": self.occupancy(feats) if run_occupancy else None,
            "attention_logits": logits,
            "mask": mask,
        }
