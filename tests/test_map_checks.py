"""One box-versus-map definition: pad_sim.map_checks against an independent shapely computation,
and the same answers through its three call sites (events, open-loop metric, training loss)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pad_sim.conventions import STATE_DIM, State
from pad_sim.geometry import box_corners, poses_to_ego
from pad_sim.map_checks import MapChecks, box_violations, on_drivable


def _truth(corners, polygons, lines):
    area = shapely.union_all([shapely.Polygon(p) for p in polygons])
    solid = shapely.MultiLineString([shapely.LineString(x) for x in lines])
    off = np.array([not all(area.intersects(shapely.Point(*c)) for c in box) for box in corners])
    cross = np.array([shapely.Polygon(box).intersects(solid) for box in corners])
    return off, cross


def test_box_violations_match_shapely_on_random_boxes():
    # an L of two overlapping lanes and a disjoint square; solid lines along some edges
    polygons = [np.array([[0, 0], [40, 0], [40, 4], [0, 4.0]]),
                np.array([[36, 0], [40, 0], [40, 30], [36, 30.0]]),
                np.array([[10, 10], [20, 10], [20, 20], [10, 20.0]])]
    lines = [np.array([[0, 0], [40, 0.0]]), np.array([[0, 4], [36, 4], [36, 30.0]])]
    checks = MapChecks.build(polygons, lines)
    rng = np.random.default_rng(0)
    p = rng.uniform([-2, -2, -np.pi, 1, 0.5], [42, 32, np.pi, 6, 3], (2000, 5))
    corners = box_corners(*p.T)
    off, cross = box_violations(corners, checks)
    t_off, t_cross = _truth(corners, polygons, lines)
    assert np.array_equal(off, t_off) and np.array_equal(cross, t_cross)
    assert 100 < (~off).sum() < 1900 and 100 < cross.sum() < 1900  # both answers occur
    # shapes, and a point on an edge is on the road
    off2, cross2 = box_violations(corners.reshape(40, 50, 4, 2), checks)
    assert off2.shape == (40, 50) and np.array_equal(off2.ravel(), off)
    assert on_drivable(np.array([[40.0, 10.0], [40.1, 10.0]]), checks).tolist() == [True, False]


def test_bad_input_raises():
    checks = MapChecks.build([np.array([[0, 0], [1, 0], [1, 1.0]])], [])
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 2\)"):
        box_violations(np.zeros((3, 2)), checks)
    with pytest.raises(ValueError, match="finite"):
        box_violations(np.full((1, 4, 2), np.nan), checks)
    with pytest.raises(ValueError, match=r"lane_polygons\[0\]"):
        MapChecks.build([np.zeros((4, 3))], [])
    empty = MapChecks.build([], [])
    off, cross = box_violations(np.zeros((2, 4, 2)), empty)
    assert not off.any() and not cross.any()  # no map information: no violation


def test_events_metrics_and_loss_agree_on_a_real_map():
    """The same boxes (5 m x 2 m, the loss's ego box) near the ego of a roundabout log, through
    EventChecker (world), metrics.box_lane_violation (world) and losses.violation_flags (ego
    frame, from the frame's cropped labels)."""
    from pad_sim.bench.metrics import MapIndex, box_lane_violation
    from pad_sim.envs.events import EventChecker
    from pad_sim.envs.labels import frame_labels
    from pad_sim.envs.pad_env import PadEnv
    from pad_sim.train.losses import LossConfig, violation_flags

    env = PadEnv(scenario="roundabout", vehicles_count=1)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros((6, 3), np.float32))
    log = env.episode_log()
    step = 10
    ego = log.states[step, 0]
    rng = np.random.default_rng(1)
    n = 40 * 6
    world = np.stack([ego[State.X] + rng.uniform(-25, 25, n),
                      ego[State.Y] + rng.uniform(-25, 25, n),
                      rng.uniform(-np.pi, np.pi, n)], -1)  # (n, 3) world poses
    cfg = LossConfig()
    rows = np.zeros((n, STATE_DIM))
    rows[:, [State.X, State.Y, State.HEADING]] = world
    rows[:, State.LENGTH], rows[:, State.WIDTH] = cfg.ego_length_m, cfg.ego_width_m
    checker = EventChecker(log.map)
    events = np.array([checker.lane_violation(r) for r in rows])
    corners = box_corners(world[:, 0], world[:, 1], world[:, 2], cfg.ego_length_m, cfg.ego_width_m)
    metric = box_lane_violation(corners, MapIndex.build(log))
    labels = frame_labels(log, step)
    negatives = poses_to_ego(world, ego[[State.X, State.Y]], float(ego[State.HEADING]))
    f = violation_flags(negatives.reshape(40, 6, 3), {**labels, "actor_future_valid":
                        np.zeros_like(labels["actor_future_valid"])}, cfg)
    loss = (f["lane"] | f["drivable"]).ravel()
    assert np.array_equal(events, metric) and np.array_equal(events, loss)
    assert 20 < events.sum() < n - 20  # both answers occur
