"""Frozen snapshots of the world: the one thing the pure core (LiDAR, raster, metrics) reads.

All arrays are in the PAD world frame (:mod:`pad_sim.conventions`); the ego frame of a scene
is the pose ``ego[X, Y, HEADING]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely import Polygon

from pad_sim.conventions import STATE_DIM, State
from pad_sim.map_checks import drivable_union

_MAP_FIELDS = ("centerlines", "solid_lines", "dashed_lines", "lane_polygons", "route")


def _arrays_equal(a, b) -> bool:
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(
            _arrays_equal(x, y) for x, y in zip(a, b, strict=True))
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(
        np.array_equal(a, b, equal_nan=a.dtype.kind == "f" and b.dtype.kind == "f"))


@dataclass(frozen=True)
class MapGeometry:
    """Static road geometry of an episode, sampled once per episode, world frame.

    Every polyline is an ``(K, 2)`` float64 array of points [m].
    """

    centerlines: tuple[np.ndarray, ...]
    """Lane centre lines, in driving direction."""
    solid_lines: tuple[np.ndarray, ...]
    """Continuous lane boundaries (crossing one is a lane violation)."""
    dashed_lines: tuple[np.ndarray, ...]
    """Striped lane boundaries (crossing one is a lane change)."""
    lane_polygons: tuple[np.ndarray, ...]
    """Each lane's outline ``(K, 2)``; their union is the drivable area."""
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """The ego's route as a centre-line polyline ``(K, 2)``."""

    def __post_init__(self) -> None:
        for name in ("centerlines", "solid_lines", "dashed_lines", "lane_polygons"):
            for i, line in enumerate(getattr(self, name)):
                if line.ndim != 2 or line.shape[1] != 2:
                    raise ValueError(f"MapGeometry.{name}[{i}] must be (K, 2), got {line.shape}")

    def __eq__(self, other: object) -> bool:
        """Exact equality of every polyline (dataclass equality cannot compare arrays)."""
        if not isinstance(other, MapGeometry):
            return NotImplemented
        return all(_arrays_equal(getattr(self, k), getattr(other, k)) for k in _MAP_FIELDS)

    __hash__ = None  # type: ignore[assignment]  (mutable arrays inside)

    def drivable_area(self):
        """The drivable area as a shapely geometry (:func:`pad_sim.map_checks.drivable_union` of
        the lane polygons; computed on demand: cache per episode)."""
        return drivable_union([Polygon(p).buffer(0) for p in self.lane_polygons if len(p) >= 3])


@dataclass(frozen=True)
class Scene:
    """Every vehicle's state at one instant."""

    time_s: float
    ego: np.ndarray
    """``(STATE_DIM,)`` ego state, columns :class:`~pad_sim.conventions.State`."""
    actors: np.ndarray
    """``(N, STATE_DIM)`` other vehicles' states."""
    actor_ids: np.ndarray
    """``(N,)`` int64 stable ids (index into the episode log's vehicle axis)."""

    def __post_init__(self) -> None:
        if self.ego.shape != (STATE_DIM,):
            raise ValueError(f"Scene.ego must be ({STATE_DIM},), got {self.ego.shape}")
        if self.actors.ndim != 2 or self.actors.shape[1] != STATE_DIM:
            raise ValueError(f"Scene.actors must be (N, {STATE_DIM}), got {self.actors.shape}")
        if self.actor_ids.shape != (self.actors.shape[0],):
            raise ValueError("Scene.actor_ids must have one id per actor")

    def __eq__(self, other: object) -> bool:
        """Exact equality (NaN equals NaN); dataclass equality cannot compare arrays."""
        if not isinstance(other, Scene):
            return NotImplemented
        return self.time_s == other.time_s and all(
            _arrays_equal(getattr(self, k), getattr(other, k))
            for k in ("ego", "actors", "actor_ids"))

    __hash__ = None  # type: ignore[assignment]

    @property
    def ego_xy(self) -> np.ndarray:
        return self.ego[[State.X, State.Y]]

    @property
    def ego_heading(self) -> float:
        return float(self.ego[State.HEADING])
