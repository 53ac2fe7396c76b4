"""Benchmark metrics on hand-built logs with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.bench import metrics as M
from pad_sim.conventions import PLAN_TIMES_S

SPEED = 10.0


def straight_plan(speed: float = SPEED, dy: np.ndarray | float = 0.0) -> np.ndarray:
    """(T, 3) ego-frame plan at constant speed along +x, lateral offset dy(t)."""
    p = np.zeros((len(PLAN_TIMES_S), 3))
    p[:, 0] = speed * PLAN_TIMES_S
    p[:, 1] = dy
    return p


def head_on_log(make_log, track, steps: int = 60):
    """Ego at x = 0 driving +x at 10 m/s; an oncoming car at x = 40 driving -x at 10 m/s in the
    same lane: centres meet at t = 2 s (boxes first touch at t = (40 - 4.5) / 20 = 1.775 s)."""
    ego = track(0.0, 0.0, 0.0, SPEED, steps)
    other = track(40.0, 0.0, math.pi, SPEED, steps)
    contact = np.zeros(steps)
    contact[18:] = 1.0  # first sim step with overlap: t = 1.8 s
    return make_log([ego, other], events={"collision": contact, "collision_at_fault": contact})


def test_head_on_collision_at_two_seconds_open_loop(make_log, track):
    log = head_on_log(make_log, track)
    frame = M.open_loop_frame(log, 0, straight_plan(), M.MapIndex.build(log))
    hits = M.collision_waypoints(frame)
    # waypoints at 0.5, 1.0, 1.5 s: centres 30, 20, 10 m apart; at 2.0 s: 0 m -> the hit;
    # the logged car drives on through the ego (a log does not react): 10, 20 m apart after
    assert hits.tolist() == [False, False, False, True, False, False]
    assert M.open_collision(frame) == 1.0
    # a plan that stops at once (stays at x = 0) is hit only when the other car arrives
    # (t = (40 - 4.5) / 10 = 3.55 s > 3 s): no collision within 3 s
    stopped = np.zeros((len(PLAN_TIMES_S), 3))
    assert M.open_collision(M.open_loop_frame(log, 0, stopped)) == 0.0


def test_head_on_collision_closed_loop_and_ttc(make_log, track):
    log = head_on_log(make_log, track)
    m = M.closed_loop_episode_metrics(log, M.EpisodeExtras())
    assert m["collision"] == 1.0 and m["collision_at_fault"] == 1.0
    ttc = M.time_to_collision(log)
    assert ttc[0] == pytest.approx((40 - 4.5) / 20)  # gap / closing speed
    assert ttc[10] == pytest.approx((20 - 4.5) / 20)
    assert ttc[20] == 0.0  # boxes overlap
    assert m["min_ttc_s"] == 0.0
    assert m["score"] == 0.0  # an at-fault collision zeroes the composite score


def test_plan_clipping_solid_line_is_a_lane_violation(make_log, track):
    log = make_log([track(0.0, 0.0, 0.0, SPEED, 60)])
    geometry = M.MapIndex.build(log)
    # drift right at 0.5 m/s to y = -1.5 at 3 s: the right box edge (y - 1 m) touches the solid
    # line y = -2 at t = 2 s and crosses it after
    drift = straight_plan(dy=-0.5 * PLAN_TIMES_S)
    frame = M.open_loop_frame(log, 0, drift, geometry)
    assert M.lane_violation_waypoints(frame).tolist() == [False, False, False, True, True, True]
    assert M.open_lane_violation(frame) == 1.0
    # the same drift to the left crosses only the dashed line (y = 2): a lane change, allowed
    change = straight_plan(dy=4.0 / 3.0 * PLAN_TIMES_S)  # to the lane-1 centre y = 4
    assert M.open_lane_violation(M.open_loop_frame(log, 0, change, geometry)) == 0.0
    assert M.open_lane_violation(M.open_loop_frame(log, 0, straight_plan(), geometry)) == 0.0


def test_l2_of_known_offset(make_log, track):
    log = make_log([track(0.0, 0.0, 0.0, SPEED, 60)])
    expert = M.open_loop_frame(log, 0, straight_plan()).expert
    np.testing.assert_allclose(expert, straight_plan(), atol=1e-9)
    frame = M.open_loop_frame(log, 5, straight_plan(dy=PLAN_TIMES_S))  # 1 m per s sideways
    assert M.OPEN_LOOP_METRICS["l2_1s"](frame) == pytest.approx(1.0)
    assert M.OPEN_LOOP_METRICS["l2_2s"](frame) == pytest.approx(2.0)
    assert M.OPEN_LOOP_METRICS["l2_3s"](frame) == pytest.approx(3.0)
    offset = straight_plan() + np.array([3.0, 4.0, 0.0])
    assert M.OPEN_LOOP_METRICS["l2_3s"](M.open_loop_frame(log, 5, offset)) == pytest.approx(5.0)


def test_l2_is_in_the_ego_frame_of_a_rotated_log(make_log, track):
    """Ego driving along +y (heading pi/2): a plan straight ahead in the ego frame has L2 0."""
    log = make_log([track(0.0, 0.0, math.pi / 2, SPEED, 60)])
    frame = M.open_loop_frame(log, 10, straight_plan())
    assert M.OPEN_LOOP_METRICS["l2_3s"](frame) == pytest.approx(0.0, abs=1e-9)


def test_open_loop_steps_need_a_full_future(make_log, track):
    log = make_log([track(0.0, 0.0, 0.0, SPEED, 60)])  # S = 60, plans at 0, 5, ..., 55
    assert M.open_loop_steps(log).tolist() == [0, 5, 10, 15, 20, 25]  # step + 30 <= 59
    with pytest.raises(ValueError, match="future"):
        M.open_loop_frame(log, 40, straight_plan())


def test_open_loop_log_means(make_log, track):
    log = make_log([track(0.0, 0.0, 0.0, SPEED, 60)])
    frames = [M.open_loop_frame(log, s, straight_plan(dy=d), M.MapIndex.build(log))
              for s, d in ((0, 0.0), (5, 2.0))]
    m = M.open_loop_log_metrics(frames)
    assert m["frames"] == 2 and m["l2_3s"] == pytest.approx(1.0)
    assert m["collision"] == 0.0 and m["lane_violation"] == 0.0


def test_clean_episode_scores_one_and_progress(make_log, track):
    log = make_log([track(0.0, 0.0, 0.0, SPEED, 101)])  # 10 s at 10 m/s: 100 m
    m = M.closed_loop_episode_metrics(log, M.EpisodeExtras(reference_progress_m=200.0,
                                                           latencies_s=(0.01, 0.03)))
    assert m["collision"] == 0.0 and m["lane_violation"] == 0.0 and m["off_road"] == 0.0
    assert m["progress_m"] == pytest.approx(100.0)
    assert m["progress_ratio"] == pytest.approx(0.5)
    assert m["route_completion"] == pytest.approx(100.0 / 500.0)
    assert m["comfortable"] == 1.0 and m["min_ttc_s"] == M.TTC_CAP_S
    assert m["mean_speed_mps"] == pytest.approx(SPEED)
    assert m["duration_s"] == pytest.approx(10.0)
    assert m["planning_latency_ms"] == pytest.approx(20.0)
    assert m["score"] == pytest.approx((5 + 5 * 0.5 + 4 + 2) / 16)
    full = M.closed_loop_episode_metrics(log, M.EpisodeExtras(reference_progress_m=100.0))
    assert full["score"] == pytest.approx(1.0)


def test_hard_braking_is_uncomfortable(make_log, track):
    ego = track(0.0, 0.0, 0.0, SPEED, 60)
    v = np.maximum(SPEED - 8.0 * np.clip(np.arange(60) * 0.1 - 2.0, 0, None), 0.0)  # -8 m/s^2
    ego[:, 3] = v
    ego[:, 0] = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    m = M.closed_loop_episode_metrics(make_log([ego]), M.EpisodeExtras())
    assert m["comfortable"] == 0.0
    assert m["max_abs_jerk_mps3"] > M.COMFORT_LIMITS["max_abs_lon_jerk_mps3"]


def test_bootstrap_ci_contains_mean_and_shrinks_with_n():
    rng = np.random.default_rng(1)
    small = (rng.random(20) < 0.3).astype(float)
    large = (rng.random(2000) < 0.3).astype(float)
    m1, lo1, hi1 = M.bootstrap_ci(small)
    m2, lo2, hi2 = M.bootstrap_ci(large)
    assert lo1 <= m1 <= hi1 and lo2 <= m2 <= hi2
    assert m1 == pytest.approx(small.mean()) and m2 == pytest.approx(large.mean())
    assert (hi2 - lo2) < (hi1 - lo1) / 3
    assert M.bootstrap_ci(small) == (m1, lo1, hi1)  # fixed seed: reproducible
    assert M.bootstrap_ci(np.zeros(10)) == (0.0, 0.0, 0.0)
    assert all(math.isnan(v) for v in M.bootstrap_ci(np.array([])))


def test_bootstrap_weighted_mean():
    mean, lo, hi = M.bootstrap_ci(np.array([1.0, 0.0]), np.array([3.0, 1.0]))
    assert mean == pytest.approx(0.75) and 0.0 <= lo <= mean <= hi <= 1.0


def test_every_metric_has_a_definition():
    defs = M.metric_definitions()
    assert set(defs["open"]) == set(M.OPEN_LOOP_METRICS)
    assert set(defs["closed"]) == set(M.CLOSED_LOOP_METRICS) | {"score"}
    assert all(len(v) > 20 for d in defs.values() for v in d.values())
    assert "value AT t" in defs["open"]["l2_3s"]
