"""YieldingIDMVehicle: yields at a crossing where IDM does not, cruises on a free road, caps speed
on curves, is deterministic and isolated from highway-env's class-attribute mutations."""

from __future__ import annotations

import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from highway_env.road.lane import CircularLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

from pad_sim.envs.expert_driver import YieldingConfig, YieldingIDMVehicle

DT = 0.1


def _crossing_road() -> Road:
    """Two straight one-lane roads crossing at the origin: "w"->"e" (x axis), "s"->"n" (y axis)."""
    net = RoadNetwork()
    net.add_lane("w", "e", StraightLane([-100.0, 0.0], [100.0, 0.0], speed_limit=20.0))
    net.add_lane("s", "n", StraightLane([0.0, -100.0], [0.0, 100.0], speed_limit=20.0))
    return Road(network=net, np_random=np.random.RandomState(0))


def _crossing_scene(ego_cls: type[IDMVehicle], other_before_m: float = 25.0,
                    other_speed: float = 8.0):
    """Ego 30 m before the crossing at 8 m/s; a car ``other_before_m`` before it on the other
    road at ``other_speed``. With the defaults both reach the crossing at about 3.5 s.
    """
    road = _crossing_road()
    ego = ego_cls(road, road.network.get_lane(("w", "e", 0)).position(70.0, 0.0), heading=0.0,
                  speed=8.0, target_speed=8.0, enable_lane_change=False)
    other = IDMVehicle(road, road.network.get_lane(("s", "n", 0)).position(100 - other_before_m,
                                                                            0.0),
                       heading=np.pi / 2, speed=other_speed, target_speed=other_speed,
                       enable_lane_change=False)
    road.vehicles.extend([ego, other])
    return road, ego, other


def _simulate(road: Road, seconds: float) -> np.ndarray:
    """Step the road; returns the states (S, V, 4) [x, y, heading, speed] after each step."""
    states = []
    for _ in range(int(round(seconds / DT))):
        road.act()
        road.step(DT)
        states.append([[*v.position, v.heading, v.speed] for v in road.vehicles])
    return np.array(states)


def test_yields_at_crossing_where_idm_does_not():
    road, ego, other = _crossing_scene(YieldingIDMVehicle)
    states = _simulate(road, 10.0)
    ego_x, other_y = states[:, 0, 0], states[:, 1, 1]
    assert not ego.crashed and not other.crashed
    # While the crossing car is within a car length + widths of the crossing, the ego's front
    # bumper stays out of the other road's corridor (x < -1 m, the other car's half width).
    occupied = np.abs(other_y) < (other.LENGTH / 2 + ego.WIDTH / 2 + 0.5)
    assert occupied.any()
    assert np.max(ego_x[occupied] + ego.LENGTH / 2) < -other.WIDTH / 2
    # It slowed down to let the other car pass first...
    assert np.min(states[:, 0, 3]) < 6.0
    assert any(c.kind == "yield" for c in ego.last_conflicts) or ego_x[-1] > 0
    # ...and then went on across.
    assert ego_x[-1] > 10.0

    road, ego, other = _crossing_scene(IDMVehicle)
    states = _simulate(road, 10.0)
    # Plain IDM does not see the crossing car: it keeps its speed into the crossing and collides.
    assert ego.crashed
    assert np.min(states[:, 0, 3][: int(2.5 / DT)]) > 7.9


def test_stops_for_slow_crossing_car_then_goes():
    """A car crawls across (2 m/s from 8 m before the crossing): the expert brakes early, comes
    to a stop with its front bumper before the crossing road, never reverses, then crosses."""
    road, ego, other = _crossing_scene(YieldingIDMVehicle, other_before_m=8.0, other_speed=2.0)
    states = _simulate(road, 15.0)
    speed, x = states[:, 0, 3], states[:, 0, 0]
    assert not ego.crashed
    assert speed.min() < 0.2 and speed.min() >= 0.0
    stop = int(np.argmin(speed))
    lane_half_width = 2.0
    assert x[stop] + ego.LENGTH / 2 < -lane_half_width
    assert abs(states[stop, 1, 1]) < other.LENGTH / 2 + ego.WIDTH / 2  # the car is crossing
    assert speed[int(1.0 / DT)] < 7.0  # braking well before plain IDM would see the car
    assert x[-1] > 20.0


def test_free_road_reaches_target_speed():
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0.0, 0.0], [2000.0, 0.0], speed_limit=40.0))
    road = Road(network=net, np_random=np.random.RandomState(0))
    ego = YieldingIDMVehicle(road, [10.0, 0.0], speed=10.0, target_speed=20.0)
    road.vehicles.append(ego)
    states = _simulate(road, 30.0)
    assert states[-1, 0, 3] == pytest.approx(20.0, abs=0.3)
    assert ego.last_conflicts == ()
    assert np.allclose(states[:, 0, 1], 0.0, atol=1e-9)  # stays on the lane centre
    assert np.all(np.diff(states[:, 0, 3]) > -1e-9)  # never brakes on a free road


def test_curve_speed_cap():
    radius = 20.0
    net = RoadNetwork()
    net.add_lane("a", "b", CircularLane([0.0, 0.0], radius, 0.0, 6.0, clockwise=True,
                                        speed_limit=30.0))
    road = Road(network=net, np_random=np.random.RandomState(0))
    lane = net.get_lane(("a", "b", 0))
    cfg = YieldingConfig(max_lateral_accel_mps2=2.5)
    ego = YieldingIDMVehicle(road, lane.position(1.0, 0.0), heading=lane.heading_at(1.0),
                             speed=5.0, target_speed=15.0, config=cfg)
    road.vehicles.append(ego)
    states = _simulate(road, 15.0)
    v_cap = np.sqrt(2.5 / (1.0 / radius))  # 7.07 m/s
    assert ego.last_desired_speed == pytest.approx(v_cap, rel=0.02)
    assert states[-1, 0, 3] == pytest.approx(v_cap, abs=0.3)
    assert np.max(states[:, 0, 3]) < v_cap + 0.3


def test_deterministic():
    runs = []
    for _ in range(2):
        road, _, _ = _crossing_scene(YieldingIDMVehicle)
        runs.append(_simulate(road, 8.0))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_isolated_from_idm_class_mutation(monkeypatch):
    road, ego, _ = _crossing_scene(YieldingIDMVehicle)
    reference = _simulate(road, 6.0)
    # intersection-v0 does this to its "other_vehicles_type" (IDMVehicle) on every reset
    monkeypatch.setattr(IDMVehicle, "DISTANCE_WANTED", 7.0)
    monkeypatch.setattr(IDMVehicle, "COMFORT_ACC_MAX", 6.0)
    monkeypatch.setattr(IDMVehicle, "COMFORT_ACC_MIN", -3.0)
    road, ego, other = _crossing_scene(YieldingIDMVehicle)
    mutated = _simulate(road, 6.0)
    # the ego's own trajectory is unchanged (the other car, a plain IDMVehicle, may differ)
    np.testing.assert_array_equal(reference[:, 0], mutated[:, 0])
    assert YieldingIDMVehicle.DISTANCE_WANTED == 10.0
    assert ego.yield_config == YieldingConfig()


def test_config_validation():
    with pytest.raises(ValueError, match="gap_acceptance_s"):
        YieldingConfig(gap_acceptance_s=-1.0)
    with pytest.raises(ValueError, match="horizon_s"):
        YieldingConfig(horizon_s=0.0)
    road = _crossing_road()
    with pytest.raises(ValueError, match="YieldingConfig"):
        YieldingIDMVehicle(road, [0.0, 0.0], config={"horizon_s": 5.0})


def _replace_ego(env) -> YieldingIDMVehicle:
    base = env.unwrapped
    old = base.vehicle
    new = YieldingIDMVehicle.create_from(old)
    base.road.vehicles[base.road.vehicles.index(old)] = new
    base.vehicle = new
    return new


@pytest.mark.parametrize("seed", [3, 5, 8])
def test_roundabout_seeds_where_idm_collides(seed):
    """highway-env roundabout-v0 seeds where its IDM ego collides (measured): the expert does not
    and still enters and leaves the roundabout."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("roundabout-v0", config={"simulation_frequency": 10,
                                                "policy_frequency": 1, "duration": 25})
        env.reset(seed=seed)
    ego = _replace_ego(env)
    assert ego.route and ego.route[-1][1] == "nxs"
    for _ in range(25):
        env.step(None)
        assert env.unwrapped.vehicle is ego
        if ego.crashed or ego.lane_index[:2] == ("nx", "nxs"):
            break
    env.close()
    assert not ego.crashed
    assert ego.lane_index[:2] == ("nx", "nxs")


def _arrival_times_on_arrays(self, sigma, v_lim, accel):
    """The arrival times as first written (the sweeps on numpy arrays element by element): the
    reference the Python-float sweeps must equal bit for bit."""
    import math
    decel = self.yield_config.curve_decel_mps2
    times = np.zeros(sigma.size)
    k0 = int(np.searchsorted(sigma, 0.0))
    if k0 >= sigma.size:
        return times
    ds = np.diff(sigma[k0:])
    v = np.minimum(v_lim[k0:].astype(float), np.inf)
    v[0] = max(self.speed, 0.0)
    for k in range(ds.size):
        v[k + 1] = min(v[k + 1], math.sqrt(v[k] ** 2 + 2 * accel * ds[k]))
    for k in range(ds.size - 1, 0, -1):
        v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2 * decel * ds[k]))
    mean_v = np.maximum(0.5 * (v[:-1] + v[1:]), 1e-3)
    times[k0 + 1:] = np.cumsum(ds / mean_v)
    return times


def test_arrival_times_known_answer_and_equal_to_the_array_sweeps():
    _, ego, _ = _crossing_scene(YieldingIDMVehicle)
    ego.speed = 10.0
    sigma = np.arange(-5.0, 60.0, 0.5)
    # at the speed limit already, no acceleration room: constant 10 m/s, t = sigma / 10 ahead
    t = ego._arrival_times(sigma, np.full(sigma.size, 10.0), 2.0)
    ahead = sigma >= 0
    assert np.allclose(t[ahead], sigma[ahead] / 10.0) and (t[~ahead] == 0).all()
    # random limits and speeds: bit for bit the array sweeps
    rng = np.random.default_rng(0)
    for _ in range(200):
        ego.speed = float(rng.uniform(0.0, 30.0))
        v_lim = rng.uniform(0.5, 30.0, sigma.size)
        accel = float(rng.uniform(0.1, 4.0))
        assert np.array_equal(ego._arrival_times(sigma, v_lim, accel),
                              _arrival_times_on_arrays(ego, sigma, v_lim, accel))
