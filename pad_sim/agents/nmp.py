"""The original NMP backbone (Zeng et al. 2019, paper Section III-A), scaled to CPU size.

Five blocks. Blocks 1-4 each downsample by 2 (a stride-2 3x3 conv-BN-ReLU, then ``convs - 1``
3x3 conv-BN-ReLU at that resolution), giving features at 1/2, 1/4, 1/8 and 1/16 of the raster.
These four multi-scale features are brought to 1/4 resolution (1/2: 2x2 average pool; 1/8, 1/16:
nearest upsampling), concatenated and fed to block 5 (3x3 conv-BN-ReLU layers at 1/4) whose
output, ``(B, out_channels, H/4, W/4)``, feeds the same detection and planning headers as SA-NMP.
No attention, no mask. H and W must be divisible by 16.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pad_sim.agents.blocks import ConvBNReLU


class DownBlock(nn.Module):
    """Stride-2 3x3 conv-BN-ReLU followed by ``convs - 1`` 3x3 conv-BN-ReLU."""

    def __init__(self, *, in_channels: int, out_channels: int, convs: int = 2) -> None:
        super().__init__()
        self.down = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )
        self.convs = nn.ModuleList(
            ConvBNReLU(in_channels=out_channels, out_channels=out_channels)
            for _ in range(convs - 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        for c in self.convs:
            x = c(x)
        return x


class NMPBackbone(nn.Module):
    """Raster ``(B, in_channels, H, W)`` -> features ``(B, out_channels, H/4, W/4)``."""

    def __init__(
        self,
        *,
        in_channels: int,
        widths: tuple[int, int, int, int] = (32, 64, 96, 128),
        out_channels: int = 64,
        convs_per_block: int = 2,
    ) -> None:
        super().__init__()
        if len(widths) != 4:
            raise ValueError(f"NMPBackbone needs 4 block widths, got {widths}")
        chans = (in_channels, *widths)
        self.blocks = nn.ModuleList(
            DownBlock(in_channels=chans[i], out_channels=chans[i + 1], convs=convs_per_block)
            for i in range(4)
        )
        self.final = nn.Sequential(
            ConvBNReLU(in_channels=sum(widths), out_channels=out_channels),
            ConvBNReLU(in_channels=out_channels, out_channels=out_channels),
        )
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-2] % 16 or x.shape[-1] % 16:
            raise ValueError(f"NMPBackbone needs H, W divisible by 16, got {tuple(x.shape[-2:])}")
        feats = []
        for b in self.blocks:
            x = b(x)
            feats.append(x)  # 1/2, 1/4, 1/8, 1/16
        f2, f4, f8, f16 = feats
        cat = torch.cat(
            [
                F.avg_pool2d(f2, 2),
                f4,
                F.interpolate(f8, scale_factor=2, mode="nearest"),
                F.interpolate(f16, scale_factor=4, mode="nearest"),
            ],
            1,
        )  # (B, sum(widths), H/4, W/4)
        return self.final(cat)
