"""Issue 14.4: the cost-volume diagnostics (pad_sim.cost_diagnostics) at every validation, in
TensorBoard and train.jsonl, equal to the diagnostics computed directly on the same frames; and
training without TensorBoard."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import TINY_LOSS, TINY_MODEL

from pad_sim import cost_diagnostics as cd
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sanmp import SANMP
from pad_sim.config import REPO_ROOT, from_mapping
from pad_sim.train.checkpoint import load_checkpoint

TAGS = ("val/diag_actor_pct", "val/diag_seen_actor_pct", "val/diag_offroad_pct",
        "val/diag_actor_rise_sd")
TINY = ["--batch-size", "2", "--workers", "0", "--threads", "1", "--val-batches", "1",
        "--log-every", "1", "--no-progress", *sum((["--model", m] for m in TINY_MODEL), []),
        *sum((["--loss", m] for m in TINY_LOSS), [])]


def _train(cmd_prefix: list[str], tiny_logs: Path, out: Path, *extra: str):
    return subprocess.run(
        [*cmd_prefix, "--agent", "sa-nmp", "--logs", str(tiny_logs), "--out", str(out),
         "--steps", "3", "--val-every", "2", "--diag-frames", "4", *TINY, *extra],
        capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)


def _direct(ckpt_path: Path, frames: list[dict], output: str = "cost_volume"
            ) -> dict[str, float]:
    """The diagnostics of the checkpoint's model on the listed frames, computed here from the
    logs: observe, the same frame with every other vehicle deleted, pad_sim.cost_diagnostics;
    over the cost volume, or (``output="occupancy_logits"``) the occupancy probabilities."""
    from pad_sim.envs import frames as F
    from pad_sim.episode_log import load
    from pad_sim.train.dataset import env_config_of

    ckpt = load_checkpoint(ckpt_path)
    model = SANMP(config=from_mapping(ModelConfig, ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    model.eval()
    rows = {"actor": [], "seen": [], "offroad": [], "rise": []}
    for fr in frames:
        log = load(fr["log"])
        cfg = env_config_of(log)
        valid = log.valid.copy()
        valid[:, 1:] = False
        empty = dataclasses.replace(log, valid=valid)
        obs, info = F.observe(log, fr["step"], cfg, F.FrameCache())
        obs0, _ = F.observe(empty, fr["step"], cfg, F.FrameCache())
        ego = torch.tensor([[info["ego_speed_mps"], info.get("ego_curvature_1pm", 0.0)]],
                           dtype=torch.float32)
        with torch.no_grad():
            cost, cost0 = (model(torch.from_numpy(np.asarray(o, np.float32))[None],
                                 ego_state=ego)[output][0].double() for o in (obs, obs0))
        if output == "occupancy_logits":
            cost, cost0 = torch.sigmoid(cost), torch.sigmoid(cost0)
        cost, cost0 = cost.numpy(), cost0.numpy()
        road = obs[list(info["channel_names"]).index("drivable")] > 0.5
        lab = info["labels"]
        boxes = np.where(np.asarray(lab["actor_future_valid"])[..., None],
                         np.asarray(lab["actor_future_boxes"], np.float64), np.nan)
        actors = cd.box_cells(boxes, cfg.grid)
        rows["offroad"].append(cd.offroad_percentile(cost, road))
        if actors.any():
            rows["actor"].append(cd.actor_percentile(cost, actors, road))
            rows["rise"].append(cd.actor_sensitivity(cost, cost0, actors, road))
        # seen: a LiDAR return in the input; the rest left out of the target and the road
        hit = np.asarray(lab["actor_lidar_points"]) > 0
        seen, unseen = cd.box_cells(boxes[hit], cfg.grid), cd.box_cells(boxes[~hit], cfg.grid)
        if seen.any():
            rows["seen"].append(cd.actor_percentile(cost, seen, road & ~unseen))
    return {f"val/diag_{k}": float(np.median(rows[v])) for k, v in
            (("actor_pct", "actor"), ("seen_actor_pct", "seen"), ("offroad_pct", "offroad"),
             ("actor_rise_sd", "rise"))}


def test_validation_writes_the_cost_diagnostics_to_tensorboard_and_jsonl(tiny_logs, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    r = _train([sys.executable, "-m", "pad_sim.train"], tiny_logs, out)
    assert r.returncode == 0, r.stderr[-3000:]
    frames = json.loads((out / "diagnostic_frames.json").read_text())
    assert len(frames) == 4 and {Path(f["log"]).name for f in frames} == {"highway_004.npz"}
    acc = EventAccumulator(str(out / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert set(TAGS) <= tags and {"train/loss", "val/plan_l2_3s_m"} <= tags
    # validations at step 2 (val_every) and at the end (step 3, the weights of last.pt)
    assert [e.step for e in acc.Scalars(TAGS[0])] == [2, 3]
    direct = _direct(out / "last.pt", frames)
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    for tag in TAGS:
        logged = acc.Scalars(tag)[-1].value  # float32 in the event file
        key = tag.replace("/", "_", 1)
        assert lines[-1][key] == pytest.approx(logged, rel=1e-6, abs=1e-6), key  # one number
        # recomputed frame by frame: the batched validation's costs differ in the last float
        # bits, and a rank statistic moves by a tie's share of a cell (seen: 4e-4 of 47.47)
        assert logged == pytest.approx(direct[tag], rel=1e-4, abs=1e-4), tag
        assert lines[-1][key] == pytest.approx(direct[tag], rel=1e-4, abs=1e-4), key
    assert 0 <= direct["val/diag_actor_pct"] <= 100 and 0 <= direct["val/diag_offroad_pct"] <= 100


def test_training_runs_without_tensorboard_with_a_one_line_warning(tiny_logs, tmp_path):
    out = tmp_path / "run"
    hide = ("import runpy, sys; sys.modules['torch.utils.tensorboard'] = None; "
            "sys.argv[0] = 'pad_sim.train'; runpy.run_module('pad_sim.train', run_name='__main__')")
    r = _train([sys.executable, "-c", hide], tiny_logs, out, "--diag-frames", "0")
    assert r.returncode == 0, r.stderr[-3000:]
    warnings = [x for x in r.stderr.splitlines() if "warning" in x]
    assert len(warnings) == 1 and "TensorBoard" in warnings[0]
    assert not (out / "tb").exists() and (out / "last.pt").exists()
    last = json.loads((out / "train.jsonl").read_text().splitlines()[-1])
    assert "val_loss" in last and not any(k.startswith("val_diag") for k in last)


def test_a_model_with_an_occupancy_header_logs_its_probabilities_diagnostics(tiny_logs, tmp_path):
    """``--model occupancy_head=true --loss lambda_occupancy=1``: the entry point trains the
    header (train_occupancy logged) and validation adds the same diagnostics over its
    probabilities (val_diag_occupancy_*), equal to those computed directly."""
    out = tmp_path / "run"
    r = _train([sys.executable, "-m", "pad_sim.train"], tiny_logs, out, "--model",
               "occupancy_head=true", "--loss", "lambda_occupancy=1.0")
    assert r.returncode == 0, r.stderr[-3000:]
    frames = json.loads((out / "diagnostic_frames.json").read_text())
    last = json.loads((out / "train.jsonl").read_text().splitlines()[-1])
    assert last["train_occupancy"] > 0 and last["val_occupancy"] > 0
    direct = _direct(out / "last.pt", frames, "occupancy_logits")
    for tag in TAGS:
        key = tag.replace("/", "_", 1).replace("diag_", "diag_occupancy_")
        assert last[key] == pytest.approx(direct[tag], rel=1e-4, abs=1e-4), key
    cost = _direct(out / "last.pt", frames)  # the cost volume's, as without the header
    assert last["val_diag_actor_pct"] == pytest.approx(cost["val/diag_actor_pct"], rel=1e-4,
                                                       abs=1e-4)


def test_train_only_the_occupancy_header_leaves_every_other_weight_as_initialised(tiny_logs,
                                                                                   tmp_path):
    """``--train-only occupancy`` from an ``--init`` without the header: the header trains,
    and every other tensor of the state dict (weights, batch-norm statistics, SA-NMP's
    attention net) is bit-for-bit the init's, so the cost volume and the detections are too."""
    base, occ = tmp_path / "base", tmp_path / "occ"
    r = _train([sys.executable, "-m", "pad_sim.train"], tiny_logs, base, "--diag-frames", "0")
    assert r.returncode == 0, r.stderr[-3000:]
    r = _train([sys.executable, "-m", "pad_sim.train"], tiny_logs, occ, "--init",
               str(base / "last.pt"), "--model", "occupancy_head=true", "--loss",
               "lambda_occupancy=1.0", "--train-only", "occupancy")
    assert r.returncode == 0, r.stderr[-3000:]
    start = load_checkpoint(base / "last.pt")["model"]
    end = load_checkpoint(occ / "last.pt")["model"]
    new = set(end) - set(start)
    assert new and all(k.startswith("occupancy.") for k in new)
    for key, value in start.items():
        assert torch.equal(value, end[key]), key
    last = json.loads((occ / "train.jsonl").read_text().splitlines()[-1])
    assert last["train_occupancy"] > 0 and "val_diag_occupancy_actor_pct" in last
