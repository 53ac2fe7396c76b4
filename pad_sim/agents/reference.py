"""Reference planners: the expert, constant velocity, and a privileged cost-volume planner.

- :class:`ExpertAgent` (privileged): replays ``info["expert_plan"]`` (the env's yielding
  IDM/MOBIL expert). Needs ``gym.make("PAD-v0", privileged=True)``.
- :class:`ConstantVelocityAgent`: keeps the current speed and heading (a straight line at
  ``info["ego_speed_mps"]``): the naive baseline.
- :class:`PrivilegedCostAgent` (privileged): a PDM-Closed analogue. It builds a cost volume
  ``C[T, H, W]`` from ground truth (actors' future boxes, drivable area, solid lines, lane centre
  lines), samples trajectories with :mod:`pad_sim.sampler` and plans the argmin with
  :func:`pad_sim.cost_volume.trajectory_costs`: exactly the inference of NMP / SA-NMP with a
  perfect cost. The strongest simple reference a learned planner should be held to.

Everything is in the ego frame at planning time (:mod:`pad_sim.conventions`). Plans are
``(T, 3)`` (x, y, heading) at ``PLAN_TIMES_S``. This module imports neither torch nor the env.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import distance_transform_edt

from pad_sim.agents.base import Agent
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, State, Waypoint
from pad_sim.cost_volume import waypoint_costs
from pad_sim.geometry import world_to_ego
from pad_sim.grid import GridSpec
from pad_sim.sampler import SamplerConfig, TrajectorySampler, ego_motion

__all__ = [
    "PRIVILEGED_GRID",
    "ConstantVelocityAgent",
    "ExpertAgent",
    "PrivilegedCostAgent",
    "PrivilegedCostConfig",
    "build_cost_volume",
    "constant_velocity_plan",
    "extrapolate_actor_boxes",
]

PRIVILEGED_GRID = GridSpec(x_min_m=-8.0, x_max_m=120.0, y_half_m=24.0, resolution_m=0.5)
"""Default grid of the privileged planner (256 x 96): it reaches 120 m ahead, so a 3 s plan at
highway speed (~90 m) and its stopping point stay on the grid (the observation grid: 64 m)."""


def _require(info: dict[str, Any], key: str, agent: str) -> Any:
    if key not in info:
        raise ValueError(
            f"agent {agent!r} needs info[{key!r}], which only a privileged env provides: create "
            f"it with gym.make('PAD-v0', ..., privileged=True)"
        )
    return info[key]


class ExpertAgent(Agent):
    """Returns the env's expert plan ``info["expert_plan"]`` (privileged)."""

    name = "expert"
    privileged = True

    def __init__(self) -> None:
        super().__init__()

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        plan = np.asarray(_require(info, "expert_plan", self.name), dtype=np.float64)
        if plan.shape != (PLAN_STEPS, 3):
            raise ValueError(f"info['expert_plan'] must be ({PLAN_STEPS}, 3), got {plan.shape}")
        return plan.copy()


def constant_velocity_plan(speed_mps: float, times_s: np.ndarray = PLAN_TIMES_S) -> np.ndarray:
    """Straight ahead at constant speed: ``x = v t``, ``y = 0``, heading 0; ``(T, 3)``.

    Negative speeds are treated as 0 (plans never reverse).
    """
    v = max(float(speed_mps), 0.0)
    plan = np.zeros((len(times_s), 3))
    plan[:, Waypoint.X] = v * np.asarray(times_s, dtype=np.float64)
    return plan


class ConstantVelocityAgent(Agent):
    """Keeps the current speed and heading: the naive baseline (not privileged)."""

    name = "constant-velocity"
    privileged = False

    def __init__(self) -> None:
        super().__init__()

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        speed = float(info["ego_speed_mps"])
        if not np.isfinite(speed):
            raise ValueError(f"info['ego_speed_mps'] must be finite, got {speed}")
        return constant_velocity_plan(speed)


@dataclass(frozen=True)
class PrivilegedCostConfig:
    """Weights and margins of the privileged cost volume (costs per waypoint, SI units)."""

    collision_cost: float = 1000.0
    """Inside an actor's box inflated by the ego's half length / half width (+ margins)."""
    proximity_cost: float = 50.0
    """Peak of a linear ramp from the inflated box out to ``proximity_margin_m``."""
    proximity_margin_m: float = 2.0
    """Width of the proximity ramp around actors [m]."""
    lon_margin_m: float = 1.0
    """Extra longitudinal inflation of actor boxes [m]."""
    lat_margin_m: float = 0.3
    """Extra lateral inflation of actor boxes [m]."""
    offroad_cost: float = 200.0
    """Where the ego centre is closer than half the ego's width to leaving the drivable area."""
    solid_line_cost: float = 100.0
    """Where the ego's body (half width) would touch a solid line."""
    centerline_cost_per_m: float = 2.0
    """Per metre of distance from the nearest lane centre line (capped at 2 m); needs
    info["map"] and info["scene"]."""
    progress_reward_per_m: float = 1.0
    """Negative cost per metre of ego-frame x (forward progress)."""
    stopping_cost_weight: float = 1.0
    """Weight of the extra check at each plan's stopping point (final pose + v_T^2 / (2 b)),
    scored on the last time step: penalises plans that end too fast to stop before an obstacle."""
    comfort_decel_mps2: float = 4.0
    """b of the stopping point [m/s^2]."""
    ignore_followers: bool = True
    """Leave out actors now behind the ego and overlapping it laterally (the follower's job is not
    to hit us; counting it would forbid braking)."""
    default_ego_length_m: float = 5.0
    """Used when info["scene"] is absent."""
    default_ego_width_m: float = 2.0
    """Used when info["scene"] is absent."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(
                    f"PrivilegedCostConfig.{name} must be finite and >= 0, got {value}"
                )
        for name in ("proximity_margin_m", "comfort_decel_mps2", "default_ego_length_m",
                     "default_ego_width_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PrivilegedCostConfig.{name} must be > 0")


def extrapolate_actor_boxes(info: dict[str, Any], times_s: np.ndarray = PLAN_TIMES_S) -> np.ndarray:
    """Actors' boxes at the plan times, ego frame: ``(N, T, 5)`` [x, y, heading, length, width].

    Ground-truth futures (``labels["actor_future_boxes"]`` where ``actor_future_valid``) where
    known; elsewhere constant-velocity extrapolation of ``labels["actor_boxes"]`` along each
    actor's heading at its speed from ``info["scene"]`` (0 if the scene does not list it).
    """
    labels = info["labels"]
    boxes = np.asarray(labels["actor_boxes"], dtype=np.float64).reshape(-1, 5)
    n = len(boxes)
    t = np.asarray(times_s, dtype=np.float64)
    speed = np.zeros(n)
    scene = info.get("scene")
    ids = np.asarray(labels.get("actor_ids", np.arange(n)))
    if scene is not None and n:
        row = {int(i): k for k, i in enumerate(np.asarray(scene.actor_ids))}
        for k, i in enumerate(ids):
            if int(i) in row:
                speed[k] = max(float(scene.actors[row[int(i)], State.SPEED]), 0.0)
    cv = np.repeat(boxes[:, None, :], len(t), axis=1)  # (N, T, 5)
    step = speed[:, None] * t[None, :]
    cv[..., 0] += step * np.cos(boxes[:, None, 2])
    cv[..., 1] += step * np.sin(boxes[:, None, 2])
    fut = labels.get("actor_future_boxes")
    if fut is None or n == 0:
        return cv
    fut = np.asarray(fut, dtype=np.float64)
    known = np.isfinite(fut).all(-1)
    valid = labels.get("actor_future_valid")
    if valid is not None:
        known &= np.asarray(valid, dtype=bool)
    return np.where(known[..., None], fut, cv)


def _segments(lines: tuple[np.ndarray, ...]) -> np.ndarray:
    """Polylines -> their segments ``(S, 2, 2)`` (start, end)."""
    segs = [np.stack([ln[:-1], ln[1:]], 1) for ln in (np.asarray(x, dtype=np.float64)
                                                      for x in lines) if len(ln) >= 2]
    return np.concatenate(segs) if segs else np.zeros((0, 2, 2))


def _segment_mask(segs: np.ndarray, grid: GridSpec) -> np.ndarray:
    """(H, W) bool: pixels that ego-frame segments ``(S, 2, 2)`` pass through (sampled at res/3)."""
    mask = np.zeros(grid.shape, dtype=bool)
    if len(segs) == 0:
        return mask
    lo, hi = segs.min(1), segs.max(1)  # (S, 2) bounding boxes
    near = ((hi[:, 0] >= grid.x_min_m) & (lo[:, 0] <= grid.x_max_m)
            & (hi[:, 1] >= -grid.y_half_m) & (lo[:, 1] <= grid.y_half_m))
    segs = segs[near]
    if len(segs) == 0:
        return mask
    d = segs[:, 1] - segs[:, 0]
    n = np.maximum(np.ceil(np.hypot(d[:, 0], d[:, 1]) / (grid.resolution_m / 3.0)), 1).astype(int)
    first = np.cumsum(n) - n
    k = np.arange(n.sum()) - np.repeat(first, n)
    frac = (k / np.repeat(n, n))[:, None]
    pts = np.concatenate([np.repeat(segs[:, 0], n, 0) + np.repeat(d, n, 0) * frac, segs[:, 1]])
    rc = np.floor(grid.to_pixel(pts)).astype(np.int64)
    ok = (rc[:, 0] >= 0) & (rc[:, 0] < grid.height) & (rc[:, 1] >= 0) & (rc[:, 1] < grid.width)
    mask[rc[ok, 0], rc[ok, 1]] = True
    return mask


def _polyline_mask(lines: tuple[np.ndarray, ...], grid: GridSpec) -> np.ndarray:
    """(H, W) bool: pixels that the polylines (ego frame) pass through."""
    return _segment_mask(_segments(lines), grid)


def _distance_to(mask: np.ndarray, grid: GridSpec) -> np.ndarray:
    """(H, W) distance [m] from each pixel centre to the nearest True pixel (inf if none)."""
    if not mask.any():
        return np.full(mask.shape, np.inf)
    return distance_transform_edt(~mask) * grid.resolution_m


def _drivable_mask(polygons: tuple[np.ndarray, ...], grid: GridSpec) -> np.ndarray | None:
    """(H, W) bool: pixel centres inside the union of lane polygons (None if there are none)."""
    import shapely

    polys = [shapely.Polygon(p).buffer(0) for p in polygons if len(p) >= 3]
    if not polys:
        return None
    area = shapely.union_all(polys)
    shapely.prepare(area)
    xy = grid.pixel_centres()
    return shapely.contains_xy(area, xy[..., 0], xy[..., 1])


_WORLD_SEGMENTS: dict[tuple[int, str], tuple[Any, np.ndarray]] = {}


def _ego_frame_segments(info: dict[str, Any], kind: str) -> np.ndarray:
    """Segments ``(S, 2, 2)`` of ``info["map"].<kind>`` in the ego frame (needs info["map"] and
    info["scene"]; the world-frame segments are cached per map object)."""
    world_map, scene = info.get("map"), info.get("scene")
    if world_map is None or scene is None:
        return np.zeros((0, 2, 2))
    key = (id(world_map), kind)
    hit = _WORLD_SEGMENTS.get(key)
    if hit is None or hit[0] is not world_map:
        if len(_WORLD_SEGMENTS) > 16:
            _WORLD_SEGMENTS.clear()
        hit = (world_map, _segments(tuple(getattr(world_map, kind))))
        _WORLD_SEGMENTS[key] = hit
    return world_to_ego(hit[1], scene.ego_xy, scene.ego_heading)


def build_cost_volume(
    info: dict[str, Any], grid: GridSpec, cfg: PrivilegedCostConfig | None = None
) -> np.ndarray:
    """The privileged cost volume ``(T, H, W)`` float32 on ``grid`` from ground-truth labels.

    ``C[t](p)`` = actors (collision inside inflated future boxes at ``PLAN_TIMES_S[t]``, a
    proximity ramp around them) + off-road + solid lines + distance from lane centre lines
    (static) - progress reward (x). See :class:`PrivilegedCostConfig`.
    """
    cfg = cfg if cfg is not None else PrivilegedCostConfig()
    labels = info["labels"]
    scene = info.get("scene")
    if scene is not None:
        ego_l, ego_w = float(scene.ego[State.LENGTH]), float(scene.ego[State.WIDTH])
    else:
        ego_l, ego_w = cfg.default_ego_length_m, cfg.default_ego_width_m
    half_w = 0.5 * ego_w
    h, w = grid.shape
    xy = grid.pixel_centres()  # (H, W, 2)

    static = np.zeros((h, w))
    static -= cfg.progress_reward_per_m * xy[..., 0]
    drivable = _drivable_mask(tuple(labels.get("lane_polygons", ())), grid)
    if drivable is not None:
        inside_d = _distance_to(~drivable, grid)  # distance to the nearest off-road pixel
        static += cfg.offroad_cost * (inside_d < half_w + 0.5 * grid.resolution_m)
    solid = _polyline_mask(tuple(labels.get("solid_lines", ())), grid)
    if solid.any():
        static += cfg.solid_line_cost * (_distance_to(solid, grid) < half_w)
    if cfg.centerline_cost_per_m > 0:
        centre = _segment_mask(_ego_frame_segments(info, "centerlines"), grid)
        if centre.any():
            static += cfg.centerline_cost_per_m * np.minimum(_distance_to(centre, grid), 2.0)

    vol = np.repeat(static[None].astype(np.float32), PLAN_STEPS, axis=0)
    boxes = extrapolate_actor_boxes(info)  # (N, T, 5)
    if cfg.ignore_followers and len(boxes):
        now = np.asarray(labels["actor_boxes"], dtype=np.float64).reshape(-1, 5)
        follower = (now[:, 0] < -0.5 * ego_l) & (np.abs(now[:, 1]) < half_w + 0.5 * now[:, 4])
        boxes = boxes[~follower]
    reach_l = 0.5 * ego_l + cfg.lon_margin_m
    reach_w = half_w + cfg.lat_margin_m
    ramp = cfg.proximity_margin_m
    res = grid.resolution_m
    for t in range(PLAN_STEPS):
        for bx, by, bh, bl, bw in boxes[:, t]:
            if not np.isfinite([bx, by, bh, bl, bw]).all():
                continue
            hl, hw = 0.5 * bl + reach_l, 0.5 * bw + reach_w
            rad = np.hypot(hl, hw) + ramp
            # pixel window around the box
            r0 = max(int(np.floor((grid.x_max_m - bx - rad) / res)), 0)
            r1 = min(int(np.ceil((grid.x_max_m - bx + rad) / res)), h)
            c0 = max(int(np.floor((grid.y_half_m - by - rad) / res)), 0)
            c1 = min(int(np.ceil((grid.y_half_m - by + rad) / res)), w)
            if r0 >= r1 or c0 >= c1:
                continue
            d = xy[r0:r1, c0:c1] - (bx, by)
            cos_h, sin_h = np.cos(bh), np.sin(bh)
            lon = np.abs(cos_h * d[..., 0] + sin_h * d[..., 1]) - hl
            lat = np.abs(-sin_h * d[..., 0] + cos_h * d[..., 1]) - hw
            dist = np.maximum(lon, lat)  # <= 0 inside the inflated box
            cost = np.where(dist <= 0, cfg.collision_cost,
                            cfg.proximity_cost * np.clip(1.0 - dist / ramp, 0.0, 1.0))
            window = vol[t, r0:r1, c0:c1]
            np.maximum(window, static[r0:r1, c0:c1] + cost, out=window)
    return vol


class PrivilegedCostAgent(Agent):
    """Samples trajectories and takes the argmin of a ground-truth cost volume (privileged).

    ``last_cost_volume`` (T, H, W) is on ``self.grid`` (default :data:`PRIVILEGED_GRID`, longer
    than the observation grid); ``last_costs`` (N,) and ``last_candidates`` (N, T, 3) are kept
    for inspection.
    """

    name = "privileged-cost"
    privileged = True

    def __init__(
        self,
        *,
        grid: GridSpec = PRIVILEGED_GRID,
        sampler: SamplerConfig | None = None,
        cost: PrivilegedCostConfig | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.grid = grid
        self.cost_cfg = cost if cost is not None else PrivilegedCostConfig()
        self.sampler = TrajectorySampler(sampler if sampler is not None else SamplerConfig(), seed)
        self.last_costs: np.ndarray | None = None
        self.last_candidates: np.ndarray | None = None

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        _require(info, "labels", self.name)
        vol = build_cost_volume(info, self.grid, self.cost_cfg)
        cand = self.sampler.sample_detailed(*ego_motion(info))
        trajs = cand.poses
        # beyond the grid: the border's value (the grid is long enough for the horizon)
        costs = waypoint_costs(vol, trajs, self.grid, out_of_grid_cost=None).sum(-1,
                                                                                dtype=np.float64)
        cfg = self.cost_cfg
        if cfg.stopping_cost_weight > 0:
            v_end = cand.speed_mps[:, -1]
            stop = v_end * v_end / (2.0 * cfg.comfort_decel_mps2)
            last = trajs[:, -1]
            pt = np.stack([last[:, 0] + stop * np.cos(last[:, 2]),
                           last[:, 1] + stop * np.sin(last[:, 2]), last[:, 2]], -1)[:, None]
            stop_cost = waypoint_costs(vol[-1:], pt, self.grid, out_of_grid_cost=None)[:, 0]
            # progress does not count twice: keep only the penalties at the stopping point
            stop_cost += cfg.progress_reward_per_m * np.clip(
                pt[:, 0, 0], self.grid.x_min_m, self.grid.x_max_m)
            costs += cfg.stopping_cost_weight * np.maximum(stop_cost, 0.0)
        best = int(np.argmin(costs))
        self.last_cost_volume = vol
        self.last_costs = costs
        self.last_candidates = trajs
        return trajs[best].copy()
