"""SA-NMP (paper Section III-B): gated cross-scale backbone, attention, detection/forecasting and
planning headers; plus the static-mask baselines and the NMP backbone variant.

Data flow (default grid: raster H=160, W=96 at 0.5 m/px):

    raster (B, C, H, W)
      -> stem: 3x3 conv stride 2 + BN + ReLU                       (B, width, H/2, W/2)
      -> mask A (B, 1, H/2, W/2): learned (U-Net on the stem features + Gumbel-sigmoid ST),
         static (road / vehicle / proximity) or None (dense)
      -> ``depth`` CrossScaleBlocks, each ``x + A * F(x * A)``      (B, width, H/2, W/2)
      -> down: 3x3 conv stride 2 + BN + ReLU                       (B, feature_width, H/4, W/4)
      -> detection header: cls_logits (B, A_n, H/4, W/4), reg (B, A_n, T+1, 6, H/4, W/4)
      -> planning header: conv (+ cell position, pooled-scene and ego-motion terms) + 2 deconvs
         + conv -> cost_volume (B, T, H, W); the pooled scene features are pooled over the
         attended cells only (``plan_scene_pool="mask"``, new models) or over the whole grid
         (``"all"``, the shipped weights)

``backbone="nmp"`` replaces stem + blocks + down by :class:`~pad_sim.agents.nmp.NMPBackbone`.

Anchors (one set per 1/4-resolution cell): ``num_anchors`` headings ``k * pi / num_anchors``
(default 0 and pi/2), size ``anchor_length_m x anchor_width_m``, centred on the cell centre in
the ego frame. Box parameterisation (paper eq. 13) of a box (x, y, w=length, h=width, theta)
w.r.t. its anchor (x_a, y_a, w_a, h_a, theta_a), per step t = 0 (now) .. T (3 s):

    delta = [(x_a - x) / w_a, (y_a - y) / h_a, log(w / w_a), log(h / h_a),
             sin(theta_a - theta), cos(theta_a - theta)]

(see :func:`encode_boxes` / :func:`decode_boxes`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.attention import AttentionUNet, gumbel_sigmoid
from pad_sim.agents.blocks import SCALES, ConvBNReLU, CrossScaleBlock
from pad_sim.agents.nmp import NMPBackbone
from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS
from pad_sim.grid import GridSpec
from pad_sim.raster import MAP_CHANNELS

MASKS = ("learned", "none", "road", "vehicle", "proximity")
STATIC_MASKS = ("road", "vehicle", "proximity")
BACKBONES = ("cross-scale", "nmp")
BOX_DIM = 6
"""Regression targets per box per step: [dx, dy, log w, log h, sin, cos]."""
SCENE_POOLS = ("all", "mask", "none")
"""``ModelConfig.plan_scene_pool``: where the planning header's pooled scene features come from."""
NEW_MODEL_DEFAULTS = {"plan_scene_pool": "mask"}
"""ModelConfig values every newly trained model gets (``pad_sim.train.tasks.model_config_for``)
where the dataclass default must stay the old behaviour, because a stored config (a card's
``[model]``, a checkpoint's ``model_config``) that lacks the key was trained with it."""


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Everything that fixes an SA-NMP / baseline network's shape. Stored in checkpoints and
    agent cards (``[model]`` table; ``[model.grid]`` for the grid)."""

    in_channels: int
    """C of the raster: LIDAR_SWEEPS * Z LiDAR channels then ``num_map_channels`` map channels."""
    grid: GridSpec = field(default_factory=GridSpec)
    """Raster extent / resolution the network was trained on (H, W must be divisible by 8; by 16
    for ``backbone="nmp"``). A learned agent refuses an env whose grid differs
    (:meth:`pad_sim.agents.learned.LearnedAgent.check_observation`)."""
    channel_names: tuple[str, ...] = ()
    """Names of the raster channels in order, as the env that made the training data names them
    (``PadEnv.channel_names`` / :func:`pad_sim.envs.frames.channel_names`); ``()`` = not recorded
    (cards from before the raster contract). When given: ``in_channels`` names, the map channels
    (:data:`pad_sim.raster.MAP_CHANNELS`) are the last ``num_map_channels``, and the road mask
    reads the channel named ``drivable``; a learned agent refuses an env whose names differ."""
    width: int = 32
    """Channels of the 1/2-resolution backbone (stem and cross-scale blocks)."""
    branch_width: int = 16
    """Channels inside each cross-scale branch."""
    depth: int = 4
    """Number of gated cross-scale blocks."""
    feature_width: int = 64
    """Channels of the 1/4-resolution features fed to the headers."""
    head_width: int = 32
    """Channels inside the detection and planning headers."""
    mask: str = "learned"
    """One of ``MASKS``: learned attention, none (dense), static road / vehicle / proximity."""
    backbone: str = "cross-scale"
    """``"cross-scale"`` (SA-NMP) or ``"nmp"`` (original NMP backbone; requires mask="none")."""
    temperature: float = 1.0
    """Gumbel-sigmoid temperature K."""
    attention_width: int = 8
    """U-Net base width (its FLOPs are reported separately from the backbone's)."""
    attention_init_logit: float = 2.0
    """Initial bias of the attention logit (sigmoid(2) = 0.88: starts mostly on)."""
    num_anchors: int = 2
    """Anchor headings k * pi / num_anchors, k = 0 .. num_anchors - 1."""
    anchor_length_m: float = 4.5
    anchor_width_m: float = 2.0
    horizon: int = PLAN_STEPS
    """T: future steps of the cost volume and of the forecasts (forecasts have T + 1 boxes)."""
    num_map_channels: int = 5
    """Map channels at the end of the raster (drivable, centerline, solid, dashed, route)."""
    proximity_radius_m: float = 8.0
    """Radius of the proximity mask around the ego [m] (8 m ~ 95% sparsity on the default grid)."""
    road_threshold: float = 0.5
    """A 1/2-res cell is in the road mask if any raster pixel under it has drivable >= this."""
    vehicle_threshold: float = 0.5
    """VehicleSegNet probability threshold for the vehicle mask."""
    vehicle_dilation_px: int = 1
    """Dilation of the thresholded vehicle mask, in 1/2-resolution cells."""
    vehicle_seg_width: int = 16
    """VehicleSegNet width."""
    nmp_widths: tuple[int, int, int, int] = (32, 64, 96, 128)
    """NMP backbone block widths at 1/2, 1/4, 1/8, 1/16."""
    plan_context: bool = True
    """Planning header adds, at every 1/4-res cell, an encoding of its ego-frame position and of
    the scene's globally pooled features (see :class:`PlanningHeader`). Without it a cell's cost
    sees only the backbone features near it: enough for a dense backbone, whose receptive field
    covers the ego, but a static mask leaves far cells with stem features alone, which cannot
    tell how far the cell is from the ego or how fast the ego goes."""
    plan_scene_pool: str = "all"
    """Cells the planning header's pooled scene features (``plan_context``) are averaged and
    max-pooled over, one of ``SCENE_POOLS``: ``"all"``, the whole grid, attended or not: the
    only version before issue 14, so a stored config without this key means it (every shipped
    weight); ``"mask"``, only the cells the mask attends (a 1/4-res cell counts if any of its
    2x2 children at 1/2 res is on; every cell when dense), so the only header inputs that
    bypass the mask are the cell's position and the ego's own motion; ``"none"``, no pooled
    term. New training runs get ``"mask"`` (:data:`NEW_MODEL_DEFAULTS`): with ``"all"`` an
    unattended car still reaches every cell's cost through the pooled features, so a masked
    model is not limited to what its mask computes, and ``"mask"`` keeps one header for all the
    models (dense pools over every cell either way), the mask the only difference."""
    plan_ego: bool = True
    """Planning header also takes the ego's own motion state, ``ego_state = (speed [m/s],
    curvature [1/m])`` per frame, through a two-layer 1x1 MLP at every 1/4-res cell of the
    speed, the curvature and the cell's offsets from the constant-velocity poses at t = 1..T
    (see :meth:`PlanningHeader.ego_features`). The raster shows the ego's motion only as the
    ``ego_history`` footprints around the ego, which reach a far cell's cost through the
    backbone's receptive field; a static mask cuts that path (and the vehicle mask does not
    even cover the ego, whom the LiDAR never sees), so those models planned blind to their own
    speed: too slow on highways, too fast where the expert slows to merge. Needs
    ``plan_context``."""

    occupancy_head: bool = False
    """Also learn where the other vehicles will be: an :class:`OccupancyHeader` beside the
    detection and planning headers, per-pixel logits ``(B, T, H, W)`` that a pixel lies inside
    an actor's box at t = 1..T (``"occupancy_logits"``; trained by
    :func:`pad_sim.train.losses.occupancy_loss`; the planner adds its probabilities with
    ``ForecastCost.occupancy_weight``, :mod:`pad_sim.agents.forecast_cost`). A deviation from the
    paper, whose forecasts are boxes only; off in every stored config without the key."""

    occupancy_context: int = 0
    """Dilated residual 3x3 convs at 1/4 resolution before the occupancy header's upsampling,
    layer ``i`` with dilation ``2**i`` (4 layers: +-15 cells of context, +-30 m at the default
    grid, so a car's evidence reaches where it may be 3 s later; 0: none, the header of the
    stored configs without the key). Needs ``occupancy_head``."""
    occupancy_width: int = 0
    """Channels of the occupancy header's trunk (0: ``head_width``, as in the stored configs
    without the key)."""

    plan_position_scale_m: float = 32.0
    """Planning header input scale: a cell's ego-frame (x, y) [m] is divided by this."""
    plan_speed_scale_mps: float = 20.0
    """Planning header input scale: the ego speed [m/s] is divided by this (``plan_ego``)."""
    plan_curvature_scale_m: float = 10.0
    """Planning header input scale: the ego curvature [1/m] is multiplied by this [m]."""
    plan_offset_scale_m: float = 8.0
    """Planning header input scale: a cell's offsets [m] from the constant-velocity poses are
    divided by this (``plan_ego``)."""

    def __post_init__(self) -> None:
        ints = (
            "in_channels",
            "width",
            "branch_width",
            "depth",
            "feature_width",
            "head_width",
            "attention_width",
            "num_anchors",
            "horizon",
            "vehicle_seg_width",
        )
        for name in ints:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name == "depth" else 1):
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {v!r}")
        if not isinstance(self.grid, GridSpec):
            raise ValueError(f"ModelConfig.grid must be a GridSpec, got {type(self.grid).__name__}")
        if self.mask not in MASKS:
            raise ValueError(f"ModelConfig.mask must be one of {MASKS}, got {self.mask!r}")
        if self.backbone not in BACKBONES:
            raise ValueError(
                f"ModelConfig.backbone must be one of {BACKBONES}, got {self.backbone!r}"
            )
        if self.backbone == "nmp" and self.mask != "none":
            raise ValueError(
                "ModelConfig.mask must be 'none' with backbone='nmp' (NMP has no mask)"
            )
        div = 16 if self.backbone == "nmp" else 2 * SCALES[-1]
        h, w = self.grid.shape
        if h % div or w % div:
            raise ValueError(
                f"ModelConfig.grid: raster {h}x{w} must be divisible by {div} for {self.backbone!r}"
            )
        if not 0 <= self.num_map_channels < self.in_channels:
            raise ValueError(
                "ModelConfig.num_map_channels must be in [0, in_channels), "
                f"got {self.num_map_channels}"
            )
        if self.mask == "road" and self.num_map_channels < 1:
            raise ValueError("ModelConfig.mask='road' needs the drivable map channel")
        if self.mask == "vehicle" and self.num_map_channels == self.in_channels:
            raise ValueError("ModelConfig.mask='vehicle' needs LiDAR channels")
        self._check_channel_names()
        scales = ("plan_position_scale_m", "plan_speed_scale_mps", "plan_curvature_scale_m",
                  "plan_offset_scale_m")
        for name in ("temperature", "anchor_length_m", "anchor_width_m", "proximity_radius_m",
                     *scales):
            if not getattr(self, name) > 0:
                raise ValueError(f"ModelConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.vehicle_threshold < 1:
            raise ValueError(
                f"ModelConfig.vehicle_threshold must be in (0, 1), got {self.vehicle_threshold}"
            )
        if not isinstance(self.vehicle_dilation_px, int) or self.vehicle_dilation_px < 0:
            raise ValueError(
                "ModelConfig.vehicle_dilation_px must be an int >= 0, "
                f"got {self.vehicle_dilation_px}"
            )
        for name in ("plan_context", "plan_ego", "occupancy_head"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("occupancy_context", "occupancy_width"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"ModelConfig.{name} must be an int >= 0, got {v!r}")
            if v and not self.occupancy_head:
                raise ValueError(f"ModelConfig.{name} = {v} needs occupancy_head=True")
        if self.plan_scene_pool not in SCENE_POOLS:
            raise ValueError(f"ModelConfig.plan_scene_pool must be one of {SCENE_POOLS}, got "
                             f"{self.plan_scene_pool!r}")
        if self.plan_ego and not self.plan_context:
            raise ValueError("ModelConfig.plan_ego needs plan_context=True (the cell positions)")
        if len(self.nmp_widths) != 4 or any(int(v) < 1 for v in self.nmp_widths):
            raise ValueError(
                f"ModelConfig.nmp_widths must be 4 positive ints, got {self.nmp_widths}"
            )

    def _check_channel_names(self) -> None:
        names = self.channel_names
        if not names:
            return
        if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"ModelConfig.channel_names must be distinct strings, got {names!r}")
        if len(names) != self.in_channels:
            raise ValueError(f"ModelConfig.channel_names names {len(names)} channels but "
                             f"in_channels is {self.in_channels}")
        head, tail = names[: self.lidar_channels], names[self.lidar_channels:]
        if any(n in MAP_CHANNELS for n in head) or any(n not in MAP_CHANNELS for n in tail):
            raise ValueError(
                f"ModelConfig.channel_names: the map channels {MAP_CHANNELS} must be the last "
                f"num_map_channels={self.num_map_channels}, got "
                f"{names[-self.num_map_channels - 1:]}"
            )
        if self.mask == "road" and "drivable" not in names:
            raise ValueError("ModelConfig.mask='road' needs a channel named 'drivable'")

    @property
    def lidar_channels(self) -> int:
        """Number of sensor channels (LiDAR and ``ego_history``: all before the map channels)."""
        return self.in_channels - self.num_map_channels

    @property
    def drivable_channel(self) -> int:
        """Index of the "drivable" map channel: by name when ``channel_names`` are recorded, else
        the first map channel (the PAD-v0 order)."""
        if self.channel_names:
            return self.channel_names.index("drivable")
        return self.lidar_channels

    @property
    def half_shape(self) -> tuple[int, int]:
        """(H/2, W/2): resolution of the mask and of the gated blocks."""
        return self.grid.height // 2, self.grid.width // 2

    @property
    def head_shape(self) -> tuple[int, int]:
        """(H/4, W/4): resolution of the detection outputs."""
        return self.grid.height // 4, self.grid.width // 4


# ----------------------------------------------------------------------------- anchors / deltas


def anchor_headings(config: ModelConfig) -> np.ndarray:
    """``(A,)`` anchor headings [rad]: k * pi / A."""
    return np.pi * np.arange(config.num_anchors) / config.num_anchors


def head_cell_centres(config: ModelConfig) -> np.ndarray:
    """Ego-frame (x, y) [m] of every 1/4-resolution cell centre, ``(H/4, W/4, 2)``."""
    h, w = config.head_shape
    r, c = np.meshgrid(4 * np.arange(h) + 2.0, 4 * np.arange(w) + 2.0, indexing="ij")
    return config.grid.to_ego(np.stack([r, c], -1))


def anchor_boxes(config: ModelConfig) -> np.ndarray:
    """``(A, H/4, W/4, 5)`` anchors [x, y, heading, length, width] in the ego frame [m, rad]."""
    xy = head_cell_centres(config)  # (h, w, 2)
    a = config.num_anchors
    out = np.empty((a, *xy.shape[:2], 5))
    out[..., 0:2] = xy[None]
    out[..., 2] = anchor_headings(config)[:, None, None]
    out[..., 3] = config.anchor_length_m
    out[..., 4] = config.anchor_width_m
    return out


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Boxes ``(..., 5)`` [x, y, heading, length, width] -> deltas ``(..., 6)`` (module doc).

    ``anchors`` broadcasts against ``boxes``. Length plays the paper's w, width its h.
    """
    xa, ya, ta, wa, ha = anchors.unbind(-1)
    x, y, t, w, h = boxes.unbind(-1)
    return torch.stack(
        [
            (xa - x) / wa,
            (ya - y) / ha,
            torch.log(w / wa),
            torch.log(h / ha),
            torch.sin(ta - t),
            torch.cos(ta - t),
        ],
        -1,
    )


def decode_boxes(deltas: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`: deltas ``(..., 6)`` -> boxes ``(..., 5)``.

    The heading is ``theta_a - atan2(sin, cos)`` wrapped to [-pi, pi) (sin/cos need not be
    normalised).
    """
    xa, ya, ta, wa, ha = anchors.unbind(-1)
    dx, dy, lw, lh, s, c = deltas.unbind(-1)
    t = ta - torch.atan2(s, c)
    t = torch.remainder(t + math.pi, 2 * math.pi) - math.pi
    return torch.stack([xa - dx * wa, ya - dy * ha, t, wa * torch.exp(lw), ha * torch.exp(lh)], -1)


# ----------------------------------------------------------------------------- static masks


def dilate(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Binary dilation of ``(B, 1, H, W)`` by a (2r+1)^2 square (max pool, stride 1)."""
    if radius <= 0:
        return mask
    return F.max_pool2d(mask, 2 * radius + 1, stride=1, padding=radius)


def road_mask(raster: torch.Tensor, config: ModelConfig) -> torch.Tensor:
    """``(B, 1, H/2, W/2)`` drivable-area mask from the raster's "drivable" channel (max-pooled)."""
    d = raster[:, config.drivable_channel : config.drivable_channel + 1]
    return (F.max_pool2d(d.float(), 2) >= config.road_threshold).to(raster.dtype)


def proximity_disc(config: ModelConfig) -> torch.Tensor:
    """``(1, 1, H/2, W/2)`` disc of radius ``proximity_radius_m`` around the ego origin: a 1/2-res
    cell is on if its centre is within the radius."""
    h, w = config.half_shape
    r, c = np.meshgrid(2 * np.arange(h) + 1.0, 2 * np.arange(w) + 1.0, indexing="ij")
    xy = config.grid.to_ego(np.stack([r, c], -1))
    on = np.hypot(xy[..., 0], xy[..., 1]) <= config.proximity_radius_m
    return torch.from_numpy(on.astype(np.float32))[None, None]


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


# ----------------------------------------------------------------------------- headers


class DetectionHeader(nn.Module):
    """Features ``(B, Fc, h, w)`` -> cls logits ``(B, A, h, w)``, reg ``(B, A, T+1, 6, h, w)``."""

    def __init__(self, *, in_channels: int, width: int, num_anchors: int, horizon: int) -> None:
        super().__init__()
        self.num_anchors, self.horizon = num_anchors, horizon
        self.trunk = nn.Sequential(
            ConvBNReLU(in_channels=in_channels, out_channels=width),
            ConvBNReLU(in_channels=width, out_channels=width),
        )
        self.cls = nn.Conv2d(width, num_anchors, 3, padding=1)
        self.reg = nn.Conv2d(width, num_anchors * (horizon + 1) * BOX_DIM, 3, padding=1)
        nn.init.constant_(self.cls.bias, -math.log(99.0))  # prior p = 0.01
        nn.init.normal_(self.reg.weight, 0.0, 0.01)
        nn.init.zeros_(self.reg.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(x)
        b, _, hh, ww = h.shape
        reg = self.reg(h).view(b, self.num_anchors, self.horizon + 1, BOX_DIM, hh, ww)
        return self.cls(h), reg


class PlanningHeader(nn.Module):
    """Features ``(B, Fc, H/4, W/4)`` -> cost volume ``(B, T, H, W)``: conv, 2 deconvs, conv.

    With ``cell_xy`` (the ego-frame position of every 1/4-res cell, ``(h, w, 2)`` [m]) the trunk
    output gains two terms before the deconvs, each a two-layer 1x1 MLP: one of the cell's
    position (x, y scaled by ``position_scale_m``) and one of the features average- and
    max-pooled over the grid (``scene_pool``: ``"all"`` cells, the cells the ``mask`` passed to
    forward attends, ``"mask"``, or no such term, ``"none"``), broadcast to every cell. With
    ``ego_state=True`` a third
    one takes, per cell, the ego's speed and curvature (the ``ego_state`` ``(B, 2)`` passed to
    forward) and the cell's offsets from the constant-velocity poses (:meth:`ego_features`). Their
    last layers start at zero, so a header initialised from one without them computes the same
    cost volume until trained.
    """

    def __init__(
        self,
        *,
        in_channels: int,
        width: int,
        horizon: int,
        cell_xy: np.ndarray | None = None,
        ego_state: bool = False,
        position_scale_m: float = 32.0,
        speed_scale_mps: float = 20.0,
        curvature_scale_m: float = 10.0,
        offset_scale_m: float = 8.0,
        scene_pool: str = "all",
    ) -> None:
        super().__init__()
        if scene_pool not in SCENE_POOLS:
            raise ValueError(f"PlanningHeader: scene_pool must be one of {SCENE_POOLS}, got "
                             f"{scene_pool!r}")
        self.scene_pool = scene_pool
        self.net = _upsampling_net(in_channels, width, horizon)
        self.position = self.scene = self.ego = None
        if ego_state and cell_xy is None:
            raise ValueError("PlanningHeader: ego_state needs cell_xy")
        if cell_xy is not None:
            xy = torch.from_numpy(np.asarray(cell_xy, np.float32) / position_scale_m)
            self.register_buffer("cell_xy", xy.permute(2, 0, 1)[None], persistent=False)
            self.position = _mlp(2, width)
            self.scene = _mlp(2 * in_channels, width) if scene_pool != "none" else None
        if ego_state:
            times = torch.as_tensor(PLAN_DT_S * np.arange(1, horizon + 1), dtype=torch.float32)
            self.register_buffer("times_s", times, persistent=False)
            self.position_scale_m = position_scale_m
            self.speed_scale_mps = speed_scale_mps
            self.curvature_scale_m = curvature_scale_m
            self.offset_scale_m = offset_scale_m
            self.ego = _mlp(4 + 2 * horizon, width)

    def forward(self, x: torch.Tensor, ego_state: torch.Tensor | None = None,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` the features; ``ego_state`` ``(B, 2)`` (speed [m/s], curvature [1/m]), required
        exactly when the header was built with ``ego_state=True``; ``mask`` ``(B, 1, H/2,
        W/2)`` the backbone's mask (None when dense), which ``scene_pool="mask"`` pools under."""
        if ego_state is None and self.ego is not None:
            raise ValueError(
                "PlanningHeader: plan_ego needs ego_state (B, 2) = (speed [m/s], curvature [1/m])"
            )
        if ego_state is not None and self.ego is None:
            raise ValueError("PlanningHeader was built without ego_state")
        h = self.net[0](x)
        if self.position is not None:
            xy = self.cell_xy.to(h.dtype)
            h = h + self.position(xy)
            if self.scene is not None:
                h = h + self.scene(self.pooled(x, mask))
            if self.ego is not None:
                if ego_state.shape != (x.shape[0], 2) or not torch.isfinite(ego_state).all():
                    raise ValueError(
                        f"PlanningHeader: ego_state must be finite ({x.shape[0]}, 2), "
                        f"got {tuple(ego_state.shape)}"
                    )
                h = h + self.ego(self.ego_features(ego_state).to(h.dtype))
        return self.net[1:](h)

    def pooled(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, 2 Fc, 1, 1)``: the features ``x`` ``(B, Fc, h, w)`` averaged and max-pooled over
        every cell (``scene_pool="all"``, or no mask) or over the cells ``mask`` ``(B, 1, 2h,
        2w)`` attends (max-pooled 2x2 to the features' resolution; a frame with no attended
        cell pools to 0). The masked mean is ``sum(A x) / sum(A)``, so a learned mask's
        straight-through gradient reaches it."""
        if self.scene_pool == "all" or mask is None:
            return torch.cat([x.mean((2, 3), keepdim=True), x.amax((2, 3), keepdim=True)], 1)
        a = F.adaptive_max_pool2d(mask, x.shape[-2:]).to(x.dtype)  # (B, 1, h, w)
        mean = (x * a).sum((2, 3), keepdim=True) / a.sum((2, 3), keepdim=True).clamp_min(1.0)
        peak = torch.where(a > 0, x, torch.full_like(x, -math.inf)).amax((2, 3), keepdim=True)
        peak = torch.where(torch.isfinite(peak), peak, torch.zeros_like(peak))
        return torch.cat([mean, peak], 1)

    def ego_features(self, ego_state: torch.Tensor) -> torch.Tensor:
        """``(B, 4 + 2T, h, w)`` float32 input of the ``ego`` MLP at every 1/4-res cell: cell
        (x, y) / ``position_scale_m``, speed / ``speed_scale_mps``, curvature *
        ``curvature_scale_m``, then for each t = 1..T the cell's (x, y) offset from where the ego
        would be at t keeping its speed and curvature (an arc from the origin, heading 0), over
        ``offset_scale_m``. The offsets let a cost ask "ahead of or behind constant velocity?"
        without deriving it from speed and position."""
        state = ego_state.float()
        v, k = state[:, :1].clamp_min(0.0), state[:, 1:]
        s = v * self.times_s  # (B, T) arc length
        half = 0.5 * k * s
        cv_x = s * torch.sinc(2 * half / math.pi)  # sin(ks) / k, exact at k = 0
        cv_y = s * half * torch.sinc(half / math.pi) ** 2  # (1 - cos(ks)) / k
        cell = self.cell_xy.float()  # (1, 2, h, w), over position_scale_m
        xy = cell * self.position_scale_m  # [m]
        b, hh, ww = state.shape[0], xy.shape[2], xy.shape[3]
        off_x = (xy[:, :1] - cv_x[:, :, None, None]) / self.offset_scale_m
        off_y = (xy[:, 1:] - cv_y[:, :, None, None]) / self.offset_scale_m
        scalars = torch.cat([v / self.speed_scale_mps, k * self.curvature_scale_m], 1)
        return torch.cat([
            cell.expand(b, -1, -1, -1),
            scalars[:, :, None, None].expand(-1, -1, hh, ww),
            off_x, off_y,
        ], 1)


def _upsampling_net(in_channels: int, width: int, out_channels: int) -> nn.Sequential:
    """1/4-res features ``(B, in, h, w)`` -> full-res maps ``(B, out, 4h, 4w)``: conv, two 2x
    deconvs, conv (the planning and occupancy headers' trunk)."""
    w2, w4 = max(width // 2, 1), max(width // 4, 1)
    return nn.Sequential(
        ConvBNReLU(in_channels=in_channels, out_channels=width),
        nn.ConvTranspose2d(width, w2, 2, stride=2, bias=False),
        nn.BatchNorm2d(w2),
        nn.ReLU(inplace=True),
        nn.ConvTranspose2d(w2, w4, 2, stride=2, bias=False),
        nn.BatchNorm2d(w4),
        nn.ReLU(inplace=True),
        nn.Conv2d(w4, out_channels, 3, padding=1),
    )


class DilatedResidual(nn.Module):
    """``relu(x + BN(conv3x3_d(x)))``: one residual 3x3 conv with dilation ``d``, shape kept."""

    def __init__(self, *, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation,
                              bias=False)
        self.bn = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn(self.conv(x)))


class OccupancyHeader(nn.Module):
    """Features ``(B, Fc, H/4, W/4)`` -> occupancy logits ``(B, T, H, W)``: per pixel and future
    step t = 1..T, the logit that the pixel centre lies inside another vehicle's box
    (``ModelConfig.occupancy_head``). ``context`` dilated residual convs at 1/4 resolution
    (dilations 1, 2, 4, ...; ``ModelConfig.occupancy_context``), then the planning header's
    trunk without its context terms; the output bias starts at the prior p = 0.01."""

    def __init__(self, *, in_channels: int, width: int, horizon: int, context: int = 0) -> None:
        super().__init__()
        self.context = nn.Sequential(*(DilatedResidual(channels=in_channels, dilation=2**i)
                                       for i in range(context)))
        self.net = _upsampling_net(in_channels, width, horizon)
        nn.init.constant_(self.net[-1].bias, -math.log(99.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.context(x))


def _mlp(in_channels: int, width: int) -> nn.Sequential:
    """1x1 conv, ReLU, 1x1 conv whose weights and bias start at zero."""
    out = nn.Conv2d(width, width, 1)
    nn.init.zeros_(out.weight)
    nn.init.zeros_(out.bias)
    return nn.Sequential(nn.Conv2d(in_channels, width, 1), nn.ReLU(inplace=True), out)


# ----------------------------------------------------------------------------- the model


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
      - ``"reg"`` ``(B, A, T+1, 6, H/4, W/4)``: deltas per step t = 0..T (see :func:`encode_boxes`).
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
                in_channels=c.width, width=c.attention_width, init_logit=c.attention_init_logit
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
            logits = self.attention(x)
            mask = gumbel_sigmoid(
                logits, temperature=c.temperature, generator=self.generator,
                training=self.attention.training, noise_scale=self.attention_noise,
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
