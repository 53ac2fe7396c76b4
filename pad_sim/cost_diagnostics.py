"""Does a cost volume see the other cars? Diagnostics over ``C[T, H, W]`` (pure numpy).

A learned cost volume can imitate the expert's path while ignoring other vehicles
(DESIGN section 8), so L2 alone cannot tell. These measure it directly, per frame:

- :func:`actor_percentile`: where the cost at the actors' future boxes ranks among the road
  cells of the same time slice, 0 - 100 (100: costlier than every road cell; 50: no different
  from the road; a planner that sees actors puts them near 100).
- :func:`seen_actor_percentile`: the same over the actors the input holds (at least one LiDAR
  return in its sweeps: ``labels["actor_lidar_points"] > 0``); the other actors' cells are
  left out of the target and of the road. A cost computed from the sensor has no evidence of
  a car the sensor never saw, so this separates what the input showed from what it did not.
- :func:`offroad_percentile`: the same for the off-road cells (they too should rank high).
- :func:`actor_sensitivity`: how much the cost at the actors' boxes rises when the actors are
  in the input, against the same frame with every other vehicle deleted, in standard deviations
  of the road cells' cost.
- :func:`phase_pattern` / :func:`lattice_ratio`: the fixed 4 x 4-pixel lattice a header's
  strided transposed convolutions print on the cost (issue 29), and its strength against the
  slice's own spread.

Frames: the raster grid of :mod:`pad_sim.grid` (ego frame, ISO); boxes ``[x, y, heading, length,
width]`` in the ego frame at the cost volume's time steps.
"""

from __future__ import annotations

import math

import numpy as np

from pad_sim.grid import GridSpec

__all__ = ["actor_percentile", "actor_sensitivity", "box_cells", "lattice_ratio",
           "offroad_percentile", "phase_pattern", "seen_actor_percentile"]


def box_cells(boxes: np.ndarray, grid: GridSpec) -> np.ndarray:
    """bool ``(T, H, W)``: pixel centres inside any of the boxes ``(A, T, 5)`` at each step
    (non-finite boxes are skipped).

    Each box is tested only on the pixels of its window: the rows and columns whose centres can
    lie within its circumscribed circle, padded by a pixel. The test is the same arithmetic on
    the same pixel centres as over the whole grid, so the cells are the same, bit for bit; a
    box costs its window instead of the grid (a car's window is about 1% of it)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 3 or boxes.shape[-1] != 5:
        raise ValueError(f"box_cells: boxes must be (A, T, 5), got {boxes.shape}")
    xy = grid.pixel_centres()  # (H, W, 2)
    height, width_px = grid.shape
    res = grid.resolution_m
    out = np.zeros((boxes.shape[1], *grid.shape), dtype=bool)
    finite = np.isfinite(boxes).all(-1)  # (A, T)
    for t in range(boxes.shape[1]):
        for x, y, h, length, width in boxes[finite[:, t], t]:
            reach = 0.5 * math.hypot(length, width) + res
            r0 = max(int(math.floor((grid.x_max_m - x - reach) / res)), 0)
            r1 = min(int(math.ceil((grid.x_max_m - x + reach) / res)) + 1, height)
            c0 = max(int(math.floor((grid.y_half_m - y - reach) / res)), 0)
            c1 = min(int(math.ceil((grid.y_half_m - y + reach) / res)) + 1, width_px)
            if r0 >= r1 or c0 >= c1:
                continue  # the box is off the grid
            d = xy[r0:r1, c0:c1] - (x, y)
            c, s = np.cos(h), np.sin(h)
            out[t, r0:r1, c0:c1] |= ((np.abs(c * d[..., 0] + s * d[..., 1]) <= 0.5 * length)
                                     & (np.abs(-s * d[..., 0] + c * d[..., 1]) <= 0.5 * width))
    return out


def _check(cost: np.ndarray, mask: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    cost = np.asarray(cost, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if cost.ndim != 3:
        raise ValueError(f"{name}: cost volume must be (T, H, W), got {cost.shape}")
    if mask.shape[-2:] != cost.shape[-2:]:
        raise ValueError(f"{name}: mask {mask.shape} does not fit the cost volume {cost.shape}")
    return cost, np.broadcast_to(mask, cost.shape)


def _percentile_of(cost: np.ndarray, target: np.ndarray, road: np.ndarray) -> float:
    """Mean over target cells of the share [%] of same-slice road cells cheaper than them (ties
    count half); NaN without target or road cells."""
    ranks, weights = [], []
    for t in range(cost.shape[0]):
        ref = np.sort(cost[t][road[t]])
        vals = cost[t][target[t]]
        if len(ref) == 0 or len(vals) == 0:
            continue
        below = np.searchsorted(ref, vals, side="left")
        upto = np.searchsorted(ref, vals, side="right")
        ranks.append(100.0 * (0.5 * (below + upto)).mean() / len(ref))
        weights.append(len(vals))
    return float(np.average(ranks, weights=weights)) if ranks else float("nan")


def actor_percentile(cost: np.ndarray, actors: np.ndarray, road: np.ndarray) -> float:
    """Percentile (0 - 100) of the cost at the actors' cells among the road cells of the same
    time slice.

    Args:
        cost: ``(T, H, W)`` cost volume.
        actors: bool ``(T, H, W)`` cells inside the actors' future boxes (:func:`box_cells`).
        road: bool ``(H, W)`` or ``(T, H, W)`` drivable cells; the actors' own cells are not
            counted as road.
    """
    cost, road = _check(cost, road, "actor_percentile")
    actors = np.asarray(actors, dtype=bool)
    if actors.shape != cost.shape:
        raise ValueError(f"actor_percentile: actors {actors.shape} must be {cost.shape}")
    return _percentile_of(cost, actors, road & ~actors)


def seen_actor_percentile(cost: np.ndarray, seen: np.ndarray, unseen: np.ndarray,
                          road: np.ndarray) -> float:
    """:func:`actor_percentile` over the cells of the actors the input holds (``seen``, bool
    ``(T, H, W)``), against the road cells that are in no actor's box (``unseen``: the cells of
    the actors with no LiDAR return, left out of both)."""
    road = np.asarray(road, dtype=bool) & ~np.asarray(unseen, dtype=bool)
    return actor_percentile(cost, seen, road)


def offroad_percentile(cost: np.ndarray, road: np.ndarray) -> float:
    """Percentile (0 - 100) of the cost at off-road cells among the road cells."""
    cost, road = _check(cost, road, "offroad_percentile")
    return _percentile_of(cost, ~road, road)


def actor_sensitivity(cost_with: np.ndarray, cost_without: np.ndarray, actors: np.ndarray,
                      road: np.ndarray) -> float:
    """Mean rise of the cost at the actors' cells from the frame without the actors to the frame
    with them, in standard deviations of the road cells' cost (with them); NaN without cells."""
    cost_with, road = _check(cost_with, road, "actor_sensitivity")
    cost_without = np.asarray(cost_without, dtype=np.float64)
    actors = np.asarray(actors, dtype=bool)
    if cost_without.shape != cost_with.shape or actors.shape != cost_with.shape:
        raise ValueError("actor_sensitivity: cost volumes and actors must have one shape")
    free = road & ~actors
    if not actors.any() or not free.any():
        return float("nan")
    sd = float(cost_with[free].std())
    rise = float((cost_with[actors] - cost_without[actors]).mean())
    return rise / sd if sd > 0 else float("nan")


def phase_pattern(cost_slice: np.ndarray, period: int = 4) -> np.ndarray:
    """``(period, period)``: the fixed lattice in a cost slice ``(H, W)``. Each ``period x
    period`` block has its own mean subtracted; the residuals are then averaged over every block
    at each pixel phase (row mod ``period``, column mod ``period``). A cost with no lattice
    averages to about 0 at every phase; strided transposed convolutions (one set of weights per
    output phase) leave the same pattern in every block. Rows / columns beyond the last whole
    block are left out."""
    c = np.asarray(cost_slice, dtype=np.float64)
    if c.ndim != 2 or not isinstance(period, int) or period < 2:
        raise ValueError(f"phase_pattern: need an (H, W) slice and an int period >= 2, got "
                         f"shape {c.shape}, period {period!r}")
    h, w = (c.shape[0] // period) * period, (c.shape[1] // period) * period
    if not h or not w or not np.isfinite(c[:h, :w]).all():
        raise ValueError(f"phase_pattern: the slice {c.shape} must hold at least one finite "
                         f"{period}x{period} block")
    blocks = c[:h, :w].reshape(h // period, period, w // period, period)
    residual = blocks - blocks.mean(axis=(1, 3), keepdims=True)
    return residual.mean(axis=(0, 2))


def lattice_ratio(cost_slice: np.ndarray, period: int = 4) -> float:
    """The lattice's strength in a cost slice: the standard deviation of its
    :func:`phase_pattern` over the standard deviation of the slice itself (over the same whole
    blocks). 0 for a cost without a fixed lattice; issue 29 measured 0.29-0.30 for the v7
    agents' 3 s slice on unseen frames. A constant slice has no lattice: 0."""
    c = np.asarray(cost_slice, dtype=np.float64)
    pattern = phase_pattern(c, period)
    h, w = (c.shape[0] // period) * period, (c.shape[1] // period) * period
    spread = float(c[:h, :w].std())
    return float(pattern.std() / spread) if spread > 0 else 0.0
