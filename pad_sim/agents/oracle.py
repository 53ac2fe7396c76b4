"""The privileged planner (``privileged-cost``): the PDM-Closed role, on ground truth.

It plans like every other PAD planner: the same :class:`~pad_sim.sampler.TrajectorySampler`
candidates for the ego's speed and curvature, and the argmin of a cost. Its cost is what a
perfect cost volume would say, computed from ground truth and the real geometry instead of read
at waypoint centres:

- every candidate is checked at the simulation rate (0.1 s: the same candidates at 30 times, from
  a sampler with the same seed), as the ego's oriented box (body heading, not the path tangent);
- **collision**: the ego box overlaps an actor's box at a step (separating axes), actors at their
  known future boxes (non-reactive replay: the labels, interpolated between the 0.5 s steps) or,
  where unknown (reactive traffic), at constant speed along their lane on every branch at a fork
  (:class:`LaneGraph`), from their offset off the lane centre back to it as highway-env's
  drivers steer (:func:`lane_return`); followers in the ego's lane are left out (hitting us is
  their job not to do), and so is every collision that is not the ego's fault by the events' rule
  (:func:`pad_sim.envs.events.at_fault`: motion along the contact normal; but a contact the
  ego crawls into counts, ``OracleConfig.fault_stopped_mps``); earlier collisions cost more;
- **stopping**: from the plan's end, braking at ``comfort_decel_mps2``, the ego would run into an
  actor ahead (each actor also braking at that rate): a plan must end where it can still stop;
- **off-road**: a box corner or side midpoint off the drivable area (the event checker's own
  polygon: :class:`pad_sim.envs.events.EventChecker`);
- **wrong way**: the box centre lies on lanes that all run against its heading (with margins
  against the event's rule: see ``OracleConfig.lane_halfwidth_m``);
- **solid line**: the box touches a solid line;
- soft terms: closeness to actors (boxes inflated by margins), distance from the nearest lane
  centre line, speed above the target speed, and comfort (acceleration, its change from the
  current one, lateral acceleration above ``comfort_lat_accel_mps2``);
- reward: progress along the route (the projection on the route's centre line), capped at the
  target speed times the horizon, so that faster than the target pays nothing; waypoints more
  than ``route_tolerance_m`` from the route's centre line pay per metre (a wrong turn costs more
  than waiting for the right one; highways excepted, where every lane is on the route).

The hard terms cost more than any progress can pay (``1e4`` - ``1e6`` against a reward capped at
``progress_reward_per_m`` times the target speed times the 3 s horizon), so progress never buys a
collision or leaving the road; among plans that all collide, the one that collides latest
(usually full braking) wins: it stops and yields when it must.

Map lookups go through world-frame rasters (``resolution_m``) of the drivable area's signed
distance, the distance to solid lines, the distance to lane centre lines and, per heading bin,
which lanes run which way: built once per map and cached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle
from scipy.ndimage import distance_transform_edt, map_coordinates
from scipy.spatial import cKDTree

from pad_sim.agents.base import Agent, Plan
from pad_sim.bicycle import VEHICLE_LENGTH_M
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, STATE_DIM, State, wrap_angle
from pad_sim.envs.events import at_fault
from pad_sim.geometry import box_corners, boxes_overlap, ego_to_world, world_to_ego
from pad_sim.map_checks import LANE_HALF_WIDTH_M
from pad_sim.sampler import SamplerConfig, TrajectorySampler, ego_motion

__all__ = ["DENSE_TIMES_S", "MapRasters", "OracleConfig", "PrivilegedCostAgent", "actor_boxes_at",
           "map_rasters", "score_candidates"]

DENSE_TIMES_S = PLAN_TIMES_S[-1] * np.arange(1, 31) / 30
"""The simulation-rate times at which candidates are checked [s] (0.1 .. 3.0)."""
_STRIDE = 5  # DENSE_TIMES_S[_STRIDE - 1 :: _STRIDE] == PLAN_TIMES_S
_HEADING_BINS = 8


@dataclass(frozen=True)
class OracleConfig:
    """Weights, margins and targets of the privileged planner (SI units).

    The cases behind the margins: docs/planning-layer.md, "Why the oracle's margins are what
    they are"."""

    collision_cost: float = 1.0e6
    """A collision at the first step; later ones cost down to half of it."""
    offroad_cost: float = 1.0e5
    wrong_way_cost: float = 1.0e5
    stopping_cost: float = 1.0e4
    solid_line_cost: float = 1.0e3
    proximity_cost: float = 30.0
    """Per simulation step with the ego box inside an actor's box inflated by the margins."""
    lon_margin_m: float = 1.5
    lat_margin_m: float = 0.4
    centerline_cost_per_m: float = 2.0
    """Per metre from the nearest lane centre line, per plan waypoint (capped at 2 m)."""
    progress_reward_per_m: float = 1.0
    off_route_cost_per_m: float = 20.0
    """Per metre beyond ``route_tolerance_m`` from the route's centre line, per plan waypoint
    (a wrong turn costs more than waiting for the right one). Not on highways: highway-env's
    highway route names one lane, and every lane of the road leads the same way."""
    route_tolerance_m: float = 3.5
    target_speed_mps: float = 25.0
    """Used when ``info`` carries no ``target_speed_mps`` (the scenario's target speed: the
    speed its expert driver wants)."""
    overspeed_cost: float = 2.0
    """Per (m/s above the target speed) per waypoint."""
    accel_cost: float = 0.5
    """Per m/s^2 of the candidate's acceleration, and again of its change from the current one."""
    lat_accel_cost: float = 2.0
    """Per m/s^2 of lateral acceleration above ``comfort_lat_accel_mps2``, per waypoint."""
    comfort_lat_accel_mps2: float = 3.0
    comfort_decel_mps2: float = 4.0
    offroad_margin_m: float = 0.05
    """A box point must lie this far inside the drivable area."""
    lane_halfwidth_m: float = 1.8
    """Wrong way: a point is on a lane it may drive when a centre line running its way (within 90
    degrees) is this close, and on lanes at all when any centre line is within 2.2 m. The
    events use 2.0 m for both (``map_checks.LANE_HALF_WIDTH_M``): the margins make every plan
    this accepts also pass the event."""
    fault_stopped_mps: float = 0.0
    """A planned contact is not the ego's fault below this speed (the events' rule,
    :func:`pad_sim.envs.events.at_fault`, with this threshold instead of the events' 0.1 m/s).
    0: only a contact the ego does not move into is free, because the tracked ego lags a plan
    that brakes into a car and touches it sooner and faster than planned."""
    braking_mps2: float = 1.0
    """An actor whose speed fell faster than this since the previous plan (in reactive traffic,
    where its future is unknown) may go on braking as hard until it stops: a second future
    beside constant speed (a car that brakes hard ahead may have hit another)."""
    resolution_m: float = 0.2
    """Cell size of the world map rasters [m]."""
    num_samples: int = 2000
    """Candidates per plan (the sampler's default)."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"OracleConfig.{name} must be finite and >= 0, got {value}")
        for name in ("resolution_m", "comfort_decel_mps2", "lane_halfwidth_m", "num_samples"):
            if not getattr(self, name) > 0:
                raise ValueError(f"OracleConfig.{name} must be > 0")


class MapRasters:
    """World-frame rasters of one map, for fast lookups at many points (see the module)."""

    def __init__(self, world_map, drivable, cfg: OracleConfig) -> None:
        import shapely

        res = cfg.resolution_m
        lo, hi = np.array(drivable.bounds[:2]) - 6.0, np.array(drivable.bounds[2:]) + 6.0
        self.origin, self.res = lo, res
        w, h = (np.ceil((hi - lo) / res).astype(int) + 1)
        xs, ys = lo[0] + res * np.arange(w), lo[1] + res * np.arange(h)
        gx, gy = np.meshgrid(xs, ys)  # (h, w): rows are y
        inside = shapely.contains_xy(drivable, gx, gy)
        self.sdf = (distance_transform_edt(inside) - distance_transform_edt(~inside)) * res
        self.solid = self._distance(world_map.solid_lines, (h, w))
        self.lanes = LaneGraph(world_map.centerlines)
        self.centre = self._distance(world_map.centerlines, (h, w))
        # per heading bin: is there a lane within lane_halfwidth_m running within 67.5 degrees
        # of the bin's centre (so within 90 degrees of any heading in the bin)
        near_any = self.centre <= LANE_HALF_WIDTH_M + 0.2
        pts, heads = _dense_centrelines(world_map.centerlines, 0.5 * res)
        centres = np.arange(_HEADING_BINS) * (2 * np.pi / _HEADING_BINS)
        self.allowed = np.zeros((_HEADING_BINS, h, w), dtype=bool)
        for b, c in enumerate(centres):
            sel = np.abs(wrap_angle(heads - c)) < np.deg2rad(67.5)
            d = self._distance_to_points(pts[sel], (h, w))
            self.allowed[b] = (d <= cfg.lane_halfwidth_m) | ~near_any

    def _cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ij = (pts - self.origin) / self.res
        return ij[..., 1], ij[..., 0]  # (row, col) continuous

    def _distance_to_points(self, pts: np.ndarray, shape) -> np.ndarray:
        mask = np.zeros(shape, dtype=bool)
        if len(pts):
            r, c = self._cells(pts)
            r = np.clip(np.rint(r).astype(int), 0, shape[0] - 1)
            c = np.clip(np.rint(c).astype(int), 0, shape[1] - 1)
            mask[r, c] = True
        if not mask.any():
            return np.full(shape, np.inf)
        return distance_transform_edt(~mask) * self.res

    def _distance(self, lines, shape) -> np.ndarray:
        pts, _ = _dense_centrelines(lines, 0.5 * self.res)
        return self._distance_to_points(pts, shape)

    def lookup(self, raster: np.ndarray, pts: np.ndarray, outside: float) -> np.ndarray:
        """Bilinear values of ``raster`` at world points ``(..., 2)`` (``outside`` off the grid)."""
        r, c = self._cells(pts)
        vals = map_coordinates(raster, [r.ravel(), c.ravel()], order=1, mode="constant",
                               cval=outside)
        return vals.reshape(r.shape)

    def allowed_at(self, pts: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """bool ``(...)``: some lane under the point runs within 90 degrees of ``heading``."""
        b = np.rint(np.mod(heading, 2 * np.pi) / (2 * np.pi / _HEADING_BINS)).astype(int)
        b %= _HEADING_BINS
        r, c = self._cells(pts)
        r = np.clip(np.rint(r).astype(int), 0, self.allowed.shape[1] - 1)
        c = np.clip(np.rint(c).astype(int), 0, self.allowed.shape[2] - 1)
        return self.allowed[b, r, c]


class LaneGraph:
    """Lane centre lines with their arc lengths and successors (lanes whose start lies within
    1 m of another's end, heading within 45 degrees): to move actors along their lanes, on every
    branch at a fork (their intention is unknown, so each branch is a possible future)."""

    MAX_BRANCHES = 4

    def __init__(self, lines) -> None:
        self.lines = [np.asarray(ln, dtype=np.float64) for ln in lines if len(ln) >= 2]
        self.s = [np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ln, axis=0), axis=1))])
                  for ln in self.lines]
        heads = [np.arctan2(*np.diff(ln, axis=0)[:, ::-1].T) for ln in self.lines]
        starts = np.array([ln[0] for ln in self.lines]) if self.lines else np.zeros((0, 2))
        self.next: list[list[int]] = []
        for k, ln in enumerate(self.lines):
            d = np.linalg.norm(starts - ln[-1], axis=1)
            turn = [abs(wrap_angle(heads[j][0] - heads[k][-1])) for j in range(len(self.lines))]
            self.next.append([int(j) for j in np.flatnonzero(d < 1.0)
                              if j != k and turn[j] < np.pi / 4])
        dense = [_dense_centrelines([ln], 0.5) for ln in self.lines]
        self.pts = np.concatenate([p for p, _ in dense]) if dense else np.zeros((0, 2))
        self.heads = np.concatenate([h for _, h in dense]) if dense else np.zeros(0)
        self.owner = np.concatenate([np.full(len(p), k) for k, (p, _) in enumerate(dense)]) \
            if dense else np.zeros(0, dtype=int)

    def _chains(self, k: int, length: float) -> list[list[int]]:
        """Lane sequences from lane ``k`` covering ``length`` metres past its start (or ending
        where the lanes do), at most MAX_BRANCHES of them."""
        chains, todo = [], [([k], self.s[k][-1])]
        while todo:
            chain, covered = todo.pop()
            nxt = self.next[chain[-1]]
            if covered >= length or not nxt or len(chain) > 4:
                chains.append(chain)
                continue
            for j in nxt[: max(self.MAX_BRANCHES - len(chains) - len(todo), 1)]:
                todo.append((chain + [j], covered + self.s[j][-1]))
        return chains[: self.MAX_BRANCHES]

    LANE_CHANGE_REACH_M = 6.0
    """A lane whose centre passes within this of a driver may be the one it changes into."""
    LANE_CHANGE_HEADING_RAD = 0.03
    """A driver whose heading points this far across its lane, towards a neighbour, is changing
    into it."""
    LANE_END_REACH_M = 100.0
    """A driver whose lane (with its successors) ends within this may change out of it at any
    moment, not only near the end: highway-env's drivers change lanes by MOBIL whenever it pays,
    anywhere along an on-ramp's acceleration lane (80 m in the merge)."""
    LANE_CHANGE_MAX_TURN_RAD = 0.1
    """Lane changes are hypothesised only where the driver's lane turns by at most this over the
    next 20 m (straight roads: not on a roundabout's ring or through a junction's turns)."""

    def nearest_lane(self, xy: np.ndarray, heading: float) -> int | None:
        """The lane under ``xy`` (a centre-line point within 3 m, heading within 45 degrees),
        or None."""
        d = np.linalg.norm(self.pts - xy, axis=1)
        ok = (d < 3.0) & (np.abs(wrap_angle(self.heads - heading)) < np.pi / 4)
        return int(self.owner[np.flatnonzero(ok)[np.argmin(d[ok])]]) if ok.any() else None

    def _project(self, k: int, xy: np.ndarray) -> tuple[np.ndarray, float, float]:
        """``(foot (2,), s0, heading)``: the point of lane ``k`` nearest ``xy``, its arc length
        along the lane [m] and the lane's direction there [rad]."""
        ln, s = self.lines[k], self.s[k]
        seg = np.diff(ln, axis=0)
        t = np.clip(((xy - ln[:-1]) * seg).sum(1) / np.maximum((seg * seg).sum(1), 1e-12), 0, 1)
        foot = ln[:-1] + t[:, None] * seg
        i = int(np.argmin(((foot - xy) ** 2).sum(1)))
        return foot[i], float(s[i] + t[i] * (s[i + 1] - s[i])), float(np.arctan2(*seg[i, ::-1]))

    def lane_changes(self, xy: np.ndarray, heading: float, length_m: float,
                     lane: int | None = None) -> list[int]:
        """Neighbouring lanes (running the same way, centre within ``LANE_CHANGE_REACH_M``) that
        a driver at ``xy`` may be changing into within ``length_m`` of travel: every one when
        its own lane ends within that or ``LANE_END_REACH_M`` (an on-ramp's acceleration lane),
        else those its heading points towards by more than ``LANE_CHANGE_HEADING_RAD`` (a lane
        change under way). ``lane``: the driver's lane, if known (else :meth:`nearest_lane`)."""
        if len(self.pts) == 0:
            return []
        k = self.nearest_lane(xy, heading) if lane is None else lane
        if k is None:
            return []
        s, seg = self.s[k], np.diff(self.lines[k], axis=0)
        _, s0, lane_h = self._project(k, xy)
        err = float(wrap_angle(heading - lane_h))
        ahead = np.flatnonzero((s[:-1] >= s0 - 1e-9) & (s[:-1] <= s0 + 20.0))
        turn = np.arctan2(seg[ahead, 1], seg[ahead, 0]) if len(ahead) else np.zeros(1)
        if np.abs(wrap_angle(turn - lane_h)).max(initial=0.0) > self.LANE_CHANGE_MAX_TURN_RAD:
            return []
        reach = s0 + max(length_m, self.LANE_END_REACH_M)
        ends = all(not self.next[c[-1]] and sum(self.s[j][-1] for j in c) < reach
                   for c in self._chains(k, reach))
        d = np.linalg.norm(self.pts - xy, axis=1)
        same = np.abs(wrap_angle(self.heads - lane_h)) < np.pi / 4
        out = []
        for j in np.unique(self.owner[(d < self.LANE_CHANGE_REACH_M) & same]):
            if j == k:
                continue
            near = self.pts[self.owner == j]
            p = near[np.argmin(np.linalg.norm(near - xy, axis=1))]
            side = np.sign(np.cos(lane_h) * (p[1] - xy[1]) - np.sin(lane_h) * (p[0] - xy[0]))
            if ends or side * err > self.LANE_CHANGE_HEADING_RAD:
                out.append(int(j))
        return out

    def follow(self, xy: np.ndarray, heading: float, dist: np.ndarray,
               times_s: np.ndarray | None = None, speed_mps: float = 0.0,
               lane: int | None = None) -> list[np.ndarray]:
        """Pose sequences ``(len(dist), 3)`` ``dist`` metres along the lane under ``xy`` (within
        3 m, heading within 45 degrees), one per branch through the successors (straight on past
        the lanes' end); empty when no lane fits. With ``times_s`` (the times of ``dist``) the
        poses keep the actor's offset from the lane centre and its heading error, returning to
        the lane as highway-env's drivers do (:func:`lane_return`); without, on the centre."""
        if len(self.pts) == 0:
            return []
        k = self.nearest_lane(xy, heading) if lane is None else lane
        if k is None:
            return []
        foot, s0, lane_h = self._project(k, xy)
        q = s0 + np.asarray(dist, dtype=np.float64)
        rel = xy - foot
        offset = float(np.cos(lane_h) * rel[1] - np.sin(lane_h) * rel[0])  # + = left of it
        err = float(wrap_angle(heading - lane_h))
        if times_s is None:
            lateral, turn = np.zeros_like(q), np.zeros_like(q)
        else:
            lateral = lane_return(offset, speed_mps, np.asarray(times_s, dtype=np.float64))
            keep = lateral / offset if abs(offset) > 1e-2 else np.exp(-np.asarray(times_s)
                                                                        / TAU_LATERAL_S)
            turn = err * keep
        out = []
        for chain in self._chains(k, float(q.max())):
            pts = np.concatenate([self.lines[chain[0]]] + [self.lines[j][1:] for j in chain[1:]])
            ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            x, y = np.interp(q, ss, pts[:, 0]), np.interp(q, ss, pts[:, 1])
            j = np.clip(np.searchsorted(ss, q) - 1, 0, len(ss) - 2)
            h = np.arctan2(pts[j + 1, 1] - pts[j, 1], pts[j + 1, 0] - pts[j, 0])
            beyond = q > ss[-1]  # past the chain's end: straight on
            x = np.where(beyond, pts[-1, 0] + (q - ss[-1]) * np.cos(h), x)
            y = np.where(beyond, pts[-1, 1] + (q - ss[-1]) * np.sin(h), y)
            x, y = x - lateral * np.sin(h), y + lateral * np.cos(h)
            out.append(np.stack([x, y, h + turn], -1))
        return out


TAU_LATERAL_S = ControlledVehicle.TAU_LATERAL
"""highway-env's drivers' lateral time constant [s] (``ControlledVehicle.TAU_LATERAL``)."""


def lane_return(offset_m: float, speed_mps: float, times_s: np.ndarray) -> np.ndarray:
    """Offset [m] from its lane centre, at ``times_s``, of a highway-env driver that is now
    ``offset_m`` off it at ``speed_mps``: its lateral controller asks for a lateral speed of
    ``-offset / TAU_LATERAL``, at most ``speed sin(45 deg)`` (the heading command is clipped to
    45 degrees), so it returns at that cap while far off and exponentially once within
    ``cap * TAU_LATERAL`` (the 0.2 s heading loop neglected; constant speed)."""
    t = np.asarray(times_s, dtype=np.float64)
    e0, tau = abs(float(offset_m)), TAU_LATERAL_S
    cap = max(float(speed_mps), 0.0) * np.sin(np.pi / 4)
    if cap <= 0.0 or e0 == 0.0:
        return np.full_like(t, float(offset_m))
    knee = cap * tau
    t1 = max(e0 - knee, 0.0) / cap  # when it is within the knee
    e = np.where(t < t1, e0 - cap * t, min(e0, knee) * np.exp(-(t - t1) / tau))
    return np.sign(offset_m) * e


def _dense_centrelines(lines, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` metres along polylines, and the direction there [rad]."""
    pts, heads = [np.zeros((0, 2))], [np.zeros(0)]
    for line in lines:
        line = np.asarray(line, dtype=np.float64)
        if len(line) < 2:
            continue
        d = np.diff(line, axis=0)
        seg = np.linalg.norm(d, axis=1)
        for a, v, n in zip(line[:-1], d, np.maximum(np.ceil(seg / spacing), 1).astype(int),
                           strict=True):
            u = (np.arange(n) / n)[:, None]
            pts.append(a + u * v)
            heads.append(np.full(n, np.arctan2(v[1], v[0])))
    return np.concatenate(pts), np.concatenate(heads)


_RASTERS: dict[int, tuple[Any, MapRasters]] = {}


def map_rasters(world_map, cfg: OracleConfig) -> MapRasters:
    """The :class:`MapRasters` of a map (cached per map object and resolution)."""
    from pad_sim.envs.events import EventChecker

    key = id(world_map)
    hit = _RASTERS.get(key)
    if hit is None or hit[0] is not world_map or hit[1].res != cfg.resolution_m:
        if len(_RASTERS) > 4:
            _RASTERS.clear()
        hit = (world_map, MapRasters(world_map, EventChecker(world_map).drivable, cfg))
        _RASTERS[key] = hit
    return hit[1]


def braking_distance(speed_mps: float, decel_mps2: float, times_s: np.ndarray) -> np.ndarray:
    """Distance [m] travelled at ``times_s`` by a car braking at ``decel_mps2`` (> 0) from
    ``speed_mps`` until it stops."""
    t = np.minimum(np.asarray(times_s, dtype=np.float64), speed_mps / decel_mps2)
    return speed_mps * t - 0.5 * decel_mps2 * t * t


def crashed_distance(speed_mps: float, times_s: np.ndarray) -> np.ndarray:
    """Distance [m] travelled at ``times_s`` by a crashed highway-env vehicle from
    ``speed_mps``: it no longer steers and brakes with acceleration ``-speed``
    (``Vehicle.clip_actions``), so ``v(t) = v0 exp(-t)`` and ``d(t) = v0 (1 - exp(-t))``."""
    return speed_mps * (1.0 - np.exp(-np.asarray(times_s, dtype=np.float64)))


def _straight_on(box: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
    """``(len(dist_m), 5)``: ``box`` [x, y, heading, length, width] moved ``dist_m`` along its
    heading."""
    f = np.repeat(box[None], len(dist_m), axis=0)
    f[:, 0] += dist_m * np.cos(box[2])
    f[:, 1] += dist_m * np.sin(box[2])
    return f


def actor_boxes_at(info: dict[str, Any], times_s: np.ndarray, lanes: LaneGraph | None = None,
                   decel_mps2: dict[int, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Possible futures of the actors: boxes ``(F, len(times_s), 5)`` [x, y, heading, length,
    width] in the ego frame at planning time, and ``owner (F,)`` the actor (row of
    ``labels["actor_boxes"]``) each belongs to.

    The labelled future boxes where known (one future per actor, interpolated linearly between
    the plan times from the current box at t = 0); elsewhere constant speed along the actor's
    lane (``lanes``), one future per branch at a fork, straight on past the lanes' end, starting
    from its offset off the lane centre and heading error and returning to the lane
    (:func:`lane_return`); off the lanes or without ``lanes``, constant speed along its heading.
    An unknown future of an actor in ``decel_mps2`` (actor id -> deceleration > 0) is taken
    both at constant speed and braking at that deceleration until it stops
    (:func:`braking_distance`). An actor that has crashed into another (privileged
    ``info["actor_crashed"]``, ids) goes straight on along its heading as highway-env moves it
    (:func:`crashed_distance`): it neither follows nor returns to its lane.
    """
    labels = info["labels"]
    now = np.asarray(labels["actor_boxes"], dtype=np.float64).reshape(-1, 5)
    n = len(now)
    t = np.asarray(times_s, dtype=np.float64)
    speed = np.zeros(n)
    scene = info.get("scene")
    ids = np.asarray(labels.get("actor_ids", np.arange(n)))
    if scene is not None and n:
        row = {int(i): k for k, i in enumerate(np.asarray(scene.actor_ids))}
        for k, i in enumerate(ids):
            if int(i) in row:
                speed[k] = max(float(scene.actors[row[int(i)], State.SPEED]), 0.0)
    step = speed[:, None] * t[None, :]
    known = np.zeros((n, PLAN_STEPS), dtype=bool)
    fut = labels.get("actor_future_boxes")
    if fut is not None and n:
        fut = np.asarray(fut, dtype=np.float64)
        known = np.isfinite(fut).all(-1)
        valid = labels.get("actor_future_valid")
        if valid is not None:
            known &= np.asarray(valid, dtype=bool)
    knots_t = np.concatenate([[0.0], PLAN_TIMES_S])
    crashed = {int(i) for i in np.asarray(info.get("actor_crashed", ()), dtype=np.int64)}
    boxes, owner = [], []
    for a in range(n):
        if known[a].all():  # the log's future (partly unknown: it leaves or the log ends)
            k = np.concatenate([now[a:a + 1], fut[a]])
            k[:, 2] = np.unwrap(k[:, 2])
            futures = [np.stack([np.interp(t, knots_t, k[:, j]) for j in range(5)], -1)]
        elif int(ids[a]) in crashed:  # straight on, braking as a crashed vehicle does
            futures = [_straight_on(now[a], crashed_distance(speed[a], t))]
        else:
            futures = []
            dists = [step[a]]  # at constant speed, and braking on when it brakes hard
            brake = (decel_mps2 or {}).get(int(ids[a]))
            if brake is not None and brake > 0:
                dists.append(braking_distance(speed[a], brake, t))
            if lanes is not None and scene is not None and speed[a] > 0.1:
                w = ego_to_world(now[a, :2], scene.ego_xy, scene.ego_heading)
                h = now[a, 2] + scene.ego_heading
                own = lanes.nearest_lane(w, h)  # found once, for every future below
                chosen = [] if own is None else [own, *lanes.lane_changes(
                    w, h, float(step[a, -1]), own)]
                for dist in dists:
                    for lane in chosen:  # its lane, then each lane it may change into
                        for poses in lanes.follow(w, h, dist, t, speed[a], lane):
                            f = np.repeat(now[a:a + 1], len(t), axis=0)
                            f[:, :2] = world_to_ego(poses[:, :2], scene.ego_xy,
                                                    scene.ego_heading)
                            f[:, 2] = poses[:, 2] - scene.ego_heading
                            futures.append(f)
            if not futures:  # off the lanes: along its heading
                futures = [_straight_on(now[a], dist) for dist in dists]
        boxes.extend(futures)
        owner.extend([a] * len(futures))
    if not boxes:
        return np.zeros((0, len(t), 5)), np.zeros(0, dtype=np.intp)
    return np.stack(boxes), np.asarray(owner, dtype=np.intp)


def _overlaps(ego: np.ndarray, ego_r: float, actors: np.ndarray, act_r: np.ndarray
              ) -> np.ndarray:
    """Index triples ``(K, 3)`` ``(candidate, step, actor)`` where ego corners ``(N, S, 4, 2)``
    overlap an actor's ``(A, S, 4, 2)``: a broad phase on the centres (bounding radii ``ego_r``
    and ``act_r (A,)``; one k-d tree query over (x, y, step) with the steps far apart), then
    separating axes on the pairs it leaves."""
    if len(actors) == 0:
        return np.zeros((0, 3), dtype=np.intp)
    n, s = ego.shape[:2]
    a = actors.shape[0]
    far = 1.0e4  # metres between steps in the third coordinate: pairs only within a step
    step = far * np.arange(s, dtype=np.float64)
    ec = np.concatenate([ego.mean(2), np.broadcast_to(step[None, :, None], (n, s, 1))], -1)
    ac = np.concatenate([actors.mean(2), np.broadcast_to(step[None, :, None], (a, s, 1))], -1)
    reach = ego_r + float(np.max(act_r))
    pairs = cKDTree(ec.reshape(-1, 3)).sparse_distance_matrix(
        cKDTree(ac.reshape(-1, 3)), reach, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 3), dtype=np.intp)
    i, j = np.divmod(pairs["i"], s)
    k, _ = np.divmod(pairs["j"], s)
    keep = pairs["v"] <= ego_r + act_r[k]
    i, j, k = i[keep], j[keep], k[keep]
    near = np.stack([i, j, k], 1).astype(np.intp)
    return near[boxes_overlap(ego[i, j], actors[k, j])]


def _any_step(hits: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape, dtype=bool)
    out[hits[:, 0], hits[:, 1]] = True
    return out


def _ego_at_fault(hits: np.ndarray, poses: np.ndarray, speed: np.ndarray, actors: np.ndarray,
                  now: np.ndarray, ego_l: float, ego_w: float, stopped_mps: float
                  ) -> np.ndarray:
    """Which overlaps ``hits (K, 3)`` (candidate, step, future) would be the ego's fault, by
    :func:`pad_sim.envs.events.at_fault` (the events' rule: motion along the contact normal over
    the last step, never below ``stopped_mps``). Ego poses ``(N, S, 3)`` and speeds ``(N, S)`` at
    :data:`DENSE_TIMES_S`, actor futures ``(F, S, 5)`` and their boxes now ``(F, 5)``, all in the
    ego frame; the step before the first is the present (the ego at the origin)."""
    i, j, a = hits.T

    def rows(xyh: np.ndarray, length, width, v=0.0) -> np.ndarray:
        r = np.zeros((len(xyh), STATE_DIM))
        r[:, [State.X, State.Y, State.HEADING]] = xyh
        r[:, State.SPEED], r[:, State.LENGTH], r[:, State.WIDTH] = v, length, width
        return r

    first = j == 0
    ego_prev_xyh = np.where(first[:, None], 0.0, poses[i, np.maximum(j - 1, 0)])
    act_prev = np.where(first[:, None], now[a], actors[a, np.maximum(j - 1, 0)])
    act = actors[a, j]
    return at_fault(rows(poses[i, j], ego_l, ego_w, speed[i, j]),
                    rows(act[:, :3], act[:, 3], act[:, 4]),
                    rows(ego_prev_xyh, ego_l, ego_w), rows(act_prev[:, :3], act[:, 3], act[:, 4]),
                    stopped_mps=stopped_mps)


def score_candidates(cand, dense, info: dict[str, Any], cfg: OracleConfig,
                     decel_mps2: dict[int, float] | None = None
                     ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Costs ``(N,)`` of sampled candidates and each term ``(N,)``.

    Args:
        cand: :class:`~pad_sim.sampler.SampledTrajectories` at the plan times.
        dense: the same candidates at :data:`DENSE_TIMES_S`.
        info: a privileged PAD-v0 info (``labels``, ``scene``, ``map``).
        cfg: weights and margins.
        decel_mps2: actors braking hard (id -> deceleration), :func:`actor_boxes_at`.
    """
    scene = info.get("scene")
    ego_l = float(scene.ego[State.LENGTH]) if scene is not None else VEHICLE_LENGTH_M
    ego_w = float(scene.ego[State.WIDTH]) if scene is not None else 2.0
    poses = dense.poses  # (N, S, 3) ego frame
    n, s = poses.shape[:2]
    terms: dict[str, np.ndarray] = {}

    # --- actors ---
    world_map = info.get("map")
    rasters = map_rasters(world_map, cfg) if world_map is not None and scene is not None else None
    actors, owner = actor_boxes_at(info, DENSE_TIMES_S, rasters.lanes if rasters else None,
                                   decel_mps2)
    now = np.asarray(info["labels"]["actor_boxes"], dtype=np.float64).reshape(-1, 5)[owner]
    follower = (now[:, 0] < -0.5 * ego_l) & (np.abs(now[:, 1]) < 0.5 * (ego_w + now[:, 4]))
    actors, now = actors[~follower], now[~follower]  # (F, S, 5): every possible future
    ego_box = box_corners(poses[..., 0], poses[..., 1], poses[..., 2], ego_l, ego_w)  # (N, S, 4, 2)
    ego_r = 0.5 * np.hypot(ego_l, ego_w)
    act_box = box_corners(actors[..., 0], actors[..., 1], actors[..., 2], actors[..., 3],
                          actors[..., 4])
    act_r = 0.5 * np.hypot(now[:, 3], now[:, 4]) if len(now) else np.zeros(0)
    hits = _overlaps(ego_box, ego_r, act_box, act_r)
    if len(hits):  # only the ego's fault counts, by the events' own rule
        hits = hits[_ego_at_fault(hits, poses, dense.speed_mps, actors, now, ego_l, ego_w,
                                  cfg.fault_stopped_mps)]
    hit = _any_step(hits, (n, s))
    first = np.where(hit.any(1), hit.argmax(1), s)
    terms["collision"] = np.where(first < s, cfg.collision_cost * (1.0 - 0.5 * first / s), 0.0)
    grown = box_corners(actors[..., 0], actors[..., 1], actors[..., 2],
                        actors[..., 3] + 2 * cfg.lon_margin_m,
                        actors[..., 4] + 2 * cfg.lat_margin_m)
    reach = act_r + np.hypot(cfg.lon_margin_m, cfg.lat_margin_m)
    close = _any_step(_overlaps(ego_box, ego_r, grown, reach), (n, s))
    terms["proximity"] = cfg.proximity_cost * close.sum(1)

    # stopping from the plan's end: swept boxes, ego and actors braking at comfort_decel
    b = cfg.comfort_decel_mps2
    end, v_end = cand.poses[:, -1], cand.speed_mps[:, -1]
    reach = v_end * v_end / (2 * b)
    sweep = box_corners(end[:, 0] + 0.5 * reach * np.cos(end[:, 2]),
                        end[:, 1] + 0.5 * reach * np.sin(end[:, 2]), end[:, 2],
                        ego_l + reach, ego_w)[:, None]  # (N, 1, 4, 2)
    stop_hit = np.zeros(n, dtype=bool)
    if len(actors):
        last = actors[:, -1]
        speed = np.hypot(*(actors[:, -1, :2] - actors[:, -2, :2]).T) / (DENSE_TIMES_S[1]
                                                                          - DENSE_TIMES_S[0])
        a_reach = speed * speed / (2 * b)
        a_sweep = box_corners(last[:, 0] + 0.5 * a_reach * np.cos(last[:, 2]),
                              last[:, 1] + 0.5 * a_reach * np.sin(last[:, 2]), last[:, 2],
                              last[:, 3] + a_reach, last[:, 4])[:, None]
        stop_hit = _any_step(_overlaps(sweep, 0.5 * np.hypot(ego_l + reach.max(), ego_w), a_sweep,
                                       0.5 * np.hypot(last[:, 3] + a_reach, last[:, 4])),
                             (n, 1))[:, 0]
    terms["stopping"] = cfg.stopping_cost * stop_hit

    # --- map ---
    if rasters is not None:
        ego_xy, ego_h = scene.ego_xy, scene.ego_heading
        hl, hw = 0.5 * ego_l, 0.5 * ego_w
        # corners and side midpoints of the box at every step
        lx = np.array([hl, -hl, -hl, hl, 0.0, 0.0, hl, -hl])
        ly = np.array([hw, hw, -hw, -hw, hw, -hw, 0.0, 0.0])
        c, sn = np.cos(poses[..., 2:3]), np.sin(poses[..., 2:3])
        px = poses[..., 0:1] + c * lx - sn * ly
        py = poses[..., 1:2] + sn * lx + c * ly
        pts = ego_to_world(np.stack([px, py], -1), ego_xy, ego_h)  # (N, S, 8, 2)
        sdf = rasters.lookup(rasters.sdf, pts, -10.0)
        off = (sdf < cfg.offroad_margin_m).any(-1)  # (N, S)
        terms["off_road"] = cfg.offroad_cost * off.any(1)
        axis = np.linspace(-hl, hl, 5)
        ax = ego_to_world(np.stack([poses[..., 0:1] + c * axis, poses[..., 1:2] + sn * axis], -1),
                          ego_xy, ego_h)
        solid = (rasters.lookup(rasters.solid, ax, np.inf) < hw).any(-1)
        terms["solid_line"] = cfg.solid_line_cost * solid.any(1)
        centre_w = ego_to_world(poses[..., :2], ego_xy, ego_h)
        wrong = ~rasters.allowed_at(centre_w, poses[..., 2] + ego_h)
        # any wrong-way step costs the full weight, and each further one more (up to twice the
        # weight): where every candidate starts wrong-way, the one that leaves soonest wins
        terms["wrong_way"] = cfg.wrong_way_cost * (wrong.any(1) + wrong.mean(1))
        d_centre = rasters.lookup(rasters.centre, centre_w[:, _STRIDE - 1::_STRIDE], 2.0)
        terms["centerline"] = cfg.centerline_cost_per_m * np.minimum(d_centre, 2.0).sum(1)
        plan_w = centre_w[:, _STRIDE - 1::_STRIDE]
        progress, d_route = _route_progress(world_map.route, plan_w, ego_xy)
        if info.get("scenario") == "highway":  # every lane of a highway is on the route
            d_route = np.zeros_like(d_route)
        terms["off_route"] = cfg.off_route_cost_per_m * np.maximum(
            d_route - cfg.route_tolerance_m, 0.0).sum(1)
    else:
        progress = cand.poses[:, -1, 0]
        for name in ("off_road", "solid_line", "wrong_way", "centerline", "off_route"):
            terms[name] = np.zeros(n)

    # --- progress, speed, comfort ---
    target = float(info.get("target_speed_mps", cfg.target_speed_mps))
    cap = target * PLAN_TIMES_S[-1]
    terms["progress"] = -cfg.progress_reward_per_m * np.minimum(progress, cap)
    terms["overspeed"] = cfg.overspeed_cost * np.maximum(cand.speed_mps - target, 0.0).sum(1)
    a_now = float(info.get("ego_accel_mps2", 0.0))
    lat = cand.speed_mps**2 * np.abs(cand.curvature_1pm)
    terms["comfort"] = (cfg.accel_cost * (np.abs(cand.accel_mps2) + np.abs(cand.accel_mps2 - a_now))
                        + cfg.lat_accel_cost
                        * np.maximum(lat - cfg.comfort_lat_accel_mps2, 0.0).sum(1))
    total = np.sum(list(terms.values()), axis=0)
    return total, terms


def _route_progress(route: np.ndarray, points_xy: np.ndarray, ego_xy: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``(progress (N,), distance (N, T))`` [m] for plan points ``(N, T, 2)`` (world): the
    progress along the route's centre line from the ego's projection to each plan's last point's,
    and each point's distance from that centre line, both searched within -10 .. +150 m of the
    ego's projection. With no route: the straight distance to the last point, and 0."""
    route = np.asarray(route, dtype=np.float64)
    n, t = points_xy.shape[:2]
    if len(route) < 2:
        return np.linalg.norm(points_xy[:, -1] - ego_xy, axis=1), np.zeros((n, t))
    a, b = route[:-1], route[1:]
    ab = b - a
    seg = np.linalg.norm(ab, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(seg)])[:-1]
    den = np.maximum(seg * seg, 1e-12)

    def project(xy: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        aa, ab_, den_, s0_, seg_ = a[sel], ab[sel], den[sel], s0[sel], seg[sel]
        u = np.clip(np.einsum("nsd,sd->ns", xy[:, None] - aa[None], ab_) / den_, 0.0, 1.0)
        foot = aa[None] + u[..., None] * ab_[None]
        d2 = ((foot - xy[:, None]) ** 2).sum(-1)
        i = np.argmin(d2, axis=1)
        rows = np.arange(len(xy))
        return s0_[i] + u[rows, i] * seg_[i], np.sqrt(d2[rows, i])

    s_ego, _ = project(ego_xy[None], np.ones(len(seg), dtype=bool))
    window = (s0 + seg >= s_ego[0] - 10.0) & (s0 <= s_ego[0] + 150.0)
    s_pts, d_pts = project(points_xy.reshape(-1, 2), window)
    return s_pts.reshape(n, t)[:, -1] - s_ego[0], d_pts.reshape(n, t)


class PrivilegedCostAgent(Agent):
    """Samples trajectories and takes the argmin of :func:`score_candidates` (privileged).

    Its :class:`~pad_sim.agents.base.Plan` carries the candidates, their costs and the cost
    terms they sum. Between plans of an episode it keeps the actors' speeds, to see which
    of them brake hard (``OracleConfig.braking_mps2``); :meth:`reset` forgets them.
    """

    name = "privileged-cost"
    privileged = True

    def __init__(self, *, sampler: SamplerConfig | None = None, cost: OracleConfig | None = None,
                 seed: int = 0) -> None:
        self.cost_cfg = cost if cost is not None else OracleConfig()
        scfg = sampler if sampler is not None else SamplerConfig(
            num_samples=self.cost_cfg.num_samples)
        self.sampler = TrajectorySampler(scfg, seed)
        self.dense_sampler = TrajectorySampler(scfg, seed, times_s=DENSE_TIMES_S)
        self._speeds: tuple[float, dict[int, float]] | None = None

    def reset(self, info: dict[str, Any]) -> None:
        super().reset(info)
        self._speeds = None

    def braking_actors(self, info: dict[str, Any]) -> dict[int, float]:
        """Actor id -> deceleration [m/s^2] of the actors whose speed fell by more than
        ``braking_mps2`` per second since the previous plan (at most 1 s ago), from the scene's
        speeds; remembers this plan's speeds."""
        scene, now = info.get("scene"), info.get("time_s")
        if scene is None or now is None:
            return {}
        speeds = {int(i): float(v) for i, v in zip(np.asarray(scene.actor_ids),
                                                   scene.actors[:, State.SPEED], strict=True)}
        out: dict[int, float] = {}
        if self._speeds is not None and 0.0 < float(now) - self._speeds[0] <= 1.0:
            dt, before = float(now) - self._speeds[0], self._speeds[1]
            for i, v in speeds.items():
                if i in before and (before[i] - v) / dt > self.cost_cfg.braking_mps2:
                    out[i] = (before[i] - v) / dt
        self._speeds = (float(now), speeds)
        return out

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        if "labels" not in info:
            raise ValueError(
                "agent 'privileged-cost' needs info['labels'], which only a privileged env "
                "provides: create it with gym.make('PAD-v0', ..., privileged=True)")
        speed, curvature = ego_motion(info)
        scene = info.get("scene")
        length = float(scene.ego[State.LENGTH]) if scene is not None else VEHICLE_LENGTH_M
        cand = self.sampler.sample_detailed(speed, curvature, length_m=length)
        dense = self.dense_sampler.sample_detailed(speed, curvature, length_m=length)
        costs, terms = score_candidates(cand, dense, info, self.cost_cfg,
                                        self.braking_actors(info))
        best = int(np.argmin(costs))
        return Plan(trajectory=cand.poses[best].copy(), candidates=cand.poses,
                    candidate_costs=costs, cost_terms=terms)
