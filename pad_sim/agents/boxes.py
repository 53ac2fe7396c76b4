"""Anchors and box coding of the detection / forecasting header (paper eq. 13).

Anchors (one set per 1/4-resolution cell): ``num_anchors`` headings ``k * pi / num_anchors``
(default 0 and pi/2), size ``anchor_length_m x anchor_width_m``, centred on the cell centre in
the ego frame. Box parameterisation of a box (x, y, w=length, h=width, theta) w.r.t. its anchor
(x_a, y_a, w_a, h_a, theta_a), per step t = 0 (now) .. T (3 s):

    delta = [(x_a - x) / w_a, (y_a - y) / h_a, log(w / w_a), log(h / h_a),
             sin(theta_a - theta), cos(theta_a - theta)]

(see :func:`encode_boxes` / :func:`decode_boxes`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pad_sim.agents.model_config import ModelConfig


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

