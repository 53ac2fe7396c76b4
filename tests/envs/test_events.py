"""Events: collision vs shapely on random boxes, at-fault rule, lane violation on crafted poses."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import shapely

from pad_sim.conventions import STATE_DIM, State
from pad_sim.envs.events import EV, EventChecker, at_fault, contact_normal, corners_of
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


def test_at_fault_rule_from_relative_motion():
    """Hand-built states one step (0.1 s) apart: who moved into whom along the contact normal."""
    ego_prev, ego = row(-1.0, 0.0, 0.0), row(0.0, 0.0, 0.0)  # 10 m/s along +x
    # pushed into: a car alongside (y = 2.6 -> 1.9) is shoved sideways into the ego's flank
    assert not at_fault(ego, row(1.0, 1.9, 0.0), ego_prev, row(0.0, 2.6, 0.0))
    # the old position-only rule blamed the ego for this one (the other's centre is ahead)
    assert not at_fault(ego, row(1.0, 1.9, 0.0))
    # rear-ended: the car behind closes 1.5 m per step, the ego moves away from it
    assert not at_fault(ego, row(-4.8, 0.2, 0.0, v=15.0), ego_prev, row(-6.3, 0.2, 0.0, v=15.0))
    # head-on: both approach at the same rate -> the ego's fault
    assert at_fault(ego, row(4.9, 0.1, np.pi), ego_prev, row(5.9, 0.1, np.pi))
    # the ego drives into a stopped car ahead
    assert at_fault(ego, row(4.9, 0.3, 0.0, v=0.0), ego_prev, row(4.9, 0.3, 0.0, v=0.0))
    # the ego changes lanes into a car alongside (it moves 0.5 m sideways, the other does not)
    assert at_fault(row(0.0, 0.0, 0.3), row(1.0, 2.1, 0.0), row(-1.0, -0.5, 0.3),
                    row(0.0, 2.1, 0.0))
    # hit while stopped
    stopped = row(0.0, 0.0, 0.0, v=0.0)
    assert not at_fault(stopped, row(4.5, 0.0, np.pi), stopped, row(5.5, 0.0, np.pi))
    with pytest.raises(ValueError, match="both"):
        at_fault(ego, row(4.5, 0.0, 0.0), ego_prev, None)


def test_at_fault_on_batches_equals_the_rule_row_by_row():
    rng = np.random.default_rng(0)
    n = 400
    ego, other = _random_rows(rng, n), _random_rows(rng, n)
    ego_prev, other_prev = ego.copy(), other.copy()  # each moved up to 1.5 m in the last step
    ego_prev[:, :2] -= rng.uniform(-1.5, 1.5, (n, 2))
    other_prev[:, :2] -= rng.uniform(-1.5, 1.5, (n, 2))
    batch = at_fault(ego, other, ego_prev, other_prev)
    assert batch.shape == (n,) and batch.dtype == bool
    assert 0.1 * n < batch.sum() < 0.9 * n  # both answers occur
    rows = [at_fault(ego[k], other[k], ego_prev[k], other_prev[k]) for k in range(n)]
    assert all(isinstance(x, bool) for x in rows)
    assert batch.tolist() == rows
    no_history = [at_fault(e, o) for e, o in zip(ego, other, strict=True)]
    assert at_fault(ego, other).tolist() == no_history
    assert np.allclose(contact_normal(ego, other, ego_prev, other_prev),
                       [contact_normal(e, o, ep, op)
                        for e, o, ep, op in zip(ego, other, ego_prev, other_prev, strict=True)])


def test_a_planner_may_ask_for_a_stricter_stopped_threshold():
    # the ego crawls 0.5 cm per step (0.05 m/s) into a stopped car ahead: stopped for the
    # events, its fault for a planner that asks for stopped_mps = 0
    ego_prev, ego = row(-0.005, 0.0, 0.0, v=0.05), row(0.0, 0.0, 0.0, v=0.05)
    other = row(4.99, 0.0, 0.0, v=0.0)
    assert not at_fault(ego, other, ego_prev, other)
    assert at_fault(ego, other, ego_prev, other, stopped_mps=0.0)
    # standing still it is hit, whatever the threshold
    still = row(0.0, 0.0, 0.0, v=0.0)
    assert not at_fault(still, row(4.9, 0.0, np.pi), still, row(5.9, 0.0, np.pi), stopped_mps=0.0)


def _random_rows(rng, n):
    r = np.zeros((n, STATE_DIM))
    r[:, 0], r[:, 1] = rng.uniform(-2.0, 2.0, n), rng.uniform(-2.0, 2.0, n)
    r[:, 2], r[:, 3] = rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.0, 15.0, n)
    r[:, 4], r[:, 5], r[:, 6] = 5.0, 2.0, 1.5
    return r


def test_contact_normal_is_the_axis_that_closed_last():
    ego_prev, ego = row(-1.0, 0.0, 0.0), row(0.0, 0.0, 0.0)
    # overlapping 1.6 m sideways and 0.4 m lengthwise now, but one step ago only the lengthwise
    # axis separated them: the contact is at the ego's front (least overlap would say: front too)
    n = contact_normal(ego, row(4.6, 0.4, 0.0), ego_prev, row(4.6, 0.4, 0.0))
    assert np.allclose(n, [1.0, 0.0])
    # deep lengthwise overlap (1.9 m) at 0.2 m sideways overlap; one step earlier the boxes were
    # apart lengthwise only: still a front contact, although least overlap would say sideways
    n = contact_normal(ego, row(3.1, 1.8, 0.0), ego_prev, row(3.1 + 2.0, 1.8, 0.0))
    assert np.allclose(n, [1.0, 0.0])
    assert np.allclose(contact_normal(ego, row(3.1, 1.8, 0.0)), [0.0, 1.0])  # no history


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
    assert over["lane_violation"] == 1 and over["off_road"] == 0  # the centre is on the road
    assert events(50.0, -4.1, 0.0)["off_road"] == 1  # the centre is beyond the edge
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


def test_wrong_way_uses_centre_line_segments_regression():
    """Issue 11: on the intersection's northbound lane (x = 2) inside the junction, the old check
    (5 m centre samples within 2 m) flagged (2.0, 2.2) heading pi/2 as wrong way."""
    env = gym.make("PAD-v0", scenario="intersection")
    env.reset(seed=0)
    checker = EventChecker(env.unwrapped._map)
    for y in (1.0, 2.0, 2.2, 3.0):
        assert not checker.wrong_way(row(2.0, y, np.pi / 2)), y
    # truly wrong way: southbound in the northbound approach lane, away from the junction
    assert checker.wrong_way(row(2.0, -30.0, -np.pi / 2))
    assert not checker.wrong_way(row(2.0, -30.0, np.pi / 2))
    # in the junction a crossing lane runs across (90 degrees), not against: not flagged
    assert not checker.wrong_way(row(2.0, 2.2, -np.pi / 2))
    assert not checker.wrong_way(row(60.0, 60.0, 0.0))  # on no lane at all
    env.close()


def test_wrong_way_on_a_straight_road_between_lanes():
    c = EventChecker(straight_road())  # both lanes run along +x, centres at y = -2 and 2
    assert c.wrong_way(row(50.0, -2.0, np.pi)) and c.wrong_way(row(50.0, 1.9, np.pi - 0.3))
    assert c.wrong_way(row(50.0, -2.0, np.pi - 0.5))  # 151 deg off > 115 deg
    assert not c.wrong_way(row(50.0, -2.0, np.pi / 2))  # 90 deg off: crossing, not against
    assert not c.wrong_way(row(50.0, 4.5, np.pi))  # 2.5 m from the nearest centre: on no lane
