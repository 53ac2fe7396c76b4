"""Trajectory tracking: pure pursuit (steering) + speed control (acceleration) for the ego.

The vehicle model is highway-env's kinematic bicycle (:mod:`pad_sim.bicycle`): the reference
point is the box centre, which moves along ``heading + beta`` with slip
``beta = atan(tan(delta) / 2)``; with a constant steering it drives a circle of curvature
``kappa = 2 sin(beta) / L`` tangent to ``heading + beta``.

Which controller, and why: pure pursuit on the centre, aimed along the direction of travel. A
plan is ``T`` ego-frame waypoints at :data:`PLAN_TIMES_S`; the tracker turns the plan origin and
the waypoint positions into a smooth path: cubic Hermite pieces between consecutive points, with
the tangent at each point that of the circle through it and its neighbours (so a path sampled
from a circle is that circle, to ~1e-4 of its radius, and not the polygon of its chords),
extended straight past the last point. The waypoint headings are not read: the path is a
function of the positions only, whatever convention a planner uses for headings. Pure pursuit
then aims at the path point ``lookahead`` metres of arc ahead of the vehicle's projection, at
distance ``d`` and bearing ``phi`` from the body heading, and picks the slip angle whose circle,
tangent to the new direction of travel ``heading + beta``, passes through it: the chord
identity ``kappa = 2 sin(phi - beta) / d`` with ``kappa = 2 sin(beta) / L`` gives
``beta = atan2(L sin(phi), d + L cos(phi))`` in closed form, then ``delta = atan(2 tan(beta))``.
On a circular path that starts along the direction of travel (as the sampler's candidates do)
this is exactly the circle's curvature, with no memory of the previous steering. The earlier
tracker aimed the same way but planners started their paths along the body heading; the lost
slip angle (``kappa L / 2``) at every re-plan under-steered circles to 59-76% of their heading
change. A Stanley or LQR law would need the path's heading and curvature from the plan; pure
pursuit needs only points and is exact on circles and straight lines, which is what the sampler
makes. The lookahead (``max(min_lookahead_m, v * lookahead_time_s)``) is short so that lane
changes are not cut, and long enough to be stable at 10 Hz up to 35 m/s (the known-answer tests
in tests/envs/test_tracker.py: circles, a lane change and a stop, at 5 - 30 m/s).

The speed target comes from the plan's timing: the path's arc length at the waypoint times,
``s_ref(t)``, interpolated linearly. The acceleration is the constant one that reaches
``s_ref(t + tau)`` after ``tau`` seconds of Euler steps (each moves at the speed before the
step), ``a = 2 (s_ref(t + tau) - s - v tau) / (tau (tau - dt))`` (a PD law on the arc-length
error that also anticipates speed changes; exact on constant-acceleration profiles), clipped to
the limits and never reversing (speed stays >= 0). A straight plan at the current constant
speed gives ``a = 0`` and zero steering: exact tracking.

All in the PAD world frame (ISO). Pure functions: same inputs, same outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pad_sim.bicycle import slip_from_steering, steering_from_slip
from pad_sim.conventions import PLAN_TIMES_S, wrap_angle
from pad_sim.geometry import poses_to_world


@dataclass(frozen=True)
class TrackerConfig:
    """Gains and limits of the tracker."""

    lookahead_time_s: float = 0.3
    """Lookahead distance = max(min_lookahead_m, speed * lookahead_time_s)."""
    min_lookahead_m: float = 2.0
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
    """``(K, 2)`` world points of the smooth path from the plan origin through the waypoints,
    then one straight extension."""
    path_s: np.ndarray
    """``(K,)`` arc length of the path points [m]."""
    times_s: np.ndarray
    """``(T + 1,)`` 0 then PLAN_TIMES_S [s]."""
    s_at_times: np.ndarray
    """``(T + 1,)`` arc length the plan reaches at ``times_s`` [m]."""


EXTENSION_M = 100.0
"""The path continues straight this far past the last waypoint [m]."""
SAMPLE_SPACING_M = 0.25
"""Spacing of the dense path's points along each Hermite piece [m]."""
_SAME_POINT_M = 1e-3
"""Consecutive waypoints closer than this are one point of the path (a stopped plan)."""


def _circle_tangents(pts: np.ndarray) -> np.ndarray:
    """Unit tangents ``(K, 2)`` of a polyline's points ``(K, 2)`` (K >= 2, distinct neighbours):
    at each point that of the circle through it and its two neighbours (the first / last three
    points at the ends), the chord direction where the three are collinear."""
    k = len(pts)
    chord = np.diff(pts, axis=0)
    chord /= np.linalg.norm(chord, axis=1, keepdims=True)
    if k == 2:
        return np.repeat(chord[:1], 2, axis=0)
    idx = np.clip(np.arange(k), 1, k - 2)  # the middle point of each point's triple
    a, b, c = pts[idx - 1], pts[idx], pts[idx + 1]
    # circumcentre of (a, b, c)
    ab, ac = b - a, c - a
    den = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    nab, nac = (ab * ab).sum(1), (ac * ac).sum(1)
    scale = np.maximum(np.linalg.norm(ab, axis=1) * np.linalg.norm(ac, axis=1), 1e-12)
    curved = np.abs(den) > 1e-9 * scale
    safe = np.where(curved, den, 1.0)
    centre = a + np.stack([(ac[:, 1] * nab - ab[:, 1] * nac) / safe,
                           (ab[:, 0] * nac - ac[:, 0] * nab) / safe], 1)
    radial = pts - centre
    tangent = np.stack([-radial[:, 1], radial[:, 0]], 1)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    # orient along the direction of travel: the chord leaving the point (the last: arriving)
    along = np.concatenate([chord, chord[-1:]])
    tangent *= np.where((tangent * along).sum(1, keepdims=True) < 0, -1.0, 1.0)
    return np.where(curved[:, None], tangent, along)


def _hermite_path(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense points ``(M, 2)`` of the C1 path through ``pts (K, 2)`` (K >= 2): cubic Hermite
    pieces with the circle tangents of :func:`_circle_tangents`, scaled by each chord; and the
    index ``(K,)`` of each of ``pts`` among them."""
    tan = _circle_tangents(pts)
    out, at = [pts[:1]], [0]
    for i in range(len(pts) - 1):
        p0, p1 = pts[i], pts[i + 1]
        m = float(np.linalg.norm(p1 - p0))
        n = max(int(np.ceil(m / SAMPLE_SPACING_M)), 2)
        u = (np.arange(1, n + 1) / n)[:, None]
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        out.append(h00 * p0 + h10 * m * tan[i] + h01 * p1 + h11 * m * tan[i + 1])
        at.append(at[-1] + n)
    return np.concatenate(out), np.array(at)


def make_plan(plan_ego: np.ndarray, origin_pose: np.ndarray) -> TrackedPlan:
    """``plan_ego (T, 3)`` in the ego frame of ``origin_pose (3,)`` (world x, y, heading)."""
    world = poses_to_world(np.asarray(plan_ego, dtype=np.float64), origin_pose[:2],
                           float(origin_pose[2]))
    pts = np.concatenate([origin_pose[None, :2], world[:, :2]])  # (T + 1, 2)
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], step > _SAME_POINT_M])
    # each waypoint's index among the distinct points (a repeated point is the one before it)
    which = np.cumsum(keep) - 1
    distinct = pts[keep]
    if len(distinct) >= 2:
        dense, at_point = _hermite_path(distinct)
        sub = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        dense_s = np.concatenate([[0.0], np.cumsum(sub)])
        s_points = dense_s[at_point]
        end_dir = dense[-1] - dense[-2]
        end_dir /= max(float(np.linalg.norm(end_dir)), 1e-12)
    else:  # a plan that stays where it is
        dense, dense_s, s_points = distinct, np.zeros(1), np.zeros(1)
        end_dir = np.array([np.cos(origin_pose[2]), np.sin(origin_pose[2])])
    ext = dense[-1] + EXTENSION_M * end_dir
    path = np.concatenate([dense, ext[None]])
    path_s = np.concatenate([dense_s, [dense_s[-1] + EXTENSION_M]])
    times = np.concatenate([[0.0], PLAN_TIMES_S])
    return TrackedPlan(path, path_s, times, s_points[which])


def _project(path: np.ndarray, path_s: np.ndarray, xy: np.ndarray) -> float:
    if len(path) < 2:
        return 0.0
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


def pursuit_slip(phi_rad: float, dist_m: float, step_m: float, length_m: float) -> float:
    """The slip angle whose Euler path reaches a target at distance ``dist_m`` and bearing
    ``phi_rad`` from the body heading, for a vehicle that moves ``step_m`` per step.

    With the slip ``beta`` held, the positions lie on a circle of curvature ``2 sin(beta) / L``
    whose tangent is at ``beta - step sin(beta) / L`` from the heading
    (:func:`pad_sim.bicycle.travel_slip`); the target lies on it when the chord angle
    ``phi - tangent`` is ``asin(dist sin(beta) / L)``. Newton's method from the small-angle
    solution ``atan2(L sin(phi), dist - step + L cos(phi))``; ``step_m = 0`` is continuous-time
    pure pursuit, ``atan2(L sin(phi), dist + L cos(phi))``, exactly.
    """
    lw = float(length_m)
    beta = float(np.arctan2(lw * np.sin(phi_rad), dist_m - step_m + lw * np.cos(phi_rad)))
    if step_m == 0.0:
        return beta
    for _ in range(4):
        sb, cb = np.sin(beta), np.cos(beta)
        chord = np.clip(dist_m * sb / lw, -1.0 + 1e-9, 1.0 - 1e-9)
        f = phi_rad - beta + step_m * sb / lw - np.arcsin(chord)
        df = -1.0 + step_m * cb / lw - dist_m * cb / lw / np.sqrt(1.0 - chord * chord)
        beta = float(beta - f / df)
    return beta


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
    max_beta = float(slip_from_steering(cfg.max_steering_rad))
    if dist < 1e-9:
        beta = 0.0
    else:
        phi = float(wrap_angle(np.arctan2(d[1], d[0]) - pose[2]))
        beta = pursuit_slip(phi, dist, abs(speed_mps) * dt_s, length_m)
    beta = float(np.clip(beta, -max_beta, max_beta))
    steering = float(np.clip(steering_from_slip(beta), -cfg.max_steering_rad,
                             cfg.max_steering_rad))
    tau = cfg.speed_horizon_s
    s_ref, _ = plan_speed(plan, t_s + tau)
    accel = 2.0 * (s_ref - s_now - speed_mps * tau) / (tau * max(tau - dt_s, dt_s))
    accel = float(np.clip(accel, -cfg.max_brake_mps2, cfg.max_accel_mps2))
    accel = max(accel, -max(speed_mps, 0.0) / dt_s)  # stop, never reverse
    return accel, steering
