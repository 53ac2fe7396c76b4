"""highway-env's kinematic bicycle, in the PAD (ISO) frame: the one place for its relations.

highway-env's ``Vehicle.step`` (1.12) takes the box centre as the reference point, half the
length ``L`` to each axle, and a front steering angle ``delta``:

- slip angle ``beta = atan(tan(delta) / 2)``: the centre moves along ``heading + beta``;
- yaw rate ``v sin(beta) / (L / 2)``;
- so the centre's path has curvature ``kappa = 2 sin(beta) / L`` (per metre travelled the
  heading turns by ``kappa``), and with a constant steering the centre drives a circle of that
  curvature tangent to ``heading + beta``, not to ``heading``.

A plan's path therefore starts along the ego's direction of travel, and on a curve the body
heading lags the path's tangent. highway-env integrates with Euler steps of ``dt``: the centre
moves along the straight chord ``heading + beta`` for a whole step, then the heading turns by
``omega dt``. With a constant steering the positions lie on a circle whose tangent at each of
them is the chord direction minus half the turn, ``heading + beta - omega dt / 2`` (``omega = v
kappa``): :func:`travel_slip` is that angle from the body heading to the tangent, ``asin(kappa
L / 2) - v kappa dt / 2``. At 30 m/s on a 0.02 1/m curve the half-turn term (0.03 rad) is larger
than what remains of the slip (0.02 rad), so the continuous-time slip alone over-steers.
Steering here is counter-clockwise positive (ISO); highway-env's is clockwise positive (its y
axis points right), so the env negates it.

Pure numpy; SI units.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MAX_STEERING_RAD",
    "VEHICLE_LENGTH_M",
    "curvature_from_steering",
    "max_curvature",
    "slip_from_curvature",
    "slip_from_steering",
    "steering_from_slip",
    "step",
    "travel_slip",
]

VEHICLE_LENGTH_M = 5.0
"""highway-env's ``Vehicle.LENGTH``: the box length, also the axle distance of its bicycle."""
MAX_STEERING_RAD = np.pi / 3
"""highway-env's ``ControlledVehicle.MAX_STEERING_ANGLE``."""


def slip_from_steering(delta_rad: np.ndarray | float) -> np.ndarray | float:
    """``beta = atan(tan(delta) / 2)`` [rad]."""
    return np.arctan(0.5 * np.tan(delta_rad))


def steering_from_slip(beta_rad: np.ndarray | float) -> np.ndarray | float:
    """Inverse of :func:`slip_from_steering`: ``delta = atan(2 tan(beta))`` [rad]."""
    return np.arctan(2.0 * np.tan(beta_rad))


def curvature_from_steering(delta_rad: np.ndarray | float,
                            length_m: float = VEHICLE_LENGTH_M) -> np.ndarray | float:
    """Curvature of the centre's path ``2 sin(beta) / L`` [1/m] for a steering angle."""
    return 2.0 * np.sin(slip_from_steering(delta_rad)) / length_m


def max_curvature(length_m: float = VEHICLE_LENGTH_M,
                  max_steering_rad: float = MAX_STEERING_RAD) -> float:
    """The tightest curvature the steering limit allows [1/m] (0.262 for highway-env's car)."""
    return float(curvature_from_steering(max_steering_rad, length_m))


def slip_from_curvature(kappa_1pm: np.ndarray | float,
                        length_m: float = VEHICLE_LENGTH_M) -> np.ndarray | float:
    """The slip angle ``beta = asin(kappa L / 2)`` [rad] at which the centre's path has curvature
    ``kappa``: the angle from the body heading to the direction of travel (``kappa L / 2`` is
    clipped to [-1, 1])."""
    return np.arcsin(np.clip(0.5 * np.asarray(kappa_1pm, dtype=np.float64) * length_m, -1.0, 1.0))


def travel_slip(kappa_1pm: np.ndarray | float, speed_mps: np.ndarray | float, dt_s: float,
                length_m: float = VEHICLE_LENGTH_M) -> np.ndarray | float:
    """Angle [rad] from the body heading to the tangent of the path the centre traces under a
    constant steering with curvature ``kappa``, at ``speed`` with Euler steps of ``dt_s``:
    ``asin(kappa L / 2) - v kappa dt / 2`` (the continuous slip when ``dt_s = 0``)."""
    kappa = np.asarray(kappa_1pm, dtype=np.float64)
    return slip_from_curvature(kappa, length_m) - 0.5 * np.asarray(speed_mps) * kappa * dt_s


def step(pose: np.ndarray, speed_mps: float, accel_mps2: float, delta_rad: float, dt_s: float,
         length_m: float = VEHICLE_LENGTH_M) -> tuple[np.ndarray, float]:
    """One Euler step of ``Vehicle.step``: ``(pose (3,) world (x, y, heading), speed)`` after
    ``dt_s`` with the command held (the position moves along ``heading + beta`` at the old speed,
    then the heading turns, then the speed changes: highway-env's order)."""
    x, y, h = (float(v) for v in pose)
    beta = float(slip_from_steering(delta_rad))
    x += speed_mps * np.cos(h + beta) * dt_s
    y += speed_mps * np.sin(h + beta) * dt_s
    h += speed_mps * np.sin(beta) / (0.5 * length_m) * dt_s
    return np.array([x, y, h]), float(speed_mps + accel_mps2 * dt_s)
