"""Gated cross-scale residual blocks: the unit SA-NMP's attention mask switches on and off.

Semantics (shared by training, FLOP counting and block-sparse inference):

    out = x + A * F(x * A)

with ``A`` a binary ``(B, 1, H, W)`` mask (the paper's ``x + F(x * A)`` cannot run sparsely
because ``F(0) != 0``). Inside ``F`` every layer's output is multiplied by the mask at that
layer's resolution, so an inactive location holds exactly zero at every layer: a block-sparse
executor that computes only active tiles (plus the one-pixel halo a 3x3 conv reads) produces the
same numbers. ``mask=None`` means dense: ``out = x + F(x)``.

F is a PnPNet-style cross-scale block: three parallel branches at strides 1, 2, 4 (average pool
down, two 3x3 conv-BN-ReLU, nearest upsample back), concatenated and fused by a 1x1 conv-BN.
Spatial sizes must be divisible by the largest stride.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.model_config import SCALES


def mask_at_scale(mask: torch.Tensor, scale: int) -> torch.Tensor:
    """A location at stride ``scale`` is active if any full-resolution pixel under it is."""
    return mask if scale == 1 else F.max_pool2d(mask, scale)


class ConvBNReLU(nn.Module):
    """3x3 (or k x k) conv without bias, batch norm, ReLU; output masked when a mask is given."""

    def __init__(self, *, in_channels: int, out_channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False
        )
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        y = F.relu(self.bn(self.conv(x)))
        return y if mask is None else y * mask


class Branch(nn.Module):
    """One resolution of a cross-scale block: pool by ``scale``, two conv layers, upsample."""

    def __init__(self, *, channels: int, branch_channels: int, scale: int) -> None:
        super().__init__()
        self.scale = scale
        self.conv1 = ConvBNReLU(in_channels=channels, out_channels=branch_channels)
        self.conv2 = ConvBNReLU(in_channels=branch_channels, out_channels=branch_channels)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        s = self.scale
        h = F.avg_pool2d(x, s) if s > 1 else x  # (B, C, H/s, W/s)
        m = None if mask is None else mask_at_scale(mask, s)
        h = self.conv2(self.conv1(h, m), m)
        return F.interpolate(h, scale_factor=s, mode="nearest") if s > 1 else h


class CrossScaleBlock(nn.Module):
    """``x + A * F(x * A)`` with F the three-branch cross-scale block (see module doc)."""

    def __init__(self, *, channels: int, branch_channels: int) -> None:
        super().__init__()
        self.channels = channels
        self.branch_channels = branch_channels
        self.branches = nn.ModuleList(
            Branch(channels=channels, branch_channels=branch_channels, scale=s) for s in SCALES
        )
        self.fuse = nn.Conv2d(branch_channels * len(SCALES), channels, 1, bias=False)
        self.fuse_bn = nn.BatchNorm2d(channels)

    def residual(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """``A * F(x * A)`` (or ``F(x)`` when dense), shape of ``x``."""
        xa = x if mask is None else x * mask
        h = torch.cat([b(xa, mask) for b in self.branches], 1)  # (B, 3 Cb, H, W)
        y = self.fuse_bn(self.fuse(h))
        return y if mask is None else y * mask

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x: (B, C, H, W); mask: (B, 1, H, W) in {0, 1} or None."""
        if x.shape[-2] % SCALES[-1] or x.shape[-1] % SCALES[-1]:
            raise ValueError(
                f"CrossScaleBlock needs H, W divisible by {SCALES[-1]}, got {tuple(x.shape[-2:])}"
            )
        return x + self.residual(x, mask)
