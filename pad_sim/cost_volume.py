"""Cost-volume planning (NMP): score sampled trajectories against ``C[T, H, W]``, take the argmin.

The cost of a trajectory is ``sum_t C[t](x_t, y_t)``: the cost volume at time step ``t`` read
at the waypoint's continuous pixel coordinate (:meth:`pad_sim.grid.GridSpec.to_pixel`) by
bilinear interpolation between pixel centres (pixel ``(r, c)`` has its centre at continuous
``(r + 0.5, c + 0.5)``). Within half a pixel of the grid's border the value is the border's
(edge replication, as ``scipy.ndimage.map_coordinates(order=1, mode="nearest")``); a waypoint
outside the grid costs ``out_of_grid_cost`` (or, with ``None``, the nearest border value).

Pure numpy; one vectorised gather for all N x T waypoints.
"""

from __future__ import annotations

import numpy as np

from pad_sim.conventions import Waypoint
from pad_sim.grid import GridSpec

__all__ = ["OUT_OF_GRID_COST", "select", "trajectory_costs", "waypoint_costs"]

OUT_OF_GRID_COST = 1.0e3
"""Default cost of one waypoint outside the grid."""


def waypoint_costs(
    cost_volume: np.ndarray,
    trajs: np.ndarray,
    grid: GridSpec,
    *,
    out_of_grid_cost: float | None = OUT_OF_GRID_COST,
) -> np.ndarray:
    """Bilinear cost of every waypoint: ``(T, H, W)``, ``(N, T, >=2)`` -> ``(N, T)``.

    Args:
        cost_volume: ``(T, H, W)`` cost of the ego being at each pixel at each plan step;
            float32 or float64 (the result has its dtype). ``H, W >= 2``.
        trajs: ``(N, T, 3)`` (or ``(N, T, 2)``) ego-frame waypoints [m]; only x, y are read.
        grid: the raster grid of ``cost_volume``.
        out_of_grid_cost: cost of a waypoint outside the grid; ``None`` = clamp to the border.
    """
    vol = np.asarray(cost_volume)
    if vol.dtype not in (np.float32, np.float64):
        vol = vol.astype(np.float64)
    trajs = np.asarray(trajs)
    t_steps, h, w = vol.shape if vol.ndim == 3 else (None, None, None)
    if vol.ndim != 3 or (h, w) != grid.shape:
        raise ValueError(f"cost_volume must be (T, {grid.height}, {grid.width}), got {vol.shape}")
    if h < 2 or w < 2:
        raise ValueError(f"cost_volume needs H, W >= 2, got {vol.shape}")
    if trajs.ndim != 3 or trajs.shape[1] != t_steps or trajs.shape[2] < 2:
        raise ValueError(f"trajs must be (N, {t_steps}, 3), got {trajs.shape}")
    inv_res = 1.0 / grid.resolution_m
    # continuous index coordinates with pixel centres at integers
    r = (grid.x_max_m - trajs[..., Waypoint.X]) * inv_res - 0.5  # (N, T)
    c = (grid.y_half_m - trajs[..., Waypoint.Y]) * inv_res - 0.5
    if not (np.isfinite(r).all() and np.isfinite(c).all()):
        raise ValueError("trajs contain non-finite x or y")
    rc = np.clip(r, 0.0, h - 1.0)
    cc = np.clip(c, 0.0, w - 1.0)
    r0 = np.minimum(rc.astype(np.intp), h - 2)
    c0 = np.minimum(cc.astype(np.intp), w - 2)
    fr = (rc - r0).astype(vol.dtype, copy=False)
    fc = (cc - c0).astype(vol.dtype, copy=False)
    flat = vol.reshape(-1)
    idx = r0 * w
    idx += c0
    idx += np.arange(t_steps) * (h * w)  # (N, T) flat index of the top-left neighbour
    v00 = flat[idx]
    v01 = flat[idx + 1]
    v10 = flat[idx + w]
    v11 = flat[idx + (w + 1)]
    top = v00 + fc * (v01 - v00)
    val = top + fr * (v10 + fc * (v11 - v10) - top)
    if out_of_grid_cost is not None:
        outside = (r < -0.5) | (r > h - 0.5) | (c < -0.5) | (c > w - 0.5)
        if outside.any():
            val[outside] = out_of_grid_cost
    return val


def trajectory_costs(
    cost_volume: np.ndarray,
    trajs: np.ndarray,
    grid: GridSpec,
    *,
    out_of_grid_cost: float | None = OUT_OF_GRID_COST,
) -> np.ndarray:
    """``(N,)`` cost of each trajectory: the sum over t of :func:`waypoint_costs`."""
    return waypoint_costs(cost_volume, trajs, grid, out_of_grid_cost=out_of_grid_cost).sum(-1)


def select(
    cost_volume: np.ndarray,
    trajs: np.ndarray,
    grid: GridSpec,
    *,
    out_of_grid_cost: float | None = OUT_OF_GRID_COST,
) -> tuple[np.ndarray, np.ndarray]:
    """The lowest-cost trajectory (ties -> the lowest index) and every trajectory's cost.

    Returns:
        ``(best (T, 3), costs (N,))``; ``best`` is a copy of ``trajs[argmin]``.
    """
    costs = trajectory_costs(cost_volume, trajs, grid, out_of_grid_cost=out_of_grid_cost)
    if len(costs) == 0:
        raise ValueError("select needs at least one trajectory")
    if not np.isfinite(costs).all():
        raise ValueError("non-finite trajectory costs (is the cost volume finite?)")
    best = int(np.argmin(costs))
    return np.array(trajs[best], dtype=np.float64), costs
