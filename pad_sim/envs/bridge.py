"""The one conversion from highway-env objects to PAD's Scene / MapGeometry.

Positions and headings go through :func:`pad_sim.conventions.from_highway` (y and heading
negated). Lane geometry is sampled once per road network (cached by network identity) with
vectorised lane formulas; lanes are cut into pieces of at most :data:`CHUNK_M` metres so that
per-step crops select whole pieces (see :mod:`pad_sim.envs.labels`).

highway-env line types -> PAD: ``STRIPED`` -> dashed, ``CONTINUOUS`` / ``CONTINUOUS_LINE`` ->
solid, ``NONE`` -> no line. ``line_types[0]`` is the boundary at lateral ``-width/2``,
``line_types[1]`` at ``+width/2`` (highway-env lane frame). Where a lane ends short of the lane it
feeds (highway-env's roundabout entries end just outside the ring), a junction filler closes
exactly that gap (:func:`_junction_fillers`). Where a solid boundary runs inside
another lane (a ramp's edge at its merge), or across the mouth of a lane that joins it (a
roundabout's outer line across an entry or exit: :func:`_mouths`), that stretch is left out:
drivers legitimately cross it there, and real roads break the line there. Where a lane joins
another at a kink (a roundabout's entries and exits meet the ring at ~55 degrees, highway-env's
lanes have no flare), the corner on the inside of the turn is rounded by a fillet of radius
:data:`FILLET_RADIUS_M` (:func:`_fillets`): the fillet is drivable, its arc is the solid edge, and
the straight edges it replaces are left out. Everywhere else the lanes are highway-env's.
"""

from __future__ import annotations

from dataclasses import dataclass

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
JOIN_GAP_M = 3.0
"""Longest gap [m] between a lane's open end and another lane, measured along the lane's end
tangent, that a junction filler closes (highway-env's roundabout entries end < 1 m short of the
ring); longer gaps are not junctions (a road's end, a merge lane's end)."""
JOIN_RAYS = 41
"""Rays cast across a lane's end edge to find the gap in front of it."""
JOIN_OVERLAP_M = 0.05
"""A filler reaches this far [m] into the lane it joins (no seam in the union)."""
MOUTH_M = 1.0
"""A solid line of another lane that passes within this distance [m] of a joining lane's open
end edge (along the lane's end tangent, and laterally inside the lane by more than
:data:`LINE_INSIDE_M`) crosses its mouth and is left out; the roundabout's outer line passes
<= 0.6 m from its entries' and exits' end edges."""
LINE_INSIDE_M = 0.15
"""A solid point counts as inside another lane (or mouth) when it is this far [m] inside it: the
lines lying on a neighbour's edge stay."""
KINK_RAD = np.deg2rad(15.0)
"""A junction whose lanes' headings differ by more than this [rad] at the joint is a kink and
gets a fillet; tangent joins (highway, merge, the intersection's turns) do not."""
U_TURN_RAD = np.deg2rad(120.0)
"""A "join" turning by more than this [rad] is no junction: the intersection's outer nodes are
both the start of an incoming lane and the end of the outgoing lane beside it."""
FILLET_RADIUS_M = 12.0
"""Radius [m] of the fillet that rounds a kink's inside corner (a kerb radius at the low end of
real roundabout entries). Its arc lies up to ~1.5 m outside highway-env's sharp ~55 degree
roundabout corners, where highway-env's drivers (and the expert) cut up to 0.8 m."""
LANE_WIDTH_M = 4.0
"""The width [m] of every lane in PAD's highway-env networks (highway-env's DEFAULT_WIDTH);
:func:`pad_sim.map_checks.LANE_HALF_WIDTH_M` relies on it; other widths are rejected."""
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
        if abs(lane.width_at(0.0) - LANE_WIDTH_M) > 1e-9:
            raise ValueError(f"lane {index} is {lane.width_at(0.0)} m wide; PAD's map checks "
                             f"assume LANE_WIDTH_M = {LANE_WIDTH_M} m")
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
    # Junction fillers: only the real gaps (see :func:`_junction_fillers`).
    for key, poly in _junction_fillers(lanes, polygons, polygon_lane):
        polygons.append(poly)
        polygon_lane.append(key)
    ends = _joined_ends(lanes)
    fillets = _fillets(ends, polygons)
    for key, poly, _arc in fillets:
        polygons.append(poly)
        polygon_lane.append(key)
    shrunk = {}
    for poly, index in zip(polygons, polygon_lane, strict=True):
        shrunk.setdefault(index, []).append(shapely.Polygon(poly).buffer(-LINE_INSIDE_M))
    lane_area = {k: shapely.union_all(v) for k, v in shrunk.items()}
    mouths = _mouths(ends)
    # The straight edges a fillet replaces: on its outline, not along its arc.
    replaced = shapely.union_all(
        [shapely.Polygon(p).buffer(0.01).difference(shapely.LineString(a).buffer(LINE_INSIDE_M))
         for _k, p, a in fillets]) if fillets else None
    solid, dashed = [], []
    for _key, _poly, arc in fillets:
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(arc, axis=0), axis=1))])
        solid.extend(arc[sl] for sl in _chunks(len(arc), d))
    for pts, is_solid, index, s in boundaries:
        if not is_solid:
            dashed.extend(pts[sl] for sl in _chunks(len(s), s))
            continue
        others = [a for k, a in lane_area.items() if k != index and not a.is_empty]
        others += [m for k, m in mouths if k != index]
        if replaced is not None:
            others.append(replaced)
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
    geo = {"centre": centre, "polygons": tuple(polygons), "polygon_lane": tuple(polygon_lane),
           "solid": tuple(solid),
           "dashed": tuple(dashed)}
    if len(_NETWORK_CACHE) > 16:
        _NETWORK_CACHE.clear()
    _NETWORK_CACHE[id(network)] = (network, geo)
    return geo


def _junction_fillers(lanes: dict, polygons: list[np.ndarray], polygon_lane: list
                      ) -> list[tuple[tuple, np.ndarray]]:
    """Polygons (PAD world frame) that close the gaps between a lane's open end and the lanes
    in front of it.

    For each lane end (and start), JOIN_RAYS points across its end edge cast a ray along the
    lane's tangent there (outwards). A ray that starts inside another lane has no gap; one that
    meets another lane within JOIN_GAP_M has a gap of that length (plus JOIN_OVERLAP_M); one
    that meets nothing is a free end (no gap). Where some ray has a gap, the filler is the
    region the rays sweep: the end edge extruded ray by ray to where the other lanes begin. It
    lies in front of the lane, inside its own lateral strip, and stops at the other lanes, so it
    adds only the gap (e.g. the sliver between a roundabout entry's end and the ring)."""
    owners = np.array([hash(k) for k in polygon_lane])
    shapes = [shapely.Polygon(p) for p in polygons]
    tree = shapely.STRtree(shapes)
    out = []
    for index, lane in lanes.items():
        half = lane.width_at(0.0) / 2
        mine = hash(index)
        for s_end, sign, tag in ((lane.length, 1.0, "end"), (0.0, -1.0, "start")):
            lat = np.linspace(-half, half, JOIN_RAYS)
            edge = _pad(lane_points(lane, np.full(JOIN_RAYS, s_end), lat))  # (R, 2)
            _, heading = from_highway(np.zeros(2), float(lane_headings(lane, np.array([s_end]))[0]))
            tangent = sign * np.array([np.cos(heading), np.sin(heading)])
            far = edge + JOIN_GAP_M * tangent
            rays = shapely.linestrings(np.stack([edge, far], 1))
            hits = tree.query(rays, predicate="intersects")  # (2, P): ray i meets shape j
            keep = owners[hits[1]] != mine
            gap = np.zeros(JOIN_RAYS)
            free = np.ones(JOIN_RAYS, dtype=bool)
            for i, j in zip(hits[0][keep], hits[1][keep], strict=True):
                piece = shapely.get_coordinates(shapely.intersection(rays[i], shapes[j]))
                d = float(np.min(np.linalg.norm(piece - edge[i], axis=1))) if len(piece) else 0.0
                gap[i] = d if free[i] else min(gap[i], d)
                free[i] = False
            gap[free] = 0.0
            if gap.max() <= 1e-6:
                continue
            reach = np.where(gap > 0, gap + JOIN_OVERLAP_M, 0.0)
            tips = edge + reach[:, None] * tangent
            poly = shapely.Polygon(np.concatenate([edge, tips[::-1]])).buffer(0)
            for part in getattr(poly, "geoms", [poly]):
                if part.geom_type == "Polygon" and part.area > 1e-6:
                    out.append((("join", tag, *index), np.asarray(part.exterior.coords)[:-1]))
    return out


@dataclass(frozen=True)
class JoinedEnd:
    """An end (``tag`` "end") or start ("start") of lane ``index`` that the network joins to
    other lanes (lanes that start at its end node, or end at its start node), PAD world frame."""

    index: tuple
    tag: str
    centre: np.ndarray
    """``(2,)`` the middle of the end edge [m]."""
    travel: np.ndarray
    """``(2,)`` unit direction of travel of the lane there."""
    half: float
    """Half the lane's width [m]."""
    turn_rad: float
    """Heading change (CCW positive) from the arriving lane to the leaving one at the joint,
    measured on the joined lane nearest the end's centre (0: a tangent join)."""

    @property
    def left(self) -> np.ndarray:
        """``(2,)`` unit lateral direction (left of travel)."""
        return np.array([-self.travel[1], self.travel[0]])


def _joined_ends(lanes: dict) -> list[JoinedEnd]:
    """Every lane end or start that the network joins to other lanes, with its turn at the
    joint (see :class:`JoinedEnd`); joins turning by more than :data:`U_TURN_RAD` are left
    out."""
    out = []
    for index, lane in lanes.items():
        for tag, s_end in (("end", lane.length), ("start", 0.0)):
            node = index[1] if tag == "end" else index[0]
            joined = [k for k in lanes if k != index and (k[0] if tag == "end" else k[1]) == node]
            if not joined:
                continue
            p_hw = lane_points(lane, np.array([s_end]))[0]
            h_hw = float(lane_headings(lane, np.array([s_end]))[0])
            best, turn = np.inf, 0.0
            for k in joined:
                other = lanes[k]
                s_o, lat_o = other.local_coordinates(p_hw)
                h_o = float(lane_headings(other, np.array([float(s_o)]))[0])
                if abs(lat_o) < best:
                    # highway-env's heading is clockwise positive in PAD's frame: negate
                    d = h_o - h_hw if tag == "end" else h_hw - h_o
                    best, turn = abs(lat_o), -float(np.arctan2(np.sin(d), np.cos(d)))
            if abs(turn) > U_TURN_RAD:
                continue
            centre, heading = from_highway(p_hw, h_hw)
            out.append(JoinedEnd(index=index, tag=tag, centre=np.asarray(centre, float),
                                 travel=np.array([np.cos(heading), np.sin(heading)]),
                                 half=lane.width_at(0.0) / 2, turn_rad=turn))
    return out


def _mouths(ends: list[JoinedEnd]) -> list[tuple[tuple, object]]:
    """``(lane index, polygon)`` per joined end: its end edge swept :data:`MOUTH_M` both ways
    along the lane's tangent, :data:`LINE_INSIDE_M` narrower than the lane on each side. A
    solid line of another lane inside it runs across the lane's mouth."""
    out = []
    for e in ends:
        a, b = MOUTH_M * e.travel, (e.half - LINE_INSIDE_M) * e.left
        c = e.centre
        out.append((e.index, shapely.Polygon([c - a - b, c + a - b, c + a + b, c - a + b])))
    return out


def _fillets(ends: list[JoinedEnd], polygons: list[np.ndarray]
             ) -> list[tuple[tuple, np.ndarray, np.ndarray]]:
    """``(key, outline (K, 2), arc (M, 2))`` per kinked joint (``|turn| > KINK_RAD``): the
    corner on the inside of the turn rounded with radius :data:`FILLET_RADIUS_M`.

    The fillet is what a morphological closing by that radius adds to the lanes near the
    corner (the region a disc of the radius rolling inside the road cannot reach), kept within
    one radius of the corner and on the turn's inside half of the lane (so the other corner of
    the same end, a splitter island's nose, stays as it is). The arc is its outline off the
    lanes: the new kerb."""
    r = FILLET_RADIUS_M
    out = []
    shapes = [shapely.Polygon(p) for p in polygons]
    tree = shapely.STRtree(shapes)
    for e in ends:
        if abs(e.turn_rad) <= KINK_RAD:
            continue
        side = 1.0 if e.turn_rad > 0 else -1.0
        corner = e.centre + side * e.half * e.left
        near = shapely.Point(corner).buffer(3 * r)
        local = shapely.union_all([shapes[i] for i in tree.query(near)]).intersection(near)
        closed = local.buffer(r, quad_segs=32).buffer(-r, quad_segs=32)
        t, n = 4 * r * e.travel, 4 * r * side * e.left
        inner = shapely.Polygon([e.centre - t, e.centre + t, e.centre + t + n, e.centre - t + n])
        add = closed.difference(local).intersection(shapely.Point(corner).buffer(r))
        add = add.intersection(inner)
        for part in getattr(add, "geoms", [add]):
            if part.geom_type != "Polygon" or part.area < 0.05 or part.distance(
                    shapely.Point(corner)) > 0.1:
                continue
            arc = shapely.line_merge(part.exterior.difference(local.buffer(1e-3)))
            arcs = [g for g in getattr(arc, "geoms", [arc])
                    if g.geom_type == "LineString" and g.length > 0.5]
            if not arcs:
                continue
            line = max(arcs, key=lambda g: g.length)
            out.append((("fillet", e.tag, *e.index), np.asarray(part.exterior.coords)[:-1],
                        np.asarray(line.coords)))
    return out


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
