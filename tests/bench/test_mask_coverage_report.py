"""A masked agent's open-loop records carry its mask's coverage (the benchmark side of issue 30
item 2), equal to pad_sim.mask_coverage on the same frames, and the report tabulates it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pad_sim.agents import make_agent
from pad_sim.bench import metrics as M
from pad_sim.bench import report
from pad_sim.bench.runner import env_config, open_loop_metrics
from pad_sim.diagnostics import golden_frame
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import load
from pad_sim.mask_coverage import MASK_COVERAGE_KEYS, coverage_regions, mask_coverage


def test_open_loop_records_carry_the_mask_coverage_of_their_frames():
    log = load(golden_frame.LOG)
    cfg = env_config(str(log.meta.get("scenario")), {})
    got = open_loop_metrics(log, cfg, make_agent("sa-nmp"), every=4)
    agent, cache, masks, regions = make_agent("sa-nmp"), FrameCache(), [], []
    for i, step in enumerate(M.open_loop_steps(log)[::4]):
        obs, info = observe(log, int(step), cfg, cache)
        if i == 0:
            agent.reset(info)
        mask = agent.act(obs, info).attention
        masks.append(mask)
        regions.append(coverage_regions(info["labels"], info["grid"], mask.shape))
    want = mask_coverage(masks, regions)
    assert set(MASK_COVERAGE_KEYS) >= set(want) and "mask_sparsity" in want
    for k, v in want.items():
        assert got[k] == pytest.approx(v)
    assert 0.9 < got["mask_sparsity"] < 1.0  # SA-NMP v7 keeps about 2% of the cells
    dense = open_loop_metrics(log, cfg, make_agent("dense"), every=4)
    assert not set(MASK_COVERAGE_KEYS) & set(dense)  # no mask, no coverage


def _open(agent, seed, frames, **cov):
    return {"key": f"{agent}|open|highway|{seed}", "agent": agent, "mode": "open",
            "scenario": "highway", "family": "highway", "seed": seed, "status": "ok",
            "error": "", "stats": {}, "config": {"suite": "smoke"},
            "metrics": {"frames": frames, "l2_3s": 1.0, **cov}}


def test_the_report_weights_logs_by_frames(tmp_path):
    records = [_open("sa-nmp", 0, 10, mask_corridor=0.2, mask_sparsity=0.98),
               _open("sa-nmp", 1, 30, mask_corridor=0.6, mask_sparsity=0.94),
               _open("dense", 0, 10), _open("dense", 1, 30)]
    (row,) = report.mask_coverage_rows(records)
    assert row["agent"] == "sa-nmp" and row["logs"] == 2
    assert row["mask_corridor"] == pytest.approx((0.2 * 10 + 0.6 * 30) / 40)
    assert row["mask_sparsity"] == pytest.approx((0.98 * 10 + 0.94 * 30) / 40)
    assert math.isnan(row["mask_actors_now"])
    report.write_report(records, report.summarise(records), tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "## What the masks keep (open loop)" in text
    assert "| `sa-nmp` | 2 | 0.500 | - | - | - | 0.950 |" in text
    assert np.isclose(0.5, row["mask_corridor"])
