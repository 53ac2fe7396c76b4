"""Events: collision vs shapely on random boxes, at-fault rule, lane violation on crafted poses."""

from __future__ import annotations

import numpy as np
import shapely

from pad_sim.conventions import STATE_DIM, State
from pad_sim.envs.events import EV, EventChecker, at_fault, corners_of
from pad_sim.scene import MapGeometry


def row(x, y, h, v=10.0, length=5.0, width=2.0) -> np.ndarray:
    s = np.zeros(STATE_DIM)
    s[[State.X, State.Y, State.HEADING, State.SPEED, State.LENGTH, State.WIDTH, State.HEIGHT]] = (
        x, y, h, v, length, width, 1.5)
    return s


def straight_road() -> MapGeometry:
    """Two 4 m lanes along +x, x in [0, 200]: y in [-4, 0] and [0, 4]; solid outer edges,
    dashed centre line; route along the lower lane's centre."""
    xs = np.linspace(0.0, 200.0, 11)

    def line(y):
        return np.stack([xs, np.full_like(xs, y)], -1)

    lanes = tuple(np.concatenate([line(a), line(b)[::-1]]) for a, b in ((-4, 0), (0, 4)))
    return MapGeometry(centerlines=(line(-2.0), line(2.0)), solid_lines=(line(-4.0), line(4.0)),
                       dashed_lines=(line(0.0),), lane_polygons=lanes, route=line(-2.0))


def test_collision_agrees_with_shapely_on_random_boxes():
    rng = np.random.default_rng(0)
    checker = EventChecker(straight_road())
    agree = hits = 0
    for _ in range(400):
        ego = row(*rng.uniform([-3, -3, -np.pi], [3, 3, np.pi]),
                  length=rng.uniform(1, 6), width=rng.uniform(0.5, 3))
        others = np.stack([row(*rng.uniform([-6, -6, -np.pi], [6, 6, np.pi]),
                               length=rng.uniform(1, 6), width=rng.uniform(0.5, 3))
                           for _ in range(3)])
        hit, _, who = checker.collision(ego, others, np.array([4, 5, 6]))
        pe = shapely.Polygon(corners_of(ego))
        truth = [pe.intersects(shapely.Polygon(c)) for c in corners_of(others)]
        agree += hit == any(truth)
        hits += hit
        if hit:
            assert truth[who - 4]
    assert agree == 400 and 50 < hits < 350


def test_at_fault_rule():
    ego = row(0.0, 0.0, 0.0, v=10.0)
    assert not at_fault(ego, row(-4.5, 0.3, 0.0))  # rear-ended while ahead
    assert at_fault(ego, row(4.5, 0.0, 0.0))  # ego runs into the car ahead
    assert at_fault(ego, row(1.0, 2.0, 0.0))  # side swipe
    assert not at_fault(row(0.0, 0.0, 0.0, v=0.0), row(4.5, 0.0, 0.0))  # stopped ego


def test_lane_violation_on_crafted_positions():
    c = EventChecker(straight_road())

    def events(x, y, h):
        r, _ = c.step(row(x, y, h), np.zeros((0, STATE_DIM)), np.zeros(0, np.int64), None)
        return {k: r[i] for k, i in EV.items()}

    centred = events(50.0, -2.0, 0.0)
    assert centred["lane_violation"] == 0 and centred["off_road"] == 0
    # the centre point is on the road but the box corner crosses the solid edge at y = -4
    corner = events(50.0, -2.8, 0.0)  # box spans y in [-3.8, -1.8]: fine
    assert corner["lane_violation"] == 0
    over = events(50.0, -3.2, 0.0)  # box spans y in [-4.2, -2.2]: crosses the solid line
    assert over["lane_violation"] == 1 and over["off_road"] == 1
    # rotated in its lane: a corner reaches the edge even though the centre is 1.5 m inside
    rotated = events(50.0, -2.5, 0.3)
    assert rotated["lane_violation"] == 1
    # crossing the dashed centre line is a lane change, not a violation
    change = events(50.0, 0.0, 0.1)
    assert change["lane_violation"] == 0 and change["off_road"] == 0
    # wrong way: heading against both lanes
    assert events(50.0, -2.0, np.pi)["wrong_way"] == 1 and centred["wrong_way"] == 0


def test_route_progress_is_monotone_arc_length():
    c = EventChecker(straight_road())
    p = c.progress(row(30.0, -2.5, 0.0), None)
    assert abs(p - 30.0) < 1e-9
    assert c.progress(row(25.0, -2.0, 0.0), p) == p  # going back does not undo progress
    assert abs(c.progress(row(41.0, -1.0, 0.0), p) - 41.0) < 1e-9


def test_solid_line_crossing_agrees_with_shapely_on_random_boxes():
    rng = np.random.default_rng(1)
    road = straight_road()
    c = EventChecker(road)
    lines = shapely.MultiLineString([list(map(tuple, line)) for line in road.solid_lines])
    for _ in range(300):
        ego = row(rng.uniform(0, 200), rng.uniform(-7, 7), rng.uniform(-np.pi, np.pi),
                  length=rng.uniform(1, 6), width=rng.uniform(0.5, 3))
        truth = shapely.Polygon(corners_of(ego)).intersects(lines)
        assert c.crosses_solid(ego) == truth


def test_corners_match_geometry_box_corners():
    from pad_sim.geometry import box_corners

    rng = np.random.default_rng(2)
    rows = np.stack([row(*rng.uniform(-9, 9, 3), length=rng.uniform(1, 6)) for _ in range(5)])
    ref = box_corners(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 4], rows[:, 5])
    assert np.allclose(corners_of(rows), ref) and np.allclose(corners_of(rows[0]), ref[0])
