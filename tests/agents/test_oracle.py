"""The privileged planner (pad_sim.agents.oracle) on hand-built scenes with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.agents.oracle import DENSE_TIMES_S, OracleConfig, PrivilegedCostAgent, actor_boxes_at
from pad_sim.agents.reference import ConstantVelocityAgent
from pad_sim.conventions import PLAN_TIMES_S
from pad_sim.sampler import SamplerConfig
from tests.agents.test_reference import EGO_L, _collides, _info

SMALL = SamplerConfig(num_samples=600)


def _agent(**cost):
    return PrivilegedCostAgent(sampler=SMALL, cost=OracleConfig(**cost))


def test_drives_on_in_a_free_lane_at_the_target_speed():
    info = dict(_info(15.0), target_speed_mps=15.0)
    agent = _agent()
    result = agent.act(None, info)
    plan = result.trajectory
    assert 15.0 * 3.0 - 3.0 <= plan[-1, 0] <= 15.0 * 3.0 + 3.0  # about its target speed
    assert np.abs(plan[:, 1]).max() < 0.5  # stays in its lane
    best = int(np.argmin(result.candidate_costs))
    assert all(result.cost_terms[k][best] == 0 for k in
               ("collision", "off_road", "wrong_way", "solid_line", "stopping"))
    # the plan is the cheapest candidate; each candidate's cost is the sum of its terms
    n = len(result.candidates)
    assert result.candidates.shape == (n, 6, 3) and n == len(result.candidate_costs) > 1
    np.testing.assert_array_equal(plan, result.candidates[best])
    np.testing.assert_allclose(result.candidate_costs, sum(result.cost_terms.values()))
    assert all(v.shape == (n,) for v in result.cost_terms.values())
    assert result.cost_volume is None and result.attention is None and result.latency_s > 0


def test_brakes_for_a_stopped_car_in_a_single_lane():
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)])
    plan = _agent().act(None, info).trajectory
    assert not _collides(plan, info)
    assert plan[-1, 0] < 30.0 - EGO_L  # stopped behind it
    assert np.abs(plan[:, 1]).max() < 1.0
    # the baseline would hit it
    assert _collides(ConstantVelocityAgent().act(None, info).trajectory, info)


def test_swerves_into_a_free_lane():
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)], lanes=((-2.0, 2.0), (-6.0, -2.0)),
                 solid=(2.0, -6.0))
    plan = _agent().act(None, info).trajectory
    assert not _collides(plan, info)
    assert plan[-1, 0] > 30.0  # passes it ...
    assert -5.0 < plan[-1, 1] < -2.5  # ... in the right lane


def test_follows_a_moving_car_using_known_or_extrapolated_futures():
    for future in ("gt", "unknown"):  # unknown futures: along its lane at the scene speed
        info = _info(15.0, [(20.0, 0.0, 0.0, 15.0)], future=future)
        plan = _agent().act(None, info).trajectory
        assert not _collides(plan, info)
        assert plan[-1, 0] > 35.0, future  # no emergency stop behind a car moving at our speed


def test_never_drives_against_its_lane():
    # the only free lane runs the other way: it must brake behind the stopped car instead
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)], lanes=((-2.0, 2.0), (2.0, 6.0)),
                 solid=(-2.0, 6.0))
    other = info["map"].centerlines[1][::-1].copy()  # the left lane runs along -x
    info["map"] = type(info["map"])(centerlines=(info["map"].centerlines[0], other),
                                    solid_lines=info["map"].solid_lines, dashed_lines=(),
                                    lane_polygons=info["map"].lane_polygons)
    agent = _agent()
    result = agent.act(None, info)
    plan = result.trajectory
    assert not _collides(plan, info)
    assert np.abs(plan[:, 1]).max() < 1.0 and plan[-1, 0] < 30.0 - EGO_L
    assert (result.cost_terms["wrong_way"] > 0).any()  # the swerves were there, and refused


def test_collision_geometry_is_heading_aware_and_checked_between_waypoints():
    # a car crossing at 120 degrees, 3.4 m to the left of the lane centre at t = 0.25 s: a
    # centre-point region (half width 2.3 m) misses it; the boxes overlap
    info = _info(20.0, [(5.0 + 20.0 * 0.25, 3.4, np.deg2rad(120.0), 0.0)], lanes=((-2.0, 6.0),),
                 solid=(-2.0, 6.0))
    agent = _agent()
    result = agent.act(None, dict(info, target_speed_mps=20.0))
    straight = 0  # anchor 0: straight on at 20 m/s; its box at t = 0.25 s sits on the car
    assert result.cost_terms["collision"][straight] > 0
    # ... and between waypoints: the car is there only at t = 0.25 s (it moves away fast)
    boxes, _ = actor_boxes_at(info, DENSE_TIMES_S)
    assert boxes.shape == (1, len(DENSE_TIMES_S), 5)


def test_hit_while_stopped_is_not_its_fault():
    # a car comes from the left across the ego's path: driving on collides at fault, standing
    # still is hit (not the ego's fault): it stops
    info = _info(3.0, [(8.0, 12.0, -np.pi / 2, 8.0)], lanes=((-2.0, 2.0), (-30.0, 30.0)),
                 solid=())
    agent = _agent()
    result = agent.act(None, info)
    plan = result.trajectory
    assert not _collides(plan, info)
    assert plan[-1, 0] + 0.5 * EGO_L < 8.0 - 1.0  # stops short of the crossing car
    assert result.cost_terms["collision"][int(np.argmin(result.candidate_costs))] == 0


def test_creeping_into_a_crossing_car_is_its_fault():
    # dev intersection 508: at 0.4 m/s the ego may not creep into the flank of a car crossing
    # just ahead (the events blame a moving ego from 0.1 m/s; a private 0.5 m/s threshold let
    # the oracle creep on); the car is past after 2.2 s, so a plan's end sees nothing
    info = _info(0.4, [(4.0, 3.0, -np.pi / 2, 3.0)], lanes=((-2.0, 2.0), (-30.0, 30.0)),
                 solid=())
    agent = _agent()
    result = agent.act(None, info)
    plan = result.trajectory
    assert not _collides(plan, info)
    assert result.cost_terms["collision"][int(np.argmin(result.candidate_costs))] == 0
    # every plan that creeps on at under 0.5 m/s (3 s end point 1.0 - 1.45 m: at 0.33 - 0.48
    # m/s on average) and straight on meets the car's flank, and is charged with it
    end = result.candidates[:, -1]
    creep = (end[:, 0] > 1.0) & (end[:, 0] < 1.45) & (np.abs(end[:, 1]) < 0.2)
    assert creep.sum() >= 3
    assert (result.cost_terms["collision"][creep] > 0).all()


def test_actor_futures_interpolate_known_boxes_and_extrapolate_unknown_ones():
    info = _info(10.0, [(20.0, 4.0, np.pi / 2, 3.0)], future="unknown")
    fut, _ = actor_boxes_at(info, PLAN_TIMES_S)
    np.testing.assert_allclose(fut[0, :, 0], 20.0, atol=1e-12)
    np.testing.assert_allclose(fut[0, :, 1], 4.0 + 3.0 * PLAN_TIMES_S)
    info = _info(10.0, [(20.0, 0.0, 0.0, 6.0)])  # known futures: linear between the labels
    fut, _ = actor_boxes_at(info, DENSE_TIMES_S)
    np.testing.assert_allclose(fut[0, :, 0], 20.0 + 6.0 * DENSE_TIMES_S, atol=1e-9)


def test_needs_labels_and_validates_its_config():
    with pytest.raises(ValueError, match="privileged=True"):
        _agent().act(None, {"ego_speed_mps": 3.0})
    with pytest.raises(ValueError, match="collision_cost"):
        OracleConfig(collision_cost=-1.0)


def test_lane_graph_follows_every_branch_at_a_fork():
    from pad_sim.agents.oracle import LaneGraph

    stem = np.array([[0.0, 0.0], [20.0, 0.0]])
    straight = np.array([[20.0, 0.0], [60.0, 0.0]])
    left = np.array([[20.0, 0.0], [30.0, 3.0], [40.0, 10.0]])
    oncoming = np.array([[60.0, 4.0], [0.0, 4.0]])
    graph = LaneGraph([stem, straight, left, oncoming])
    futures = graph.follow(np.array([5.0, 0.3]), 0.0, np.array([5.0, 25.0]))
    assert len(futures) == 2  # straight on, and the left branch (not the oncoming lane)
    ends = sorted((tuple(f[-1, :2]) for f in futures), key=lambda e: e[1])
    np.testing.assert_allclose(ends[0], (30.0, 0.0), atol=1e-9)  # 5 + 25 m along the stem
    assert ends[1][1] > 2.0  # along the left branch
    np.testing.assert_allclose([f[0, :2] for f in futures], [[10.0, 0.0]] * 2, atol=1e-9)
    assert graph.follow(np.array([5.0, 4.0]), 0.0, np.array([1.0])) == []  # against the lane


def test_lane_futures_keep_the_offset_and_return_as_highway_env_drivers_do():
    from pad_sim.agents.oracle import TAU_LATERAL_S, LaneGraph, lane_return

    # far off at walking pace: back at the capped lateral speed v sin(45 deg), linearly
    t = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(lane_return(0.64, 0.33, t), 0.64 - 0.33 * np.sqrt(0.5) * t)
    # near the centre at speed: exponentially with highway-env's TAU_LATERAL (0.6 s)
    np.testing.assert_allclose(lane_return(-0.3, 15.0, t), -0.3 * np.exp(-t / TAU_LATERAL_S))
    np.testing.assert_allclose(lane_return(0.5, 0.0, t), 0.5)  # stopped: stays where it is
    # dev intersection 508: a car 0.64 m off its lane centre at 0.33 m/s was predicted on the
    # centre from the first step, 0.64 m away from the ego it was about to touch
    graph = LaneGraph([np.array([[0.0, 0.0], [60.0, 0.0]])])
    dist = 0.33 * t
    on_centre, = graph.follow(np.array([5.0, 0.64]), 0.0, dist)
    kept, = graph.follow(np.array([5.0, 0.64]), 0.05, dist, t, 0.33)
    np.testing.assert_allclose(on_centre[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(kept[0], [5.0, 0.64, 0.05], atol=1e-12)  # where it is now
    np.testing.assert_allclose(kept[:, 1], lane_return(0.64, 0.33, t), atol=1e-12)
    np.testing.assert_allclose(kept[:, 0], 5.0 + dist, atol=1e-12)
    np.testing.assert_allclose(kept[:, 2], 0.05 * kept[:, 1] / 0.64, atol=1e-12)


def test_lane_change_hypotheses_for_cut_ins_and_ending_lanes():
    from pad_sim.agents.oracle import LaneGraph

    right = np.array([[0.0, 0.0], [200.0, 0.0]])
    left = np.array([[0.0, 4.0], [200.0, 4.0]])
    ramp = np.array([[0.0, -4.0], [60.0, -4.0]])  # an acceleration lane that ends at x = 60
    oncoming = np.array([[200.0, 8.0], [0.0, 8.0]])
    graph = LaneGraph([right, left, ramp, oncoming])
    xy = np.array([20.0, 0.2])
    assert graph.lane_changes(xy, 0.0, 60.0) == []  # straight on its lane: no lane change
    assert graph.lane_changes(xy, 0.1, 60.0) == [1]  # heading left, towards the left lane
    assert graph.lane_changes(xy, -0.1, 60.0) == [2]  # heading right, towards the ramp
    # on the ramp, which ends 30 m on: it may merge whatever its heading, also when its 3 s of
    # travel end before (highway-env's drivers merge anywhere along it: dev merge 524)
    assert graph.lane_changes(np.array([30.0, -4.0]), 0.0, 60.0) == [0]
    assert graph.lane_changes(np.array([30.0, -4.0]), 0.0, 10.0) == [0]
    # a lane that ends farther on than LANE_END_REACH_M and its travel: no merge hypothesis
    far = LaneGraph([right, left, np.array([[0.0, -4.0], [160.0, -4.0]])])
    assert far.lane_changes(np.array([30.0, -4.0]), 0.0, 60.0) == []
    assert far.lane_changes(np.array([30.0, -4.0]), 0.0, 140.0) == [0]
    # the merge future moves it onto the right lane, from where it is
    t = np.array([0.1, 1.0, 3.0])
    fut, = graph.follow(np.array([30.0, -4.0]), 0.0, 20.0 * t, t, 20.0, lane=0)
    assert fut[0, 1] < -3.0 and abs(fut[-1, 1]) < 0.1
    # a curved lane (a ring): no lane-change hypotheses
    a = np.linspace(0.0, np.pi, 60)
    ring = LaneGraph([np.stack([20 * np.cos(a), 20 * np.sin(a)], 1),
                      np.stack([24 * np.cos(a), 24 * np.sin(a)], 1)])
    p = np.array([20 * np.cos(0.5), 20 * np.sin(0.5)])
    assert ring.lane_changes(p, 0.5 + np.pi / 2 - 0.2, 30.0) == []


def test_route_progress_is_along_the_route_and_drift_off_it():
    from pad_sim.agents.oracle import _route_progress

    route = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])  # a right-angle turn
    pts = np.array([[[10.0, 0.0], [30.0, 0.0]], [[10.0, 0.0], [100.0, 20.0]],
                    [[10.0, 6.0], [30.0, 8.0]]])
    progress, dist = _route_progress(route, pts, np.array([10.0, 0.0]))
    np.testing.assert_allclose(progress, [20.0, 110.0, 20.0])
    np.testing.assert_allclose(dist, [[0.0, 0.0], [0.0, 0.0], [6.0, 8.0]])


def test_braking_distance_stops_the_car():
    from pad_sim.agents.oracle import braking_distance

    t = np.array([0.0, 0.5, 1.0, 1.5, 3.0])
    np.testing.assert_allclose(braking_distance(15.0, 10.0, t), [0.0, 6.25, 10.0, 11.25, 11.25])


def test_a_car_braking_hard_may_go_on_braking_until_it_stops():
    from pad_sim.agents.oracle import braking_distance

    # reactive traffic (unknown futures): the lead car's speed fell from 20 to 15 m/s in 0.5 s
    before = dict(_info(15.0, [(25.0, 0.0, 0.0, 20.0)], future="unknown"), time_s=0.0,
                  target_speed_mps=15.0)
    now = dict(_info(15.0, [(22.0, 0.0, 0.0, 15.0)], future="unknown"), time_s=0.5,
               target_speed_mps=15.0)
    fresh = _agent()
    assert fresh.braking_actors(now) == {}  # nothing to compare with: constant speed only
    # keeps its speed behind a car at its speed
    assert fresh.act(None, now).trajectory[-1, 0] > 35.0
    agent = _agent()
    agent.act(None, before)
    assert agent.braking_actors(dict(now)) == pytest.approx({1: 10.0})
    agent.reset(before)
    agent.act(None, before)
    plan = agent.act(None, now).trajectory
    # braking on at 10 m/s^2 it stops 11.25 m on, at x = 33.25: the ego stops behind that
    assert plan[-1, 0] < 33.25 - EGO_L
    boxes, owner = actor_boxes_at(now, PLAN_TIMES_S, decel_mps2={1: 10.0})
    np.testing.assert_allclose(boxes[:, :, 0], [22.0 + 15.0 * PLAN_TIMES_S,  # without lanes
                                                22.0 + braking_distance(15.0, 10.0, PLAN_TIMES_S)])
    assert owner.tolist() == [0, 0]
    agent.reset(now)
    assert agent.braking_actors(now) == {}  # reset forgets the speeds


def test_wrong_way_check_script_counts_what_the_events_flag(monkeypatch, tmp_path):
    """pad_sim.diagnostics.oracle_wrong_way: with the events' rule forced to flag every pose,
    every plan the oracle accepted counts; with the real rule, none on a short free episode;
    and its command line in a subprocess."""
    import json
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT
    from pad_sim.diagnostics import oracle_wrong_way as mod
    from pad_sim.envs.events import EventChecker

    real = mod.check_episode("highway", 0, "reactive", None, {"duration_s": 1.5,
                                                              "vehicles_count": 5})
    assert real["plans"] >= 3 and real["accepted_but_flagged"] == 0
    monkeypatch.setattr(EventChecker, "wrong_way", lambda self, ego: True)
    forced = mod.check_episode("highway", 0, "reactive", None, {"duration_s": 1.5,
                                                                "vehicles_count": 5})
    assert forced["accepted_but_flagged"] == forced["plans"] - forced["chosen_wrong_way"] > 0
    assert forced["first_accepted_but_flagged"] == 0
    p = subprocess.run([sys.executable, "-m", mod.__name__, "--family", "highway", "--seeds",
                        "0:1",
                        "--set", "duration_s=1.5", "--set", "vehicles_count=5",
                        "--out", str(tmp_path / "ww.jsonl")],
                       capture_output=True, text=True, timeout=300, cwd=REPO_ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1].startswith("episodes 1: plans ")
    (row,) = [json.loads(x) for x in (tmp_path / "ww.jsonl").read_text().splitlines()]
    assert row["accepted_but_flagged"] == 0 and row["seed"] == 0


def test_when_every_candidate_starts_wrong_way_it_leaves_the_oncoming_lane():
    # the ego sits on a lane that runs against it (every candidate is wrong-way from its first
    # step); the lane on its left runs its way. A flat wrong-way term cannot rank the
    # candidates and the old oracle drove on straight for 3 s; the graded one changes lanes
    info = dict(_info(10.0, [], lanes=((-2.0, 2.0), (2.0, 6.0)), solid=(-2.0, 6.0)),
                target_speed_mps=10.0)
    m = info["map"]
    against = m.centerlines[0][::-1].copy()
    info["map"] = type(m)(centerlines=(against, m.centerlines[1]), solid_lines=m.solid_lines,
                          dashed_lines=(), lane_polygons=m.lane_polygons)
    agent = _agent()
    result = agent.act(None, info)
    plan = result.trajectory
    wrong = result.cost_terms["wrong_way"]
    assert (wrong > 0).all()  # no candidate avoids it
    assert wrong.max() > wrong.min()  # but they are ranked by how long they stay
    assert plan[-1, 1] > 2.0  # in the left lane, which runs its way, by 3 s


def test_a_crashed_car_goes_straight_on_braking_as_highway_env_moves_it():
    from pad_sim.agents.oracle import crashed_distance, map_rasters

    np.testing.assert_allclose(crashed_distance(10.0, np.array([0.0, 1.0, np.inf])),
                               [0.0, 10.0 * (1 - np.exp(-1.0)), 10.0])
    # a car 1.2 m off its lane's centre (y = 0), heading along it at 10 m/s, future unknown
    info = _info(15.0, [(20.0, 1.2, 0.0, 10.0)], lanes=((-2.0, 2.0),), future="unknown")
    lanes = map_rasters(info["map"], OracleConfig()).lanes
    live, _ = actor_boxes_at(info, PLAN_TIMES_S, lanes)
    assert abs(live[0, -1, 1]) < 0.5  # a driver returns to its lane centre
    crashed, owner = actor_boxes_at(dict(info, actor_crashed=np.array([1])), PLAN_TIMES_S,
                                    lanes, decel_mps2={1: 5.0})
    assert owner.tolist() == [0]  # one future: no lane, no braking hypothesis
    np.testing.assert_allclose(crashed[0, :, 0], 20.0 + crashed_distance(10.0, PLAN_TIMES_S))
    np.testing.assert_allclose(crashed[0, :, 1], 1.2)  # it stays where the crash put it
    # known futures (replayed traffic) are the log's, crashed or not
    known = _info(15.0, [(20.0, 1.2, 0.0, 10.0)])
    np.testing.assert_allclose(actor_boxes_at(dict(known, actor_crashed=np.array([1])),
                                              PLAN_TIMES_S)[0], actor_boxes_at(known,
                                                                              PLAN_TIMES_S)[0])
