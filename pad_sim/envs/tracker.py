"""Trajectory tracking: pure pursuit (steering) + speed control (acceleration) for the ego.

The vehicle model is highway-env's kinematic bicycle (``Vehicle.step``): the reference point is
the box centre, half the length ``L`` to each axle, slip angle ``beta = atan(tan(delta) / 2)``,
velocity along ``heading + beta``, yaw rate ``v sin(beta) / (L / 2)``: with a constant steering
the centre drives a circle of curvature ``kappa = 2 sin(beta) / L`` tangent to
``heading + beta``.

A plan is ``T`` ego-frame waypoints ``(x, y, heading)`` at :data:`PLAN_TIMES_S` after the
planning instant; the path is the polyline from the ego pose at planning time through the
waypoints (extended straight past the last one). Pure pursuit aims at the path point
``lookahead`` metres of arc ahead of the vehicle's projection, at distance ``d`` and bearing
``phi`` from the heading, and picks the slip angle whose circle passes through it: the chord
identity ``kappa = 2 sin(phi - beta) / d`` with ``kappa = 2 sin(beta) / L`` gives
``beta = atan2(L sin(phi), d + L cos(phi))`` in closed form, then
``delta = atan(2 tan(beta))``. On a circular path this is exactly the circle's curvature, and it
needs no memory of the previous steering. The speed target comes from the waypoint spacing:
the plan's arc length at the waypoint times, ``s_ref(t)``, interpolated linearly. The
acceleration is the constant one that reaches ``s_ref(t + tau)`` after ``tau`` seconds,
``a = 2 (s_ref(t + tau) - s - v tau) / tau^2`` (a PD law on the arc-length error that also
anticipates speed changes), clipped to the limits and never reversing (speed stays >= 0). A
straight plan at the current constant speed gives ``a = 0`` and zero steering: exact tracking.

All in the PAD world frame (ISO). Pure functions: same inputs, same outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pad_sim.conventions import PLAN_TIMES_S
from pad_sim.geometry import poses_to_world


@dataclass(frozen=True)
class TrackerConfig:
    """Gains and limits of the tracker."""

    lookahead_time_s: float = 0.8
    """Lookahead distance = max(min_lookahead_m, speed * lookahead_time_s)."""
    min_lookahead_m: float = 4.0
    speed_horizon_s: float = 0.6
    """tau: the acceleration reaches the plan's arc length this far ahead [s]."""
    max_accel_mps2: float = 5.0
    max_brake_mps2: float = 8.0
    max_steering_rad: float = np.pi / 3
    """highway-env's ControlledVehicle.MAX_STEERING_ANGLE."""

    def __post_init__(self) -> None:
        for name in ("lookahead_time_s", "min_lookahead_m", "speed_horizon_s", "max_accel_mps2",
                     "max_brake_mps2", "max_steering_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrackerConfig.{name} must be > 0")


@dataclass(frozen=True)
class TrackedPlan:
    """A plan turned into a world-frame path with a time-parameterised arc length."""

    path_xy: np.ndarray
    """``(K, 2)`` world points: plan origin, waypoints, one straight extension."""
    path_s: np.ndarray
    """``(K,)`` arc length of the path points [m]."""
    times_s: np.ndarray
    """``(T + 1,)`` 0 then PLAN_TIMES_S [s]."""
    s_at_times: np.ndarray
    """``(T + 1,)`` arc length the plan reaches at ``times_s`` [m]."""


EXTENSION_M = 100.0


def make_plan(plan_ego: np.ndarray, origin_pose: np.ndarray) -> TrackedPlan:
    """``plan_ego (T, 3)`` in the ego frame of ``origin_pose (3,)`` (world x, y, heading)."""
    world = poses_to_world(np.asarray(plan_ego, dtype=np.float64), origin_pose[:2],
                           float(origin_pose[2]))
    pts = np.concatenate([origin_pose[None, :2], world[:, :2]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    h_last = world[-1, 2]
    ext = pts[-1] + EXTENSION_M * np.array([np.cos(h_last), np.sin(h_last)])
    path = np.concatenate([pts, ext[None]])
    path_s = np.concatenate([s, [s[-1] + EXTENSION_M]])
    times = np.concatenate([[0.0], PLAN_TIMES_S])
    return TrackedPlan(path, path_s, times, s)


def _project(path: np.ndarray, path_s: np.ndarray, xy: np.ndarray) -> float:
    a, b = path[:-1], path[1:]
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / den, 0.0, 1.0)
    foot = a + t[:, None] * ab
    i = int(np.argmin(np.einsum("ij,ij->i", foot - xy, foot - xy)))
    return float(path_s[i] + t[i] * (path_s[i + 1] - path_s[i]))


def _point_at(path: np.ndarray, path_s: np.ndarray, s: float) -> np.ndarray:
    s = float(np.clip(s, path_s[0], path_s[-1]))
    return np.array([np.interp(s, path_s, path[:, 0]), np.interp(s, path_s, path[:, 1])])


def plan_speed(plan: TrackedPlan, t: float) -> tuple[float, float]:
    """(arc length [m], speed [m/s]) the plan asks for at time ``t`` after planning."""
    times, s = plan.times_s, plan.s_at_times
    if t >= times[-1]:
        v = (s[-1] - s[-2]) / (times[-1] - times[-2])
        return float(s[-1] + v * (t - times[-1])), float(v)
    j = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    v = (s[j + 1] - s[j]) / (times[j + 1] - times[j])
    return float(s[j] + v * (t - times[j])), float(v)


def control(
    plan: TrackedPlan,
    pose: np.ndarray,
    speed_mps: float,
    t_s: float,
    dt_s: float,
    length_m: float,
    cfg: TrackerConfig = TrackerConfig(),  # noqa: B008 (frozen, immutable)
) -> tuple[float, float]:
    """Command ``(acceleration [m/s^2], steering [rad])`` for the next ``dt_s``.

    ``pose (3,)`` world (x, y, heading), ``t_s`` time since the plan was made. Steering is
    counter-clockwise positive (ISO); highway-env's is clockwise positive.
    """
    xy = np.asarray(pose[:2], dtype=np.float64)
    s_now = _project(plan.path_xy, plan.path_s, xy)
    lookahead = max(cfg.min_lookahead_m, abs(speed_mps) * cfg.lookahead_time_s)
    target = _point_at(plan.path_xy, plan.path_s, s_now + lookahead)
    d = target - xy
    dist = float(np.hypot(d[0], d[1]))
    max_beta = np.arctan(0.5 * np.tan(cfg.max_steering_rad))
    if dist < 1e-9:
        beta = 0.0
    else:
        phi = np.arctan2(d[1], d[0]) - pose[2]
        beta = np.arctan2(length_m * np.sin(phi), dist + length_m * np.cos(phi))
    beta = float(np.clip(beta, -max_beta, max_beta))
    steering = float(np.clip(np.arctan(2.0 * np.tan(beta)), -cfg.max_steering_rad,
                             cfg.max_steering_rad))
    tau = cfg.speed_horizon_s
    s_ref, _ = plan_speed(plan, t_s + tau)
    accel = 2.0 * (s_ref - s_now - speed_mps * tau) / tau**2
    accel = float(np.clip(accel, -cfg.max_brake_mps2, cfg.max_accel_mps2))
    accel = max(accel, -max(speed_mps, 0.0) / dt_s)  # stop, never reverse
    return accel, steering
