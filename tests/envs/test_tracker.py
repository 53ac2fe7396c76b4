"""Tracker known answers on highway-env's own kinematic bicycle."""

from __future__ import annotations

import numpy as np

from pad_sim.conventions import PLAN_TIMES_S
from pad_sim.envs.tracker import control, make_plan, plan_speed
from pad_sim.geometry import poses_to_ego


class Bicycle:
    """highway-env's Vehicle.step in the PAD frame (steering CCW-positive, as the tracker's)."""

    def __init__(self, x, y, h, v, length=5.0):
        self.x, self.y, self.h, self.v, self.length, self.delta = x, y, h, v, length, 0.0

    def step(self, accel, delta, dt):
        self.delta = delta
        beta = np.arctan(0.5 * np.tan(delta))
        self.x += self.v * np.cos(self.h + beta) * dt
        self.y += self.v * np.sin(self.h + beta) * dt
        self.h += self.v * np.sin(beta) / (self.length / 2) * dt
        self.v += accel * dt

    @property
    def pose(self):
        return np.array([self.x, self.y, self.h])


def test_plan_speed_from_waypoint_spacing():
    plan = np.zeros((6, 3))
    plan[:, 0] = 10.0 * PLAN_TIMES_S
    tp = make_plan(plan, np.zeros(3))
    assert np.allclose(plan_speed(tp, 0.25), (2.5, 10.0))
    assert np.allclose(plan_speed(tp, 3.5), (35.0, 10.0))


def test_straight_constant_speed_is_tracked_exactly():
    car = Bicycle(3.0, -2.0, 0.7, 12.0)
    plan = np.zeros((6, 3))
    plan[:, 0] = 12.0 * PLAN_TIMES_S
    tp = make_plan(plan, car.pose)
    for k in range(30):
        a, d = control(tp, car.pose, car.v, 0.1 * k, 0.1, car.length)
        assert abs(a) < 1e-9 and abs(d) < 1e-12
        car.step(a, d, 0.1)
    expected = np.array([3.0, -2.0]) + 12.0 * 3.0 * np.array([np.cos(0.7), np.sin(0.7)])
    assert np.allclose([car.x, car.y], expected, atol=1e-9)
    assert abs(car.v - 12.0) < 1e-9


def test_circle_plan_converges_to_the_circle_radius():
    radius, speed, dt = 30.0, 8.0, 0.1
    car = Bicycle(radius + 1.0, 0.0, np.pi / 2, speed)  # starts 1 m outside the circle
    radii = []
    for k in range(600):
        if k % 5 == 0:  # re-plan at 2 Hz: points on the circle ahead of the car's projection
            phi0 = np.arctan2(car.y, car.x)
            phi = phi0 + speed * PLAN_TIMES_S / radius
            world = np.stack([radius * np.cos(phi), radius * np.sin(phi), phi + np.pi / 2], -1)
            tp = make_plan(poses_to_ego(world, car.pose[:2], car.h), car.pose)
            t0 = k
        a, d = control(tp, car.pose, car.v, dt * (k - t0), dt, car.length)
        car.step(a, d, dt)
        radii.append(np.hypot(car.x, car.y))
    tail = np.array(radii[-200:])
    assert np.abs(tail - radius).max() < 0.05 * 1.0 + 0.02  # within 7 cm of the 30 m circle
    assert abs(car.v - speed) < 0.1


def test_stop_plan_stops_without_reversing():
    car = Bicycle(0.0, 0.0, 0.0, 5.0)
    plan = np.zeros((6, 3))
    plan[:, 0] = 2.0  # stop 2 m ahead
    tp = make_plan(plan, car.pose)
    for k in range(60):
        a, d = control(tp, car.pose, car.v, 0.1 * k, 0.1, car.length)
        car.step(a, d, 0.1)
        assert car.v >= -1e-12
    assert car.v < 1e-6 and car.x < 3.5
