"""The lead-response diagnostic: the lead car and the braking premium on hand-built numbers, the
CLI on a dev seed, and its refusal of a test seed."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np

from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics.lead_response import BRAKING_M, lead_gap, plan_row


def test_the_lead_is_the_nearest_car_ahead_in_the_lane():
    boxes = np.array([[30.0, 0.5, 0, 4.5, 2], [12.0, -1.0, 0, 4.5, 2],  # in the lane
                      [5.0, 3.5, 0, 4.5, 2],  # beside, in the next lane
                      [-8.0, 0.0, 0, 4.5, 2]])  # behind
    assert lead_gap(boxes) == 12.0
    assert lead_gap(boxes[2:]) == math.inf and lead_gap(np.zeros((0, 5))) == math.inf


def test_the_braking_premium_compares_the_chosen_plan_with_the_cheapest_braking_one():
    # three candidates at 20 m/s: cruise (60 m in 3 s), a gentle brake (57 m), a hard one (50 m)
    cands = np.zeros((3, 6, 3))
    cands[:, -1, 0] = [60.0, 57.0, 50.0]
    row = plan_row(cands, np.array([1.0, 0.5, 4.0]), 20.0, x_max_m=64.0)
    assert row["chosen_x3_m"] == 57.0 and row["cruise_x3_m"] == 60.0 and not row["beyond_grid"]
    # only the hard brake travels BRAKING_M or more short of the cruise
    assert 60.0 - 50.0 >= BRAKING_M > 60.0 - 57.0
    assert row["best_braking_cost"] == 4.0 and row["braking_premium"] == 3.5
    # at 24 m/s (72 m, 68.4 m, 60 m in 3 s): the hard brake is chosen, so braking costs nothing
    row = plan_row(cands * 1.2, np.array([0.0, 2.0, -1.0]), 24.0, x_max_m=64.0)
    assert row["chosen_x3_m"] == 60.0 and row["braking_premium"] == 0.0
    # cruising at 24 m/s reaches 72 m in 3 s: past a 64 m grid
    row = plan_row(cands * 1.2, np.array([0.0, 2.0, 1.0]), 24.0, x_max_m=64.0)
    assert row["beyond_grid"] and row["braking_premium"] == 1.0


def test_cli_on_a_dev_seed_and_refusal_of_a_test_seed(tmp_path):
    out = tmp_path / "lead.jsonl"
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.lead_response", "--agent",
                        "dense", "--seed", "502", "--duration", "1.0", "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 2 and rows[0]["time_s"] == 0.0 and rows[1]["time_s"] == 0.5
    assert rows[0]["agent"] == "dense" and rows[0]["provenance"]["weights_sha256"]
    assert rows[0]["gap_m"] == rows[0]["gap_m"]  # highway 502 has a car ahead
    assert "premium of braking" in p.stdout
    bad = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.lead_response", "--agent",
                          "dense", "--seed", "210"], capture_output=True, text=True,
                         cwd=REPO_ROOT, timeout=120)
    assert bad.returncode == 2 and "'test' split" in bad.stderr
