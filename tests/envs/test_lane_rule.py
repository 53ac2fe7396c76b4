"""The lane-violation rule on scenes with known answers: hand-built maps (a solid line, a lane, a
kerb corner) and the roundabout's junctions as the bridge builds them (mouths open, kink corners
filleted: :mod:`pad_sim.envs.bridge`), including the expert's own entry and exit."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pad_sim.conventions import STATE_DIM, State
from pad_sim.envs import bridge, scenarios
from pad_sim.envs import recorder as record
from pad_sim.envs.config import make_config
from pad_sim.envs.events import EV, EventChecker, corners_of
from pad_sim.map_checks import MapChecks, box_violations
from pad_sim.scene import MapGeometry


def row(x: float, y: float, h: float, length: float = 5.0, width: float = 2.0) -> np.ndarray:
    r = np.zeros(STATE_DIM)
    r[[State.X, State.Y, State.HEADING, State.LENGTH, State.WIDTH]] = x, y, h, length, width
    return r


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def violations(checks: MapChecks, state: np.ndarray) -> tuple[bool, bool]:
    off, solid = box_violations(corners_of(state), checks)
    return bool(off), bool(solid)


# --- hand-built scenes ----------------------------------------------------------------------
def two_lanes_with_a_solid_middle() -> MapChecks:
    """Two 4 m lanes, y in [-4, 0] and [0, 4], x in [0, 100]; solid lines at y = -4, 0, 4."""
    lines = [np.array([[0.0, y], [100.0, y]]) for y in (-4.0, 0.0, 4.0)]
    return MapChecks.build([rect(0, -4, 100, 0), rect(0, 0, 100, 4)], lines)


def test_a_box_straddling_a_solid_line_violates():
    checks = two_lanes_with_a_solid_middle()
    assert violations(checks, row(50.0, 0.0, 0.0)) == (False, True)  # y in [-1, 1]
    assert violations(checks, row(50.0, -0.9, 0.0)) == (False, True)  # 0.1 m over the line
    assert violations(checks, row(50.0, -1.0, 0.0)) == (False, True)  # touching counts


def test_a_box_inside_its_lane_does_not_violate():
    checks = two_lanes_with_a_solid_middle()
    assert violations(checks, row(50.0, -2.0, 0.0)) == (False, False)
    assert violations(checks, row(50.0, 2.0, 0.0)) == (False, False)
    assert violations(checks, row(50.0, -1.1, 0.0)) == (False, False)  # 0.1 m short of it
    assert violations(checks, row(50.0, -2.0, 0.2)) == (False, False)  # turned a little


def l_junction() -> tuple[MapChecks, np.ndarray]:
    """An 8 m wide road west of x = 8 (y in [0, 8]) turning north (x in [0, 8], y >= 0): the
    kerb corner (0, 8) is the block's corner; edges are solid. Returns (checks, corner)."""
    polys = [rect(-50, 0, 8, 8), rect(0, 0, 8, 50)]
    lines = [np.array([[-50.0, 8.0], [0.0, 8.0], [0.0, 50.0]]),
             np.array([[-50.0, 0.0], [8.0, 0.0], [8.0, 50.0]])]
    return MapChecks.build(polys, lines), np.array([0.0, 8.0])


def test_a_box_cutting_a_kerb_corner_by_1m_violates():
    checks, corner = l_junction()
    h = np.pi / 4  # turning north-east across the corner
    diag = np.array([-1.0, 1.0]) / np.sqrt(2.0)  # from the corner into the block
    front_left = np.array([2.5 * np.cos(h) - np.sin(h), 2.5 * np.sin(h) + np.cos(h)])
    centre = corner + 1.0 * diag - front_left  # the front-left corner 1 m into the block
    box = row(*centre, h)
    c = corners_of(box)
    assert np.isclose(np.linalg.norm(c[0] - corner), 1.0)
    inside = shapely.contains_xy(checks.area, c[:, 0], c[:, 1])
    assert list(inside) == [False, True, True, True]  # only that corner is off
    off, _ = violations(checks, box)
    assert off
    # the same box 1.1 m back along the diagonal: every corner on the road, nothing met
    back = row(*(centre - 1.1 * diag), h)
    assert violations(checks, back) == (False, False)


def test_event_checker_reports_the_rule():
    road = MapGeometry(centerlines=(np.array([[0.0, -2.0], [100.0, -2.0]]),
                                    np.array([[0.0, 2.0], [100.0, 2.0]])),
                       solid_lines=tuple(np.array([[0.0, y], [100.0, y]]) for y in (-4, 0, 4)),
                       dashed_lines=(), lane_polygons=(rect(0, -4, 100, 0), rect(0, 0, 100, 4)),
                       route=np.array([[0.0, -2.0], [100.0, -2.0]]))
    checker = EventChecker(road)
    assert checker.lane_violation(row(50.0, 0.0, 0.0))
    assert not checker.lane_violation(row(50.0, -2.0, 0.0))


# --- the roundabout as the bridge builds it -------------------------------------------------
@pytest.fixture(scope="module")
def roundabout():
    sc = scenarios.build(make_config("roundabout"), np.random.default_rng(0), with_traffic=False)
    geo = bridge.map_geometry(sc.road, sc.route)
    net = bridge._network_geometry(sc.road.network)
    fillets = [shapely.Polygon(p) for p, k in zip(net["polygons"], net["polygon_lane"],
                                                    strict=True) if k[0] == "fillet"]
    return geo, EventChecker(geo), fillets


def test_the_ring_line_stays_solid_away_from_the_mouths(roundabout):
    """The ring's outer edge (radius 26 m about the origin) between the east exit and the
    south entry: a box straddling it violates (the line and the area both say so)."""
    _geo, checker, _ = roundabout
    a = np.deg2rad(-45.0)  # PAD frame: south-east of the centre, between two mouths
    box = row(26.0 * np.cos(a), 26.0 * np.sin(a), a + np.pi / 2)
    assert checker.crosses_solid(box) and checker.lane_violation(box)


def test_a_splitter_island_nose_is_not_filleted(roundabout):
    """The south entry's left edge ends at the ring at (3.4, -25.8) (PAD): the nose of the
    island between the entry and the exit stays sharp, and a box over it violates."""
    _geo, checker, fillets = roundabout
    nose = np.array([0.0, -27.0])  # inside the island, 1.2 m outside the ring
    assert not checker.drivable.contains(shapely.Point(nose))
    assert not any(f.distance(shapely.Point(nose)) < 2.0 for f in fillets)
    assert checker.lane_violation(row(0.0, -26.0, 0.0))  # straddles the ring's edge there


def test_a_box_cutting_the_fillet_arc_by_1m_violates(roundabout):
    """The fillet rounds the corner; its arc is the kerb: a box corner 1 m past it is off."""
    _geo, checker, fillets = roundabout
    area = checker.drivable
    lanes_only = area.difference(shapely.union_all(fillets).buffer(1e-3))
    for f in fillets:
        # the fillet's deepest point (on its arc) and the way out: from the lanes through it
        pts = shapely.get_coordinates(shapely.segmentize(f.exterior, 0.05))
        far = pts[np.argmax(shapely.distance(lanes_only, shapely.points(pts)))]
        a = np.linspace(-np.pi, np.pi, 720, endpoint=False)
        ring = far + np.stack([np.cos(a), np.sin(a)], 1)  # 1 m from the arc point
        target = ring[np.argmax(shapely.distance(area, shapely.points(ring)))]
        assert abs(area.distance(shapely.Point(target)) - 1.0) < 0.01  # 1 m past the kerb
        assert area.distance(shapely.Point(far)) < 1e-6  # the arc itself is on the road
        for h in np.linspace(-np.pi, np.pi, 8, endpoint=False):
            fl = np.array([2.5 * np.cos(h) - np.sin(h), 2.5 * np.sin(h) + np.cos(h)])
            assert checker.lane_violation(row(*(target - fl), h))


def test_the_expert_enters_and_leaves_the_roundabout_without_a_lane_violation(roundabout):
    """Dev seed 500: the expert's box crosses where the ring's line ran across the mouth and
    sweeps over a fillet on both the entry and the exit (it cut highway-env's corners by up to
    0.7 m), and violates nothing; without the fix this episode had 26 violating steps."""
    _geo, _checker, fillets = roundabout
    log = record.record_episode("roundabout", 500, vehicles_count=1)
    ok = log.valid[:, 0]
    assert log.events[ok, EV["lane_violation"]].sum() == 0
    assert log.events[ok, EV["off_road"]].sum() == 0
    corners = corners_of(log.states[ok, 0]).reshape(-1, 2)
    on_fillet = [bool(shapely.contains_xy(f, corners[:, 0], corners[:, 1]).any())
                 for f in fillets]
    assert sum(on_fillet) >= 2  # the entry's and the exit's fillet are both used


@pytest.mark.parametrize(("family", "solid_m"),
                         [("highway", 5000.0), ("merge", 1380.6), ("intersection", 844.0)])
def test_other_families_keep_their_lines(family, solid_m):
    """Mouths and fillets are the roundabout's only: the other maps' solid lines are as before
    the change (total lengths measured on the previous bridge) and get no fillet."""
    sc = scenarios.build(make_config(family), np.random.default_rng(0), with_traffic=False)
    net = bridge._network_geometry(sc.road.network)
    total = shapely.union_all([shapely.LineString(s) for s in net["solid"]]).length
    assert abs(total - solid_m) < 0.1, total
    assert not any(k[0] == "fillet" for k in net["polygon_lane"])
