"""``python -m pad_sim.diagnostics.detection_ap`` on the golden log (a subprocess, 3 frames):
the table, the records, every agent scored on the same attended cars, and its refusals."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from pad_sim.config import REPO_ROOT
from pad_sim.detection_ap import centres_in_mask
from pad_sim.diagnostics.common import log_frames
from pad_sim.diagnostics.detection_ap import IOU_THRESHOLDS, ground_truth
from pad_sim.episode_log import load
from pad_sim.grid import GridSpec

LOG = REPO_ROOT / "tests" / "data" / "golden" / "frame_log.npz"
EVERY = 3


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.detection_ap", *args],
                          capture_output=True, text=True, timeout=600, check=False)


def test_detection_ap_on_the_golden_log(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(LOG, logs / LOG.name)
    out = tmp_path / "ap.jsonl"
    p = _run("--logs", str(logs), "--agent", "dense", "--agent", "sa-nmp", "--every",
             str(EVERY), "--bootstrap", "50", "--out", str(out))
    assert p.returncode == 0, p.stderr[-2000:]
    frames = log_frames(load(LOG), EVERY, empty=False)
    assert f"over {len(frames)} frames" in p.stdout
    first = p.stdout.split("\n\n")[0]  # the AP table, then the differences
    rows = [line for line in first.splitlines() if line.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == ["dense", "sa-nmp"]
    head, *records = [json.loads(line) for line in out.read_text().splitlines()]
    assert head["kind"] == "header" and head["region_agent"] == "sa-nmp"
    assert head["region_rule"] == "ignore"
    assert head["frames"] == len(frames) and set(head["provenance"]) == {"dense", "sa-nmp"}
    assert {r.get("family") for r in records if r["kind"] == "ap"} == {"roundabout", "all"}
    assert [{k: v for k, v in r.items() if k != "family"} for r in records
            if r.get("family") == "all"] == [{k: v for k, v in r.items() if k != "family"}
                                             for r in records if r.get("family") == "roundabout"]
    diffs = [r for r in records if r["kind"] == "difference"]
    records = [r for r in records if r["kind"] == "ap" and r["family"] == "all"]
    assert len(records) == 2 * 2 * len(IOU_THRESHOLDS)  # agents x regions x IoUs
    # the full grid's cars are the labelled cars with their centre on the raster
    on_grid = sum(int(centres_in_mask(ground_truth(info), np.ones((1, 1), bool),
                                      GridSpec()).sum()) for _, _, info in frames)
    by = {(r["agent"], r["region"], r["iou"]): r for r in records}
    for agent in ("dense", "sa-nmp"):
        for t in IOU_THRESHOLDS:
            full, att = by[agent, "full", t], by[agent, "attended", t]
            assert full["n_gt"] == on_grid > 0
            # the same attended cars for both agents (the sa-nmp mask), fewer than on the grid
            assert att["n_gt"] == by["sa-nmp", "attended", t]["n_gt"] < on_grid
            for r in (full, att):
                assert 0 <= r["n_tp"] <= min(r["n_gt"], r["n_pred"])
                assert math.isnan(r["ap"]) or 0.0 <= r["ap"] <= 1.0
        # a stricter IoU never finds more cars
        tps = [by[agent, "full", t]["n_tp"] for t in IOU_THRESHOLDS]
        assert tps == sorted(tps, reverse=True) and tps[0] > 0
    # the differences: attended minus full per agent, dense minus sa-nmp per column, each the
    # difference of the two APs above, with an ordered CI
    assert "attended minus full" in p.stdout and "minus the region agent" in p.stdout
    assert len(diffs) == 2 * len(IOU_THRESHOLDS) + 2 * len(IOU_THRESHOLDS)
    for d in diffs:
        if d["comparison"] == "attended-full":
            want = by[d["agent"], "attended", d["column"]]["ap"] - \
                by[d["agent"], "full", d["column"]]["ap"]
        else:
            assert d["agent"] == "dense" and d["reference"] == "sa-nmp"
            region, t = d["column"].split(" @")
            want = by["dense", region, float(t)]["ap"] - by["sa-nmp", region, float(t)]["ap"]
        assert d["difference"] == pytest.approx(want) and d["resamples"] == 50
        assert d["ci95"][0] <= d["ci95"][1]
    # the hard cut scores the same cars, with only the boxes centred inside
    cut = tmp_path / "cut.jsonl"
    p = _run("--logs", str(logs), "--agent", "sa-nmp", "--every", str(EVERY), "--region-rule",
             "cut", "--bootstrap", "0", "--out", str(cut))
    assert p.returncode == 0, p.stderr[-2000:]
    head, *records = [json.loads(line) for line in cut.read_text().splitlines()]
    assert head["region_rule"] == "cut" and {r["kind"] for r in records} == {"ap"}
    for r in records:
        assert r["n_gt"] == by["sa-nmp", r["region"], r["iou"]]["n_gt"]
        if r["region"] == "attended":
            assert r["n_pred"] < by["sa-nmp", "full", r["iou"]]["n_pred"]


def test_detection_ap_refuses_a_region_without_a_mask_and_no_agent(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(LOG, logs / LOG.name)
    p = _run("--logs", str(logs), "--agent", "dense", "--region-agent", "dense", "--every", "7")
    assert p.returncode == 2 and "has no mask" in p.stderr
    p = _run("--logs", str(logs))
    assert p.returncode == 2 and "at least one --agent" in p.stderr
    p = _run("--logs", str(tmp_path / "empty"), "--agent", "dense")
    assert p.returncode == 2 and "no *.npz logs" in p.stderr
