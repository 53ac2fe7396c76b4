"""pad_sim.diagnostics.failure_taxonomy: known answers on hand-built episode logs (one per
class of docs/failure-taxonomy.md's rules), the lateral-motion measure on straight and curved
lanes, and the command on a tiny real run (constant velocity rear-ends on the smoke highway,
seed 11)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from pad_sim.conventions import PLAN_STEPS, STATE_DIM, State
from pad_sim.diagnostics import failure_taxonomy as FT
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.scene import MapGeometry

DT = 0.1
S = 41  # 4 s of steps


def straight(y: float, x0: float = -200.0, x1: float = 600.0) -> np.ndarray:
    return np.array([[x, y] for x in np.linspace(x0, x1, 81)])


def circle(r: float, n: int = 181) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n)  # counter-clockwise, as the roundabout's ring
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


def track(x, y, speed, length=4.5, width=2.0) -> np.ndarray:
    """States (S, 7) along the path (x, y), heading from the path's direction."""
    x, y = np.broadcast_to(x, (S,)).astype(float), np.broadcast_to(y, (S,)).astype(float)
    h = np.arctan2(np.gradient(y), np.gradient(x))
    if np.allclose(np.gradient(x), 0) and np.allclose(np.gradient(y), 0):
        h = np.zeros(S)
    out = np.zeros((S, STATE_DIM))
    out[:, State.X], out[:, State.Y], out[:, State.HEADING] = x, y, h
    out[:, State.SPEED] = np.broadcast_to(speed, (S,))
    out[:, State.LENGTH], out[:, State.WIDTH], out[:, State.HEIGHT] = length, width, 1.5
    return out


def make_log(vehicles, centerlines, *, at_fault=None, collision=None, off_road=None,
             other=1) -> EpisodeLog:
    """An EpisodeLog of the given vehicle tracks (vehicle 0 the ego), events set at the given
    steps; the log ends at the last of them (or after S steps)."""
    states = np.stack(vehicles, 1)
    given = [s for s in (at_fault, collision, off_road) if s is not None]
    end = max(given) if given else S - 1
    states = states[:end + 1]
    n = len(states)
    events = np.zeros((n, len(EVENT_NAMES)))
    collided = np.full(n, -1, dtype=np.int64)
    if at_fault is not None:
        events[at_fault, EVENT_NAMES.index("collision")] = 1
        events[at_fault, EVENT_NAMES.index("collision_at_fault")] = 1
        collided[at_fault] = other
    if collision is not None:
        events[collision, EVENT_NAMES.index("collision")] = 1
        collided[collision] = other
    if off_road is not None:
        events[off_road, EVENT_NAMES.index("off_road")] = 1
    geometry = MapGeometry(centerlines=tuple(centerlines), solid_lines=(), dashed_lines=(),
                           lane_polygons=())
    return EpisodeLog(states=states, valid=np.isfinite(states[..., 0]),
                      plans=np.zeros((0, PLAN_STEPS, 3)), plan_steps=np.zeros(0, np.int64),
                      events=events, collided_with=collided, map=geometry,
                      meta={"sim_dt_s": DT, "scenario": "test", "seed": 0})


T = np.arange(S) * DT
HIGHWAY = [straight(0.0), straight(4.0)]


def test_rear_end_at_speed():
    ego = track(20 * T, 0.0, 20.0)
    lead = track(20 * T[-1] + 4.4 - 10 * (T[-1] - T), 0.0, 10.0)  # 4.4 m ahead at the end
    row = FT.classify_log(make_log([ego, lead], HIGHWAY, at_fault=S - 1), "highway", 0.5)
    assert row["class"] == "rear end at speed"
    assert row["kind"] == "at-fault collision"
    assert abs(row["bearing_deg"]) < 1 and row["v_ego_mps"] > row["v_other_mps"]
    assert abs(row["lat_ego_m"]) < 1e-6


def test_lane_change_into_a_car():
    y = np.clip((T - (T[-1] - 2.0)) / 2.0, 0, 1) * 2.6  # 2.6 m left in the last 2 s
    ego = track(20 * T, y, 20.0)
    beside = track(20 * T + 0.5, 4.0, 20.0)
    row = FT.classify_log(make_log([ego, beside], HIGHWAY, at_fault=S - 1), "highway", 1.0)
    assert row["class"] == "lane change into a car"
    assert row["lat_ego_m"] == pytest.approx(2.6, abs=0.05)
    assert 30 < abs(row["bearing_deg"]) <= 150


def test_cut_in_not_yielded_to():
    ego = track(12 * T, 0.0, 12.0)
    y = 4.0 - np.clip((T - (T[-1] - 2.0)) / 2.0, 0, 1) * 3.5  # from 4 m to 0.5 m
    cutter = track(12 * T[-1] + 5.0 - 10 * (T[-1] - T), y, 10.0)  # 5 m ahead at contact
    row = FT.classify_log(make_log([ego, cutter], [straight(0.0), straight(4.0)], at_fault=S - 1),
                          "merge", 0.9)
    assert row["class"] == "cut-in not yielded to"
    assert row["lat_other_m"] == pytest.approx(-3.5, abs=0.05)
    assert abs(row["lat_ego_m"]) <= 1.0


def test_junction_conflict():
    ego = track(-30 + 10 * T, 0.0, 10.0)  # eastbound, at x = 10 at the end
    crosser = track(13.0, -40 + 10 * T + 0.0, 10.0)  # northbound at x = 13, y = 0 at the end
    crosser[:, State.Y] -= crosser[-1, State.Y] + 2.0  # ends 2 m to the ego's right
    lanes = [straight(0.0, -100, 100), np.array([[13.0, -100.0], [13.0, 100.0]])]
    row = FT.classify_log(make_log([ego, crosser], lanes, at_fault=S - 1), "intersection", 0.2)
    assert row["class"] == "junction conflict"
    assert row["dpsi_deg"] == pytest.approx(90.0, abs=1.0)
    # the same contact on a highway is no junction, and no other rule takes it
    row = FT.classify_log(make_log([ego, crosser], lanes, at_fault=S - 1), "highway", 0.2)
    assert row["class"] == "other collision"


def test_leaving_the_ring_and_other_off_road():
    a = 0.8 * T  # rad along the ring
    r = 22 + np.clip((T - 2.0) / 2.0, 0, 1) * 9  # drifts out to 31 m
    ego = track(r * np.cos(a), r * np.sin(a), 17.0)
    ring = [circle(20.0), circle(24.0)]
    row = FT.classify_log(make_log([ego], ring, off_road=S - 1), "roundabout", 0.4)
    assert row["class"] == "leaving the ring" and row["kind"] == "off-road"
    assert row["centre_distance_m"] == pytest.approx(31.0, abs=0.1)
    assert row["lat_ego_m"] == pytest.approx(-9.0, abs=1.0)  # outwards = to the right of CCW
    far = track(60 + 10 * T, 0.0, 10.0)  # an approach road, 60+ m from the centre
    row = FT.classify_log(make_log([far], [straight(0.0)], off_road=S - 1), "roundabout", 0.4)
    assert row["class"] == "other off-road"
    row = FT.classify_log(make_log([ego], ring, off_road=S - 1), "highway", 0.4)
    assert row["class"] == "other off-road"


def test_off_road_before_a_collision_is_off_road():
    ego = track(20 * T, 0.0, 20.0)
    lead = track(20 * T + 4.4, 0.0, 10.0)
    row = FT.classify_log(make_log([ego, lead], HIGHWAY, at_fault=30, off_road=20), "highway",
                          1.0)
    assert row["class"] == "other off-road" and row["off_road"]


def test_stalls():
    speed = np.where(T < 1.0, 5.0, 0.0)  # stops after 1 s, stays 3 s
    x = np.cumsum(speed) * DT
    ego = track(x, 0.0, speed)
    row = FT.classify_log(make_log([ego], HIGHWAY), "highway", 0.3)
    assert row["class"] == "stop-and-wait, nothing ahead" and row["kind"] == "stall"
    assert row["stop_s"] == pytest.approx(3.0, abs=0.11) and row["blocked_share"] == 0.0
    queue = track(x[-1] + 8.0, 0.0, 0.0)  # a stopped car 8 m ahead throughout
    row = FT.classify_log(make_log([ego, queue], HIGHWAY), "highway", 0.3)
    assert row["class"] == "stop-and-wait, behind traffic" and row["blocked_share"] == 1.0
    slow = track(3 * T, 0.0, 3.0)
    row = FT.classify_log(make_log([slow], HIGHWAY), "highway", 0.5)
    assert row["class"] == "slow driving" and row["mean_speed_mps"] == pytest.approx(3.0)
    hit = track(20 * T - 6.0, 0.0, 25.0)
    row = FT.classify_log(make_log([slow, hit], HIGHWAY, collision=20), "highway", 0.1)
    assert row["class"] == "struck (not at fault)"
    # progress at or above 0.7 (or unknown) and no event: no failure
    assert FT.classify_log(make_log([slow], HIGHWAY), "highway", 0.7) is None
    assert FT.classify_log(make_log([slow], HIGHWAY), "highway", float("nan")) is None


def test_lateral_motion_follows_curved_lanes():
    lanes = FT.LaneSegments.of([circle(20.0), circle(24.0)])
    a = np.linspace(0, 1.5, 40)
    on_ring = np.stack([22 * np.cos(a), 22 * np.sin(a)], 1)
    assert FT.lateral_motion(on_ring, a + np.pi / 2, lanes) == pytest.approx(0.0, abs=0.05)
    r = np.linspace(20, 24, 40)  # outwards = to the right of counter-clockwise travel
    out = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    assert FT.lateral_motion(out, a + np.pi / 2, lanes) == pytest.approx(-4.0, abs=0.15)
    # absent rows are skipped
    gap = on_ring.copy()
    gap[5] = np.nan
    assert FT.lateral_motion(gap, a + np.pi / 2, lanes) == pytest.approx(0.0, abs=0.05)


def test_longest_run():
    assert FT.longest_run(np.array([0, 1, 1, 0, 1, 1, 1], bool)) == (4, 3)
    assert FT.longest_run(np.array([1, 1, 0, 1, 1], bool)) == (0, 2)
    assert FT.longest_run(np.zeros(3, bool)) == (0, 0)


def test_counts_table():
    rows = [{"agent": "dense", "mode": "closed-reactive", "family": "highway",
             "class": "rear end at speed"}]
    eps = [{"agent": "dense", "mode": "closed-reactive", "family": "highway"}] * 3 + [
        {"agent": "sa-nmp", "mode": "closed-reactive", "family": "merge"}]
    assert FT.counts_table(rows, eps) == [
        "| class | dense reactive | sa-nmp reactive |", "|---|---:|---:|",
        "| rear end at speed | 1 | 0 |", "| **failures / episodes** | **1 / 3** | **0 / 1** |"]
    assert FT.counts_table(rows, eps, "merge")[-1] == "| **failures / episodes** | **0 / 1** |"


def test_command_on_a_tiny_run(tmp_path):
    run = tmp_path / "run"
    bench = subprocess.run(
        [sys.executable, "-m", "pad_sim.bench", "--agent", "constant-velocity", "--suite",
         "smoke", "--mode", "closed-reactive", "--episodes", "2", "--seed", "10", "--out", str(run),
         "--no-progress", "--no-board"], capture_output=True, text=True, timeout=600)
    assert bench.returncode == 0, bench.stderr[-2000:]
    out = tmp_path / "tax"
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.failure_taxonomy", str(run),
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [json.loads(s) for s in (out / "taxonomy.jsonl").read_text().splitlines()]
    assert rows and {r["agent"] for r in rows} == {"constant-velocity"}
    assert any(r["class"] == "rear end at speed" and r["family"] == "highway" for r in rows)
    md = (out / "taxonomy.md").read_text()
    assert "| rear end at speed |" in md and "### rear end at speed" in md
    assert "/gallery/" in md and "2 closed-loop episodes classified" in md
