"""The one conversion from highway-env objects to PAD's Scene / MapGeometry.

Positions and headings go through :func:`pad_sim.conventions.from_highway` (y and heading
negated). Lane geometry is sampled once per road network (cached by network identity) with
vectorised lane formulas; lanes are cut into pieces of at most :data:`CHUNK_M` metres so that
per-step crops select whole pieces (see :mod:`pad_sim.envs.labels`).

highway-env line types -> PAD: ``STRIPED`` -> dashed, ``CONTINUOUS`` / ``CONTINUOUS_LINE`` ->
solid, ``NONE`` -> no line. ``line_types[0]`` is the boundary at lateral ``-width/2``,
``line_types[1]`` at ``+width/2`` (highway-env lane frame). Where one lane ends and its successor
starts at an angle, a junction filler (convex hull of both ends) is added to the lane polygons,
so the drivable area has no notch there. Where a solid boundary runs inside
another lane (a roundabout's outer line at an entry, a ramp's edge at its merge), that stretch is
left out: drivers legitimately cross it there, and real roads break the line there.
"""

from __future__ import annotations

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, CircularLane, LineType, SineLane, StraightLane
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from pad_sim.conventions import STATE_DIM, State, from_highway
from pad_sim.scene import MapGeometry

CHUNK_M = 20.0
"""Longest piece [m] of a lane polygon or boundary line in a MapGeometry."""
SAMPLE_M = 1.0
"""Sampling step [m] of curved lanes (straight lanes: 5 m)."""
JOIN_M = 6.0
"""Length [m] of lane ends / starts joined by a junction filler polygon."""
JOIN_GAP_M = 6.0
"""Largest gap [m] between a lane's end and a successor's start that gets a filler (highway-env's
roundabout entries end 4.5 m from the ring lane they feed)."""
VEHICLE_HEIGHT_M = 1.5
"""Height of every highway-env vehicle box [m] (highway-env is 2-D)."""

_NETWORK_CACHE: dict[int, tuple[RoadNetwork, dict]] = {}


def lane_points(lane: AbstractLane, s: np.ndarray, lateral: float | np.ndarray = 0.0) -> np.ndarray:
    """Vectorised ``lane.position(s, lateral)``: ``(K, 2)`` highway-env world points."""
    s = np.asarray(s, dtype=np.float64)
    lat = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    if isinstance(lane, SineLane):
        lat = lat + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
    if isinstance(lane, StraightLane):
        return lane.start + s[:, None] * lane.direction + lat[:, None] * lane.direction_lateral
    if isinstance(lane, CircularLane):
        phi = lane.direction * s / lane.radius + lane.start_phase
        r = lane.radius - lat * lane.direction
        return lane.center + r[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    return np.array([lane.position(float(a), float(b)) for a, b in zip(s, lat, strict=True)])


def lane_headings(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Vectorised ``lane.heading_at(s)`` (highway-env frame)."""
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, SineLane):
        return lane.heading + np.arctan(
            lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase))
    if isinstance(lane, StraightLane):
        return np.full(s.shape, lane.heading)
    if isinstance(lane, CircularLane):
        return lane.direction * s / lane.radius + lane.start_phase + np.pi / 2 * lane.direction
    return np.array([lane.heading_at(float(a)) for a in s])


def _stations(lane: AbstractLane) -> np.ndarray:
    step = 5.0 if type(lane) is StraightLane else SAMPLE_M
    n = max(int(np.ceil(lane.length / step)), 1)
    return np.linspace(0.0, lane.length, n + 1)


def _chunks(n_points: int, stations: np.ndarray) -> list[slice]:
    """Index ranges (sharing their end points) covering at most CHUNK_M each."""
    out, start = [], 0
    while start < n_points - 1:
        stop = start + 1
        while stop < n_points - 1 and stations[stop + 1] - stations[start] <= CHUNK_M + 1e-9:
            stop += 1
        out.append(slice(start, stop + 1))
        start = stop
    return out


def _pad(xy: np.ndarray) -> np.ndarray:
    return from_highway(xy, 0.0)[0]


def _network_geometry(network: RoadNetwork) -> dict:
    """Lane geometry of a network in the PAD world frame, computed once per network."""
    hit = _NETWORK_CACHE.get(id(network))
    if hit is not None and hit[0] is network:
        return hit[1]
    lanes = network.lanes_dict()
    centre: dict[LaneIndex, np.ndarray] = {}
    polygons, polygon_lane, boundaries = [], [], []  # boundaries: (points, solid?, lane index)
    for index, lane in lanes.items():
        s = _stations(lane)
        half = lane.width_at(0.0) / 2
        c = _pad(lane_points(lane, s))
        left = _pad(lane_points(lane, s, -half))
        right = _pad(lane_points(lane, s, half))
        centre[index] = c
        for sl in _chunks(len(s), s):
            polygons.append(np.concatenate([left[sl], right[sl][::-1]]))
            polygon_lane.append(index)
        for side, pts in ((0, left), (1, right)):
            kind = lane.line_types[side]
            if kind == LineType.NONE:
                continue
            boundaries.append((pts, kind in (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE),
                               index, s))
    # Junction fillers: where a lane ends and the next begins at an angle (a roundabout entry
    # joining the ring), the union of the two lane polygons leaves a notch that a car's box
    # corner sweeps through. The convex hull of the last JOIN_M of a lane and the first JOIN_M
    # of each successor is drivable too.
    for (a_from, a_to, _), lane in lanes.items():
        for b_to, succ in network.graph.get(a_to, {}).items():
            for lane_b in succ:
                end = lane.position(lane.length, 0.0)
                if np.linalg.norm(lane_b.position(0.0, 0.0) - end) > JOIN_GAP_M:
                    continue
                pts = []
                for ln, s0, s1 in ((lane, max(lane.length - JOIN_M, 0.0), lane.length),
                                   (lane_b, 0.0, min(JOIN_M, lane_b.length))):
                    st = np.linspace(s0, s1, 4)
                    half = ln.width_at(0.0) / 2
                    pts += [lane_points(ln, st, -half), lane_points(ln, st, half)]
                hull = shapely.MultiPoint(_pad(np.concatenate(pts))).convex_hull
                if hull.geom_type == "Polygon":
                    polygons.append(np.asarray(hull.exterior.coords)[:-1])
                    polygon_lane.append(("join", a_from, a_to, b_to))
    shrunk = {}
    for poly, index in zip(polygons, polygon_lane, strict=True):
        shrunk.setdefault(index, []).append(shapely.Polygon(poly).buffer(-0.15))
    lane_area = {k: shapely.union_all(v) for k, v in shrunk.items()}
    solid, dashed = [], []
    for pts, is_solid, index, s in boundaries:
        if not is_solid:
            dashed.extend(pts[sl] for sl in _chunks(len(s), s))
            continue
        others = [a for k, a in lane_area.items() if k != index and not a.is_empty]
        inside = np.zeros(len(pts), dtype=bool)
        if others:
            other = shapely.union_all(others)
            shapely.prepare(other)
            inside = shapely.contains_xy(other, pts[:, 0], pts[:, 1])
        # Keep runs of points outside every other lane, as pieces of at most CHUNK_M.
        keep = ~inside
        run_start = None
        for i in range(len(pts) + 1):
            if i < len(pts) and keep[i]:
                if run_start is None:
                    run_start = i
                continue
            if run_start is not None and i - run_start >= 2:
                seg, st = pts[run_start:i], s[run_start:i]
                solid.extend(seg[sl] for sl in _chunks(len(st), st))
            run_start = None
    geo = {"centre": centre, "polygons": tuple(polygons), "solid": tuple(solid),
           "dashed": tuple(dashed)}
    if len(_NETWORK_CACHE) > 16:
        _NETWORK_CACHE.clear()
    _NETWORK_CACHE[id(network)] = (network, geo)
    return geo


def route_polyline(network: RoadNetwork, route: list[LaneIndex]) -> np.ndarray:
    """The route's centre line ``(K, 2)``, PAD world frame, consecutive lanes joined."""
    centre = _network_geometry(network)["centre"]
    parts = [centre[i] if k == 0 else centre[i][1:] for k, i in enumerate(route)]
    return np.concatenate(parts) if parts else np.zeros((0, 2))


def map_geometry(road: Road, route: list[LaneIndex]) -> MapGeometry:
    """MapGeometry of ``road``'s network with the ego ``route``, PAD world frame."""
    geo = _network_geometry(road.network)
    chunked_centres = []
    for c in geo["centre"].values():
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        chunked_centres.extend(c[sl] for sl in _chunks(len(c), d))
    return MapGeometry(
        centerlines=tuple(chunked_centres),
        solid_lines=geo["solid"],
        dashed_lines=geo["dashed"],
        lane_polygons=geo["polygons"],
        route=route_polyline(road.network, route),
    )


def vehicle_state(v: Vehicle) -> np.ndarray:
    """``(STATE_DIM,)`` PAD world-frame state of a highway-env vehicle."""
    xy, heading = from_highway(v.position, v.heading)
    out = np.empty(STATE_DIM)
    out[State.X], out[State.Y] = xy
    out[State.HEADING] = heading  # unwrapped (continuous), so log -> vehicle is exact
    out[State.SPEED] = v.speed
    out[State.LENGTH] = v.LENGTH
    out[State.WIDTH] = v.WIDTH
    out[State.HEIGHT] = VEHICLE_HEIGHT_M
    return out


def vehicle_states(vehicles: list[Vehicle]) -> np.ndarray:
    """``(N, STATE_DIM)`` states of many vehicles, vectorised."""
    n = len(vehicles)
    out = np.empty((n, STATE_DIM))
    if n == 0:
        return out
    pos = np.array([v.position for v in vehicles], dtype=np.float64).reshape(n, 2)
    h = -np.array([v.heading for v in vehicles], dtype=np.float64)  # unwrapped, exact
    out[:, State.X] = pos[:, 0]
    out[:, State.Y] = -pos[:, 1]
    out[:, State.HEADING] = h
    out[:, State.SPEED] = [v.speed for v in vehicles]
    out[:, State.LENGTH] = [v.LENGTH for v in vehicles]
    out[:, State.WIDTH] = [v.WIDTH for v in vehicles]
    out[:, State.HEIGHT] = VEHICLE_HEIGHT_M
    return out


def set_vehicle_state(v: Vehicle, state: np.ndarray) -> None:
    """Put a highway-env vehicle at a PAD world-frame state (inverse of :func:`vehicle_state`)."""
    xy, heading = from_highway(state[[State.X, State.Y]], state[State.HEADING])
    v.position = xy
    v.heading = float(heading)
    v.speed = float(state[State.SPEED])
