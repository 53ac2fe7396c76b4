"""What a mask keeps: its coverage of the expert's path corridor and of the other cars' boxes.

A mask (SA-NMP's learned attention or a static mask) is a grid of cells over the raster
(SA-NMP's: 2 x 2 pixels, 1 m). :func:`coverage_regions` turns a frame's PAD-v0 labels into the
regions a planner needs kept: the cells within :data:`CORRIDOR_RADIUS_M` of the expert's 3 s
path (and those beyond :data:`CORRIDOR_FAR_M`), and the cells inside the actors' current and
future boxes. :func:`mask_coverage` gives the share of each region a set of masks keeps, pooled
over frames, and their sparsity. Training logs it at validation (``val_mask_*``), the benchmark
records it per open-loop log, and ``python -m pad_sim.diagnostics.mask_coverage`` measures it on
any logs. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CORRIDOR_FAR_M", "CORRIDOR_RADIUS_M", "MASK_COVERAGE_KEYS", "CoverageRegions",
           "box_region", "coverage_regions", "mask_cell_centres", "mask_coverage",
           "path_corridor"]


CORRIDOR_RADIUS_M = 1.5
"""A cell is in the expert's path corridor when its centre is within this distance [m] of the
expert's 3 s path (the polyline from the ego's origin through its future waypoints)."""
CORRIDOR_FAR_M = 10.0
"""``mask_corridor_far`` counts the corridor's cells whose centre is beyond this distance [m]
from the ego (the far waypoints, which the planner scores on what the mask kept)."""


def mask_cell_centres(grid: Any, shape: tuple[int, int]) -> np.ndarray:
    """``(h, w, 2)`` ego-frame (x, y) [m] of the centres of a mask's cells, a mask of ``shape``
    ``(h, w)`` over ``grid`` (a :class:`~pad_sim.grid.GridSpec`) whose cells are ``H / h`` x
    ``W / w`` raster pixels (SA-NMP's masks: 2 x 2, 1 m at 0.5 m pixels)."""
    h, w = shape
    fr, fc = grid.height / h, grid.width / w
    r, c = np.meshgrid(fr * (np.arange(h) + 0.5), fc * (np.arange(w) + 0.5), indexing="ij")
    return grid.to_ego(np.stack([r, c], -1))


def path_corridor(path_xy: np.ndarray, centres: np.ndarray, *, radius_m: float = CORRIDOR_RADIUS_M,
                  min_range_m: float = 0.0) -> np.ndarray:
    """Bool ``centres.shape[:-1]``: the cells whose centre lies within ``radius_m`` of the path
    (the polyline from the ego's origin (0, 0) through ``path_xy`` ``(T, 2)``, ego frame; rows
    that are not finite are dropped) and farther than ``min_range_m`` from the ego's origin."""
    pts = np.asarray(path_xy, np.float64).reshape(-1, 2)
    pts = np.concatenate([np.zeros((1, 2)), pts[np.isfinite(pts).all(1)]])
    q = np.asarray(centres, np.float64).reshape(-1, 2)
    a, b = pts[:-1], pts[1:]
    if not len(a):
        a, b = pts, pts
    ab = b - a
    den = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((q[:, None] - a[None]) * ab[None]).sum(-1) / den[None], 0.0, 1.0)  # (Q, S)
    d = np.linalg.norm(q[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1).min(1)
    out = (d <= radius_m) & (np.linalg.norm(q, axis=1) > min_range_m)
    return out.reshape(np.shape(centres)[:-1])


def box_region(boxes: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Bool ``centres.shape[:-1]``: the cells whose centre lies inside any of ``boxes``
    ``(..., 5)`` (x, y, heading, length, width; ego frame; rows that are not finite ignored)."""
    q = np.asarray(centres, np.float64).reshape(-1, 2)
    inside = np.zeros(len(q), bool)
    for x, y, th, ln, wd in np.asarray(boxes, np.float64).reshape(-1, 5):
        if not np.isfinite([x, y, th, ln, wd]).all():
            continue
        d = q - (x, y)
        lon = d[:, 0] * np.cos(th) + d[:, 1] * np.sin(th)
        lat = -d[:, 0] * np.sin(th) + d[:, 1] * np.cos(th)
        inside |= (np.abs(lon) <= ln / 2) & (np.abs(lat) <= wd / 2)
    return inside.reshape(np.shape(centres)[:-1])


MASK_COVERAGE_KEYS = ("mask_corridor", "mask_corridor_far", "mask_actors_now",
                      "mask_actors_future", "mask_sparsity")
"""What :func:`mask_coverage` measures (logged at validation as ``val_<key>``)."""


@dataclass(frozen=True)
class CoverageRegions:
    """One frame's regions on a mask's cells (bool ``(h, w)`` each; :func:`coverage_regions`)."""

    corridor: np.ndarray
    """Within :data:`CORRIDOR_RADIUS_M` of the expert's 3 s path."""
    corridor_far: np.ndarray
    """The same, beyond :data:`CORRIDOR_FAR_M` from the ego."""
    actors_now: np.ndarray
    """Inside an actor's current box."""
    actors_future: np.ndarray
    """Inside an actor's box at any of the 3 s future steps (where known)."""


def coverage_regions(labels: Any, grid: Any, shape: tuple[int, int]) -> CoverageRegions:
    """A frame's :class:`CoverageRegions` on a mask of ``shape`` over ``grid`` from its PAD-v0
    ``labels`` (``expert_future`` (T, 3), ``actor_boxes`` (M, 5), ``actor_future_boxes``
    (M, T, 5) where ``actor_future_valid``; ego frame)."""
    centres = mask_cell_centres(grid, shape)
    path = np.asarray(labels["expert_future"], np.float64)[:, :2]
    fut = np.asarray(labels["actor_future_boxes"], np.float64).reshape(-1, 5)
    ok = np.asarray(labels["actor_future_valid"], bool).reshape(-1)
    return CoverageRegions(
        corridor=path_corridor(path, centres),
        corridor_far=path_corridor(path, centres, min_range_m=CORRIDOR_FAR_M),
        actors_now=box_region(labels["actor_boxes"], centres),
        actors_future=box_region(fut[ok] if len(ok) == len(fut) else fut[:0], centres))


def mask_coverage(masks: Any, regions: Any) -> dict[str, float]:
    """Coverage of a set of frames: ``masks`` (K of bool / {0, 1} ``(h, w)``; a cell is active
    when > 0.5) and their :class:`CoverageRegions`. Each ``mask_<region>`` is the share of all
    the frames' cells of that region that their mask keeps active (pooled over the frames; left
    out when no frame has such a cell); ``mask_sparsity`` is the share of all cells inactive."""
    masks = [np.asarray(m, np.float64).reshape(np.shape(m)[-2:]) > 0.5 for m in masks]
    regions = list(regions)
    if len(masks) != len(regions) or not masks:
        raise ValueError(f"mask_coverage: {len(masks)} masks for {len(regions)} frames")
    out: dict[str, float] = {}
    for name in ("corridor", "corridor_far", "actors_now", "actors_future"):
        kept = sum(int((m & getattr(r, name)).sum()) for m, r in zip(masks, regions, strict=True))
        total = sum(int(getattr(r, name).sum()) for r in regions)
        if total:
            out[f"mask_{name}"] = kept / total
    out["mask_sparsity"] = 1.0 - sum(int(m.sum()) for m in masks) / sum(m.size for m in masks)
    return out
