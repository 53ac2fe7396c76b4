"""pad_sim.diagnostics.forecast_errors: actor matching with known answers, and its entry point
on the golden log."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np

from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import forecast_errors
from pad_sim.diagnostics.golden_frame import LOG
from pad_sim.grid import GridSpec

MODULE = [sys.executable, "-m", "pad_sim.diagnostics.forecast_errors"]

GRID = GridSpec()


def test_match_actors_knows_detected_missed_and_far_cars():
    # detections (K=2, t = 0 .. 2): one at (10, 0) moving 5 m per step, one at (-8, 3.5) still
    boxes = np.array([[[10.0, 0.0, 0, 4.5, 2], [15.0, 0.0, 0, 4.5, 2], [20.0, 0.0, 0, 4.5, 2]],
                      [[-8.0, 3.5, 0, 4.5, 2]] * 3])
    now = np.array([[11.0, 0.5, 0, 4.5, 2],   # detected (1.1 m off); 3 s label at (23, 4)
                    [5.0, -6.0, 0, 4.5, 2],   # missed: no box within 2 m
                    [40.0, 0.0, 0, 4.5, 2],   # beyond the 20 m radius: not counted
                    [-8.0, 3.0, 0, 4.5, 2]])  # detected, its 3 s label invalid (NaN)
    future = np.array([[[16, 0, 0, 4.5, 2], [23, 4, 0, 4.5, 2]],
                       [[5, -6, 0, 4.5, 2]] * 2,
                       [[45, 0, 0, 4.5, 2]] * 2,
                       [[-8, 3, 0, 4.5, 2], [np.nan] * 5]], dtype=np.float64)
    rows = forecast_errors.match_actors(boxes, now, future, 20.0, GRID)
    assert [r["detected"] for r in rows] == [1.0, 0.0, 1.0]
    assert rows[0]["error_3s_m"] == 5.0  # (20, 0) against (23, 4)
    assert (rows[0]["along_3s_m"], rows[0]["cross_3s_m"]) == (-3.0, -4.0)  # behind, to the right
    assert rows[0]["cv_error_3s_m"] == 5.0  # its own motion is steady: the same point
    assert np.isnan(rows[1]["error_3s_m"]) and np.isnan(rows[2]["error_3s_m"])
    assert rows[0]["distance_m"] == np.hypot(11.0, 0.5)
    assert [r["lidar_points"] for r in rows] == [-1, -1, -1]  # not given
    none = forecast_errors.match_actors(np.zeros((0, 3, 5)), now, future, 20.0, GRID,
                                        lidar_points=np.array([7, 0, 3, 2]))
    assert [r["detected"] for r in none] == [0.0, 0.0, 0.0]
    assert [r["lidar_points"] for r in none] == [7, 0, 2]
    # "on the raster" is both axes: a car 30 m to the side (|y| > 24 m) is not counted
    side = np.array([[5.0, 30.0, 0, 4.5, 2]])
    assert forecast_errors.match_actors(boxes, side, future[:1], 40.0, GRID) == []


def test_track_components_and_constant_velocity_reference():
    # a car heading +y (pi/2): an error of +x is to its right, +y is ahead
    along, cross = forecast_errors.track_components(np.array([1.0, 2.0]), np.pi / 2)
    assert np.isclose(along, 2.0) and np.isclose(cross, -1.0)
    along, cross = forecast_errors.track_components(np.array([3.0, 4.0]), 0.0)
    assert (along, cross) == (3.0, 4.0)
    # a detection that moves 2 m in x per step for its first second (steps 0 - 2), then stops:
    # at step 6 the constant-velocity reference is 12 m on, whatever the later boxes say
    track = np.zeros((7, 5))
    track[:, 0] = [0, 2, 4, 4, 4, 4, 4]
    track[:, 1] = 1.0
    assert np.allclose(forecast_errors.constant_velocity_point(track, 2), [12.0, 1.0])
    assert np.allclose(forecast_errors.constant_velocity_point(track, 1), [12.0, 1.0])
    assert np.allclose(forecast_errors.constant_velocity_point(track, 3), [8.0, 1.0])


def test_script_on_a_recorded_log(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(LOG, logs / "frame_log.npz")
    out = tmp_path / "errors.jsonl"
    card = REPO_ROOT / "agents" / "dense.toml"  # the shipped card, given by its path
    p = subprocess.run([*MODULE, "--logs", str(logs), "--agent", "dense", "--every", "40",
                        "--radius", "40", "--card", str(card), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    by_card = [r for r in rows if r["agent"] == str(card)]
    rows = [r for r in rows if r["agent"] == "dense"]
    assert rows and all(r["distance_m"] <= 40 for r in rows)
    # the current dense card, given by path: the same weights, so the same rows
    keys = ("distance_m", "detected", "error_3s_m", "along_3s_m", "lidar_points")
    assert ([[r[k] for k in keys] for r in by_card] == [[r[k] for k in keys] for r in rows])
    assert by_card[0]["provenance"]["weights_sha256"] == rows[0]["provenance"]["weights_sha256"]
    assert all(r["provenance"]["weights_sha256"] for r in rows)
    assert "| `dense` | all |" in p.stdout
    assert all(r["lidar_points"] >= 0 for r in rows)  # from the frame's labels
    empty = tmp_path / "empty"
    empty.mkdir()
    bad = subprocess.run([*MODULE, "--logs", str(empty), "--agent", "dense"],
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "no expert logs" in bad.stderr
    none = subprocess.run([*MODULE, "--logs", str(logs)], capture_output=True, text=True,
                          timeout=600)
    assert none.returncode == 2 and "give at least one --agent or --card" in none.stderr
