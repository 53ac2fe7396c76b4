"""Per-step events of the ego (the ``events`` columns of an EpisodeLog), from vector states.

:class:`EventChecker` holds one episode's map, prepared once (drivable area, solid lines,
centre-line headings, route); :meth:`EventChecker.step` turns one step's states into the event
row (columns :data:`pad_sim.episode_log.EVENT_NAMES`) and the id collided with.

Rules (PAD world frame, boxes from the state columns):

- ``collision``: the ego box overlaps another vehicle's box (separating-axis test; touching
  counts). ``collided_with`` is the id of the overlapping vehicle nearest the ego, else -1.
- ``collision_at_fault``: the collision is the ego's fault unless the ego is (nearly) stopped
  (speed < 0.1 m/s) or it is hit from behind: the other vehicle's centre lies in the ego's rear
  quadrant (ego-frame ``x < 0`` and ``|y| <= -x``), i.e. being rear-ended while ahead.
- ``off_road``: any ego box corner outside the drivable area (the union of lane polygons,
  closed by 1 m so that the seams where lanes join count as drivable).
- ``lane_violation``: ``off_road``, or the ego box crosses or touches a solid lane boundary.
  Box corners, not just the centre point (which is all highway-env checks).
- ``wrong_way``: lane centre points lie within 2 m of the ego, and none of them points within
  115 degrees of the ego's heading (the ego drives against every lane under it).
- ``route_progress_m``: the largest arc length along the route polyline that the ego's
  projection has reached so far (monotone), searched near the previous value.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree

from pad_sim.conventions import State, wrap_angle
from pad_sim.episode_log import EVENT_NAMES
from pad_sim.geometry import boxes_overlap, world_to_ego
from pad_sim.scene import MapGeometry

EV = {name: i for i, name in enumerate(EVENT_NAMES)}
WRONG_WAY_RADIUS_M = 2.0
WRONG_WAY_ANGLE_RAD = np.deg2rad(115.0)
STOPPED_MPS = 0.1
CLOSING_M = 1.0


def corners_of(states: np.ndarray) -> np.ndarray:
    """Box corners ``(..., 4, 2)`` of state rows ``(..., STATE_DIM)`` (as geometry.box_corners:
    front-left, rear-left, rear-right, front-right)."""
    states = np.asarray(states, dtype=np.float64)
    c, s = np.cos(states[..., State.HEADING]), np.sin(states[..., State.HEADING])
    hl, hw = 0.5 * states[..., State.LENGTH], 0.5 * states[..., State.WIDTH]
    lx = np.stack([hl, -hl, -hl, hl], -1)  # (..., 4)
    ly = np.stack([hw, hw, -hw, -hw], -1)
    x = states[..., State.X, None] + c[..., None] * lx - s[..., None] * ly
    y = states[..., State.Y, None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], -1)


def _segments_cross_box(seg: np.ndarray, box: np.ndarray) -> bool:
    """Does any segment ``(M, 2, 2)`` intersect or touch the convex quadrilateral ``(4, 2)``?"""
    if len(seg) == 0:
        return False
    a, b = seg[:, 0], seg[:, 1]  # (M, 2)
    e0, e1 = box, np.roll(box, -1, axis=0)  # (4, 2) box edges

    def orient(p, q, r):  # sign of the cross product (q - p) x (r - p), broadcasting
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    A, B = a[:, None], b[:, None]  # (M, 1, 2)
    o1 = orient(A, B, e0[None])
    o2 = orient(A, B, e1[None])
    o3 = orient(e0[None], e1[None], A)
    o4 = orient(e0[None], e1[None], B)
    if np.any((o1 * o2 <= 0) & (o3 * o4 <= 0)):  # proper crossing or touching (collinear: 0)
        return True
    # a segment entirely inside the box: its first point is on the inner side of every edge
    inside = orient(e0[None], e1[None], A)  # (M, 4); box corners are counter-clockwise
    return bool(np.any(np.all(inside >= 0, axis=1)))


def at_fault(ego: np.ndarray, other: np.ndarray) -> bool:
    """Is a collision between ``ego`` and ``other`` (state rows) the ego's fault? (see module)."""
    if abs(ego[State.SPEED]) < STOPPED_MPS:
        return False
    x, y = world_to_ego(other[[State.X, State.Y]], ego[[State.X, State.Y]],
                        float(ego[State.HEADING]))
    return not (x < 0 and abs(y) <= -x)


class EventChecker:
    """Event rules over one episode's map (prepared geometry cached here)."""

    def __init__(self, map: MapGeometry) -> None:
        self.map = map
        # Morphological closing (grow, then shrink by CLOSING_M) fills the slivers and notches
        # where lanes meet (e.g. a roundabout entry joining the ring) and leaves outer edges.
        self.drivable = map.drivable_area().buffer(CLOSING_M).buffer(-CLOSING_M)
        shapely.prepare(self.drivable)
        segs = [np.stack([line[:-1], line[1:]], 1) for line in map.solid_lines if len(line) >= 2]
        self.solid_segments = np.concatenate(segs) if segs else np.zeros((0, 2, 2))  # (M, 2, 2)
        self.solid_mid = self.solid_segments.mean(1)
        self.solid_half = 0.5 * np.linalg.norm(
            self.solid_segments[:, 1] - self.solid_segments[:, 0], axis=1)
        pts, heads = [], []
        for line in map.centerlines:
            if len(line) < 2:
                continue
            d = np.diff(line, axis=0)
            h = np.arctan2(d[:, 1], d[:, 0])
            pts.append(line[:-1] + 0.5 * d)
            heads.append(h)
        self.centre_xy = np.concatenate(pts) if pts else np.zeros((0, 2))
        self.centre_heading = np.concatenate(heads) if heads else np.zeros(0)
        self.centre_tree = cKDTree(self.centre_xy) if len(self.centre_xy) else None
        route = np.asarray(map.route, dtype=np.float64)
        self.route = route
        if len(route) >= 2:
            self.route_s = np.concatenate(
                [[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
        else:
            self.route_s = np.zeros(len(route))

    # --- individual rules --------------------------------------------------------------------
    def collision(self, ego: np.ndarray, actors: np.ndarray, actor_ids: np.ndarray
                  ) -> tuple[bool, bool, int]:
        """(collision, at fault, id collided with or -1)."""
        if len(actors) == 0:
            return False, False, -1
        d = np.hypot(actors[:, State.X] - ego[State.X], actors[:, State.Y] - ego[State.Y])
        reach = 0.5 * (np.hypot(actors[:, State.LENGTH], actors[:, State.WIDTH])
                       + np.hypot(ego[State.LENGTH], ego[State.WIDTH]))
        near = np.flatnonzero(d <= reach + 1e-9)
        if near.size == 0:
            return False, False, -1
        hit = near[boxes_overlap(corners_of(ego)[None], corners_of(actors[near]))]
        if hit.size == 0:
            return False, False, -1
        first = hit[np.argmin(d[hit])]
        return True, at_fault(ego, actors[first]), int(actor_ids[first])

    def off_road(self, ego: np.ndarray, corners: np.ndarray | None = None) -> bool:
        c = corners_of(ego) if corners is None else corners
        return not bool(np.all(shapely.contains_xy(self.drivable, c[:, 0], c[:, 1])))

    def crosses_solid(self, ego: np.ndarray, corners: np.ndarray | None = None) -> bool:
        if len(self.solid_segments) == 0:
            return False
        c = corners_of(ego) if corners is None else corners
        reach = 0.5 * np.hypot(ego[State.LENGTH], ego[State.WIDTH])
        d = np.hypot(self.solid_mid[:, 0] - ego[State.X], self.solid_mid[:, 1] - ego[State.Y])
        near = d <= reach + self.solid_half + 1e-9
        return _segments_cross_box(self.solid_segments[near], c)

    def wrong_way(self, ego: np.ndarray) -> bool:
        if self.centre_tree is None:
            return False
        idx = self.centre_tree.query_ball_point(ego[[State.X, State.Y]], WRONG_WAY_RADIUS_M)
        if not idx:
            return False
        diff = np.abs(wrap_angle(self.centre_heading[idx] - ego[State.HEADING]))
        return bool(diff.min() > WRONG_WAY_ANGLE_RAD)

    def progress(self, ego: np.ndarray, previous_m: float | None) -> float:
        if len(self.route) < 2:
            return 0.0
        a, b, s0 = self.route[:-1], self.route[1:], self.route_s[:-1]
        if previous_m is not None:
            sel = (self.route_s[1:] >= previous_m - 10.0) & (s0 <= previous_m + 30.0)
            if sel.any():
                a, b, s0 = a[sel], b[sel], s0[sel]
        ab = b - a
        xy = ego[[State.X, State.Y]]
        den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / den, 0.0, 1.0)
        foot = a + t[:, None] * ab
        i = int(np.argmin(np.einsum("ij,ij->i", foot - xy, foot - xy)))
        s = float(s0[i] + t[i] * np.sqrt(den[i]))
        return s if previous_m is None else max(s, previous_m)

    # --- one step ----------------------------------------------------------------------------
    def step(self, ego: np.ndarray, actors: np.ndarray, actor_ids: np.ndarray,
             previous_progress_m: float | None) -> tuple[np.ndarray, int]:
        """Event row ``(len(EVENT_NAMES),)`` and the id collided with (-1 if none)."""
        row = np.zeros(len(EVENT_NAMES))
        hit, fault, other = self.collision(ego, actors, actor_ids)
        corners = corners_of(ego)
        off = self.off_road(ego, corners)
        row[EV["collision"]] = hit
        row[EV["collision_at_fault"]] = fault
        row[EV["off_road"]] = off
        row[EV["lane_violation"]] = off or self.crosses_solid(ego, corners)
        row[EV["wrong_way"]] = self.wrong_way(ego)
        row[EV["route_progress_m"]] = self.progress(ego, previous_progress_m)
        return row, other
