"""The configuration that fixes an SA-NMP / baseline network's shape (:class:`ModelConfig`) and
the names its fields choose from. Stored in checkpoints and agent cards as a plain dict."""

from __future__ import annotations

from dataclasses import dataclass, field

from pad_sim.conventions import PLAN_STEPS
from pad_sim.grid import GridSpec
from pad_sim.raster import MAP_CHANNELS

SCALES = (1, 2, 4)
"""Downsampling factors of a cross-scale block's branches (:mod:`pad_sim.agents.blocks`)."""

MASKS = ("learned", "none", "road", "vehicle", "proximity")
STATIC_MASKS = ("road", "vehicle", "proximity")
BACKBONES = ("cross-scale", "nmp")
BOX_DIM = 6
"""Regression targets per box per step: [dx, dy, log w, log h, sin, cos]."""
SCENE_POOLS = ("all", "mask", "none")
"""``ModelConfig.plan_scene_pool``: where the planning header's pooled scene features come from."""
UPSAMPLES = ("deconv", "resize")
"""``ModelConfig.plan_upsample``: how the planning header goes from 1/4 to full resolution."""
NEW_MODEL_DEFAULTS = {"plan_scene_pool": "mask"}
"""ModelConfig values every newly trained model gets (``pad_sim.train.tasks.model_config_for``)
where the dataclass default must differ: a stored config (a card's ``[model]``, a checkpoint's
``model_config``) that lacks the key means the dataclass default."""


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
    (``PadEnv.channel_names`` / :func:`pad_sim.envs.frames.channel_names`); ``()`` = not
    recorded (the PAD-v0 order is assumed). When given: ``in_channels`` names, the map channels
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
    attention_tile: int = 1
    """Granularity of the learned mask, in 1/2-resolution cells: 1, one Gumbel-sigmoid decision
    per cell (the paper's mask; a stored config without the key means it); ``t > 1``, one per
    ``t x t`` block (the mean of its cells' logits), so the mask switches whole blocks. At 4,
    the block-sparse runner's tile (:mod:`pad_sim.agents.sparse`), the active tiles are exactly
    the attended share, so the backbone's time follows the mask's sparsity (issue 31; a stated
    deviation: docs/paper_deviations.md). The half-resolution grid must divide by it."""
    attention_keep: float = 0.0
    """The learned mask's rule: 0, the paper's threshold ``z >= 0`` of the Gumbel-sigmoid (a
    stored config without the key means it); ``q`` in (0, 1), the ``ceil(q * n)`` largest of
    each frame's ``n`` decisions (cells, or tiles with ``attention_tile > 1``) are on, so the
    mask is ``1 - q`` sparse by construction (:func:`pad_sim.agents.attention.top_k_attention`;
    a stated deviation: docs/paper_deviations.md)."""
    num_anchors: int = 2
    """Anchor headings k * pi / num_anchors, k = 0 .. num_anchors - 1."""
    anchor_length_m: float = 4.5
    anchor_width_m: float = 2.0
    horizon: int = PLAN_STEPS
    """T: future steps of the cost volume and of the forecasts (forecasts have T + 1 boxes)."""
    num_map_channels: int = 5
    """Map channels at the end of the raster (drivable, centerline, solid, dashed, route)."""
    proximity_radius_m: float = 8.0
    """Radius of the proximity mask around the ego [m]."""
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
    the scene's pooled features (see :class:`pad_sim.agents.headers.PlanningHeader`); without
    it a cell's cost sees only the backbone features near it."""
    plan_scene_pool: str = "all"
    """Cells the planning header's pooled scene features (``plan_context``) are averaged and
    max-pooled over, one of ``SCENE_POOLS``: ``"all"``, the whole grid, attended or not (the
    default, so a stored config without this key means it); ``"mask"``, only the cells the
    mask attends (a 1/4-res cell counts if any of its 2x2 children at 1/2 res is on; every
    cell when dense), so the only header inputs that bypass the mask are the cell's position
    and the ego's own motion; ``"none"``, no pooled term. New training runs get ``"mask"``
    (:data:`NEW_MODEL_DEFAULTS`)."""
    plan_ego: bool = True
    """Planning header also takes the ego's own motion state, ``ego_state = (speed [m/s],
    curvature [1/m])`` per frame, through a two-layer 1x1 MLP at every 1/4-res cell of the
    speed, the curvature and the cell's offsets from the constant-velocity poses at t = 1..T
    (see :meth:`pad_sim.agents.headers.PlanningHeader.ego_features`). Needs
    ``plan_context``."""

    plan_upsample: str = "deconv"
    """How the planning header upsamples its 1/4-res features to the cost volume's resolution,
    one of ``UPSAMPLES``: ``"deconv"``, two 2x2 stride-2 transposed convolutions (the paper's
    "2 deconvs"; every output pixel phase gets weights of its own, which prints a fixed 4 x
    4-pixel lattice on the cost: :func:`pad_sim.cost_diagnostics.lattice_ratio`; a stored
    config without the key means it); ``"resize"``, two bilinear 2x resizes each followed by a
    3x3 convolution (resize-convolution, Odena et al. 2016), whose weights are the same at every
    phase."""

    occupancy_head: bool = False
    """Also learn where the other vehicles will be: an
    :class:`~pad_sim.agents.headers.OccupancyHeader` beside the
    detection and planning headers, per-pixel logits ``(B, T, H, W)`` that a pixel lies inside
    an actor's box at t = 1..T (``"occupancy_logits"``; trained by
    :func:`pad_sim.train.losses.occupancy_loss`; the planner adds its probabilities with
    ``ForecastCost.occupancy_weight``, :mod:`pad_sim.agents.forecast_cost`). Not in the paper,
    whose forecasts are boxes only; off in a stored config without the key."""

    occupancy_context: int = 0
    """Dilated residual 3x3 convs at 1/4 resolution before the occupancy header's upsampling,
    layer ``i`` with dilation ``2**i`` (n layers reach +-(2**n - 1) cells; 0: none, as in a
    stored config without the key). Needs ``occupancy_head``."""
    occupancy_width: int = 0
    """Channels of the occupancy header's trunk (0: ``head_width``, as in a stored config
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
            "attention_tile",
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
        h2, w2 = self.half_shape
        if h2 % self.attention_tile or w2 % self.attention_tile:
            raise ValueError(f"ModelConfig.attention_tile={self.attention_tile} must divide the "
                             f"1/2-resolution grid {h2}x{w2}")
        if (isinstance(self.attention_keep, bool)
                or not isinstance(self.attention_keep, int | float)
                or not 0 <= self.attention_keep < 1):
            raise ValueError("ModelConfig.attention_keep must be in [0, 1), got "
                             f"{self.attention_keep!r}")
        if self.attention_keep and self.mask != "learned":
            raise ValueError(f"ModelConfig.attention_keep={self.attention_keep} needs "
                             f"mask='learned', got {self.mask!r}")
        if self.attention_tile > 1 and self.mask != "learned":
            raise ValueError(f"ModelConfig.attention_tile={self.attention_tile} needs "
                             f"mask='learned', got {self.mask!r}")
        if self.plan_upsample not in UPSAMPLES:
            raise ValueError(f"ModelConfig.plan_upsample must be one of {UPSAMPLES}, got "
                             f"{self.plan_upsample!r}")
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

