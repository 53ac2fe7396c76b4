"""Traffic divergence from the non-reactive replay, with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.bench import metrics as M
from pad_sim.conventions import State
from tests.bench.conftest import build_log, vehicle_track

STEPS = 41


def tracks(shift_m: float = 0.0, after: int = 0):
    ego = vehicle_track(0.0, 0.0, 0.0, 10.0, STEPS)
    a = vehicle_track(30.0, 4.0, 0.0, 8.0, STEPS)
    b = vehicle_track(60.0, 0.0, 0.0, 9.0, STEPS)
    b[after:, State.Y] += shift_m  # vehicle 2 moves sideways from step `after` on
    return [ego, a, b]


def divergence(log, ref):
    extras = M.EpisodeExtras(reference_log=ref)
    return (M.traffic_divergence_mean_m(log, extras), M.traffic_divergence_max_m(log, extras),
            M.traffic_departed_share(log, extras))


def test_identical_logs_diverge_by_zero():
    ref = build_log(tracks())
    assert divergence(build_log(tracks()), ref) == (0.0, 0.0, 0.0)


def test_a_hand_shifted_vehicle_diverges_by_its_shift():
    ref = build_log(tracks())
    mean, mx, share = divergence(build_log(tracks(shift_m=1.5)), ref)
    # 2 vehicles x 41 steps; vehicle 2 is 1.5 m off at every step
    assert mean == pytest.approx(1.5 / 2) and mx == pytest.approx(1.5) and share == 0.5
    mean, mx, share = divergence(build_log(tracks(shift_m=0.4, after=21)), ref)
    assert mean == pytest.approx(0.4 * 20 / (2 * STEPS)) and mx == pytest.approx(0.4)
    assert share == 0.0  # under the 0.5 m threshold


def test_ego_is_ignored_and_unmatched_vehicles_are_left_out():
    ref = build_log(tracks())
    t = tracks()
    t[0] = vehicle_track(0.0, 3.0, 0.0, 12.0, STEPS)  # a different ego: not traffic
    t[1][10:] = np.nan  # vehicle 1 leaves early: only its common steps count
    t.append(vehicle_track(100.0, 0.0, 0.0, 9.0, STEPS))  # not in the reference at all
    assert divergence(build_log(t), ref) == (0.0, 0.0, 0.0)


def test_no_reference_is_nan_and_registered():
    log = build_log(tracks())
    assert all(math.isnan(v) for v in divergence(log, None))
    m = M.closed_loop_episode_metrics(log, M.EpisodeExtras(reference_log=build_log(tracks(2.0))))
    assert m["traffic_divergence_max_m"] == pytest.approx(2.0)
    assert "traffic_departed_share" in M.metric_definitions()["closed"]
