"""The single pure path from a log frame to PAD-v0's ``(obs, info)``.

``observe(log, step, cfg, cache)`` is what the env returns on its running log, what the training
dataset reads from recorded logs and what open-loop evaluation scores, so the three are the same
code. ``cache`` (a :class:`FrameCache`) holds what is computed once per episode (the world-frame
map raster, :meth:`pad_sim.raster.MapRaster.build`) and once per simulation step (LiDAR sweeps);
use one cache per episode / log (never share it between episodes on the same map).

Observation ``(C, H, W)`` float32 in [0, 1], ego-centred and ego-aligned (:mod:`pad_sim.grid`):
``LIDAR_SWEEPS * Z`` LiDAR channels (index ``k * Z + z``, ``k = 0`` current sweep), then
``ego_history`` (the ego's own box at the sweep times, value ``1 - k / sweeps`` for the pose
``k`` steps ago, in the current ego frame: motion-compensated LiDAR cannot show the ego's own
motion, so without it a cost volume could not know how far the ego travels in 3 s), then the
map channels ``drivable, centerline, solid, dashed, route`` (:data:`pad_sim.raster.MAP_CHANNELS`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pad_sim import lidar
from pad_sim.conventions import State, wrap_angle
from pad_sim.envs.config import EnvConfig
from pad_sim.envs.labels import Labels, frame_labels
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.geometry import box_corners, poses_to_ego
from pad_sim.grid import GridSpec
from pad_sim.raster import MAP_CHANNELS, MapRaster
from pad_sim.scene import MapGeometry

MAP_MARGIN_M = 80.0
"""Margin [m] of the world map raster around the map's geometry (the grid reaches 64 m)."""


EGO_HISTORY_CHANNEL = "ego_history"


def channel_names(cfg: EnvConfig) -> tuple[str, ...]:
    """Names of the observation channels, in order."""
    return (*lidar.channel_names(cfg.lidar), EGO_HISTORY_CHANNEL, *MAP_CHANNELS)


def ego_history(log: EpisodeLog, step: int, sweeps: int, grid: GridSpec) -> np.ndarray:
    """float32 ``(H, W)``: the ego's footprint at steps ``step - k`` (k < sweeps) drawn in the
    ego frame at ``step`` with value ``1 - k / sweeps`` (the newest pose on top)."""
    out = np.zeros(grid.shape, dtype=np.float32)
    ego = log.states[step, 0]
    for k in range(sweeps - 1, -1, -1):  # oldest first, so newer poses overwrite
        past = step - k
        if past < 0 or not log.valid[past, 0]:
            continue
        pose = poses_to_ego(log.states[past, 0, :3], ego[:2], float(ego[State.HEADING]))
        corners = box_corners(*pose, log.states[past, 0, State.LENGTH],
                              log.states[past, 0, State.WIDTH])
        rc = grid.to_pixel(corners)
        r0, c0 = np.clip(np.floor(rc.min(0)).astype(int), 0, grid.shape)
        r1, c1 = np.clip(np.ceil(rc.max(0)).astype(int), 0, grid.shape)
        if r1 <= r0 or c1 <= c0:
            continue
        rows, cols = np.meshgrid(np.arange(r0, r1) + 0.5, np.arange(c0, c1) + 0.5, indexing="ij")
        local = grid.to_ego(np.stack([rows, cols], -1)) - pose[:2]  # centres in the bbox
        c, s = np.cos(pose[2]), np.sin(pose[2])
        along = c * local[..., 0] + s * local[..., 1]
        across = -s * local[..., 0] + c * local[..., 1]
        inside = (np.abs(along) <= log.states[past, 0, State.LENGTH] / 2) & (
            np.abs(across) <= log.states[past, 0, State.WIDTH] / 2)
        out[r0:r1, c0:c1][inside] = 1.0 - k / sweeps
    return out


@dataclass
class FrameCache:
    """Per-episode cache of :func:`observe` (map raster, LiDAR sweeps and their returns per
    vehicle, by step)."""

    map: MapGeometry | None = None
    raster: MapRaster | None = None
    sweeps: dict[int, np.ndarray] = field(default_factory=dict)
    returns: dict[int, np.ndarray] = field(default_factory=dict)

    def bind(self, log: EpisodeLog, cfg: EnvConfig) -> None:
        if self.map is not log.map:
            self.map = log.map
            self.raster = MapRaster.build(log.map, cfg.grid.resolution_m, MAP_MARGIN_M)
            self.sweeps, self.returns = {}, {}

    def sweep(self, log: EpisodeLog, step: int, cfg: EnvConfig) -> np.ndarray:
        pts = self.sweeps.get(step)
        if pts is None:
            pts = lidar.sweep(log.scene(step), cfg.lidar)
            self.sweeps[step] = pts
            for old in [k for k in self.sweeps if k < step - 4 * cfg.lidar.sweeps]:
                del self.sweeps[old]
                self.returns.pop(old, None)
        return pts

    def vehicle_returns(self, log: EpisodeLog, step: int, cfg: EnvConfig) -> np.ndarray:
        """int64 ``(N,)``: the returns of sweep ``step`` on each of the ``N`` vehicle slots
        ``log`` has when first asked (0 for the ego and for slots absent then)."""
        hits = self.returns.get(step)
        if hits is None:
            pts = self.sweep(log, step, cfg)
            boxes = log.states[step][:, [State.X, State.Y, State.HEADING, State.LENGTH,
                                         State.WIDTH]].copy()
            boxes[~log.valid[step]] = np.nan
            boxes[0] = np.nan
            hits = lidar.returns_per_box(pts, boxes)
            self.returns[step] = hits
        return hits


def ego_kinematics(log: EpisodeLog, step: int) -> tuple[float, float, float]:
    """(speed [m/s], curvature [1/m], acceleration [m/s^2]) of the ego at ``step`` from the log
    (backward differences; 0 at the first step)."""
    ego = log.states[step, 0]
    speed = float(ego[State.SPEED])
    if step == 0 or not log.valid[step - 1, 0]:
        return speed, 0.0, 0.0
    prev = log.states[step - 1, 0]
    accel = (speed - float(prev[State.SPEED])) / log.sim_dt_s
    ds = float(np.hypot(ego[State.X] - prev[State.X], ego[State.Y] - prev[State.Y]))
    dh = float(wrap_angle(ego[State.HEADING] - prev[State.HEADING]))
    curvature = dh / ds if ds > 1e-3 else 0.0
    return speed, curvature, accel


def ego_travel_heading(log: EpisodeLog, step: int) -> float:
    """The ego's direction of travel at ``step`` in its own frame [rad]: the bicycle's slip angle
    (:mod:`pad_sim.bicycle`), the angle from the body heading to the centre's velocity.

    highway-env's Euler step moves the box centre along ``heading + beta`` (the heading before
    the step's turn) and then turns the heading, so the atan2 of the last simulation step's
    displacement in the ego frame of that step's start is the slip angle ``beta`` of the
    steering in effect, exactly; the centre keeps moving along it while that steering is held.
    0 at the first step, after an invalid one and while the ego moves less than 1 mm a step
    (stopped: no direction to measure). A plan's path starts along it (docs/environment.md)."""
    if step == 0 or not log.valid[step - 1, 0]:
        return 0.0
    prev, ego = log.states[step - 1, 0], log.states[step, 0]
    dx, dy = float(ego[State.X] - prev[State.X]), float(ego[State.Y] - prev[State.Y])
    if np.hypot(dx, dy) <= 1e-3:
        return 0.0
    c, s = np.cos(prev[State.HEADING]), np.sin(prev[State.HEADING])
    return float(np.arctan2(-s * dx + c * dy, c * dx + s * dy))


def observe(log: EpisodeLog, step: int, cfg: EnvConfig, cache: FrameCache | None = None
            ) -> tuple[np.ndarray, dict[str, Any]]:
    """Observation and info of frame ``step`` of ``log`` (see the module docstring)."""
    if not 0 <= step < log.num_steps or not log.valid[step, 0]:
        raise ValueError(f"observe: step {step} has no ego state in a {log.num_steps}-step log")
    cache = cache if cache is not None else FrameCache()
    cache.bind(log, cfg)
    scene = log.scene(step)
    first = max(step - cfg.lidar.sweeps + 1, 0)
    sweeps = [cache.sweep(log, k, cfg) for k in range(step, first - 1, -1)]  # current first
    obs = np.concatenate([
        lidar.bev_occupancy(sweeps, scene.ego_xy, scene.ego_heading, cfg.grid, cfg.lidar),
        ego_history(log, step, cfg.lidar.sweeps, cfg.grid)[None],
        cache.raster.crop(scene.ego_xy, scene.ego_heading, cfg.grid),
    ])
    labels = frame_labels(log, step)
    seen = np.zeros(log.states.shape[1], dtype=np.int64)
    for k in range(step, first - 1, -1):  # a live log gains slots as vehicles enter
        hits = cache.vehicle_returns(log, k, cfg)
        seen[: len(hits)] += hits
    labels = Labels({**labels, "actor_lidar_points": seen[labels["actor_ids"]]})
    speed, curvature, accel = ego_kinematics(log, step)
    events = {name: float(log.events[step, i]) for i, name in enumerate(EVENT_NAMES)}
    events["collided_with"] = int(log.collided_with[step])
    info = {
        "scene": scene,
        "map": log.map,
        "labels": labels,
        "events": events,
        "ego_speed_mps": speed,
        "ego_curvature_1pm": curvature,
        "ego_accel_mps2": accel,
        "ego_travel_heading_rad": ego_travel_heading(log, step),
        "target_speed_mps": float(cfg.expert_speed_mps),
        "sim_step": int(step),
        "time_s": float(step * log.sim_dt_s),
        "scenario": str(log.meta.get("scenario", cfg.scenario)),
        "seed": int(log.meta.get("seed", -1)),
        # the raster contract: what the obs channels are and the grid they are drawn on (a
        # learned agent compares them with what its weights were trained on)
        "grid": cfg.grid,
        "channel_names": channel_names(cfg),
    }
    return obs, info
