"""Human view of an observation: map layers, LiDAR, boxes, the plan, attention and cost volume.

Everything is drawn in the ego grid's image axes (:mod:`pad_sim.grid`: row 0 = front, col 0 =
left), upsampled by an integer ``scale``: grid pixel ``(r, c)`` becomes the image block
``[r s, (r + 1) s) x [c s, (c + 1) s)``. Vector overlays (boxes, plan) are ego-frame metres,
mapped with :meth:`GridSpec.to_pixel`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from pad_sim.geometry import box_corners
from pad_sim.grid import GridSpec

BACKGROUND = (18, 18, 22)
MAP_COLOURS: dict[str, tuple[int, int, int]] = {
    "drivable": (62, 62, 68),
    "centerline": (70, 110, 150),
    "route": (60, 200, 110),
    "dashed": (200, 200, 200),
    "solid": (250, 250, 250),
}
"""Map layer colours, painted in this dict's order (later layers on top)."""
LIDAR_COLOUR = (255, 170, 40)
"""Current-sweep LiDAR colour; older sweeps fade towards the background."""
ACTOR_COLOUR = (80, 170, 255)
EGO_COLOUR = (60, 220, 90)
PLAN_COLOUR = (255, 40, 200)
DEFAULT_EGO_BOX = (0.0, 0.0, 0.0, 4.8, 1.9)
"""Ego box drawn when none is given: (x, y, heading, length, width), ego frame [m, rad]."""

_LIDAR_NAME = re.compile(r"^lidar_t(\d+)_z(\d+)$")


def _upsample(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Nearest upsampling of a 2-D array to ``shape`` (any input resolution)."""
    h, w = a.shape
    ri = (np.arange(shape[0]) * h) // shape[0]
    ci = (np.arange(shape[1]) * w) // shape[1]
    return a[ri[:, None], ci[None, :]]


def _blend(img: np.ndarray, mask: np.ndarray, colour, alpha: np.ndarray | float) -> None:
    """In place: ``img = img (1 - a) + colour a`` where ``a = alpha * mask``."""
    a = (np.asarray(alpha, dtype=np.float32) * mask)[..., None]
    img[:] = img * (1.0 - a) + np.asarray(colour, dtype=np.float32) * a


def render_rgb(
    obs: np.ndarray,
    channel_names: Sequence[str],
    grid: GridSpec,
    *,
    plan: np.ndarray | None = None,
    actor_boxes: np.ndarray | None = None,
    ego_box: np.ndarray | None = None,
    attention: np.ndarray | None = None,
    cost_volume: np.ndarray | None = None,
    scale: int = 4,
) -> np.ndarray:
    """Render an observation for humans: uint8 RGB ``(H * scale, W * scale, 3)``.

    ``obs`` float ``(C, H, W)`` with ``channel_names[c]`` naming channel ``c``: map channels
    (``drivable``, ``centerline``, ``solid``, ``dashed``, ``route``; any missing are skipped)
    are painted in grey/colour, then LiDAR channels ``lidar_t{k}_z{z}`` (any height bin
    occupied), the current sweep ``k = 0`` brightest and older sweeps fainter.
    Optional overlays, ego frame: ``actor_boxes`` ``(N, 5)`` = (x, y, heading, length, width)
    [m, rad] outlined; ``ego_box`` ``(5,)`` (default :data:`DEFAULT_EGO_BOX`) filled; ``plan``
    ``(T, 3)`` waypoints drawn as a polyline from the ego origin with a dot per waypoint;
    ``attention`` ``(h, w)`` at any resolution, upsampled (nearest) to the image and blended
    translucent red in proportion to its value in [0, 1]; ``cost_volume`` ``(T, h, w)`` or
    ``(h, w)``, summed over T, min-max normalised, coloured with matplotlib's ``magma`` and
    blended translucently (50%). Non-finite overlay rows are skipped.
    """
    obs = np.asarray(obs)
    if obs.ndim != 3 or obs.shape[1:] != grid.shape:
        raise ValueError(
            f"render_rgb: obs must be (C, {grid.height}, {grid.width}), got {obs.shape}"
        )
    names = tuple(channel_names)
    if len(names) != obs.shape[0]:
        raise ValueError(f"render_rgb: {len(names)} channel names for {obs.shape[0]} channels")
    if not (isinstance(scale, int) and scale >= 1):
        raise ValueError(f"render_rgb: scale must be an int >= 1, got {scale!r}")
    h, w = grid.shape
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = BACKGROUND
    index = {n: i for i, n in enumerate(names)}
    for name, colour in MAP_COLOURS.items():
        if name in index:
            _blend(img, np.clip(obs[index[name]], 0.0, 1.0), colour, 1.0)

    sweeps: dict[int, np.ndarray] = {}
    for i, n in enumerate(names):
        m = _LIDAR_NAME.match(n)
        if m:
            k = int(m.group(1))
            occ = obs[i] > 0
            sweeps[k] = sweeps[k] | occ if k in sweeps else occ
    for k in sorted(sweeps, reverse=True):  # oldest first, the current sweep on top
        alpha = 1.0 if k == 0 else 0.55 / (1.0 + 0.3 * k)
        _blend(img, sweeps[k].astype(np.float32), LIDAR_COLOUR, alpha)

    out_shape = (h * scale, w * scale)
    img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    if cost_volume is not None:
        cv = np.asarray(cost_volume, dtype=np.float64)
        if cv.ndim == 3:
            cv = cv.sum(0)
        if cv.ndim != 2:
            raise ValueError(
                f"render_rgb: cost_volume must be (T, h, w) or (h, w), got {cv.shape}"
            )
        finite = np.isfinite(cv)
        lo, hi = (cv[finite].min(), cv[finite].max()) if finite.any() else (0.0, 0.0)
        norm = np.where(finite, (cv - lo) / (hi - lo) if hi > lo else 0.0, 0.0)
        from matplotlib import colormaps

        rgb = colormaps["magma"](_upsample(norm, out_shape))[..., :3].astype(np.float32) * 255.0
        img = img * 0.5 + rgb * 0.5
    if attention is not None:
        att = np.asarray(attention, dtype=np.float32)
        if att.ndim != 2:
            raise ValueError(f"render_rgb: attention must be (h, w), got {att.shape}")
        a = np.clip(np.nan_to_num(_upsample(att, out_shape)), 0.0, 1.0)
        _blend(img, a, (255, 30, 30), 0.45)

    pil = Image.fromarray(np.clip(img + 0.5, 0, 255).astype(np.uint8))  # (h, w, 3) -> RGB
    draw = ImageDraw.Draw(pil)

    def to_img(xy: np.ndarray) -> list[tuple[float, float]]:
        # Pillow truncates coordinates, so u in [j, j + 1) lands in image pixel j.
        rc = grid.to_pixel(np.asarray(xy, dtype=np.float64)) * scale
        return [(float(c), float(r)) for r, c in rc]

    def boxes(b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
        b = b[np.all(np.isfinite(b), axis=1)]
        return box_corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4])  # (N, 4, 2)

    if actor_boxes is not None:
        for corners in boxes(actor_boxes):
            draw.polygon(to_img(corners), outline=ACTOR_COLOUR, width=max(1, scale // 2))
    ego = boxes(DEFAULT_EGO_BOX if ego_box is None else ego_box)
    for corners in ego:
        draw.polygon(to_img(corners), fill=EGO_COLOUR)
    if plan is not None:
        p = np.asarray(plan, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] < 2:
            raise ValueError(f"render_rgb: plan must be (T, 3), got {p.shape}")
        p = p[np.all(np.isfinite(p[:, :2]), axis=1), :2]
        pts = to_img(np.concatenate([np.zeros((1, 2)), p]))
        if len(pts) >= 2:
            draw.line(pts, fill=PLAN_COLOUR, width=max(1, scale // 2), joint="curve")
        rad = max(1.5, 0.6 * scale)
        for u, v in pts[1:]:
            draw.ellipse((u - rad, v - rad, u + rad, v + rad), fill=PLAN_COLOUR)
    return np.asarray(pil, dtype=np.uint8).copy()
