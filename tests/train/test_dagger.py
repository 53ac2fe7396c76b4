"""DAgger data (pad_sim.train.dagger) and how the dataset reads it: a tiny run of the command
(constant velocity, 2 train seeds of merge, 3 s, both traffic modes) in a subprocess; its labels
recomputed here step by step; the dataset's frames and labels; seeds outside TRAIN refused;
resume and a killed run; training on expert and DAgger folders at once."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from train_fixtures import TINY_GRID, TINY_LOSS, TINY_MODEL

from pad_sim.agents import make_agent
from pad_sim.config import REPO_ROOT
from pad_sim.envs import frames
from pad_sim.envs.pad_env import PadEnv
from pad_sim.envs.recorder import record_episode
from pad_sim.episode_log import load
from pad_sim.train import dagger
from pad_sim.train.dataset import (
    FrameDataset,
    dagger_labels,
    env_config_of,
    frame_steps,
    read_sidecar,
    sidecar_path,
    split_logs,
)

SEEDS = (1000, 1001)
SCENARIO = "merge"
ENV = {"duration_s": 3, **{f"grid.{k}": v for k, v in TINY_GRID.items()}}
"""3 s episodes on the training tests' tiny raster (so the logs train with the tiny network)."""
SETS = sum((["--set", f"{k}={v}"] for k, v in ENV.items()), [])
OVERRIDES = {"duration_s": 3, "grid": dict(TINY_GRID)}
CMD = [sys.executable, "-m", "pad_sim.train.dagger", "--agent", "constant-velocity",
       "--scenario", SCENARIO, "--seeds", f"{SEEDS[0]}:{SEEDS[-1] + 1}", "--round", "2",
       "--no-progress", *SETS]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, timeout=600)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dagger")
    r = _run([*CMD, "--out", str(out), "--summary", str(out / "round.json")])
    assert r.returncode == 0, r.stderr
    return out


def _copy(run_dir: Path, tmp_path: Path) -> Path:
    out = tmp_path / "round"
    shutil.copytree(run_dir, out)
    return out


def _rerun(traffic: str, seed: int) -> tuple[list[int], list, list, object]:
    """The episode driven here again: planning steps, the labels as PAD-v0 / the replayed
    rollout give them at each, the env's own info["expert_plan"], and the log."""
    agent = make_agent("constant-velocity")
    if traffic == "reactive":
        env = PadEnv(scenario=SCENARIO, privileged=True, **OVERRIDES)
    else:
        source = record_episode(SCENARIO, seed, **OVERRIDES)
        env = PadEnv(scenario=SCENARIO, traffic="nonreactive", log=source, privileged=True,
                     **OVERRIDES)
    obs, info = env.reset(seed=seed)
    agent.reset(info)
    steps, labels, given = [], [], []
    done = False
    while not done:
        steps.append(int(info["sim_step"]))
        given.append(info["expert_plan"])
        labels.append(info["expert_plan"] if traffic == "reactive"
                      else dagger.replay_expert_plan(env))
        obs, _, term, trunc, info = env.step(agent.act(obs, info).trajectory.astype(np.float32))
        done = term or trunc
    return steps, labels, given, env.episode_log()


def test_the_run_writes_logs_sidecars_and_summaries(run_dir):
    for traffic in ("reactive", "nonreactive"):
        summary = json.loads((run_dir / f"dagger_{SCENARIO}_{traffic}.json").read_text())
        frames_total = 0
        for seed in SEEDS:
            path = run_dir / traffic / f"{SCENARIO}_{seed:05d}.npz"
            log = load(path)
            meta = log.meta["dagger"]
            assert (meta["agent"], meta["round"], meta["traffic"]) == (
                "constant-velocity", 2, traffic)
            assert meta["label"] == dagger.LABEL_KINDS[traffic]
            assert meta["weights"] == {"weights_sha256": None, "weights_version": None}
            assert "commit" in meta["provenance"]
            side = read_sidecar(sidecar_path(path))
            assert side["meta"] == meta
            # 3 s at 2 Hz planning: the planner planned at steps 0, 5, ..., 25, all labelled
            assert side["steps"].tolist() == log.plan_steps.tolist() == [0, 5, 10, 15, 20, 25]
            assert side["keep"].all()
            frames_total += int(side["keep"].sum())
        assert summary["episodes"] == 2 and summary["recorded_now"] == 2
        assert summary["frames"] == frames_total == 12
        assert summary["collisions"] == 0 and summary["off_road_exits"] == 0
        assert summary["agent"] == "constant-velocity" and summary["round"] == 2
        assert summary["wall_s"] > 0
    whole = json.loads((run_dir / "round.json").read_text())  # --summary: all of them, last
    assert (whole["agent"], whole["round"]) == ("constant-velocity", 2)
    assert sorted(whole["summaries"], key=lambda x: x["traffic"]) == [
        json.loads((run_dir / f"dagger_{SCENARIO}_{t}.json").read_text())
        for t in ("nonreactive", "reactive")]


@pytest.mark.parametrize("traffic", ["reactive", "nonreactive"])
def test_the_label_is_the_expert_plan_recomputed_at_that_frame(run_dir, traffic):
    for seed in SEEDS:
        path = run_dir / traffic / f"{SCENARIO}_{seed:05d}.npz"
        side = read_sidecar(sidecar_path(path))
        steps, labels, given, log = _rerun(traffic, seed)
        assert side["steps"].tolist() == steps
        np.testing.assert_array_equal(side["expert_plan"], np.stack(labels))
        np.testing.assert_array_equal(side["info_expert_plan"], np.stack(given))
        np.testing.assert_array_equal(load(path).states, log.states)  # the same episode
        if traffic == "nonreactive":
            # the env's info["expert_plan"] is the logged ego's future: at the start (the ego on
            # the log) it is within 0.5 m of the rollout; once constant velocity has left the
            # log it is metres away, the label the rollout replaces
            gap = np.linalg.norm(side["expert_plan"][..., :2] - side["info_expert_plan"][..., :2],
                                 axis=-1).max(axis=-1)
            assert gap[0] < 0.5 and gap[-1] > 1.0, gap


def test_on_an_empty_road_both_labels_are_the_same_rollout():
    """No other vehicle: the replayed-traffic rollout and the reactive one simulate the same
    expert on the same road from the same state, at every frame of the episode."""
    env_kw = {"vehicles_count": 0, "duration_s": 3}
    source = record_episode("highway", 1000, **env_kw)
    assert source.valid.shape[1] == 1  # the ego alone
    agent = make_agent("constant-velocity")
    react = PadEnv(scenario="highway", privileged=True, **env_kw)
    replay = PadEnv(scenario="highway", traffic="nonreactive", log=source, privileged=True,
                    duration_s=3)
    (obs, ri), (_, ni) = react.reset(seed=1000), replay.reset(seed=1000)
    agent.reset(ri)
    done, n, drift = False, 0, 0.0
    while not done:
        np.testing.assert_array_equal(dagger.replay_expert_plan(replay), ri["expert_plan"])
        drift = float(np.abs(ni["expert_plan"] - ri["expert_plan"]).max())
        plan = agent.act(obs, ri).trajectory.astype(np.float32)
        obs, _, t1, u1, ri = react.step(plan)
        _, _, t2, u2, ni = replay.step(plan)
        done, n = t1 or u1, n + 1
        assert (t2 or u2) == done
    assert n == 6
    assert drift > 0.5  # the logged future (the expert accelerating) is not the label here


def test_the_dataset_uses_the_sidecar_plan_as_label(run_dir):
    train, val = split_logs(run_dir, 5)  # seeds 1000, 1001: training; sidecars are no logs
    assert val == [] and len(train) == 4
    assert all(not p.name.endswith(".dagger.npz") for p in train)
    ds = FrameDataset(train, num_negatives=4, seed=0)
    assert len(ds) == 24  # 6 labelled frames per log; the expert rule would keep 1 per log
    for i in range(len(ds)):
        path, step = ds.frame(i)
        log = load(path)
        assert frame_steps(log).tolist() == [0]  # only step 0 has its 3 s future logged
        side = read_sidecar(sidecar_path(path))
        k = side["steps"].tolist().index(step)
        sample = ds[i]
        np.testing.assert_array_equal(sample["expert"], side["expert_plan"][k].astype(np.float32))
        obs, info = frames.observe(log, step, env_config_of(log), frames.FrameCache())
        np.testing.assert_array_equal(sample["raster"], obs)
        own = info["labels"]["expert_future"]  # the log's own ego future: unknown past its end
        assert np.isnan(own).any() == (step > 0) and np.isfinite(sample["expert"]).all()


def test_the_mask_diagnostics_score_dagger_frames_against_the_sidecar_plan(run_dir, tmp_path):
    """The corridor coverage and the gradient probe of a DAgger validation frame use the
    expert's plan from that state (the training label), not the log's own ego future."""
    from pad_sim.train import tasks
    from pad_sim.train.dataset import diagnostic_frames, raster_spec
    from pad_sim.train.loop import TrainArgs

    train, _ = split_logs(run_dir, 5)
    args = TrainArgs(agent="sa-nmp", logs=str(run_dir), out=str(tmp_path / "run"), steps=1,
                     batch_size=2, workers=0, model=TINY_MODEL, loss=TINY_LOSS)
    task = tasks.build_task(args, raster_spec(train))
    diag = diagnostic_frames(FrameDataset(train, num_negatives=1, seed=0, with_negatives=False),
                             4)
    _, batch = task._mask_frames_batch(diag)
    for k, (path, step) in enumerate(diag.frames):
        side = read_sidecar(sidecar_path(path))
        plan = side["expert_plan"][side["steps"].tolist().index(step)]
        np.testing.assert_array_equal(batch["expert"][k].numpy(), plan.astype(np.float32))
    assert any(step > 0 for _, step in diag.frames)  # frames whose own future is unknown


def test_frames_without_a_label_are_not_used(run_dir, tmp_path):
    out = _copy(run_dir, tmp_path)
    path = out / "reactive" / f"{SCENARIO}_{SEEDS[0]:05d}.npz"
    side = read_sidecar(sidecar_path(path))
    side["keep"][1] = False  # e.g. after an off-road exit
    side["expert_plan"][3] = np.nan  # no label
    meta = json.dumps(side["meta"]).encode()
    np.savez(sidecar_path(path), **{**side, "meta": np.frombuffer(meta, np.uint8)})
    assert sorted(dagger_labels(path)) == [0, 10, 20, 25]
    ds = FrameDataset([path], num_negatives=2, seed=0, with_negatives=False)
    assert [ds.frame(i)[1] for i in range(len(ds))] == [0, 10, 20, 25]


def test_collided_dagger_logs_are_kept_expert_ones_dropped(run_dir, tmp_path, tiny_logs):
    import dataclasses

    out = _copy(run_dir, tmp_path)
    path = out / "reactive" / f"{SCENARIO}_{SEEDS[0]:05d}.npz"
    log = load(path)
    summary = dict(log.meta["summary"], collision=True)
    dataclasses.replace(log, meta=dict(log.meta, summary=summary)).save(path)
    train, val = split_logs([tiny_logs, out], 5)
    names = sorted(p.name for p in train + val)
    assert path in train  # the planner collided: kept
    assert "highway_009.npz" not in names  # the expert collided: dropped
    assert len(train) == 4 + 4 and [p.name for p in val] == ["highway_004.npz"]


def test_one_episode_twice_is_refused_and_a_missing_sidecar_named(run_dir, tmp_path):
    out = _copy(run_dir, tmp_path)
    again = tmp_path / "again"
    again.mkdir()
    name = f"{SCENARIO}_{SEEDS[0]:05d}"
    for suffix in (".npz", ".dagger.npz"):
        shutil.copy(out / "reactive" / f"{name}{suffix}", again / f"{name}{suffix}")
    with pytest.raises(ValueError, match="are the same episode"):
        split_logs([out, again], 5)
    (again / f"{name}.dagger.npz").unlink()
    with pytest.raises(ValueError, match=r"DAgger log without its labels .*\.dagger\.npz"):
        split_logs([again], 5)


def test_seeds_outside_train_are_refused():
    with pytest.raises(ValueError, match=r"TRAIN seeds only .*not 500 \(dev\), 150 \(test\)"):
        dagger.check_train_seeds([1000, 500, 150])
    r = _run([sys.executable, "-m", "pad_sim.train.dagger", "--agent", "constant-velocity",
              "--scenario", SCENARIO, "--seeds", "998:1001", "--out", "/nonexistent/x"])
    assert r.returncode == 2
    assert "not 998 (dev), 999 (dev)" in r.stderr
    assert not Path("/nonexistent/x").exists()


def test_resume_skips_done_seeds_and_redoes_what_a_kill_lost(run_dir, tmp_path):
    out = _copy(run_dir, tmp_path)
    before = {p.name: p.stat().st_mtime_ns for p in out.rglob("*.npz")}
    r = _run([*CMD, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("0 recorded now, 2 skipped") == 2
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob("*.npz")} == before
    # a run killed mid-way: one log never renamed into place (its sidecar was), one sidecar
    # lost with its log, and a temporary file left behind
    lost_log = out / "nonreactive" / f"{SCENARIO}_{SEEDS[1]:05d}.npz"
    lost_pair = out / "reactive" / f"{SCENARIO}_{SEEDS[0]:05d}.npz"
    old = read_sidecar(sidecar_path(lost_log))
    lost_log.unlink()
    lost_pair.unlink()
    sidecar_path(lost_pair).unlink()
    (out / "reactive" / f".{lost_pair.name}.123.part").write_bytes(b"half")
    r = _run([*CMD, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    for traffic in ("reactive", "nonreactive"):
        s = json.loads((out / f"dagger_{SCENARIO}_{traffic}.json").read_text())
        assert (s["recorded_now"], s["skipped_existing"], s["episodes"]) == (1, 1, 2)
    new = read_sidecar(sidecar_path(lost_log))
    np.testing.assert_array_equal(new["expert_plan"], old["expert_plan"])
    assert not list(out.rglob(".*.part"))
    assert lost_pair.exists() and sidecar_path(lost_pair).exists()


def test_a_folder_of_another_round_is_refused(run_dir, tmp_path):
    out = _copy(run_dir, tmp_path)
    cmd = [c if c != "2" else "3" for c in CMD]  # --round 3
    r = _run([*cmd, "--out", str(out)])
    assert r.returncode == 2
    assert "dagger round: 2 in the file, 3 in this command" in r.stderr


@pytest.fixture(scope="module")
def trained(run_dir, tiny_logs, tmp_path_factory) -> dict:
    """One optimisation step of the tiny dense network on the expert and DAgger folders at
    once, from the command line's arguments."""
    from pad_sim.cli_args import parse
    from pad_sim.train.loop import TrainArgs, train

    out = tmp_path_factory.mktemp("train") / "run"
    args = parse(TrainArgs, ["--agent", "dense", "--out", str(out),
                             "--logs", str(tiny_logs), "--logs", str(run_dir),
                             "--steps", "1", "--batch-size", "2", "--workers", "0",
                             "--val-batches", "1", "--no-progress", "--diag-frames", "0",
                             *sum((["--model", m] for m in TINY_MODEL), []),
                             *sum((["--loss", m] for m in TINY_LOSS), [])])
    assert args.logs == (str(tiny_logs), str(run_dir))
    return train(args)


def test_training_reads_expert_and_dagger_folders_at_once(trained):
    assert trained["step"] == 1
    names = sorted(Path(p).name for p in trained["train_logs"])
    assert names.count(f"{SCENARIO}_{SEEDS[0]:05d}.npz") == 2  # reactive and non-reactive
    # 4 synthetic expert logs of 60 steps (each 6 frames with a 3 s future) + 4 DAgger logs of
    # 6 labelled frames
    assert trained["train_frames"] == 4 * 6 + 4 * 6


def test_a_training_checkpoint_drives_the_next_round(trained, tmp_path):
    ckpt = Path(trained["checkpoint"])
    ref = dagger.AgentRef("dense", str(ckpt))
    out = tmp_path / "r2"
    [s] = dagger.record(ref, [SCENARIO], ["reactive"], [SEEDS[0]], out, round_=3,
                        overrides={**OVERRIDES, "duration_s": 1})
    assert (s["episodes"], s["frames"], s["round"]) == (1, 2, 3)
    import hashlib

    meta = load(out / "reactive" / f"{SCENARIO}_{SEEDS[0]:05d}.npz").meta["dagger"]
    assert meta["agent"] == f"dense+{ckpt.as_posix()}"
    assert meta["weights"]["weights_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    with pytest.raises(ValueError, match="needs a learned --agent"):
        dagger.AgentRef("constant-velocity", str(ckpt)).build()


def test_one_logs_folder_is_still_one_string_or_flag(tmp_path):
    from pad_sim.cli_args import parse
    from pad_sim.train.loop import TrainArgs

    assert TrainArgs(agent="dense", out="x", logs="data/logs").logs == ("data/logs",)
    assert parse(TrainArgs, ["--agent", "dense", "--out", "x", "--logs", "a"]).logs == ("a",)
    assert parse(TrainArgs, ["--agent", "dense", "--out", "x", "--expert-logs", "a",
                             "--expert-logs", "b"]).logs == ("a", "b")
    assert parse(TrainArgs, ["--agent", "dense", "--out", "x"]).logs == ("data/logs",)
