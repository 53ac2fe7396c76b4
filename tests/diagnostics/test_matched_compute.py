"""The equal-compute controls' matching (issue 30 item 4): FLOP counts with known answers, the
nearest candidate, the records' mean and the CLI end to end."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from pad_sim.agents.flops import (
    dense_backbone_flops,
    dense_candidates,
    nearest_dense,
    planning_header_flops,
)
from pad_sim.agents.sanmp import SANMP
from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import matched_compute
from tests.agents.conftest import tiny_config


def test_candidates_count_backbone_and_planning_header_as_flop_counter_does():
    cfg = tiny_config(mask="learned", width=8, branch_width=4, depth=2)
    cands = dense_candidates(cfg)
    assert [(c.kind, c.width, c.depth) for c in cands] == (
        [("width", w, 2) for w in range(4, 9)] + [("depth", 8, d) for d in range(3)])
    assert all(c.branch_width == (c.width + 1) // 2 for c in cands)  # the 1:2 ratio, half up
    full = next(c for c in cands if c.kind == "depth" and c.depth == 2)
    model = SANMP(config=dataclasses.replace(cfg, mask="none")).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        feats = model.backbone(torch.zeros(1, cfg.in_channels, *cfg.grid.shape))
        model.planning(feats, None, None)
    assert full.gflops * 1e9 == pytest.approx(fc.get_total_flops(), rel=1e-9)
    assert full.gflops * 1e9 == pytest.approx(
        dense_backbone_flops(model) + planning_header_flops(model), rel=1e-9)
    # fewer channels or blocks never cost more
    widths = [c.gflops for c in cands if c.kind == "width"]
    depths = [c.gflops for c in cands if c.kind == "depth"]
    assert widths == sorted(widths) and depths == sorted(depths)


def test_candidates_of_a_tile_or_top_k_mask_are_the_same_dense_models():
    plain = dense_candidates(tiny_config(mask="learned", width=8, branch_width=4, depth=2))
    for mask_keys in ({"attention_tile": 4}, {"attention_tile": 4, "attention_keep": 0.05},
                      {"attention_keep": 0.05}):
        cfg = tiny_config(mask="learned", width=8, branch_width=4, depth=2, **mask_keys)
        assert dense_candidates(cfg) == plain


def test_nearest_picks_the_closest_of_its_kind():
    cands = dense_candidates(tiny_config(mask="none", width=8, branch_width=4, depth=2))
    third = [c for c in cands if c.kind == "width"][2]
    assert nearest_dense(cands, third.gflops, "width") == third
    assert nearest_dense(cands, third.gflops * 1.001, "width") == third
    assert nearest_dense(cands, 1e-9, "depth").depth == 0
    assert nearest_dense(cands, 1e9, "depth").depth == 2
    with pytest.raises(ValueError, match="no candidate of kind 'height'"):
        nearest_dense(cands, 1.0, "height")


def test_records_mean_and_missing_agent(tmp_path):
    path = tmp_path / "records.jsonl"
    rows = [{"key": "1", "agent": "a", "status": "ok", "stats": {"total_gflops": 0.1}},
            {"key": "2", "agent": "a", "status": "ok", "stats": {"total_gflops": 0.3}},
            {"key": "3", "agent": "a", "status": "failed", "stats": {}},
            {"key": "4", "agent": "b", "status": "ok", "stats": {"total_gflops": 9.0}}]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    mean, n = matched_compute.records_gflops(path, "a")
    assert (mean, n) == (pytest.approx(0.2), 2)
    with pytest.raises(ValueError, match="no ok records of agent 'c'"):
        matched_compute.records_gflops(path, "c")


def test_cli_on_the_shipped_sa_nmp(tmp_path):
    out = tmp_path / "match.json"
    cmd = [sys.executable, "-m", "pad_sim.diagnostics.matched_compute", "--agent", "sa-nmp",
           "--target-gflops", "0.18", "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    got = json.loads(out.read_text())
    assert got["target_gflops"] > got["plan_gflops"] == 0.18  # plus the planning header
    for kind in ("width", "depth"):
        best = got[f"nearest_{kind}"]
        assert best["within_tolerance"] == (abs(best["gap"]) <= 0.05)
        assert f"nearest reduced-{kind} dense: " + " ".join(best["model_flags"]) in res.stdout
        assert all(abs(c["gflops"] - got["target_gflops"])
                   >= abs(best["gflops"] - got["target_gflops"]) - 1e-12
                   for c in got["candidates"] if c["kind"] == kind)
    bad = subprocess.run(cmd[:-4] + ["--target-gflops", "-1"], capture_output=True, text=True,
                         cwd=REPO_ROOT, timeout=300)
    assert bad.returncode == 2 and "--target-gflops must be > 0" in bad.stderr
