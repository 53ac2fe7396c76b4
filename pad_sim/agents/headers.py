"""The headers over the backbone's 1/4-resolution features: detection / forecasting boxes
(:class:`DetectionHeader`), the planning cost volume (:class:`PlanningHeader`) and the optional
occupancy logits (:class:`OccupancyHeader`)."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.blocks import ConvBNReLU
from pad_sim.agents.model_config import BOX_DIM, SCENE_POOLS
from pad_sim.conventions import PLAN_DT_S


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
    """Features ``(B, Fc, H/4, W/4)`` -> cost volume ``(B, T, H, W)``: conv, 2 deconvs (or 2
    resize-convolutions, ``upsample="resize"``), conv.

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
        upsample: str = "deconv",
    ) -> None:
        super().__init__()
        if scene_pool not in SCENE_POOLS:
            raise ValueError(f"PlanningHeader: scene_pool must be one of {SCENE_POOLS}, got "
                             f"{scene_pool!r}")
        self.scene_pool = scene_pool
        self.net = _upsampling_net(in_channels, width, horizon, upsample)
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


def _upsampling_net(in_channels: int, width: int, out_channels: int,
                    upsample: str = "deconv") -> nn.Sequential:
    """1/4-res features ``(B, in, h, w)`` -> full-res maps ``(B, out, 4h, 4w)``: conv, two 2x
    upsamplings, conv (the planning and occupancy headers' trunk). ``upsample``: ``"deconv"``,
    2x2 stride-2 transposed convolutions; ``"resize"``, :class:`ResizeConv` (no per-phase
    weights, so no fixed lattice). The two share no parameter names, so loading one's weights
    into the other keeps only the first conv and the rest starts fresh."""
    w2, w4 = max(width // 2, 1), max(width // 4, 1)
    if upsample == "resize":
        return nn.Sequential(
            ConvBNReLU(in_channels=in_channels, out_channels=width),
            ResizeConv(in_channels=width, out_channels=w2),
            ResizeConv(in_channels=w2, out_channels=w4),
            nn.Conv2d(w4, out_channels, 3, padding=1),
        )
    if upsample != "deconv":
        raise ValueError(f"_upsampling_net: upsample must be 'deconv' or 'resize', got "
                         f"{upsample!r}")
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


class ResizeConv(nn.Module):
    """``relu(BN(conv3x3(bilinear_2x(x))))``: a 2x upsampling whose weights are shared by every
    output pixel (resize-convolution, Odena et al., "Deconvolution and Checkerboard Artifacts",
    2016), where a 2x2 stride-2 transposed convolution has one set per output phase."""

    def __init__(self, *, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        return F.relu(self.bn(self.conv(up)))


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

