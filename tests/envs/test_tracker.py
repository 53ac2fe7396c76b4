"""Tracker known answers on highway-env's own kinematic bicycle (:mod:`pad_sim.bicycle`,
checked against ``Vehicle.step`` itself): re-planned circles, a lane change and a stop."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim import bicycle
from pad_sim.conventions import PLAN_TIMES_S, from_highway
from pad_sim.envs.tracker import control, make_plan, plan_speed
from pad_sim.geometry import poses_to_ego
from pad_sim.sampler import Family, SamplerConfig, TrajectorySampler

DT = 0.1
FINE_S = PLAN_TIMES_S[-1] * np.arange(1, 31) / 30  # the plan's horizon at the simulation rate


class Bicycle:
    """highway-env's Vehicle.step in the PAD frame (steering CCW-positive, as the tracker's)."""

    def __init__(self, x, y, h, v, length=5.0):
        self.x, self.y, self.h, self.v, self.length, self.delta = x, y, h, v, length, 0.0

    def step(self, accel, delta, dt):
        self.delta = delta
        (self.x, self.y, self.h), self.v = bicycle.step(self.pose, self.v, accel, delta, dt,
                                                        self.length)

    @property
    def pose(self):
        return np.array([self.x, self.y, self.h])


def test_bicycle_step_is_highway_envs():
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle

    road = Road(RoadNetwork.straight_road_network(2))
    hw = Vehicle(road, np.array([10.0, 4.0]), heading=0.3, speed=12.0)
    car = Bicycle(10.0, -4.0, -0.3, 12.0)  # the same state in the PAD frame (y, heading negated)
    for k in range(20):
        accel, delta = 0.5 - 0.1 * k, 0.02 * (k % 7) - 0.05
        hw.act({"acceleration": accel, "steering": -delta})
        hw.step(DT)
        car.step(accel, delta, DT)
        xy, h = from_highway(hw.position, hw.heading)
        np.testing.assert_allclose([car.x, car.y, car.h, car.v], [*xy, h, hw.speed], atol=1e-12)


def test_travel_slip_is_the_tangent_of_the_euler_path():
    # constant steering: the positions lie on a circle; its tangent at the start is at
    # travel_slip from the heading (the chord of the first step is at beta)
    for v, kappa in [(5.0, 0.1), (10.0, 0.05), (30.0, 0.02)]:
        delta = float(bicycle.steering_from_slip(bicycle.slip_from_curvature(kappa)))
        pts = [np.zeros(3)]
        for _ in range(3):
            pts.append(bicycle.step(pts[-1], v, 0.0, delta, DT)[0])
        a, b, c = (p[:2] for p in pts[:3])
        # circumcentre of the first three positions, then the tangent at the first one
        d = 2 * ((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        ux = ((c - a)[1] * (b - a) @ (b - a) - (b - a)[1] * (c - a) @ (c - a)) / d
        uy = ((b - a)[0] * (c - a) @ (c - a) - (c - a)[0] * (b - a) @ (b - a)) / d
        tangent = np.arctan2(-ux, uy)  # perpendicular to the radius, turning left
        assert abs(tangent - bicycle.travel_slip(kappa, v, DT)) < 1e-6
        assert abs(np.hypot(ux, uy) * kappa - 1.0) < 1e-3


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
    assert car.v < 1e-6 and 1.7 < car.x < 2.3  # where the plan stops


def _circle_run(speed, kappa):
    """Drive 3 s re-planning every 0.5 s the sampler's circle anchor (the ego's own curvature
    and speed, as an agent sees them): (realised / planned heading change, max distance [m] from
    the circle the first plan lies on)."""
    sampler = TrajectorySampler(SamplerConfig(num_samples=4), 0)
    car = Bicycle(0.0, 0.0, 0.0, speed)
    beta = bicycle.travel_slip(kappa, speed, DT)
    centre = np.array([-np.sin(beta), np.cos(beta)]) / kappa  # tangent at the start: beta
    lateral = []
    for k in range(30):
        if k % 5 == 0:
            now = kappa if k == 0 else float(bicycle.curvature_from_steering(car.delta))
            tp = make_plan(sampler.sample(car.v, now)[2], car.pose)
            t0 = k
        a, d = control(tp, car.pose, car.v, DT * (k - t0), DT, car.length)
        car.step(a, d, DT)
        lateral.append(abs(np.hypot(car.x - centre[0], car.y - centre[1]) - 1.0 / abs(kappa)))
    return car.h / (kappa * speed * 3.0), max(lateral)


@pytest.mark.parametrize("speed", [5.0, 10.0, 20.0, 30.0])
@pytest.mark.parametrize("lat_accel", [0.5, 2.0, -4.0, 5.0])
def test_replanned_circles_realise_the_planned_heading_change(speed, lat_accel):
    # curvatures from 0.2 1/m (5 m/s, 5 m/s^2: the sampler's limit) to 0.0006 1/m
    ratio, lateral = _circle_run(speed, lat_accel / speed**2)
    assert abs(ratio - 1.0) < 0.05
    assert lateral < 0.2


@pytest.mark.parametrize("speed", [5.0, 10.0, 20.0, 30.0])
def test_lane_change_is_executed_as_planned(speed):
    cfg = SamplerConfig(num_samples=20, frac_straight=0.0, frac_circle=0.0, frac_clothoid=0.0,
                        frac_lane_change=1.0, include_anchors=False, lane_change_offsets_m=(3.5,),
                        lane_change_jitter_m=0.0, lane_change_span=(0.7, 0.7))
    plans = TrajectorySampler(cfg, 0).sample_detailed(speed, 0.0)
    fine = TrajectorySampler(cfg, 0, times_s=FINE_S).sample_detailed(speed, 0.0)
    i = int(np.argmin(np.abs(plans.accel_mps2)))  # the one closest to constant speed
    assert plans.family[i] == Family.LANE_CHANGE and plans.poses[i, -1, 1] > 1.5
    car = Bicycle(0.0, 0.0, 0.0, speed)
    tp = make_plan(plans.poses[i], car.pose)
    path = fine.poses[i, :, :2]
    for k in range(30):
        a, d = control(tp, car.pose, car.v, DT * k, DT, car.length)
        car.step(a, d, DT)
        assert np.linalg.norm(car.pose[:2] - path[k]) < 0.2  # on the path, on time
    assert abs(car.h - plans.poses[i, -1, 2]) < 0.05  # straightened out
