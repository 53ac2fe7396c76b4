"""Box-versus-map checks: the one definition of a lane violation (pure: numpy and shapely).

Used by the per-step events (:mod:`pad_sim.envs.events`), the open-loop metrics
(:func:`pad_sim.bench.metrics.box_lane_violation`) and the training loss's violation flags
(:func:`pad_sim.train.losses.violation_flags`), so the three agree by construction.

Frames: any frame, as long as the boxes and the map are in the same one (the PAD world frame or
an ego frame; ISO 8855: x forward, y left, heading counter-clockwise). Units: metres.

Definitions, for an oriented box given by its 4 corners:

- **drivable area** (:func:`drivable_union`): the union of the lane polygons, as closed sets (a
  point on an edge is on the road), closed by ``SEAM_CLOSING_M`` (grown, then shrunk): that
  fills the hairline seams between the pieces of one lane and between neighbouring lanes (the
  roundabout's union had 130 holes of ~0.002 m^2, and a centre landing in one was "off-road")
  and moves no outer edge by more than that. Junction gaps are filled by polygons of their own
  (:mod:`pad_sim.envs.bridge`).
- **off drivable** (``off_drivable``): some corner of the box is outside every lane polygon.
- **crosses solid** (``crosses_solid``): the closed box (outline and interior) meets a solid
  lane line (touching counts; a line piece wholly inside the box counts).
- **lane violation**: ``off_drivable | crosses_solid``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

SEAM_CLOSING_M = 0.05
"""Seams narrower than twice this [m] between lane polygons are drivable (see the module)."""
LANE_HALF_WIDTH_M = 2.0
"""Half the width [m] of every lane of PAD's maps (highway-env's 4 m lanes; the bridge rejects
other widths). A point within this distance of a lane's centre line is on that lane."""


@dataclass(frozen=True, eq=False)
class MapChecks:
    """A map's lane polygons and solid lines, indexed for box checks (build once per map or
    frame with :meth:`build`). Geometry in the frame of the boxes that will be checked."""

    polygons: np.ndarray
    """``(P,)`` shapely Polygons, one per lane polygon."""
    polygon_tree: shapely.STRtree | None
    area: object
    """The drivable area (:func:`drivable_union` of the polygons), prepared for point queries."""
    solid: np.ndarray
    """``(S,)`` shapely LineStrings, one per solid-line polyline."""
    solid_tree: shapely.STRtree | None

    @classmethod
    def build(cls, lane_polygons: Sequence[np.ndarray], solid_lines: Sequence[np.ndarray]
              ) -> MapChecks:
        """From ``(K, 2)`` polygon outlines (``K >= 3``; shorter ones are skipped) and ``(K, 2)``
        solid polylines (``K >= 2``; shorter ones skipped) [m]."""
        polys, lines = [], []
        for i, p in enumerate(lane_polygons):
            p = _points(p, f"lane_polygons[{i}]")
            if len(p) >= 3:
                polys.append(shapely.make_valid(shapely.Polygon(p)))
        for i, line in enumerate(solid_lines):
            line = _points(line, f"solid_lines[{i}]")
            if len(line) >= 2:
                lines.append(shapely.LineString(line))
        polygons = np.array(polys, dtype=object)
        solid = np.array(lines, dtype=object)
        area = drivable_union(polys)
        shapely.prepare(area)
        return cls(polygons=polygons,
                   polygon_tree=shapely.STRtree(polygons) if len(polygons) else None, area=area,
                   solid=solid, solid_tree=shapely.STRtree(solid) if len(solid) else None)

    @property
    def has_polygons(self) -> bool:
        """False when the map has no lane polygons (no drivable-area information)."""
        return self.polygon_tree is not None

    def drivable_area(self):
        """The drivable area as one shapely geometry (:func:`drivable_union`)."""
        return self.area


def drivable_union(polygons: Sequence) -> object:
    """The drivable area of lane polygons (shapely geometries): their union closed by
    :data:`SEAM_CLOSING_M` (mitred, so corners stay corners); an empty Polygon for none."""
    if len(polygons) == 0:
        return shapely.Polygon()
    union = shapely.union_all(list(polygons))
    return union.buffer(SEAM_CLOSING_M, join_style="mitre").buffer(-SEAM_CLOSING_M,
                                                                    join_style="mitre")


def _points(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"map_checks: {name} must be (K, 2) points, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"map_checks: {name} has non-finite points")
    return a


def on_drivable(xy: np.ndarray, checks: MapChecks) -> np.ndarray:
    """Bool ``(...)``: the points ``(..., 2)`` [m] lie in or on some lane polygon (False for
    every point when the map has no polygons)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim < 1 or xy.shape[-1] != 2:
        raise ValueError(f"on_drivable: points must be (..., 2), got shape {xy.shape}")
    if not np.isfinite(xy).all():
        raise ValueError("on_drivable: points must be finite")
    flat = xy.reshape(-1, 2)
    inside = np.zeros(len(flat), dtype=bool)
    if checks.polygon_tree is not None and len(flat):
        inside = shapely.intersects_xy(checks.area, flat[:, 0], flat[:, 1])
    return inside.reshape(xy.shape[:-1])


def box_violations(corners: np.ndarray, checks: MapChecks) -> tuple[np.ndarray, np.ndarray]:
    """``(off_drivable, crosses_solid)``, bool arrays of shape ``corners.shape[:-2]``, for boxes
    given by their corners ``(..., 4, 2)`` [m] in the map's frame (definitions in the module
    docstring). A map without polygons gives ``off_drivable`` all False (no information); one
    without solid lines gives ``crosses_solid`` all False."""
    c = np.asarray(corners, dtype=np.float64)
    if c.ndim < 2 or c.shape[-2:] != (4, 2):
        raise ValueError(f"box_violations: corners must be (..., 4, 2), got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("box_violations: corners must be finite")
    shape = c.shape[:-2]
    flat = c.reshape(-1, 4, 2)
    off = np.zeros(len(flat), dtype=bool)
    if checks.polygon_tree is not None:
        off = ~on_drivable(flat, checks).all(-1)
    solid = np.zeros(len(flat), dtype=bool)
    if checks.solid_tree is not None and len(flat):
        boxes = shapely.polygons(np.concatenate([flat, flat[:, :1]], 1))
        hit = checks.solid_tree.query(boxes, predicate="intersects")
        solid[hit[0]] = True
    return off.reshape(shape), solid.reshape(shape)
