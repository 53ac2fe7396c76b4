"""Per-step events of the ego (the ``events`` columns of an EpisodeLog), from vector states.

:class:`EventChecker` holds one episode's map, prepared once (:class:`pad_sim.map_checks.MapChecks`,
centre-line segments, route); :meth:`EventChecker.step` turns one step's states into the event
row (columns :data:`pad_sim.episode_log.EVENT_NAMES`) and the id collided with. It is fed the
steps of one episode in order: it remembers the previous step's states to tell who moved.

Rules (PAD world frame, ISO 8855: x forward, y left, heading CCW; metres, seconds; boxes from
the state columns):

- ``collision``: the ego box overlaps another vehicle's box (separating-axis test; touching
  counts). ``collided_with`` is the id of the overlapping vehicle nearest the ego, else -1.
- ``collision_at_fault`` (:func:`at_fault`): who moved into whom, along the contact normal.
  ``n`` is the unit normal of the contact, pointing from the ego to the other vehicle: the
  separating axis (an edge normal of either box) that closed last, i.e. the axis with the
  largest ``gap_before / (gap_before + overlap_now)`` among those that still separated the
  boxes one step earlier (without an earlier step, or if none separated them: the axis of
  least overlap). Each vehicle's velocity ``v`` is its displacement over the last step (without
  an earlier step: speed along heading). The ego's approach is ``a_ego = v_ego . n``, the
  other's ``a_other = -v_other . n``. The ego is at fault iff it is moving
  (``|speed| >= STOPPED_MPS``), it approaches (``a_ego > 0``) and it approaches at least as
  fast as the other (``a_ego >= a_other``). So: rear-ended (``a_ego < 0``), pushed into or cut
  into from the side (``a_other > a_ego``), and hit while stopped are not the ego's fault;
  driving into a car ahead, head-on (equal shares) and changing lanes into a car are.
- ``off_road``: the ego's reference point (box centre) is outside the drivable area (the union
  of the lane polygons, :mod:`pad_sim.map_checks`; highway-env's own on-road notion). A box
  corner over the edge while the centre is on the road is a lane violation, not off-road.
- ``lane_violation``: :func:`pad_sim.map_checks.box_violations` - a box corner outside the
  drivable area, or the box meets a solid lane line (box corners, not just the centre point).
  No tolerance: touching counts. The map is what :mod:`pad_sim.envs.bridge` builds, where a
  roundabout's ring line is open across its entries' and exits' mouths and their kinked
  corners are rounded (12 m fillets), so the expert's own entries and exits do not violate.
- ``wrong_way``: the ego's centre lies within ``LANE_HALF_WIDTH_M`` of some lane centre-line
  segment, and every such segment runs against the ego's heading by more than
  ``WRONG_WAY_ANGLE_RAD`` (115 degrees). On no lane: not wrong way (that is off-road's job).
- ``route_progress_m``: the largest arc length along the route polyline that the ego's
  projection has reached so far (monotone), searched near the previous value.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree

from pad_sim.conventions import State, wrap_angle
from pad_sim.episode_log import EVENT_NAMES
from pad_sim.geometry import boxes_overlap
from pad_sim.map_checks import LANE_HALF_WIDTH_M, MapChecks, box_violations, on_drivable
from pad_sim.scene import MapGeometry

EV = {name: i for i, name in enumerate(EVENT_NAMES)}
WRONG_WAY_ANGLE_RAD = np.deg2rad(115.0)
"""A lane runs against the ego when their headings differ by more than this [rad]."""
STOPPED_MPS = 0.1
"""An ego slower than this [m/s] is stopped: a collision is then never its fault."""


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


def _axes(corners: np.ndarray) -> np.ndarray:
    """Unit edge normals ``(..., 2, 2)`` of boxes' corners ``(..., 4, 2)`` (two distinct axes)."""
    e = corners[..., [1, 2], :] - corners[..., [0, 1], :]
    n = np.stack([-e[..., 1], e[..., 0]], -1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _overlaps(a: np.ndarray, b: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Overlap [m] ``(..., K)`` of boxes ``a, b`` (corners ``(..., 4, 2)``) projected on each axis
    ``(..., K, 2)``; negative: a gap."""
    pa = np.einsum("...ci,...ki->...ck", a, axes)  # (..., 4, K)
    pb = np.einsum("...ci,...ki->...ck", b, axes)
    return np.minimum(pa.max(-2), pb.max(-2)) - np.maximum(pa.min(-2), pb.min(-2))


def contact_normal(ego: np.ndarray, other: np.ndarray, ego_prev: np.ndarray | None = None,
                   other_prev: np.ndarray | None = None) -> np.ndarray:
    """Unit contact normal ``(..., 2)`` from the ego to the other vehicle (state rows
    ``(..., STATE_DIM)``, any common frame; the ``_prev`` rows: the same vehicles one step
    earlier, or None). See the module docstring."""
    ce, co = corners_of(ego), corners_of(other)
    axes = np.concatenate([_axes(ce), _axes(co)], -2)  # (..., 4, 2)
    now = _overlaps(ce, co, axes)
    k = np.argmin(now, -1)
    if ego_prev is not None and other_prev is not None:
        gap = -_overlaps(corners_of(ego_prev), corners_of(other_prev), axes)
        t = np.where(gap > 0, gap / np.maximum(gap + now, 1e-12), -np.inf)
        k = np.where((gap > 0).any(-1), np.argmax(t, -1), k)
    n = np.take_along_axis(axes, k[..., None, None], -2)[..., 0, :]
    rel = np.asarray(other)[..., [State.X, State.Y]] - np.asarray(ego)[..., [State.X, State.Y]]
    d = (rel * n).sum(-1)
    return np.where((d >= 0)[..., None], n, -n)


def _velocity(row: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
    row = np.asarray(row, dtype=np.float64)
    if prev is None:
        h = row[..., State.HEADING]
        return row[..., State.SPEED, None] * np.stack([np.cos(h), np.sin(h)], -1)
    return row[..., [State.X, State.Y]] - np.asarray(prev)[..., [State.X, State.Y]]


def at_fault(ego: np.ndarray, other: np.ndarray, ego_prev: np.ndarray | None = None,
             other_prev: np.ndarray | None = None, *, stopped_mps: float = STOPPED_MPS
             ) -> bool | np.ndarray:
    """Is a collision between ``ego`` and ``other`` (state rows, any common frame) the ego's
    fault? The one definition of the rule (the module docstring), used by the events and by the
    privileged oracle's plan checks.

    ``ego_prev`` / ``other_prev``: the same vehicles' rows one step earlier (both or neither;
    without them velocities are speed along heading). Rows may carry leading batch dimensions
    ``(..., STATE_DIM)``: the answer is then a bool array ``(...)``; for single rows a bool.
    ``stopped_mps``: the speed below which the ego is stopped (the events use
    :data:`STOPPED_MPS`; a planner may ask for a stricter rule)."""
    if (ego_prev is None) != (other_prev is None):
        raise ValueError("at_fault: give both ego_prev and other_prev, or neither")
    ego, other = np.asarray(ego, dtype=np.float64), np.asarray(other, dtype=np.float64)
    n = contact_normal(ego, other, ego_prev, other_prev)
    a_ego = (_velocity(ego, ego_prev) * n).sum(-1)
    a_other = -(_velocity(other, other_prev) * n).sum(-1)
    fault = (np.abs(ego[..., State.SPEED]) >= stopped_mps) & (a_ego > 1e-9) & (a_ego >= a_other)
    return bool(fault) if fault.ndim == 0 else fault


class EventChecker:
    """Event rules over one episode's map (prepared geometry cached here); feed it the steps of
    one episode in order (it remembers the previous step's states for :func:`at_fault`)."""

    def __init__(self, map: MapGeometry) -> None:
        self.map = map
        self.checks = MapChecks.build(map.lane_polygons, map.solid_lines)
        self.drivable = self.checks.drivable_area()
        """The drivable area as one shapely geometry (prepared)."""
        shapely.prepare(self.drivable)
        segs = [np.stack([line[:-1], line[1:]], 1) for line in map.centerlines if len(line) >= 2]
        seg = np.concatenate(segs) if segs else np.zeros((0, 2, 2))  # (M, 2, 2) [start, end]
        d = seg[:, 1] - seg[:, 0]
        self.centre_segments = seg
        self.centre_heading = np.arctan2(d[:, 1], d[:, 0])  # (M,) driving direction
        self._centre_mid = seg.mean(1)
        self._centre_reach = (0.5 * np.linalg.norm(d, axis=1).max() if len(seg) else 0.0) \
            + LANE_HALF_WIDTH_M
        self.centre_tree = cKDTree(self._centre_mid) if len(seg) else None
        route = np.asarray(map.route, dtype=np.float64)
        self.route = route
        if len(route) >= 2:
            self.route_s = np.concatenate(
                [[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
        else:
            self.route_s = np.zeros(len(route))
        self._prev_ego: np.ndarray | None = None
        self._prev_actors: dict[int, np.ndarray] = {}

    @property
    def route_length_m(self) -> float:
        return float(self.route_s[-1]) if len(self.route_s) else 0.0

    # --- individual rules --------------------------------------------------------------------
    def collision(self, ego: np.ndarray, actors: np.ndarray, actor_ids: np.ndarray
                  ) -> tuple[bool, bool, int]:
        """(collision, at fault, id collided with or -1); at fault uses the states of the
        previous :meth:`step` where the checker has them."""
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
        other_id = int(actor_ids[first])
        other_prev = self._prev_actors.get(other_id)
        ego_prev = self._prev_ego if other_prev is not None else None
        if ego_prev is None:
            other_prev = None
        return True, at_fault(ego, actors[first], ego_prev, other_prev), other_id

    def off_road(self, ego: np.ndarray) -> bool:
        """The ego's centre is outside the drivable area."""
        return not bool(on_drivable(ego[[State.X, State.Y]], self.checks))

    def lane_violation(self, ego: np.ndarray, corners: np.ndarray | None = None) -> bool:
        """A box corner off the drivable area, or the box meets a solid line."""
        c = corners_of(ego) if corners is None else corners
        off, solid = box_violations(c, self.checks)
        return bool(off or solid)

    def crosses_solid(self, ego: np.ndarray, corners: np.ndarray | None = None) -> bool:
        """The ego box meets a solid lane line."""
        c = corners_of(ego) if corners is None else corners
        return bool(box_violations(c, self.checks)[1])

    def wrong_way(self, ego: np.ndarray) -> bool:
        """Every lane centre-line segment within LANE_HALF_WIDTH_M of the ego's centre runs
        against its heading by more than WRONG_WAY_ANGLE_RAD (False if there is none)."""
        if self.centre_tree is None:
            return False
        xy = ego[[State.X, State.Y]]
        idx = np.asarray(self.centre_tree.query_ball_point(xy, self._centre_reach), dtype=np.intp)
        if idx.size == 0:
            return False
        a, b = self.centre_segments[idx, 0], self.centre_segments[idx, 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", xy - a, ab)
                    / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(a + t[:, None] * ab - xy, axis=1)
        under = idx[dist <= LANE_HALF_WIDTH_M]
        if under.size == 0:
            return False
        diff = np.abs(wrap_angle(self.centre_heading[under] - ego[State.HEADING]))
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
        row[EV["collision"]] = hit
        row[EV["collision_at_fault"]] = fault
        row[EV["off_road"]] = self.off_road(ego)
        row[EV["lane_violation"]] = self.lane_violation(ego)
        row[EV["wrong_way"]] = self.wrong_way(ego)
        row[EV["route_progress_m"]] = self.progress(ego, previous_progress_m)
        self._prev_ego = np.array(ego, dtype=np.float64, copy=True)
        self._prev_actors = {int(i): np.array(r, dtype=np.float64, copy=True)
                             for i, r in zip(actor_ids, actors, strict=True)}
        return row, other
