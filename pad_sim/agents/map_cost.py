"""The map's drivable area added to a learned planner's cost volume (a deviation from the paper,
off unless a planner spec asks for it: ``PlannerSpec.map``, :mod:`pad_sim.agents.spec`).

A learned cost volume need not rank off-road cells above the road, so nothing in the cost keeps
a plan on the road (why this term exists: docs/paper_deviations.md). The drivable area is
already in the model's input (the ``drivable`` map channel,
:data:`pad_sim.raster.MAP_CHANNELS`). :class:`MapCost` adds, to every slice ``t`` of the cost
volume, a penalty where the ego's centre would put its body off that area:

    C'[t] = C[t] + weight * spread(C[t]) * off_road

``off_road`` is 1 at every pixel whose centre is off the drivable area or closer than
``margin_m`` to its edge, 0 elsewhere; the same map at every ``t``. The default margin, 0.5 m,
is half the ego's half width (the full half width, where a side of the ego's box would touch
the edge, leaves too narrow a band on a roundabout's ring). ``spread(C[t])`` is the slice's cost
spread (95th minus 5th percentile, :func:`pad_sim.agents.forecast_cost.slice_spread`), so
``weight`` is in the units of :class:`~pad_sim.agents.forecast_cost.ForecastCost`'s. With
``weight = 0`` the planner is the paper's.

The edge is the rasterised one: the distance from a pixel centre to the nearest off-road pixel
centre, less half a pixel. Pixels outside the raster are unknown, not off-road (the planner
reads waypoints past the grid at the border value).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pad_sim.agents.forecast_cost import slice_spread
from pad_sim.grid import GridSpec

__all__ = ["MapCost", "off_road_map"]


@dataclass(frozen=True)
class MapCost:
    """How a learned planner adds the drivable area to its cost volume (module docstring)."""

    weight: float = 0.0
    """Penalty at an off-road pixel, in units of the slice's cost spread (0: off)."""
    margin_m: float = 0.5
    """A pixel centre closer than this to the drivable area's edge counts as off-road [m]."""
    threshold: float = 0.5
    """A pixel is drivable where the ``drivable`` channel reaches this."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"MapCost.weight must be finite and >= 0, got {self.weight}")
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"MapCost.margin_m must be finite and >= 0, got {self.margin_m}")
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"MapCost.threshold must be in (0, 1], got {self.threshold}")

    @property
    def enabled(self) -> bool:
        return self.weight > 0

    def apply(self, cost_volume: np.ndarray, drivable: np.ndarray, grid: GridSpec,
              spread: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(C', off_road)``: the ``(T, H, W)`` cost volume with the penalty added, and the
        ``(H, W)`` off-road map, from the ``(H, W)`` drivable channel. ``spread`` ``(T,)`` is
        the cost spread to scale by (default: this cost volume's own, :func:`slice_spread`;
        pass the learned cost's when other terms were added first)."""
        cost = np.asarray(cost_volume, dtype=np.float64)
        if cost.ndim != 3 or np.shape(drivable) != cost.shape[1:]:
            raise ValueError(f"MapCost.apply: cost volume (T, H, W) and drivable (H, W) must "
                             f"match, got {cost.shape} and {np.shape(drivable)}")
        off = off_road_map(drivable, grid, self.margin_m, self.threshold)
        s = slice_spread(cost) if spread is None else np.asarray(spread, dtype=np.float64)
        out = cost + self.weight * s.reshape(-1, 1, 1) * off[None]
        return out.astype(np.asarray(cost_volume).dtype), off


def off_road_map(drivable: np.ndarray, grid: GridSpec, margin_m: float = 0.0,
                 threshold: float = 0.5) -> np.ndarray:
    """``(H, W)`` float, 1 at pixels off the drivable area (``drivable < threshold``) or whose
    centre is closer than ``margin_m`` to its edge, 0 elsewhere (module docstring). A raster
    with no off-road pixel is all 0.

    A drivable pixel is at least one pixel from the nearest off-road one (the transform is
    exactly 1.0 there), so a margin that does not reach past ``0.5 * resolution_m`` marks
    no drivable pixel: the map is then the off-road pixels themselves, without the distance
    transform (the driving planners' ``margin_m = 0``; the same map bit for bit)."""
    from scipy.ndimage import distance_transform_edt

    on = np.asarray(drivable, dtype=np.float64) >= threshold
    if on.all():
        return np.zeros(on.shape)
    if not (1.0 - 0.5) * grid.resolution_m < margin_m:  # the nearest drivable pixel's edge_m
        return (~on).astype(np.float64)
    edge_m = (distance_transform_edt(on) - 0.5) * grid.resolution_m  # negative: off-road
    return (edge_m < margin_m).astype(np.float64)
