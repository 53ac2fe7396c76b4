"""The static attention masks of the baselines, ``(B, 1, H/2, W/2)`` at the gated blocks'
resolution: the drivable area (``mask="road"``), a disc around the ego (``"proximity"``), and
the dilation the vehicle mask applies (:class:`pad_sim.agents.sanmp.VehicleSegNet`)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from pad_sim.agents.model_config import ModelConfig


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

