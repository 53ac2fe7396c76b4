"""Benchmark metrics: registries of pure functions over recorded data, computed after the rollout.

Two registries:

- :data:`OPEN_LOOP_METRICS`: ``fn(frame: OpenLoopFrame) -> float`` for one planning frame of an
  expert log (the agent's plan against what the logged vehicles did in the next 3 s).
- :data:`CLOSED_LOOP_METRICS`: ``fn(log: EpisodeLog, extras: EpisodeExtras) -> float`` for one
  closed-loop episode (the agent drove; the log is what happened).

Every function's docstring is its definition; the report prints them verbatim
(:func:`metric_definitions`). Frames and units follow :mod:`pad_sim.conventions`: world frame
ISO (x forward, y left, heading CCW), plans ``(T, 3)`` in the ego frame at planning time at
``PLAN_TIMES_S`` (0.5 s .. 3 s), metres, seconds.

Aggregation over episodes (rates and means with bootstrap 95% confidence intervals) is
:func:`bootstrap_ci`; the composite score is :func:`closed_loop_score`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS, PLAN_TIMES_S, State, wrap_angle
from pad_sim.episode_log import EpisodeLog
from pad_sim.geometry import box_corners, boxes_overlap, ego_to_world, world_to_ego
from pad_sim.map_checks import MapChecks, box_violations

TTC_CAP_S = 10.0
"""Time-to-collision values are capped here [s] (no vehicle on a closing course = the cap)."""
TTC_THRESHOLD_S = 0.95
"""An episode keeps a safe time-to-collision if its min TTC stays >= this [s] (nuPlan's value)."""
PROGRESS_THRESHOLD = 0.2
"""An episode 'makes progress' if its progress ratio is >= this (nuPlan's value)."""
COMFORT_LIMITS = {
    "max_abs_lon_accel_mps2": 4.05,  # nuPlan: longitudinal accel in [-4.05, 2.40] m/s^2
    "max_lon_accel_mps2": 2.40,
    "max_abs_lon_jerk_mps3": 4.13,
    "max_abs_lat_accel_mps2": 4.89,
    "max_abs_yaw_rate_rps": 0.95,
}
"""Comfort thresholds (nuPlan's ego_is_comfortable values)."""


# ------------------------------------------------------------------------------------------
# Open loop
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OpenLoopFrame:
    """One planning frame of an expert log, everything in the ego frame at planning time
    except the map geometry (world frame; use ``ego_pose`` to convert).

    ``plan`` (T, 3) the agent's plan; ``expert`` (T, 3) the logged ego poses at PLAN_TIMES_S;
    ``ego_size`` (2,) [length, width] m; ``actor_boxes`` (N, T, 5) [x, y, heading, length, width]
    of the logged other vehicles at the same times, ``actor_valid`` (N, T) bool;
    ``ego_pose`` (3,) world pose at planning time; ``geometry`` the log's cached
    :class:`MapIndex` (or None: lane violation is then NaN).
    """

    plan: np.ndarray
    expert: np.ndarray
    ego_size: np.ndarray
    actor_boxes: np.ndarray
    actor_valid: np.ndarray
    ego_pose: np.ndarray
    geometry: MapIndex | None = None


@dataclass(frozen=True)
class MapIndex:
    """A log's map prepared for box checks, built once per log, world frame
    (:class:`pad_sim.map_checks.MapChecks` of its lane polygons and solid lines)."""

    checks: MapChecks

    @classmethod
    def build(cls, log: EpisodeLog) -> MapIndex:
        return cls(checks=MapChecks.build(log.map.lane_polygons, log.map.solid_lines))


def steps_per_waypoint(log: EpisodeLog) -> int:
    """Simulation steps between plan waypoints: PLAN_DT_S / sim_dt_s (5 at 10 Hz)."""
    k = PLAN_DT_S / log.sim_dt_s
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ValueError(f"PLAN_DT_S={PLAN_DT_S} is not a multiple of sim_dt_s={log.sim_dt_s}")
    return int(round(k))


def open_loop_steps(log: EpisodeLog) -> np.ndarray:
    """Planning frames scored in open loop: the log's ``plan_steps`` whose full 3 s future is in
    the log (step + T * steps_per_waypoint <= S - 1). Shape (F,), int64."""
    k = steps_per_waypoint(log)
    steps = np.asarray(log.plan_steps, dtype=np.int64)
    return steps[steps + PLAN_STEPS * k <= log.num_steps - 1]


def open_loop_frame(
    log: EpisodeLog, step: int, plan: np.ndarray, geometry: MapIndex | None = None
) -> OpenLoopFrame:
    """Build the :class:`OpenLoopFrame` of ``plan`` (T, 3, ego frame) made at sim step ``step``."""
    k = steps_per_waypoint(log)
    future = step + k * np.arange(1, PLAN_STEPS + 1)  # (T,) sim steps of the waypoints
    if future[-1] > log.num_steps - 1:
        raise ValueError(f"step {step}: the log has no full 3 s future (S={log.num_steps})")
    ego = log.states[step, 0]
    pose_xy, pose_h = ego[[State.X, State.Y]], float(ego[State.HEADING])
    fut_ego = log.states[future, 0]  # (T, 7)
    expert = np.concatenate(
        [world_to_ego(fut_ego[:, :2], pose_xy, pose_h),
         wrap_angle(fut_ego[:, State.HEADING] - pose_h)[:, None]], -1
    )
    others = log.states[future, 1:]  # (T, N, 7)
    valid = log.valid[future, 1:].T  # (N, T)
    xy = world_to_ego(others[..., :2], pose_xy, pose_h)  # (T, N, 2)
    boxes = np.concatenate(
        [xy, wrap_angle(others[..., State.HEADING] - pose_h)[..., None],
         others[..., [State.LENGTH, State.WIDTH]]], -1
    ).transpose(1, 0, 2)  # (N, T, 5)
    return OpenLoopFrame(
        plan=np.asarray(plan, dtype=np.float64), expert=expert,
        ego_size=ego[[State.LENGTH, State.WIDTH]].astype(np.float64),
        actor_boxes=boxes, actor_valid=valid & np.isfinite(boxes).all(-1),
        ego_pose=np.array([pose_xy[0], pose_xy[1], pose_h]), geometry=geometry,
    )


def _l2_at(t_s: float) -> Callable[[OpenLoopFrame], float]:
    i = int(np.flatnonzero(np.isclose(PLAN_TIMES_S, t_s))[0])

    def l2(frame: OpenLoopFrame) -> float:
        d = frame.plan[i, :2] - frame.expert[i, :2]
        return float(np.hypot(d[0], d[1]))

    l2.__doc__ = (
        f"L2 at {t_s:g} s [m]: Euclidean distance between the planned ego position and the "
        f"logged expert position at t = {t_s:g} s after the planning instant (the value AT t, "
        "not the mean up to t, as in the SA-NMP paper's Table I)."
    )
    return l2


def _plan_boxes(frame: OpenLoopFrame) -> np.ndarray:
    """Planned ego box corners (T, 4, 2), ego frame."""
    p = frame.plan
    return box_corners(p[:, 0], p[:, 1], p[:, 2], frame.ego_size[0], frame.ego_size[1])


def collision_waypoints(frame: OpenLoopFrame) -> np.ndarray:
    """(T,) bool: the planned ego box at waypoint t overlaps a logged actor box at time t."""
    if frame.actor_boxes.shape[0] == 0:
        return np.zeros(len(frame.plan), dtype=bool)
    ego = _plan_boxes(frame)  # (T, 4, 2)
    b = np.nan_to_num(frame.actor_boxes)
    actors = box_corners(b[..., 0], b[..., 1], b[..., 2], b[..., 3], b[..., 4])  # (N, T, 4, 2)
    return (boxes_overlap(ego[None], actors) & frame.actor_valid).any(0)


def open_collision(frame: OpenLoopFrame) -> float:
    """Collision over 3 s (0/1): the planned ego box (logged ego length and width, at the
    planned pose and heading) at waypoint t overlaps any logged actor's box at the same time t,
    for any t in 0.5 .. 3 s (separating-axis test, touching counts)."""
    return float(collision_waypoints(frame).any())


def lane_violation_waypoints(frame: OpenLoopFrame) -> np.ndarray:
    """(T,) bool: the planned ego box at waypoint t is off the drivable area or touches a solid
    line (needs ``frame.geometry``)."""
    if frame.geometry is None:
        raise ValueError("lane violation needs the log's map geometry (MapIndex)")
    return box_lane_violation(_plan_boxes_world(frame), frame.geometry)


def open_lane_violation(frame: OpenLoopFrame) -> float:
    """Lane violation over 3 s (0/1): at any waypoint t in 0.5 .. 3 s, the planned ego box has
    a corner outside the drivable area (union of the log's lane polygons) or its outline
    crosses or touches a solid lane line. NaN when the log has no map geometry."""
    if frame.geometry is None:
        return math.nan
    return float(lane_violation_waypoints(frame).any())


def _plan_boxes_world(frame: OpenLoopFrame) -> np.ndarray:
    x, y, h = frame.ego_pose
    return ego_to_world(_plan_boxes(frame), np.array([x, y]), float(h))  # (T, 4, 2)


def box_lane_violation(corners_world: np.ndarray, geometry: MapIndex) -> np.ndarray:
    """Per box (..., 4, 2) world frame: a lane violation as defined by
    :func:`pad_sim.map_checks.box_violations` (a corner off the drivable area, or the box
    meeting a solid line). Returns bool (...,)."""
    off, solid = box_violations(corners_world, geometry.checks)
    return off | solid


OPEN_LOOP_METRICS: dict[str, Callable[[OpenLoopFrame], float]] = {
    "l2_1s": _l2_at(1.0),
    "l2_2s": _l2_at(2.0),
    "l2_3s": _l2_at(3.0),
    "collision": open_collision,
    "lane_violation": open_lane_violation,
}
"""Open-loop metrics per planning frame. Per log, the record holds each metric's mean over the
log's scored frames and ``frames`` (their count); rates over logs are frame-weighted."""


def open_loop_log_metrics(frames: list[OpenLoopFrame]) -> dict[str, float]:
    """Mean of every open-loop metric over the frames of one log, plus ``frames`` (count)."""
    out: dict[str, float] = {"frames": float(len(frames))}
    for name, fn in OPEN_LOOP_METRICS.items():
        vals = np.array([fn(f) for f in frames], dtype=np.float64)
        out[name] = float(np.nanmean(vals)) if len(vals) and np.isfinite(vals).any() else math.nan
    return out


# ------------------------------------------------------------------------------------------
# Closed loop
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeExtras:
    """What a closed-loop metric needs beyond the log: the agent's measured planning latencies
    [s] (one per plan, recorded by the runner) and the expert's route progress [m] on the same
    scenario and seed (NaN if unknown)."""

    latencies_s: tuple[float, ...] = ()
    reference_progress_m: float = math.nan
    meta: dict[str, Any] = field(default_factory=dict)
    reference_log: EpisodeLog | None = None
    """The expert log of the same scenario and seed (the traffic divergence metrics compare
    the other vehicles' paths with it); None: those metrics are NaN."""


def _any_event(name: str, doc: str) -> Callable[[EpisodeLog, EpisodeExtras], float]:
    def fn(log: EpisodeLog, extras: EpisodeExtras) -> float:
        return float((np.nan_to_num(log.event(name)) > 0).any())

    fn.__doc__ = doc
    fn.__name__ = name
    return fn


def progress_m(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Progress [m]: route arc length reached at the end minus at the start (event
    route_progress_m; its maximum over the episode, so it never decreases)."""
    p = log.event("route_progress_m")
    p = p[np.isfinite(p)]
    return float(p.max() - p[0]) if len(p) else 0.0


def route_completion(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Route completion in [0, 1]: the maximum route progress reached divided by the length of
    the ego's route polyline (map.route); NaN if the log has no route."""
    r = np.asarray(log.map.route, dtype=np.float64)
    length = float(np.hypot(*np.diff(r, axis=0).T).sum()) if len(r) >= 2 else 0.0
    p = log.event("route_progress_m")
    p = p[np.isfinite(p)]
    if length <= 0 or not len(p):
        return math.nan
    return float(np.clip(p.max() / length, 0.0, 1.0))


def progress_ratio(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Progress ratio in [0, 1]: progress divided by the expert's progress on the same
    scenario and seed (its recorded log), capped at 1 (nuPlan's ego progress along the expert
    route). Without an expert reference it falls back to route completion; an expert progress
    under 1 m counts as ratio 1."""
    ref = extras.reference_progress_m
    if not math.isfinite(ref):
        return route_completion(log, extras)
    if ref < 1.0:
        return 1.0
    return float(np.clip(progress_m(log, extras) / ref, 0.0, 1.0))


def time_to_collision(log: EpisodeLog) -> np.ndarray:
    """Per-step TTC [s] (S,), capped at TTC_CAP_S: for every other vehicle ahead of the ego
    (centre ahead in the ego frame) whose box overlaps the ego's lateral extent, the bumper gap
    divided by the closing speed along the ego heading (constant velocities); 0 if the boxes
    already overlap longitudinally and laterally."""
    s = log.states
    ego = s[:, 0]  # (S, 7)
    rel = world_to_ego_batched(s[:, 1:, :2], ego[:, :2], ego[:, State.HEADING])  # (S, N, 2)
    dh = s[:, 1:, State.HEADING] - ego[:, None, State.HEADING]
    lat_ok = np.abs(rel[..., 1]) < (ego[:, None, State.WIDTH] + s[:, 1:, State.WIDTH]) / 2
    half_len = (ego[:, None, State.LENGTH] + s[:, 1:, State.LENGTH]) / 2
    gap = rel[..., 0] - half_len  # bumper gap to a vehicle ahead [m]
    closing = ego[:, None, State.SPEED] - s[:, 1:, State.SPEED] * np.cos(dh)
    touching = np.abs(rel[..., 0]) <= half_len
    valid = log.valid[:, 1:] & np.isfinite(rel).all(-1) & lat_ok & ((rel[..., 0] > 0) | touching)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(touching, 0.0, np.where(closing > 0, gap / closing, np.inf))
    ttc = np.where(valid, ttc, np.inf)
    out = ttc.min(-1) if ttc.shape[1] else np.full(len(s), np.inf)
    return np.minimum(out, TTC_CAP_S)


def world_to_ego_batched(xy: np.ndarray, ego_xy: np.ndarray, ego_heading: np.ndarray) -> np.ndarray:
    """Points (S, N, 2) world -> the ego frame of each step, ego_xy (S, 2), heading (S,)."""
    d = xy - ego_xy[:, None, :]
    c, s = np.cos(ego_heading)[:, None], np.sin(ego_heading)[:, None]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def min_ttc_s(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Minimum time-to-collision over the episode [s], capped at 10 s (see time_to_collision:
    vehicles ahead within the ego's lateral extent, gap / closing speed)."""
    return float(time_to_collision(log).min()) if log.num_steps else TTC_CAP_S


def ego_kinematics(log: EpisodeLog) -> dict[str, np.ndarray]:
    """Smoothed ego signals (S,): speed [m/s], lon accel [m/s^2], lon jerk [m/s^3], yaw rate
    [rad/s], lat accel = speed * yaw rate [m/s^2]. Savitzky-Golay derivatives over a 0.9 s
    window (9 samples at 10 Hz; shorter episodes use what they have)."""
    dt = log.sim_dt_s
    v = np.nan_to_num(log.states[:, 0, State.SPEED])
    h = np.unwrap(np.nan_to_num(log.states[:, 0, State.HEADING]))
    n = len(v)
    win = min(9, n if n % 2 else n - 1)
    if win < 5:
        zero = np.zeros(n)
        return {"speed": v, "lon_accel": zero, "lon_jerk": zero, "yaw_rate": zero,
                "lat_accel": zero}
    acc = savgol_filter(v, win, 3, deriv=1, delta=dt, mode="interp")
    jerk = savgol_filter(v, win, 3, deriv=2, delta=dt, mode="interp")
    yaw = savgol_filter(h, win, 3, deriv=1, delta=dt, mode="interp")
    return {"speed": v, "lon_accel": acc, "lon_jerk": jerk, "yaw_rate": yaw,
            "lat_accel": v * yaw}


def max_abs_jerk_mps3(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Maximum absolute longitudinal jerk of the ego [m/s^3] (Savitzky-Golay, 0.9 s window)."""
    return float(np.abs(ego_kinematics(log)["lon_jerk"]).max(initial=0.0))


def max_abs_lat_accel_mps2(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Maximum absolute lateral acceleration of the ego [m/s^2] = speed x yaw rate."""
    return float(np.abs(ego_kinematics(log)["lat_accel"]).max(initial=0.0))


def comfortable(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Comfort (0/1): 1 if over the whole episode the ego's longitudinal acceleration stays in
    [-4.05, 2.40] m/s^2, |longitudinal jerk| <= 4.13 m/s^3, |lateral acceleration| <= 4.89 m/s^2
    and |yaw rate| <= 0.95 rad/s (nuPlan's ego_is_comfortable thresholds)."""
    k = ego_kinematics(log)
    lim = COMFORT_LIMITS
    ok = (
        (k["lon_accel"] >= -lim["max_abs_lon_accel_mps2"]).all()
        and (k["lon_accel"] <= lim["max_lon_accel_mps2"]).all()
        and (np.abs(k["lon_jerk"]) <= lim["max_abs_lon_jerk_mps3"]).all()
        and (np.abs(k["lat_accel"]) <= lim["max_abs_lat_accel_mps2"]).all()
        and (np.abs(k["yaw_rate"]) <= lim["max_abs_yaw_rate_rps"]).all()
    )
    return float(ok)


def mean_speed_mps(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Mean ego speed over the episode [m/s]."""
    v = log.states[:, 0, State.SPEED]
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def duration_s(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Episode duration [s]: (S - 1) x sim_dt_s."""
    return float(max(log.num_steps - 1, 0) * log.sim_dt_s)


def planning_latency_ms(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Mean planning latency [ms]: wall-clock time of Agent.act per plan, measured by the
    runner (a timing, not bit-for-bit reproducible; kept out of determinism checks)."""
    lat = np.asarray(extras.latencies_s, dtype=np.float64)
    return float(lat.mean() * 1e3) if len(lat) else math.nan


DEPARTED_THRESHOLD_M = 0.5
"""A vehicle 'departed' from its replayed path if it was ever farther than this from it [m]."""


def traffic_displacement_m(log: EpisodeLog, reference: EpisodeLog) -> np.ndarray:
    """(S', V') displacement [m] of every other vehicle (ids 1..) from its position in
    ``reference`` at the same step, vehicles matched by id (the column of the log), over the
    steps both logs have; NaN where either log lacks the vehicle."""
    s = min(log.num_steps, reference.num_steps)
    v = min(log.valid.shape[1], reference.valid.shape[1])
    both = log.valid[:s, 1:v] & reference.valid[:s, 1:v]
    d = np.hypot(*(log.states[:s, 1:v, :2] - reference.states[:s, 1:v, :2]).transpose(2, 0, 1))
    return np.where(both, d, np.nan)


def _divergence(log: EpisodeLog, extras: EpisodeExtras) -> np.ndarray | None:
    if extras.reference_log is None:
        return None
    d = traffic_displacement_m(log, extras.reference_log)
    return d if np.isfinite(d).any() else None


def traffic_divergence_mean_m(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Traffic divergence, mean [m]: the displacement between each other vehicle's position and
    its position in the expert log of the same scenario and seed (what non-reactive traffic
    replays), matched by vehicle id, averaged over vehicles and the steps both logs have it.
    0 in non-reactive replay by construction; in reactive traffic it measures how far the
    drivers reacted to this ego. NaN without the expert log or without a common vehicle."""
    d = _divergence(log, extras)
    return math.nan if d is None else float(np.nanmean(d))


def traffic_divergence_max_m(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Traffic divergence, max [m]: the largest such displacement over vehicles and steps."""
    d = _divergence(log, extras)
    return math.nan if d is None else float(np.nanmax(d))


def traffic_departed_share(log: EpisodeLog, extras: EpisodeExtras) -> float:
    """Share of other vehicles in [0, 1] that departed from their replayed path: of the vehicles
    present in both this episode and the expert log, those ever displaced by more than
    DEPARTED_THRESHOLD_M (0.5 m)."""
    d = _divergence(log, extras)
    if d is None:
        return math.nan
    seen = np.isfinite(d).any(0)
    worst = np.nanmax(np.where(np.isfinite(d), d, -1.0), axis=0)
    return float((worst[seen] > DEPARTED_THRESHOLD_M).mean())


def closed_loop_score(m: dict[str, float]) -> float:
    """Composite score in [0, 1], in the style of nuPlan's closed-loop score (CLS):
    product of multipliers x weighted average.

    multipliers (0/1): no at-fault collision, no off-road (drivable-area compliance),
    no wrong-way driving (driving-direction compliance), making progress
    (progress ratio >= 0.2).
    weighted average: 5 x TTC ok (min TTC >= 0.95 s), 5 x progress ratio,
    4 x lane keeping (no lane violation; stands in for nuPlan's speed-limit term),
    2 x comfortable; divided by 16."""
    mult = (
        (1.0 - m["collision_at_fault"]) * (1.0 - m["off_road"]) * (1.0 - m["wrong_way"])
        * float(m["progress_ratio"] >= PROGRESS_THRESHOLD)
    )
    ttc_ok = float(m["min_ttc_s"] >= TTC_THRESHOLD_S)
    weighted = (5 * ttc_ok + 5 * m["progress_ratio"] + 4 * (1.0 - m["lane_violation"])
                + 2 * m["comfortable"]) / 16
    return float(mult * weighted)


CLOSED_LOOP_METRICS: dict[str, Callable[[EpisodeLog, EpisodeExtras], float]] = {
    "collision": _any_event("collision", "Collision (0/1): the ego box overlapped another "
                            "vehicle's box at any simulation step (event 'collision')."),
    "collision_at_fault": _any_event(
        "collision_at_fault", "Collision at fault (0/1): a collision the environment attributes "
        "to the ego at any step (event 'collision_at_fault')."),
    "lane_violation": _any_event(
        "lane_violation", "Lane violation (0/1): at any step an ego box corner was across a "
        "solid line or off the drivable area (event 'lane_violation')."),
    "off_road": _any_event("off_road", "Off-road (0/1): at any step the ego's centre was "
                           "outside the drivable area (event 'off_road')."),
    "wrong_way": _any_event("wrong_way", "Wrong way (0/1): at any step the ego drove against "
                            "its lane's direction (event 'wrong_way')."),
    "progress_m": progress_m,
    "route_completion": route_completion,
    "progress_ratio": progress_ratio,
    "min_ttc_s": min_ttc_s,
    "comfortable": comfortable,
    "max_abs_jerk_mps3": max_abs_jerk_mps3,
    "max_abs_lat_accel_mps2": max_abs_lat_accel_mps2,
    "mean_speed_mps": mean_speed_mps,
    "duration_s": duration_s,
    "planning_latency_ms": planning_latency_ms,
    "traffic_divergence_mean_m": traffic_divergence_mean_m,
    "traffic_divergence_max_m": traffic_divergence_max_m,
    "traffic_departed_share": traffic_departed_share,
}
"""Closed-loop metrics per episode; ``score`` (:func:`closed_loop_score`) is added from them."""

TIMING_METRICS = frozenset({"planning_latency_ms"})
"""Metrics that are wall-clock measurements: excluded from bit-for-bit comparisons."""


def closed_loop_episode_metrics(log: EpisodeLog, extras: EpisodeExtras) -> dict[str, float]:
    """Every closed-loop metric of one episode, plus ``score``."""
    out = {name: fn(log, extras) for name, fn in CLOSED_LOOP_METRICS.items()}
    out["score"] = closed_loop_score(out)
    return out


def metric_definitions() -> dict[str, dict[str, str]]:
    """{"open": {name: definition}, "closed": {name: definition}} from the docstrings."""
    def doc(fn: Callable) -> str:
        return " ".join((fn.__doc__ or "").split())

    closed = {k: doc(v) for k, v in CLOSED_LOOP_METRICS.items()}
    closed["score"] = doc(closed_loop_score)
    return {"open": {k: doc(v) for k, v in OPEN_LOOP_METRICS.items()}, "closed": closed}


# ------------------------------------------------------------------------------------------
# Aggregation
# ------------------------------------------------------------------------------------------
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0


def bootstrap_ci(
    values: np.ndarray, weights: np.ndarray | None = None, *, level: float = 0.95,
    n_boot: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float, float]:
    """(mean, low, high): weighted mean of ``values`` (E,) over episodes and its percentile
    bootstrap confidence interval at ``level``, resampling episodes with replacement
    (``n_boot`` resamples, generator seeded with ``seed``, so the interval is reproducible).
    NaN values are dropped; no values -> all NaN."""
    v = np.asarray(values, dtype=np.float64)
    w = np.ones_like(v) if weights is None else np.asarray(weights, dtype=np.float64)
    if v.shape != w.shape or v.ndim != 1:
        raise ValueError(f"values {v.shape} and weights {w.shape} must be equal 1-D shapes")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    keep = np.isfinite(v) & np.isfinite(w) & (w > 0)
    v, w = v[keep], w[keep]
    if not len(v):
        return math.nan, math.nan, math.nan
    mean = float((v * w).sum() / w.sum())
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(v), size=(n_boot, len(v)))
    boots = (v[idx] * w[idx]).sum(1) / w[idx].sum(1)
    a = (1 - level) / 2
    lo, hi = np.quantile(boots, [a, 1 - a])
    return mean, float(min(lo, mean)), float(max(hi, mean))
