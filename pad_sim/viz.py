"""Human view of an observation: map layers, LiDAR, boxes, the plan, attention and cost volume.

Everything is drawn in the ego grid's image axes (:mod:`pad_sim.grid`: row 0 = front, col 0 =
left), upsampled by an integer ``scale``: grid pixel ``(r, c)`` becomes the image block
``[r s, (r + 1) s) x [c s, (c + 1) s)``. Vector overlays (boxes, plan) are ego-frame metres,
mapped with :meth:`GridSpec.to_pixel`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
from matplotlib import colormaps, font_manager
from PIL import Image, ImageDraw, ImageFont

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
HIGHLIGHT_COLOUR = (255, 0, 0)
EGO_COLOUR = (60, 220, 90)
PLAN_COLOUR = (255, 40, 200)
ATTENTION_COLOUR = (255, 60, 60)
ATTENTION_FILL_ALPHA = 0.25
"""Attention: a translucent fill of this opacity at value 1, and an opaque outline."""
COST_CMAP = "viridis"
"""Colour map of the cost volume (low cost dark blue, high cost yellow)."""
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
    highlight_boxes: np.ndarray | None = None,
    ego_box: np.ndarray | None = None,
    attention: np.ndarray | None = None,
    cost_volume: np.ndarray | None = None,
    cost_index: int = -1,
    scale: int = 4,
) -> np.ndarray:
    """Render an observation for humans: uint8 RGB ``(H * scale, W * scale, 3)``.

    ``obs`` float ``(C, H, W)`` with ``channel_names[c]`` naming channel ``c``: map channels
    (``drivable``, ``centerline``, ``solid``, ``dashed``, ``route``; any missing are skipped)
    are painted in grey/colour, then LiDAR channels ``lidar_t{k}_z{z}`` (any height bin
    occupied), the current sweep ``k = 0`` brightest and older sweeps fainter.
    Optional overlays, ego frame: ``actor_boxes`` ``(N, 5)`` = (x, y, heading, length, width)
    [m, rad] outlined; ``highlight_boxes`` ``(N, 5)`` outlined thick in red; ``ego_box``
    ``(5,)`` (default :data:`DEFAULT_EGO_BOX`) filled; ``plan``
    ``(T, 3)`` waypoints drawn as a polyline from the ego origin with a dot per waypoint;
    ``attention`` ``(h, w)`` at any resolution, upsampled (nearest) to the image and blended
    translucent red (25% at value 1) and outlined where it changes from off to on;
    ``cost_volume`` ``(T, h, w)`` or ``(h, w)``: the slice ``cost_index`` (default the last,
    t = 3 s; never a sum over time), normalised by :func:`cost_range`, coloured with
    :data:`COST_CMAP` and blended translucently (50%; :func:`cost_panel` draws it beside the
    scene with a colour bar instead). Non-finite overlay rows are skipped.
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
        cv = cost_slice(cost_volume, cost_index)
        rgb = _cost_rgb(cv, *cost_range(cv), out_shape)
        img = img * 0.5 + rgb * 0.5
    if attention is not None:
        att = np.asarray(attention, dtype=np.float32)
        if att.ndim != 2:
            raise ValueError(f"render_rgb: attention must be (h, w), got {att.shape}")
        a = np.clip(np.nan_to_num(_upsample(att, out_shape)), 0.0, 1.0)
        _blend(img, a, ATTENTION_COLOUR, ATTENTION_FILL_ALPHA)
        on = a > 0.5
        edge = np.zeros_like(on)  # on-pixels with an off 4-neighbour: the mask's outline
        edge[1:] |= on[1:] & ~on[:-1]
        edge[:-1] |= on[:-1] & ~on[1:]
        edge[:, 1:] |= on[:, 1:] & ~on[:, :-1]
        edge[:, :-1] |= on[:, :-1] & ~on[:, 1:]
        img[edge] = ATTENTION_COLOUR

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
    if highlight_boxes is not None:  # e.g. the vehicle the ego collided with
        for corners in boxes(highlight_boxes):
            draw.polygon(to_img(corners), outline=HIGHLIGHT_COLOUR, width=max(2, scale))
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


# --- cost volume, legend and text (videos, the failure gallery) -----------------------------
def cost_slice(cost_volume: np.ndarray, index: int = -1) -> np.ndarray:
    """The ``(h, w)`` slice ``index`` of a ``(T, h, w)`` cost volume (a 2-D one as is)."""
    cv = np.asarray(cost_volume, dtype=np.float64)
    if cv.ndim == 3:
        if not -cv.shape[0] <= index < cv.shape[0]:
            raise ValueError(f"cost_index {index} out of range for {cv.shape[0]} time slices")
        cv = cv[index]
    if cv.ndim != 2:
        raise ValueError(f"cost_volume must be (T, h, w) or (h, w), got {cv.shape}")
    return cv


def cost_range(cv: np.ndarray) -> tuple[float, float]:
    """(low, high) of the colour scale: the 2nd and 98th percentiles of the finite costs (a
    few extreme cells do not wash out the rest); (0, 1) with no finite cost."""
    finite = cv[np.isfinite(cv)]
    if not len(finite):
        return 0.0, 1.0
    lo, hi = (float(x) for x in np.percentile(finite, [2.0, 98.0]))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def _cost_rgb(cv: np.ndarray, lo: float, hi: float, shape: tuple[int, int]) -> np.ndarray:
    norm = np.clip(np.where(np.isfinite(cv), (cv - lo) / (hi - lo), 0.0), 0.0, 1.0)
    return colormaps[COST_CMAP](_upsample(norm, shape))[..., :3].astype(np.float32) * 255.0


def font(size: int = 13):
    """DejaVu Sans (shipped with matplotlib) at ``size`` px; Pillow's default font if absent."""
    try:
        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except (OSError, ValueError):
        return ImageFont.load_default()


def cost_panel(cost_volume: np.ndarray, index: int, grid: GridSpec, *, scale: int = 2,
               plan: np.ndarray | None = None, plan_times_s: Sequence[float] | None = None,
               slices: int | None = None) -> np.ndarray:
    """The cost volume's slice ``index`` as its own image, uint8 ``(H * scale + 54, W * scale
    + 46, 3)``: the slice in the same ego-grid axes as :func:`render_rgb` (front up), the
    plan's waypoint at that time as a white ring, a title naming the time and slice, and a
    vertical colour bar with the low and high ends of the scale (:func:`cost_range`).
    ``cost_volume`` is ``(T, h, w)``, or the ``(h, w)`` slice ``index`` itself of a volume of
    ``slices`` time slices (what a video keeps of each plan)."""
    if np.ndim(cost_volume) == 2:
        t = int(slices or 1)
        k = index % t
        cv = cost_slice(cost_volume)
    else:
        cv = cost_slice(cost_volume, index)
        t = np.asarray(cost_volume).shape[0]
        k = index % t
    lo, hi = cost_range(cv)
    h, w = grid.height * scale, grid.width * scale
    body = _cost_rgb(cv, lo, hi, (h, w))
    bar_w, pad, title_h, foot = 12, 6, 34, 20
    out = np.full((title_h + h + foot, w + 3 * pad + bar_w + 34, 3), 255, dtype=np.uint8)
    out[title_h:title_h + h, pad:pad + w] = np.clip(body + 0.5, 0, 255).astype(np.uint8)
    ramp = np.linspace(1.0, 0.0, h)[:, None].repeat(bar_w, 1)
    out[title_h:title_h + h, 2 * pad + w:2 * pad + w + bar_w] = np.clip(
        _cost_rgb(ramp * (hi - lo) + lo, lo, hi, (h, bar_w)) + 0.5, 0, 255).astype(np.uint8)
    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    f = font(12)
    when = (f"t = {plan_times_s[k]:.1f} s" if plan_times_s is not None else f"slice {k + 1}")
    draw.text((pad, 2), f"cost at {when}", fill=(0, 0, 0), font=font(13))
    draw.text((pad, 18), f"(slice {k + 1} of {t}; low = preferred)", fill=(60, 60, 60), font=f)
    x_bar = 2 * pad + w + bar_w + 3
    draw.text((x_bar, title_h - 2), f"{hi:.3g}", fill=(0, 0, 0), font=f)
    draw.text((x_bar, title_h + h - 12), f"{lo:.3g}", fill=(0, 0, 0), font=f)
    draw.text((pad, title_h + h + 3), "cost colour scale: 2-98th pct", fill=(60, 60, 60), font=f)
    if plan is not None and np.ndim(plan) == 2 and len(plan) > k:
        r, c = grid.to_pixel(np.asarray(plan, dtype=np.float64)[k, :2][None])[0] * scale
        u, v = pad + float(c), title_h + float(r)
        if 0 <= v - title_h < h and 0 <= u - pad < w:
            draw.ellipse((u - 5, v - 5, u + 5, v + 5), outline=(255, 255, 255), width=2)
    return np.asarray(pil, dtype=np.uint8).copy()


LEGEND = (
    ("ego", EGO_COLOUR), ("other vehicles", ACTOR_COLOUR), ("plan (6 x 0.5 s)", PLAN_COLOUR),
    ("LiDAR", LIDAR_COLOUR), ("route", MAP_COLOURS["route"]), ("solid line", MAP_COLOURS["solid"]),
)
"""What a scene frame shows, with the colours :func:`render_rgb` draws it in."""


def annotate(scene: np.ndarray, lines: Sequence[str], *, legend: Sequence = LEGEND,
             side: np.ndarray | None = None, width: int | None = None) -> np.ndarray:
    """A video frame: ``lines`` of text above, the ``scene`` (and an optional ``side`` panel to
    its right, top-aligned), the ``legend`` (name, colour) swatches below; uint8 RGB with even
    height and width (H.264 / yuv420p needs both). ``width`` pads to at least that width. The
    frame is widened to fit every text line and legend entry whole: no text is ever cut off."""
    f = font(13)
    line_h, pad, swatch = 17, 6, 16
    sh, sw = scene.shape[:2]
    side_h, side_w = (side.shape[:2] if side is not None else (0, 0))
    body_w = sw + (side_w + pad if side is not None else 0)
    text_w = max((math.ceil(f.getlength(t)) for t in lines), default=0)
    col_w = max((swatch + math.ceil(f.getlength(n)) + 14 for n, _ in legend), default=1)
    w = max(body_w + 2 * pad, text_w + 2 * pad, col_w + 2 * pad, width or 0)
    cols = max(1, (w - 2 * pad) // col_w)
    legend_rows = -(-len(legend) // cols)
    top = pad + line_h * len(lines)
    h = top + pad + max(sh, side_h) + pad + legend_rows * line_h + pad
    h, w = h + h % 2, w + w % 2
    out = np.full((h, w, 3), 255, dtype=np.uint8)
    y0 = top + pad
    out[y0:y0 + sh, pad:pad + sw] = scene
    if side is not None:
        out[y0:y0 + side_h, pad + sw + pad:pad + sw + pad + side_w] = side
    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    for i, text in enumerate(lines):
        draw.text((pad, pad + i * line_h), text, fill=(0, 0, 0), font=f)
    ly = y0 + max(sh, side_h) + pad
    col_w = max(col_w, (w - 2 * pad) // cols)
    for i, (name, colour) in enumerate(legend):
        x, y = pad + (i % cols) * col_w, ly + (i // cols) * line_h
        draw.rectangle((x, y + 3, x + 11, y + 13), fill=tuple(colour), outline=(0, 0, 0))
        draw.text((x + swatch, y), name, fill=(0, 0, 0), font=f)
    return np.asarray(pil, dtype=np.uint8).copy()
