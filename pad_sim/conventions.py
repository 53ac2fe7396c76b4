"""The one place for PAD's conventions: frames, units, state columns, planning horizon.

Frames (ISO 8855): x forward, y left, z up; heading counter-clockwise from +x, radians.
highway-env's world has +y to the driver's right (screen y down), so its y and heading are
negated. :func:`from_highway` / :func:`to_highway` are the only conversion points.

Units: metres, seconds, m/s, radians.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

PLAN_STEPS = 6
"""T: waypoints in a plan / forecast."""
PLAN_DT_S = 0.5
"""Spacing of plan / forecast waypoints [s]; T * dt = 3 s horizon."""
PLAN_TIMES_S = PLAN_DT_S * np.arange(1, PLAN_STEPS + 1)
"""Times of the waypoints after the planning instant [s], shape (T,)."""
ACTION_LOW = np.array([-20.0, -60.0, -2 * np.pi], dtype=np.float32)
ACTION_HIGH = np.array([150.0, 60.0, 2 * np.pi], dtype=np.float32)
"""Bounds of one waypoint (x [m], y [m], heading [rad]) of PAD-v0's action Box: what the env
accepts (:func:`pad_sim.envs.pad_env.validate_action`) and agents' plans are checked against
(:meth:`pad_sim.agents.base.Agent.act`). Headings are unwrapped angles from the planning
instant: a tight turn at low speed passes pi within 3 s, never a full turn each way."""


def outside_action_space(plan: np.ndarray) -> str | None:
    """What puts a finite ``(T, 3)`` plan outside the action space's bounds, e.g. ``"waypoint 3
    x = 1e+06 m is outside the action space [-20, 150] m"`` (the first such waypoint); None when
    it is inside. The one check of the env's actions and of agents' plans."""
    out = (plan < ACTION_LOW) | (plan > ACTION_HIGH)
    if not out.any():
        return None
    t, k = np.argwhere(out)[0]
    name, unit = (("x", "m"), ("y", "m"), ("heading", "rad"))[k]
    return (f"waypoint {t} {name} = {plan[t, k]:g} {unit} is outside the action space "
            f"[{ACTION_LOW[k]:g}, {ACTION_HIGH[k]:g}] {unit}")


LIDAR_SWEEPS = 10
"""T': past LiDAR sweeps in an observation."""


class State(IntEnum):
    """Columns of a vehicle state row, in the PAD (ISO) world frame."""

    X = 0  # [m]
    Y = 1  # [m]
    HEADING = 2  # [rad], CCW from +x
    SPEED = 3  # [m/s], signed along heading
    LENGTH = 4  # [m]
    WIDTH = 5  # [m]
    HEIGHT = 6  # [m]


STATE_DIM = len(State)


class Waypoint(IntEnum):
    """Columns of a trajectory waypoint (x, y, heading) in the ego frame at planning time."""

    X = 0
    Y = 1
    HEADING = 2


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def from_highway(
    xy: np.ndarray, heading: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray | float]:
    """highway-env world (x, y right, heading CW) -> PAD world (x, y left, heading CCW)."""
    xy = np.array(xy, dtype=np.float64, copy=True)  # highway-env updates positions in place
    xy[..., 1] *= -1.0
    return xy, -np.asarray(heading, dtype=np.float64)


def to_highway(
    xy: np.ndarray, heading: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray | float]:
    """PAD world -> highway-env world (the inverse of :func:`from_highway`; it is an involution)."""
    return from_highway(xy, heading)
