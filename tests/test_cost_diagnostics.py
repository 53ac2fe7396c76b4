"""Cost-volume diagnostics with known answers on hand-built volumes, and the
``pad_sim.diagnostics.cost`` and ``forecast_coverage`` entry points on the golden log."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from pad_sim.config import REPO_ROOT
from pad_sim.cost_diagnostics import (
    actor_percentile,
    actor_sensitivity,
    box_cells,
    lattice_ratio,
    offroad_percentile,
    phase_pattern,
    seen_actor_percentile,
)
from pad_sim.diagnostics import cost as script
from pad_sim.diagnostics.golden_frame import LOG
from pad_sim.grid import GridSpec

GRID = GridSpec(x_min_m=-8.0, x_max_m=24.0, y_half_m=8.0, resolution_m=0.5)  # 64 x 32


def _forecast_spec(folder, network: str):
    """A planner spec file: ``network``'s weights with its forecast boxes in the cost at 10."""
    path = folder / f"{network}-forecast10.toml"
    path.write_text(f'name = "{network}-forecast10"\nnetwork = "{network}"\n'
                    "[forecast]\nweight = 10.0\n")
    return path


def _scene():
    h, w = GRID.shape
    road = np.zeros((h, w), dtype=bool)
    road[:, 8:24] = True  # |y| < 4 m
    boxes = np.full((1, 2, 5), np.nan)
    boxes[0, 0] = (10.0, 0.0, 0.0, 4.0, 2.0)
    boxes[0, 1] = (12.0, 0.0, 0.0, 4.0, 2.0)
    return road, box_cells(boxes, GRID)


def test_box_cells_are_the_box():
    _, cells = _scene()
    assert cells[0].sum() == 8 * 4  # 4 m x 2 m at 0.5 m/px
    xy = GRID.pixel_centres()[cells[1]]
    assert np.allclose(xy[:, 0].mean(), 12.0) and np.abs(xy[:, 1]).max() < 1.0
    with pytest.raises(ValueError, match="A, T, 5"):
        box_cells(np.zeros((2, 5)), GRID)


def _box_cells_whole_grid(boxes: np.ndarray, grid: GridSpec) -> np.ndarray:
    """The definition, tested on every pixel of the grid (box_cells' windows must equal it)."""
    xy = grid.pixel_centres()
    out = np.zeros((boxes.shape[1], *grid.shape), dtype=bool)
    for t in range(boxes.shape[1]):
        for x, y, h, length, width in boxes[:, t]:
            if not np.isfinite([x, y, h, length, width]).all():
                continue
            d = xy - (x, y)
            c, s = np.cos(h), np.sin(h)
            out[t] |= ((np.abs(c * d[..., 0] + s * d[..., 1]) <= 0.5 * length)
                       & (np.abs(-s * d[..., 0] + c * d[..., 1]) <= 0.5 * width))
    return out


@pytest.mark.parametrize("grid", [GRID, GridSpec()])
def test_box_cells_windows_equal_the_whole_grid_test(grid):
    """Random boxes of every size and heading, inside, across the edge and off the grid, some on
    pixel-centre boundaries, some not finite: the same cells, bit for bit."""
    rng = np.random.default_rng(7)
    n, t = 60, 6
    boxes = np.stack([rng.uniform(grid.x_min_m - 12, grid.x_max_m + 12, (n, t)),
                      rng.uniform(-grid.y_half_m - 12, grid.y_half_m + 12, (n, t)),
                      rng.uniform(-np.pi, np.pi, (n, t)),
                      rng.uniform(0.0, 20.0, (n, t)), rng.uniform(0.0, 6.0, (n, t))], -1)
    boxes[:5, :, 2] = 0.0  # axis-aligned boxes whose edges fall on pixel centres
    boxes[:5, :, :2] = np.round(boxes[:5, :, :2] * 2) / 2 + 0.25
    boxes[:5, :, 3:] = 2.0
    boxes[5, 0] = (0.0, 0.0, 0.3, 500.0, 3.0)  # longer than the grid
    boxes[6, 1, 0] = np.nan
    boxes[7, 2, 3] = np.inf
    got = box_cells(boxes, grid)
    assert got.any() and np.array_equal(got, _box_cells_whole_grid(boxes, grid))


def test_percentiles_know_the_answer():
    road, cells = _scene()
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(2, *GRID.shape))
    blind = noise.copy()  # actors cost like any road cell
    seeing = noise.copy()
    seeing[cells] = 10.0  # costlier than every road cell
    seeing[:, ~road] = 20.0
    assert actor_percentile(seeing, cells, road) == 100.0
    assert offroad_percentile(seeing, road) == 100.0
    assert 35.0 < actor_percentile(blind, cells, road) < 65.0
    flat = np.zeros((2, *GRID.shape))
    assert actor_percentile(flat, cells, road) == 50.0  # ties count half
    inverted = noise.copy()
    inverted[cells] = -10.0
    assert actor_percentile(inverted, cells, road) == 0.0


def test_seen_actor_percentile_leaves_the_unseen_car_out_of_target_and_road():
    road, seen = _scene()
    other = np.full((1, 2, 5), np.nan)
    other[0, :, :] = (20.0, 0.0, 0.0, 4.0, 2.0)  # a car the sensor never saw
    unseen = box_cells(other, GRID)
    rng = np.random.default_rng(2)
    cost = rng.normal(size=(2, *GRID.shape))
    cost[seen] = 10.0  # the cost marks the car it saw ...
    cost[unseen] = -10.0  # ... and, unable to know it, none of the car it did not
    both = seen | unseen
    assert actor_percentile(cost, both, road) == pytest.approx(50.0)  # half at 100, half at 0
    assert seen_actor_percentile(cost, seen, unseen, road) == 100.0
    # The unseen car's cheap cells are not road either: counted as road they would not move
    # a percentile already at 100, so check it from below too.
    cost[seen] = -5.0  # cheaper than every road cell, dearer than the unseen car's
    assert seen_actor_percentile(cost, seen, unseen, road) == 0.0
    assert actor_percentile(cost, seen, road) > 0.0
    no_seen = np.zeros_like(seen)
    assert np.isnan(seen_actor_percentile(cost, no_seen, unseen, road))


def test_sensitivity_in_road_standard_deviations():
    road, cells = _scene()
    rng = np.random.default_rng(1)
    without = rng.normal(size=(2, *GRID.shape))
    with_ = without.copy()
    with_[cells] += 3.0 * without[road[None] & ~cells].std()
    assert abs(actor_sensitivity(with_, without, cells, road) - 3.0) < 0.05
    assert actor_sensitivity(without, without, cells, road) == 0.0
    assert np.isnan(actor_sensitivity(without, without, np.zeros_like(cells), road))


def test_script_on_a_recorded_log(tmp_path):
    """python -m pad_sim.diagnostics.cost in a subprocess on the golden roundabout log (tiny
    budget): one row per family and a JSONL record per frame with finite percentiles."""
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(LOG, logs / "frame_log.npz")
    out = tmp_path / "out" / "diag.jsonl"  # its folder is made
    card = REPO_ROOT / "agents" / "road-mask.toml"  # a card given by its path (--card)
    spec = _forecast_spec(tmp_path, "road-mask")  # a planner spec file: the forecasts at 10
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.cost",
                        "--logs", str(logs), "--agent", "road-mask", "--agent", str(spec),
                        "--agent", "road-mask@v7", "--every", "50", "--card", str(card),
                        "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    by_card = [r for r in rows if r["agent"] == str(card)]
    forecast = [r for r in rows if r["agent"] == "road-mask-forecast10"]  # the spec's name
    assert by_card and len(forecast) == len(by_card)
    # a version of the weights is labelled NAME@vK (v7: the shipped weights, the same numbers)
    versioned = [r for r in rows if r["agent"] == "road-mask@v7"]
    assert [r["actor_pct"] for r in versioned] == [r["actor_pct"] for r in by_card]
    # the forecasts add cost where the model sees the other cars (six of them on this log)
    assert any(f["actor_pct"] > r["actor_pct"] for f, r in zip(forecast, by_card, strict=True)
               if r["actor_cells"] > 0)
    # the seen actors are a part of all of them, and where every car is seen the two agree
    assert all(r["seen_actor_cells"] <= r["actor_cells"] for r in rows)
    assert all(r["seen_actor_pct"] == r["actor_pct"] for r in rows
               if r["seen_actor_cells"] == r["actor_cells"] > 0)
    # per future step, near and far: one value (or null) per step of the volume
    assert all(len(r["seen_near_pct_t"]) == len(r["seen_far_pct_t"]) == 6 for r in rows)
    assert any(v is not None for r in rows for v in r["seen_near_pct_t"] + r["seen_far_pct_t"])
    assert "| seen actors | 0.5 s |" in p.stdout and "| `road-mask` | within 20 m |" in p.stdout
    again = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.cost",
                            "--records", str(out)], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout == p.stdout  # the tables, from the records
    rows = [r for r in rows if r["agent"] == "road-mask"]
    assert rows and len(by_card) == len(rows)
    # the shipped card by path: the same weights, so the same numbers
    same = [{k: v for k, v in r.items() if k not in ("agent", "provenance")} for r in by_card]
    assert json.dumps(same) == json.dumps([{k: v for k, v in r.items()
                                            if k not in ("agent", "provenance")} for r in rows])
    # every record names the code and the weights that made it
    sha = tomllib.loads(card.read_text())["sha256"]
    for r in rows + by_card:
        assert r["provenance"]["commit"] is None or len(r["provenance"]["commit"]) == 40
        assert r["provenance"]["weights_sha256"] == sha and "torch" in r["provenance"]["versions"]
    assert by_card[0]["provenance"]["card"] == str(card)
    assert all(0.0 <= r["offroad_pct"] <= 100.0 for r in rows)
    assert "| `road-mask` |" in p.stdout or all(r["actor_cells"] == 0 for r in rows)


def test_horizon_table_takes_medians_per_step_over_the_frames_that_have_cells():
    rows = [{"agent": "a", "seen_near_pct_t": [90.0, None], "seen_far_pct_t": [10.0, 20.0]},
            {"agent": "a", "seen_near_pct_t": [100.0, 70.0], "seen_far_pct_t": [30.0, None]},
            {"agent": "b", "seen_near_pct_t": [0.0, 0.0], "seen_far_pct_t": [None, None]}]
    lines = script.horizon_table(rows, ["a", "b"], 2)
    assert lines[0] == "| agent | seen actors | 0.5 s | 1 s |"
    assert lines[2] == "| `a` | within 20 m | 95.0 (2) | 70.0 (1) |"
    assert lines[3] == "| `a` | 20 m and beyond | 20.0 (2) | 20.0 (1) |"
    assert lines[5] == "| `b` | 20 m and beyond | - | - |"


def test_median_ci_resamples_whole_logs():
    assert script.median_ci([7.0, 7.0, 7.0], ["a", "a", "b"]) == (7.0, 7.0, 7.0)
    # two logs, each constant: every resample's median is 0, 5 or 10
    m, lo, hi = script.median_ci([0.0, 0.0, 10.0, 10.0], ["a", "a", "b", "b"])
    assert m == 5.0 and lo == 0.0 and hi == 10.0
    # many logs agreeing closely: a narrow interval around the median; NaN dropped
    rng = np.random.default_rng(0)
    v = list(50.0 + rng.normal(size=200)) + [float("nan")]
    m, lo, hi = script.median_ci(v, [str(i // 2) for i in range(201)])
    assert lo < m < hi and hi - lo < 1.0
    assert all(np.isnan(x) for x in script.median_ci([float("nan")], ["a"]))


def test_forecast_coverage_script_on_a_recorded_log(tmp_path):
    """python -m pad_sim.diagnostics.forecast_coverage in a subprocess on the golden roundabout
    log: the grown boxes cover at least what the core boxes cover, the frame's forecast
    percentile is the cost diagnostic's one with a spec's forecasts at 10 (the same renderer
    and weight), and
    the tables print again from the records."""
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(LOG, logs / "frame_log.npz")
    out, diag = tmp_path / "cov.jsonl", tmp_path / "diag.jsonl"
    coverage = [sys.executable, "-m", "pad_sim.diagnostics.forecast_coverage"]
    p = subprocess.run([*coverage, "--logs", str(logs), "--agent", "dense",
                        "--every", "50", "--out", str(out)], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    frames = [r for r in rows if r["kind"] == "frame"]
    actors = [r for r in rows if r["kind"] == "actor"]
    assert frames and actors
    for r in frames:
        assert 0 <= r["covered_core"] <= r["covered_grown"] <= 1 and 0 <= r["road_in_grown"] <= 1
        assert r["provenance"]["weights_sha256"]
    assert all(0 <= c <= 1 for r in actors for c in r["cover_t"] if c is not None)
    q = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.cost",
                        "--logs", str(logs), "--agent", str(_forecast_spec(tmp_path, "dense")),
                        "--every", "50", "--out", str(diag)], capture_output=True, text=True,
                       timeout=600)
    assert q.returncode == 0, q.stderr[-2000:]
    with_boxes = [json.loads(x) for x in diag.read_text().splitlines()
                  if json.loads(x)["agent"] == "dense-forecast10" and json.loads(x)["actor_cells"]]
    assert [r["step"] for r in with_boxes] == [r["step"] for r in frames]
    for a, b in zip(with_boxes, frames, strict=True):
        assert a["actor_pct"] == pytest.approx(b["forecast_pct"], abs=1e-6)
    again = subprocess.run([*coverage, "--records", str(out)], capture_output=True,
                           text=True, timeout=600)
    assert again.returncode == 0 and again.stdout == p.stdout


# --- the lattice metric (issue 29) ---------------------------------------------------------------

def test_phase_pattern_recovers_a_tiled_lattice_exactly():
    rng = np.random.default_rng(3)
    pattern = rng.normal(size=(4, 4))
    pattern -= pattern.mean()
    tiled = np.tile(pattern, (40, 24))  # 160 x 96, the PAD grid
    np.testing.assert_allclose(phase_pattern(tiled), pattern, atol=1e-12)
    assert lattice_ratio(tiled) == pytest.approx(1.0)
    # on top of a smooth cost, the pattern's strength against the slice's spread
    bowl = 0.01 * np.add.outer((np.arange(160) - 80.0) ** 2, (np.arange(96) - 48.0) ** 2)
    ratio = lattice_ratio(bowl + tiled)
    assert ratio == pytest.approx(phase_pattern(bowl + tiled).std() / (bowl + tiled).std())
    assert 0.0 < ratio < 0.1


def test_lattice_ratio_of_a_ramp_and_a_constant():
    # a ramp a * row leaves a * (phase - 1.5) in every block: std a * sqrt(1.25) over the 16
    # phases, against the ramp's own std; the metric's floor for a smooth gradient
    a, rows = 0.7, 160
    ramp = a * np.repeat(np.arange(rows, dtype=float)[:, None], 96, axis=1)
    expected = a * np.sqrt(1.25) / ramp.std()
    assert lattice_ratio(ramp) == pytest.approx(expected)
    assert lattice_ratio(ramp) < 0.05
    assert lattice_ratio(np.full((16, 16), 5.0)) == 0.0


def test_lattice_metric_rejects_bad_slices():
    with pytest.raises(ValueError, match="phase_pattern"):
        phase_pattern(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="phase_pattern"):
        phase_pattern(np.zeros((3, 3)))  # no whole 4 x 4 block
    with pytest.raises(ValueError, match="phase_pattern"):
        phase_pattern(np.full((8, 8), np.nan))
    with pytest.raises(ValueError, match="phase_pattern"):
        phase_pattern(np.zeros((8, 8)), period=1)
