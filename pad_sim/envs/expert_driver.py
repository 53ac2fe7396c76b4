"""The PAD expert ("human driver"): IDM/MOBIL that yields at conflict points.

highway-env's :class:`~highway_env.vehicle.behavior.IDMVehicle` only looks at the vehicle ahead in
its own lane, so at intersections and roundabouts it drives into crossing and merging traffic
(about 1 episode in 4 ends in a collision). :class:`YieldingIDMVehicle` keeps MOBIL lane changes
and the IDM car-following law, and adds gap acceptance at conflict points:

1. **Paths.** The ego's path is its target lane followed along its route (``ds`` spaced points,
   world frame of highway-env). Every nearby vehicle is predicted along *its own* target lane and
   route (its lateral offset decaying to the lane centre), sampled every ``du`` metres.
2. **Occupancy.** A sample of another vehicle *occupies* the ego path when its box, seen across
   the ego path at the nearest path point, comes within ``lateral_margin_m`` of the ego's half
   width. The occupied samples give, per other vehicle, the interval of ego-path arc length
   ``[z_lo, z_hi]`` where the ego centre must not be while it is there (both vehicle lengths and
   ``longitudinal_margin_m`` included), and the arc length ``u_in``/``u_out`` the other vehicle
   travels before it enters/leaves.
3. **Who goes first.** Arrival times come from simple speed profiles: the other vehicle's
   earliest entry (it may accelerate at ``other_accel_mps2`` up to its target speed) and its
   exit at its current speed; the ego's earliest arrival (accelerating at ``COMFORT_ACC_MAX``)
   and latest clearing (at ``clear_accel_mps2``), both under the curve speed limits of its path,
   the latest one also behind its leaders (a car cannot clear a zone its leader blocks). The
   ego goes first only if it clears the zone ``gap_acceptance_s`` before the other can enter
   (a critical gap in the traffic-engineering sense); the other goes first if it has left
   ``clearance_s`` before the ego can arrive. Otherwise the ego yields: the start of the zone
   becomes a virtual stopped obstacle for IDM (jam gap ``stop_gap_m``) -- moved back to the
   entrance of the zone's lane (the junction's stop line) when the ego has not entered it --
   unless the ego cannot stop before it any more (``v^2 / 2 b`` with ``b = ACC_MAX``), in which
   case it is committed and clears the zone.
4. **Following.** A vehicle already on the ego path ahead and heading its way (a cut-in, a car
   on the exit lane) is an IDM leader at its bumper gap (jam gap ``DISTANCE_WANTED - LENGTH``)
   with its speed projected on the path; one crossing the path right now is a zone it is
   already in (step 3), so the ego waits only until it has left; a vehicle merging into
   the ego path ahead of the ego is followed as a "ghost" leader placed on the ego path at the
   same distance to the merge point. Vehicles on the ego path behind the ego are ignored.
5. **Curves.** The desired speed is capped so that lateral acceleration stays under
   ``max_lateral_accel_mps2`` on the path ahead, braking at ``curve_decel_mps2`` to reach it.

The expert never reverses (its speed is clipped at 0). Everything is deterministic (no random
numbers). IDM/MOBIL parameters are class constants of this
class, so highway-env envs that overwrite ``IDMVehicle``'s class attributes (intersection-v0
does) do not change the expert; tune the gap-acceptance rule through :class:`YieldingConfig`
passed to the constructor (never by mutating class attributes).

A road's ``RegulatedRoad`` priority stop (target speed set to 0 wherever the car is, even inside
the junction) is superseded by this rule: while ``is_yielding`` is set the ego keeps its own
cruise speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import LaneIndex, Road, Route
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from scipy.spatial import cKDTree

__all__ = ["YieldingConfig", "YieldingIDMVehicle", "Conflict"]


@dataclass(frozen=True)
class YieldingConfig:
    """Parameters of the gap-acceptance rule (units in the names)."""

    horizon_s: float = 8.0
    """How far ahead in time other vehicles are predicted."""
    gap_acceptance_s: float = 1.5
    """The ego must clear a conflict zone this long before another vehicle can enter it."""
    clearance_s: float = 0.5
    """Another vehicle must have left the zone this long before the ego can reach it."""
    lateral_margin_m: float = 0.6
    """Added to the half widths when testing whether a box occupies the ego path."""
    longitudinal_margin_m: float = 1.0
    """Added to both lengths along the ego path around an occupied conflict zone."""
    stop_gap_m: float = 1.5
    """IDM jam gap in front of a virtual stop line (start of a conflict zone)."""
    merge_angle_rad: float = 0.5
    """Below this heading difference at entry, a conflict is a merge (follow), else a crossing."""
    other_accel_mps2: float = 2.0
    """Acceleration assumed for another vehicle's earliest arrival."""
    clear_accel_mps2: float = 2.5
    """Acceleration assumed for the ego's latest clearing of a zone."""
    max_lateral_accel_mps2: float = 2.5
    """Curve speed cap: v <= sqrt(a_lat / |curvature|)."""
    curve_decel_mps2: float = 2.0
    """Deceleration used to reach the curve speed cap ahead."""
    lookahead_min_m: float = 40.0
    """Minimum length of the ego path ahead."""
    path_step_m: float = 1.0
    """Spacing of ego path samples."""
    other_step_m: float = 1.0
    """Spacing of other vehicles' path samples."""
    path_back_m: float = 10.0
    """Length of ego path kept behind the ego centre (to recognise followers)."""
    stop_line_snap_m: float = 20.0
    """A yield stops at the entrance of the zone's lane if it is at most this far before it."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"YieldingConfig.{f.name} must be finite and >= 0, got {value}")
        for name in ("horizon_s", "path_step_m", "other_step_m", "other_accel_mps2",
                     "clear_accel_mps2", "max_lateral_accel_mps2", "curve_decel_mps2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"YieldingConfig.{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Conflict:
    """What the rule decided about one other vehicle at the last ``act`` (for tests and views).

    ``kind``: "leader" (on the ego path ahead), "ghost" (merging ahead, followed), "yield"
    (virtual stop line at ``gap_m``), "pass" (ego goes first), "after" (other clears first),
    "committed" (ego cannot stop before the zone).
    """

    vehicle_id: int
    kind: str
    gap_m: float
    speed_mps: float


@dataclass(frozen=True)
class _Zone:
    """A conflict zone on the ego path (ego-centre arc ``[z_lo, z_hi]``) and its timing."""

    vehicle_id: int
    z_lo: float
    z_hi: float
    t_in: float  # earliest entry of the other vehicle [s]
    t_out: float  # its exit at its current speed [s] (inf for a merge: it stays)
    merge: bool
    ghost_gap: float  # bumper gap to the other placed on the ego path (merges) [m]
    ghost_speed: float
    speed: float


# ----------------------------------------------------------------------------- lane geometry


def _sample_lane(lane: AbstractLane, s: np.ndarray, lat: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 2) and headings (N,) [rad] of lane coordinates ``(s, lat)`` (N,) [m]."""
    if isinstance(lane, SineLane):
        lat_total = lat + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        pos = lane.start + s[:, None] * lane.direction + lat_total[:, None] * lane.direction_lateral
        head = lane.heading + np.arctan(
            lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase))
        return pos, head
    if isinstance(lane, StraightLane):
        pos = lane.start + s[:, None] * lane.direction + lat[:, None] * lane.direction_lateral
        return pos, np.full(s.shape, lane.heading, dtype=float)
    if isinstance(lane, CircularLane):
        phi = lane.direction * s / lane.radius + lane.start_phase
        rad = lane.radius - lat * lane.direction
        pos = lane.center + rad[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        return pos, phi + np.pi / 2 * lane.direction
    pos = np.array([lane.position(float(a), float(b)) for a, b in zip(s, lat, strict=True)])
    head = np.array([lane.heading_at(float(a)) for a in s])
    return pos.reshape(-1, 2), head


def _next_lane_index(road: Road, current: LaneIndex, route: Route | None,
                     lane: AbstractLane) -> LaneIndex | None:
    """Lane after ``current`` following ``route`` (deterministic; None at a dead end)."""
    network = road.network
    _from, _to, _id = current
    if _to not in network.graph or not network.graph[_to]:
        return None
    next_to = next_id = None
    if route:
        for k, entry in enumerate(route):
            if entry[:2] == (_from, _to):
                if k + 1 < len(route) and route[k + 1][0] == _to:
                    _, next_to, next_id = route[k + 1]
                break
        else:
            if route[0][0] == _to:
                _, next_to, next_id = route[0]
    end = lane.position(lane.length, 0.0)
    if next_to is None:
        best = None
        for candidate in network.graph[_to]:
            cid, dist = network.next_lane_given_next_road(_from, _to, _id, candidate, None, end)
            if best is None or dist < best[2]:
                best = (candidate, cid, dist)
        next_to, next_id = best[0], best[1]
    else:
        next_id, _ = network.next_lane_given_next_road(_from, _to, _id, next_to, next_id, end)
    return (_to, next_to, next_id)


def _path(road: Road, start: LaneIndex, position: np.ndarray, route: Route | None,
          u: np.ndarray, lat0: float, lat_decay_m: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample a vehicle's lane path at arc lengths ``u`` (N,) [m] from its current position.

    The path is lane ``start`` then the lanes that follow along ``route``; the lateral offset
    starts at ``lat0`` [m] and decays as ``exp(-u / lat_decay_m)``. Returns positions (N, 2) and
    headings (N,) in highway-env's world frame, and the arc lengths (K,) where each lane starts.
    """
    lane = road.network.get_lane(start)
    s0 = lane.local_coordinates(position)[0]
    lanes = [(start, lane, -s0)]  # (index, lane, path arc at lane start)
    u_max = float(u.max()) if u.size else 0.0
    while lanes[-1][2] + lanes[-1][1].length < u_max and len(lanes) < 12:
        index, ln, c = lanes[-1]
        nxt = _next_lane_index(road, index, route, ln)
        if nxt is None:
            break
        lanes.append((nxt, road.network.get_lane(nxt), c + ln.length))
    starts = np.array([c for _, _, c in lanes])
    which = np.clip(np.searchsorted(starts, u, side="right") - 1, 0, len(lanes) - 1)
    pos = np.empty((u.size, 2))
    head = np.empty(u.size)
    lat = lat0 * np.exp(-np.maximum(u, 0.0) / max(lat_decay_m, 1e-3))
    for i in np.unique(which):
        sel = which == i
        _, ln, c = lanes[i]
        p, h = _sample_lane(ln, u[sel] - c, lat[sel])
        pos[sel], head[sel] = p, h
    return pos, head, starts


def _time_to_cover(d: float, v0: float, accel: float, vmax: float) -> float:
    """Time [s] to travel ``d`` [m] from speed ``v0`` accelerating at ``accel`` up to ``vmax``."""
    if d <= 0:
        return 0.0
    v0 = max(v0, 0.0)
    vmax = max(vmax, v0)
    if vmax <= 1e-6:
        return math.inf
    if accel <= 0 or v0 >= vmax:
        return d / vmax if v0 >= vmax else (d / v0 if v0 > 1e-6 else math.inf)
    d_acc = (vmax * vmax - v0 * v0) / (2 * accel)
    if d <= d_acc:
        return (-v0 + math.sqrt(v0 * v0 + 2 * accel * d)) / accel
    return (vmax - v0) / accel + (d - d_acc) / vmax


def _distance_in(t: float, v0: float, accel: float, vmax: float) -> float:
    """Distance [m] travelled in ``t`` [s] from ``v0`` accelerating at ``accel`` up to ``vmax``."""
    v0 = max(v0, 0.0)
    vmax = max(vmax, v0)
    t_acc = (vmax - v0) / accel if accel > 0 else 0.0
    if t <= t_acc:
        return v0 * t + 0.5 * accel * t * t
    return v0 * t_acc + 0.5 * accel * t_acc * t_acc + vmax * (t - t_acc)


# ----------------------------------------------------------------------------- the driver


class YieldingIDMVehicle(IDMVehicle):
    """IDM/MOBIL driver with gap acceptance at conflict points (see the module docstring).

    Constructor: the arguments of :class:`IDMVehicle` plus ``config`` (:class:`YieldingConfig`).
    After each ``act`` the decisions are in ``last_conflicts`` (tuple of :class:`Conflict`) and
    the desired speed used in ``last_desired_speed`` [m/s].
    """

    # Own copies of the IDM/MOBIL constants (highway-env's defaults), so that envs which mutate
    # IDMVehicle's class attributes (intersection-v0: DISTANCE_WANTED, COMFORT_ACC_*) do not
    # change the expert.
    ACC_MAX = 6.0
    COMFORT_ACC_MAX = 3.0
    COMFORT_ACC_MIN = -5.0
    DISTANCE_WANTED = 5.0 + ControlledVehicle.LENGTH
    TIME_WANTED = 1.5
    DELTA = 4.0
    POLITENESS = 0.0
    LANE_CHANGE_MIN_ACC_GAIN = 0.2
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0
    LANE_CHANGE_DELAY = 1.0

    def __init__(
        self,
        road: Road,
        position,
        heading: float = 0,
        speed: float = 0,
        target_lane_index: LaneIndex = None,
        target_speed: float = None,
        route: Route = None,
        enable_lane_change: bool = True,
        timer: float = None,
        config: YieldingConfig | None = None,
    ):
        super().__init__(road, position, heading, speed, target_lane_index, target_speed, route,
                         enable_lane_change, timer)
        if config is not None and not isinstance(config, YieldingConfig):
            raise ValueError(f"config must be a YieldingConfig, got {type(config).__name__}")
        self.yield_config = config or YieldingConfig()
        self.cruise_speed = float(self.target_speed)
        self.last_conflicts: tuple[Conflict, ...] = ()
        self.last_desired_speed = float(self.target_speed)
        self._lane_starts = np.zeros(1)
        self._t_early = self._t_late = np.zeros(1)

    @classmethod
    def create_from(cls, vehicle: ControlledVehicle, config: YieldingConfig | None = None
                    ) -> YieldingIDMVehicle:
        """Same dynamical state, target lane, target speed and (copied) route as ``vehicle``."""
        route = getattr(vehicle, "route", None)
        return cls(
            vehicle.road,
            vehicle.position,
            heading=vehicle.heading,
            speed=vehicle.speed,
            target_lane_index=getattr(vehicle, "target_lane_index", None),
            target_speed=getattr(vehicle, "target_speed", None),
            route=[tuple(r) for r in route] if route else None,
            timer=getattr(vehicle, "timer", None),
            config=config,
        )

    def randomize_behavior(self) -> None:
        """The expert is deterministic: no randomisation."""

    # -- control --------------------------------------------------------------------------

    def act(self, action: dict | str = None) -> None:
        """MOBIL steering as in IDMVehicle; acceleration from IDM plus the yielding rule."""
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = float(np.clip(self.steering_control(self.target_lane_index),
                                 -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))
        acceleration = float(np.clip(self.yielding_acceleration(), -self.ACC_MAX, self.ACC_MAX))
        Vehicle.act(self, {"steering": steering, "acceleration": acceleration})

    def step(self, dt: float) -> None:
        """IDMVehicle.step, but the expert never reverses: speed is clipped at 0."""
        super().step(dt)
        if self.speed < 0:
            self.speed = 0.0

    def _desired_speed(self) -> float:
        """Cruise speed [m/s]: target speed, or the remembered one while a road 'yields' us."""
        if not getattr(self, "is_yielding", False):
            self.cruise_speed = float(self.target_speed)
        speed = self.cruise_speed
        if self.lane is not None and self.lane.speed_limit is not None:
            speed = min(speed, float(self.lane.speed_limit))
        return max(speed, 0.0)

    def _idm(self, v0: float, gap: float | None = None, lead_speed: float = 0.0,
             jam_gap: float | None = None) -> float:
        """IDM acceleration [m/s^2] for desired speed ``v0`` and a leader at bumper ``gap``."""
        v = max(self.speed, 0.0)
        acc = self.COMFORT_ACC_MAX * (1 - (v / utils.not_zero(v0)) ** self.DELTA) if v0 > 0 \
            else -self.ACC_MAX
        if gap is not None:
            s0 = self.DISTANCE_WANTED - self.LENGTH if jam_gap is None else jam_gap
            ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
            s_star = s0 + v * self.TIME_WANTED + v * (v - lead_speed) / (2 * math.sqrt(ab))
            s_star = max(s_star, s0)
            acc -= self.COMFORT_ACC_MAX * (s_star / max(gap, 0.05)) ** 2
        return acc

    def ego_path(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ego path ahead: arc lengths (M,) [m] from the ego centre, positions (M, 2), headings."""
        cfg = self.yield_config
        length = max(cfg.lookahead_min_m, max(self.speed, self._desired_speed()) * cfg.horizon_s
                     + 20.0)
        sigma = np.arange(-cfg.path_back_m, length + 1e-9, cfg.path_step_m)
        pos, head, starts = _path(self.road, self.target_lane_index, self.position, self.route,
                                  sigma, 0.0, 1.0)
        self._lane_starts = starts
        return sigma, pos, head

    def _speed_limits(self, sigma: np.ndarray, head: np.ndarray, cruise: float) -> np.ndarray:
        """Speed limit (M,) [m/s] along the path: cruise speed and lateral acceleration cap."""
        cfg = self.yield_config
        kappa = np.abs(np.gradient(np.unwrap(head), sigma))
        v_curve = np.sqrt(cfg.max_lateral_accel_mps2 / np.maximum(kappa, 1e-6))
        return np.minimum(v_curve, cruise)

    def _curve_speed(self, sigma: np.ndarray, v_lim: np.ndarray) -> float:
        """Highest speed [m/s] now from which every limit ahead is reached at ``curve_decel``."""
        ahead = sigma >= 0
        if not ahead.any():
            return math.inf
        reach = np.sqrt(v_lim[ahead] ** 2
                        + 2 * self.yield_config.curve_decel_mps2 * sigma[ahead])
        return float(reach.min())

    def _arrival_times(self, sigma: np.ndarray, v_lim: np.ndarray, accel: float) -> np.ndarray:
        """Time (M,) [s] for the ego centre to reach each path sample (0 behind the ego).

        Speed profile: from the current speed, accelerate at ``accel`` but stay under
        ``v_lim``, braking at ``curve_decel_mps2`` ahead of lower limits.
        """
        decel = self.yield_config.curve_decel_mps2
        times = np.zeros(sigma.size)
        k0 = int(np.searchsorted(sigma, 0.0))
        if k0 >= sigma.size:
            return times
        ds_m = np.diff(sigma[k0:])
        # the two sweeps on Python floats (the same operations as on numpy scalars, bit for
        # bit, at half the cost of indexing arrays element by element)
        ds = ds_m.tolist()
        v = np.minimum(v_lim[k0:].astype(float), np.inf).tolist()
        v[0] = max(self.speed, 0.0)
        for k in range(len(ds)):  # forward: acceleration bound
            v[k + 1] = min(v[k + 1], math.sqrt(v[k] ** 2 + 2 * accel * ds[k]))
        for k in range(len(ds) - 1, 0, -1):  # backward: braking bound (not the current speed)
            v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2 * decel * ds[k]))
        speeds = np.array(v, dtype=np.float64)
        mean_v = np.maximum(0.5 * (speeds[:-1] + speeds[1:]), 1e-3)
        times[k0 + 1:] = np.cumsum(ds_m / mean_v)
        times[:k0] = 0.0
        return times

    def yielding_acceleration(self) -> float:
        """Longitudinal command [m/s^2]: min of lane IDM, path leaders, ghosts and stop lines."""
        cfg = self.yield_config
        sigma, path_xy, path_head = self.ego_path()
        cruise = self._desired_speed()
        v_lim = self._speed_limits(sigma, path_head, cruise)
        v_des = min(cruise, self._curve_speed(sigma, v_lim))
        self.last_desired_speed = v_des
        self._t_early = self._arrival_times(sigma, v_lim, self.COMFORT_ACC_MAX)
        self._t_late = self._arrival_times(sigma, v_lim, cfg.clear_accel_mps2)
        accelerations = [self._idm(v_des)]
        half_len = self.LENGTH / 2
        lane_leaders = []

        # Lane neighbours exactly as IDMVehicle does (current and target lane).
        lanes = [self.lane_index]
        if self.target_lane_index != self.lane_index:
            lanes.append(self.target_lane_index)
        for lane_index in lanes:
            front, _ = self.road.neighbour_vehicles(self, lane_index)
            if front is not None:
                lane = self.road.network.get_lane(lane_index)
                gap = self.lane_distance_to(front, lane) - half_len - front.LENGTH / 2
                lead_v = float(np.dot(front.velocity, self.direction))
                accelerations.append(self._idm(v_des, gap, lead_v))
                lane_leaders.append((gap, max(lead_v, 0.0)))

        tree = cKDTree(path_xy)
        conflicts: list[Conflict] = []
        zones: list[_Zone] = []
        leaders = list(lane_leaders)
        reach = sigma[-1] + 10.0
        for other in self.road.vehicles + self.road.objects:
            if other is self or not getattr(other, "collidable", True):
                continue
            v_o = max(float(getattr(other, "speed", 0.0)), 0.0)
            v_fast = max(v_o, float(getattr(other, "target_speed", v_o) or 0.0))
            travel = _distance_in(cfg.horizon_s, v_o, cfg.other_accel_mps2, v_fast)
            if np.linalg.norm(other.position - self.position) > reach + travel + 10.0:
                continue
            found = self._assess(other, tree, sigma, path_head, v_o, v_fast, travel)
            if isinstance(found, Conflict):
                conflicts.append(found)
                leaders.append((found.gap_m, found.speed_mps))
            elif isinstance(found, _Zone):
                zones.append(found)
        # The ego cannot clear a zone before its leaders let it: bound its late arrival times.
        t_late = self._t_late.copy()
        jam = self.DISTANCE_WANTED - self.LENGTH
        for gap, lead_v in leaders:
            free = gap - jam  # ego-centre travel before the jam gap is reached [m]
            beyond = sigma > free
            if lead_v > 0.1:
                t_late[beyond] = np.maximum(t_late[beyond], (sigma[beyond] - free) / lead_v)
            else:
                t_late[beyond] = math.inf
        for zone in zones:
            conflicts.append(self._decide(zone, sigma, t_late))
        for c in conflicts:
            if c.kind in ("leader", "ghost"):
                accelerations.append(self._idm(v_des, c.gap_m, c.speed_mps))
            elif c.kind == "yield":
                accelerations.append(self._idm(v_des, c.gap_m, 0.0, cfg.stop_gap_m))
        self.last_conflicts = tuple(conflicts)
        return min(accelerations)

    def _assess(self, other, tree: cKDTree, sigma: np.ndarray, path_head: np.ndarray,
                v_o: float, v_fast: float, travel: float) -> Conflict | _Zone | None:
        """Where one other vehicle (or static object) meets the ego path.

        Returns a "leader" :class:`Conflict` when it is on the path ahead now, a :class:`_Zone`
        when it will enter the path ahead, None when it does not matter (never on the path,
        or behind the ego).
        """
        cfg = self.yield_config
        vid = id(other)
        # Other's predicted centre samples along its own path; sample 0 is where it is now.
        if isinstance(other, Vehicle) and other.lane_index is not None and v_fast > 0.1:
            start = getattr(other, "target_lane_index", None) or other.lane_index
            lane = self.road.network.get_lane(start)
            lat0 = lane.local_coordinates(other.position)[1]
            u = np.arange(0.0, travel + cfg.other_step_m, cfg.other_step_m)
            q, hq, _ = _path(self.road, start, other.position, getattr(other, "route", None), u,
                          lat0, max(v_fast, 1.0) * 1.0)
            q[0], hq[0] = other.position, other.heading
        else:
            u = np.zeros(1)
            q, hq = other.position[None, :].astype(float), np.array([float(other.heading)])
        dist, k = tree.query(q)
        dtheta = utils.wrap_to_pi(hq - path_head[k])
        sin_t, cos_t = np.abs(np.sin(dtheta)), np.abs(np.cos(dtheta))
        e_lat = other.LENGTH / 2 * sin_t + other.WIDTH / 2 * cos_t
        e_lon = other.LENGTH / 2 * cos_t + other.WIDTH / 2 * sin_t
        inside = (k > 0) & (k < sigma.size - 1)
        occupied = inside & (dist < self.WIDTH / 2 + e_lat + cfg.lateral_margin_m)
        if not occupied.any():
            return None
        s_hit = sigma[k]
        half_len = self.LENGTH / 2
        if occupied[0]:  # on the ego path now: follower behind, leader (aligned) ahead
            if s_hit[0] <= 0:
                return None
            if abs(dtheta[0]) < cfg.merge_angle_rad:
                gap = s_hit[0] - e_lon[0] - half_len
                lead_v = v_o * float(np.cos(dtheta[0]))
                return Conflict(vid, "leader", float(gap), lead_v)
            # crossing the path right now: a zone it is already in (t_in = 0)
        # First run of occupied samples: the conflict zone.
        i_in = int(np.argmax(occupied))
        run_end = i_in
        while run_end + 1 < occupied.size and occupied[run_end + 1]:
            run_end += 1
        merge = bool(abs(dtheta[run_end]) < cfg.merge_angle_rad) and run_end == occupied.size - 1
        lon_margin = cfg.longitudinal_margin_m + half_len
        if merge:
            z_lo = s_hit[i_in] - e_lon[i_in] - lon_margin
            z_hi = s_hit[i_in] + e_lon[i_in] + lon_margin
        else:
            run = slice(i_in, run_end + 1)
            z_lo = float(np.min(s_hit[run] - e_lon[run])) - lon_margin
            z_hi = float(np.max(s_hit[run] + e_lon[run])) + lon_margin
        if z_hi <= 0 or s_hit[i_in] < 0:  # zone behind the ego, or it enters behind the ego
            return None
        t_in = _time_to_cover(u[i_in], v_o, cfg.other_accel_mps2, v_fast)
        t_out = math.inf if merge else (u[run_end] / v_o if v_o > 0.1 else math.inf)
        ghost_gap = s_hit[i_in] - u[i_in] - half_len - other.LENGTH / 2
        return _Zone(vid, float(z_lo), float(z_hi), t_in, t_out, merge, float(ghost_gap),
                     v_o * float(np.cos(dtheta[i_in])), v_o)

    def _decide(self, zone: _Zone, sigma: np.ndarray, t_late: np.ndarray) -> Conflict:
        """Gap acceptance for one conflict zone (see the module docstring)."""
        cfg = self.yield_config
        v = max(self.speed, 0.0)
        ego_in = float(np.interp(zone.z_lo, sigma, self._t_early))
        ego_out = float(np.interp(zone.z_hi, sigma, t_late, right=math.inf))
        vid, v_o = zone.vehicle_id, zone.speed
        if ego_out + cfg.gap_acceptance_s <= zone.t_in:
            return Conflict(vid, "pass", zone.z_lo, v_o)
        if zone.merge:
            if zone.ghost_gap > 0:
                return Conflict(vid, "ghost", zone.ghost_gap, zone.ghost_speed)
        elif zone.t_out + cfg.clearance_s <= ego_in:
            return Conflict(vid, "after", zone.z_lo, v_o)
        stop = self._stop_line(zone.z_lo)
        if stop <= 0 or stop < v * v / (2 * self.ACC_MAX):
            return Conflict(vid, "committed", float(stop), v_o)
        return Conflict(vid, "yield", float(stop), v_o)

    def _stop_line(self, z_lo: float) -> float:
        """Where to stop [m of ego-centre travel] for a zone starting at ``z_lo``.

        Stop at the entrance of the lane that holds the zone (a junction's stop line) when the
        ego has not entered that lane yet and the entrance is at most ``stop_line_snap_m``
        before the zone: a car stopped just inside a junction lane is invisible to highway-env's
        IDM followers (they only look along their own lane) and blocks crossing traffic.
        """
        half_len = self.LENGTH / 2
        front = z_lo + half_len
        starts = self._lane_starts
        ahead = starts[(starts > half_len) & (starts <= front + 1e-6)
                       & (starts >= front - self.yield_config.stop_line_snap_m)]
        if ahead.size:
            return float(ahead.max() - half_len)
        return z_lo
