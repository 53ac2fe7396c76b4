"""The drivable area against a fine union of highway-env's own lanes, per scenario family.

The reference is built independently of :mod:`pad_sim.envs.bridge`: every lane sampled with
``lane.position(s, lat)`` every 0.1 m along and at both edges, as polygons unioned by shapely
(PAD world frame: highway-env's y negated)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pad_sim.envs import bridge, scenarios
from pad_sim.envs import recorder as record
from pad_sim.envs.config import make_config
from pad_sim.map_checks import SEAM_CLOSING_M

FAMILIES = ("highway", "merge", "roundabout", "intersection")
JUNCTION_REACH_M = 0.35
"""Largest reach [m] of a junction filler outside the lanes: half the tallest gap highway-env
leaves (the roundabout entries end ~0.6 m short of the ring at their outer edge)."""
LANE_TOL_M = 0.02
"""Everywhere else the area may differ from the fine union by sampling error only."""


def fine_union(network, ds: float = 0.1):
    polys = []
    for lane in network.lanes_dict().values():
        s = np.linspace(0.0, lane.length, max(int(np.ceil(lane.length / ds)), 1) + 1)
        w = lane.width_at(0.0) / 2
        left = np.array([lane.position(a, -w) for a in s])
        right = np.array([lane.position(a, w) for a in s])
        p = np.concatenate([left, right[::-1]]) * [1.0, -1.0]
        polys.append(shapely.Polygon(p).buffer(0))
    return shapely.union_all(polys)


def max_distance_outside(area, reference, step: float = 0.05) -> float:
    """Largest distance [m] from ``reference`` of a point of ``area`` (boundary and a grid)."""
    diff = area.difference(reference)
    if diff.is_empty:
        return 0.0
    pts = shapely.get_coordinates(shapely.segmentize(diff.boundary, step))
    x0, y0, x1, y1 = diff.bounds
    gx, gy = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    g = np.stack([gx.ravel(), gy.ravel()], 1)
    pts = np.concatenate([pts, g[shapely.contains_xy(diff, g[:, 0], g[:, 1])]])
    return float(shapely.distance(reference, shapely.points(pts)).max())


def _map(family: str):
    sc = scenarios.build(make_config(family), np.random.default_rng(0), with_traffic=False)
    return sc, bridge.map_geometry(sc.road, sc.route)


@pytest.mark.parametrize("family", FAMILIES)
def test_drivable_area_is_the_lanes_plus_only_the_junction_gaps(family):
    sc, geo = _map(family)
    fine = fine_union(sc.road.network)
    area = geo.drivable_area()
    geo_net = bridge._network_geometry(sc.road.network)
    kinds = [k[0] for k in geo_net["polygon_lane"]]
    lanes = shapely.union_all([shapely.Polygon(p) for p, k in zip(
        geo_net["polygons"], kinds, strict=True) if k not in ("join", "fillet")])
    fillets = shapely.union_all([shapely.Polygon(p) for p, k in zip(
        geo_net["polygons"], kinds, strict=True) if k == "fillet"])
    # the lane polygons alone are the fine union up to sampling error, both ways
    assert max_distance_outside(lanes, fine) <= LANE_TOL_M
    assert max_distance_outside(fine, area) <= LANE_TOL_M  # nothing of the lanes is missing
    # with the junction fillers: at most half the gap they fill; the seam closing may add up to
    # SEAM_CLOSING_M at concave corners (0.046 m at the merge's taper); the kink fillets (the
    # roundabout's only) are measured on their own below
    reach = max_distance_outside(area.difference(fillets), fine)
    assert reach <= (JUNCTION_REACH_M if family == "roundabout"
                     else LANE_TOL_M + SEAM_CLOSING_M), reach
    assert (kinds.count("fillet") == 8) == (family == "roundabout")  # 4 entries, 4 exits
    if family == "roundabout":
        # a fillet of radius R in a corner that turns by ~59 degrees reaches at most
        # R (1 / cos(59/2) - 1) = 1.79 m past the lanes (measured: 1.5 m)
        depth = max_distance_outside(fillets, fine)
        assert 1.0 < depth <= bridge.FILLET_RADIUS_M * (1 / np.cos(np.deg2rad(29.5)) - 1), depth


def test_junction_gaps_are_filled_where_vehicles_drive():
    """The expert's logged centre path through a roundabout entry (it crosses the gap between
    the entry's end and the ring) stays on the drivable area; without the fillers it leaves."""
    log = record.record_episode("roundabout", 0, vehicles_count=1, duration_s=7.0)
    sc, geo = _map("roundabout")
    xy = log.states[log.valid[:, 0], 0, :2]
    area = geo.drivable_area()
    assert shapely.contains_xy(area, xy[:, 0], xy[:, 1]).all()
    fine = fine_union(sc.road.network)
    assert not shapely.contains_xy(fine, xy[:, 0], xy[:, 1]).all()  # the gap is real


@pytest.mark.parametrize("family", ("highway", "merge", "intersection"))
def test_lane_centres_through_junctions_stay_on_the_area(family):
    """Every lane's centre line and the step from its end to each successor's start."""
    sc, geo = _map(family)
    area = geo.drivable_area()
    net = sc.road.network
    for (a, b, _), lane in net.lanes_dict().items():
        s = np.linspace(0.0, lane.length, 50)
        pts = [np.array([lane.position(x, 0.0) for x in s])]
        for nxt in net.graph.get(b, {}).values():
            for succ in nxt:
                end, start = lane.position(lane.length, 0.0), succ.position(0.0, 0.0)
                if np.linalg.norm(start - end) < 1.0:  # a continuation (node names are reused)
                    pts.append(np.linspace(end, start, 5))
        p = np.concatenate(pts) * [1.0, -1.0]
        assert shapely.intersects_xy(area, p[:, 0], p[:, 1]).all(), (a, b)  # edges count


@pytest.mark.parametrize("family", FAMILIES)
def test_no_seams_between_lane_polygons(family):
    """The union of the lane polygons alone had hairline holes along the seams between lane
    pieces (130 of ~0.002 m^2 in the roundabout: a centre landing in one was 'off-road'); the
    closed area keeps only real holes (islands, the space between roads)."""
    _, geo = _map(family)
    area = geo.drivable_area()
    holes = [shapely.Polygon(h).area for g in getattr(area, "geoms", [area]) for h in g.interiors]
    assert all(a > 1.0 for a in holes), sorted(holes)[:5]
