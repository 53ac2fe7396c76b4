"""The training pipeline on tiny logs and a tiny network: dataset, one step, CLI, resume,
non-finite stop, torchrun (2 processes, gloo), export."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import TINY_LOSS, TINY_MODEL

from pad_sim.cli_args import build_parser, parse
from pad_sim.config import REPO_ROOT
from pad_sim.train.checkpoint import load_checkpoint
from pad_sim.train.dataset import FrameDataset, collate, split_logs
from pad_sim.train.loop import NonFiniteLossError, TrainArgs, attention_noise, train

TINY = ["--batch-size", "2", "--workers", "0", "--val-batches", "1", "--log-every", "1",
        "--no-progress", *sum((["--model", m] for m in TINY_MODEL), []),
        *sum((["--loss", m] for m in TINY_LOSS), [])]


def _args(tiny_logs: Path, out: Path, **kw) -> TrainArgs:
    base = dict(agent="dense", logs=str(tiny_logs), out=str(out), steps=2, batch_size=2,
                workers=0, val_batches=1, log_every=1, progress=False, model=TINY_MODEL,
                loss=TINY_LOSS, checkpoint_every=1)
    base.update(kw)
    return TrainArgs(**base)


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, timeout=300, **kw)


def test_split_is_by_seed_and_drops_expert_collisions(tiny_logs):
    train_logs, val_logs = split_logs(tiny_logs, 5)
    assert [p.name for p in train_logs] == [f"highway_{s:03d}.npz" for s in range(4)]
    assert [p.name for p in val_logs] == ["highway_004.npz"]  # seed 9 collided: excluded


def test_split_refuses_a_copy_of_an_episode(tiny_logs, tmp_path):
    import shutil

    logs = tmp_path / "logs"
    shutil.copytree(tiny_logs, logs)
    (logs / "old").mkdir()
    shutil.copy(logs / "highway_002.npz", logs / "old" / "highway_002.npz")
    with pytest.raises(ValueError, match=r"highway_002.npz and .*old/highway_002.npz are the same "
                                         r"episode \(highway seed 2\)"):
        split_logs(logs, 5)


def test_frames_and_negatives_are_deterministic(tiny_logs):
    from pad_sim.train.losses import LossConfig

    paths, _ = split_logs(tiny_logs, 5)
    a = FrameDataset(paths, num_negatives=8, seed=3, loss_config=LossConfig())
    b = FrameDataset(paths, num_negatives=8, seed=3, loss_config=LossConfig())
    # 60-step logs, plan every 5, 30-step horizon: frames at steps 0, 5, ..., 25
    assert len(a) == 4 * 6 and a.frame(7) == (paths[1], 5)
    sa, sb = a[7], b[7]
    np.testing.assert_array_equal(sa["negatives"], sb["negatives"])
    np.testing.assert_array_equal(sa["raster"], sb["raster"])
    assert sa["negatives"].shape == (8, 6, 3) and sa["violations"].shape == (8, 6)
    # expert future of the synthetic ego: 20 m/s straight ahead
    np.testing.assert_allclose(sa["expert"][:, 0], 10.0 * np.arange(1, 7), atol=1e-4)
    np.testing.assert_allclose(sa["ego_state"], [20.0, 0.0], atol=1e-4)  # (speed, curvature)
    assert not np.array_equal(a[8]["negatives"], sa["negatives"])
    batch = collate([sa, a[8]])
    assert batch["raster"].shape == (2, *sa["raster"].shape)


@pytest.mark.parametrize("agent", ["dense", "sa-nmp"])
def test_one_step_lowers_the_loss_on_a_fixed_batch(tiny_logs, tmp_path, agent):
    from pad_sim.train import tasks
    from pad_sim.train.dataset import raster_spec

    args = _args(tiny_logs, tmp_path, agent=agent)
    paths, _ = split_logs(tiny_logs, 5)
    torch.manual_seed(0)
    task = tasks.build_task(args, raster_spec(paths))
    ds = FrameDataset(paths, num_negatives=8, seed=0, targets=task.targets,
                      loss_config=task.loss_config)
    batch = collate([ds[i] for i in (1, 9, 14, 20)])
    model = task.model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def loss_now() -> torch.Tensor:
        if agent == "sa-nmp":
            model.generator = torch.Generator().manual_seed(5)  # same Gumbel noise each time
        return task.step(model, batch, autocast=False, channels_last=False)[0]

    before = loss_now()
    opt.zero_grad()
    before.backward()
    opt.step()
    with torch.no_grad():
        after = loss_now()
    assert torch.isfinite(before) and after < before


def test_cli_smoke_writes_checkpoint_metrics_and_tensorboard(tiny_logs, tmp_path):
    out = tmp_path / "run"
    r = _run([sys.executable, "-m", "pad_sim.train", "--agent", "sa-nmp", "--logs",
              str(tiny_logs), "--out", str(out), "--steps", "2", *TINY])
    assert r.returncode == 0, r.stderr[-3000:]
    ckpt = load_checkpoint(out / "last.pt", agent="sa-nmp")
    assert ckpt["step"] == 2 and ckpt["model_config"]["mask"] == "learned"
    assert "val_plan_l2_3s_m" in ckpt["metrics"] and "val_sparsity" in ckpt["metrics"]
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines][-1] == 2 and np.isfinite(lines[-1]["train_loss"])
    assert list((out / "tb").glob("events.out.tfevents.*"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 1 and summary["val_frames"] == 2  # 1 batch of 2, spread


def test_bad_arguments_fail_by_name(tiny_logs, tmp_path):
    r = _run([sys.executable, "-m", "pad_sim.train", "--agent", "sa-nmpp", "--out", "x"])
    assert r.returncode == 2 and "unknown agent 'sa-nmpp'" in r.stderr
    r = _run([sys.executable, "-m", "pad_sim.train", "--agent", "dense", "--out",
              str(tmp_path), "--logs", str(tiny_logs), "--model", "widht=3", *TINY[:4]])
    assert r.returncode == 2 and "widht" in r.stderr
    assert "Split by seed" in build_parser(TrainArgs).format_help()
    assert parse(TrainArgs, ["--agent", "nmp", "--out", "o", "--model", "a=1", "--model",
                             "b=2"]).model == ("a=1", "b=2")


def test_attention_noise_schedule_known_answers():
    assert attention_noise(0, 100, 0.0) == 1.0
    assert attention_noise(30, 100, 0.0) == pytest.approx(0.6)
    assert attention_noise(75, 100, 0.0) == 0.0 and attention_noise(99, 100, 0.0) == 0.0
    assert attention_noise(50, 100, 0.5) == pytest.approx(1.0 - 0.5 * 50 / 75)
    assert all(attention_noise(k, 10, 1.0) == 1.0 for k in range(10))  # default: no annealing
    with pytest.raises(ValueError, match="attention_noise_end"):
        TrainArgs(agent="sa-nmp", out="o", attention_noise_end=1.5)


def test_sa_nmp_training_logs_the_annealed_noise(tiny_logs, tmp_path):
    out = tmp_path / "run"
    train(_args(tiny_logs, out, agent="sa-nmp", steps=4, attention_noise_end=0.0))
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    # logged after step k+1 with the scale used for step k (0-based): 1, 2/3, 1/3, 0
    got = [x["train_attention_noise"] for x in lines[:4]]
    assert got == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0])


def test_attention_keep_schedule_known_answers():
    from pad_sim.train.tasks import attention_keep

    assert attention_keep(0, 100, 1.0, 0.05) == 1.0
    assert attention_keep(25, 100, 1.0, 0.05) == pytest.approx(0.05 + 0.95 * 0.5 ** 3)
    assert attention_keep(50, 100, 1.0, 0.05) == 0.05 == attention_keep(99, 100, 1.0, 0.05)
    ks = [attention_keep(k, 100, 0.6, 0.1) for k in range(100)]
    assert ks == sorted(ks, reverse=True) and ks[0] == 0.6 and ks[-1] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="attention_keep_start"):
        TrainArgs(agent="sa-nmp", out="o", attention_keep_start=1.5)


def test_a_top_k_sa_nmp_trains_on_the_keep_schedule_and_validates_on_its_share(tiny_logs,
                                                                             tmp_path):
    """--attention-keep-start 1: the kept share logged per step falls 1 -> Q over the first half;
    the training mask keeps ceil(share * tiles) of the tiles, the validation (eval) mask Q's."""
    import math

    from pad_sim.agents.model_config import ModelConfig
    from pad_sim.config import from_mapping

    out = tmp_path / "run"
    train(_args(tiny_logs, out, agent="sa-nmp", steps=4, attention_keep_start=1.0,
                model=(*TINY_MODEL, "attention_keep=0.25", "attention_tile=2")))
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    keeps = [x["train_attention_keep"] for x in lines[:4]]
    assert keeps == pytest.approx([1.0, 0.25 + 0.75 * 0.5 ** 3, 0.25, 0.25])
    cfg = from_mapping(ModelConfig, load_checkpoint(out / "last.pt")["model_config"])
    tiles = (cfg.half_shape[0] // 2) * (cfg.half_shape[1] // 2)
    share = [math.ceil(k * tiles - 1e-9) / tiles for k in keeps]
    assert [x["train_sparsity"] for x in lines[:4]] == pytest.approx([1 - a for a in share])
    assert lines[-1]["val_sparsity"] == pytest.approx(1 - share[-1])
    with pytest.raises(ValueError, match="needs a top-k mask"):
        train(_args(tiny_logs, tmp_path / "bad", agent="sa-nmp", steps=1,
                    attention_keep_start=1.0))


def test_resume_continues_from_the_saved_step(tiny_logs, tmp_path):
    out = tmp_path / "run"
    train(_args(tiny_logs, out, steps=2))
    first = load_checkpoint(out / "last.pt")
    assert first["step"] == 2
    summary = train(_args(tiny_logs, out, steps=4, resume=True))
    ckpt = load_checkpoint(out / "last.pt")
    assert summary["step"] == 4 and ckpt["step"] == 4
    # the optimizer continued (Adam's step count) rather than restarting
    assert int(ckpt["optimizer"]["state"][0]["step"]) == 4
    steps = [json.loads(x)["step"] for x in (out / "train.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 2, 3, 4, 4]  # per-step records + the final record of each run


def test_a_first_start_with_resume_still_takes_its_init(tiny_logs, tmp_path, monkeypatch):
    """--resume with no checkpoint yet starts from --init (it used to start fresh, silently)."""
    import pad_sim.train.loop as loop

    dense = tmp_path / "dense"
    train(_args(tiny_logs, dense, steps=1))
    seen = []
    real = loop.restore_model
    monkeypatch.setattr(loop, "restore_model", lambda model, state, path, **kw: (
        seen.append((str(path), kw.get("strict", True))), real(model, state, path, **kw))[1])
    train(_args(tiny_logs, tmp_path / "ft", steps=1, init=str(dense / "last.pt"), resume=True))
    assert seen == [(str(dense / "last.pt"), False)]  # loaded, as without --resume
    seen.clear()
    train(_args(tiny_logs, tmp_path / "ft", steps=2, init=str(dense / "last.pt"), resume=True))
    assert seen == [(str(tmp_path / "ft" / "last.pt"), True)]  # now its own checkpoint


def test_non_finite_loss_stops_with_the_step_and_part(tiny_logs, tmp_path, monkeypatch):
    from pad_sim.train import tasks

    original = tasks.Task.step
    calls = {"n": 0}

    def poisoned(self, model, batch, **kw):
        loss, parts = original(self, model, batch, **kw)
        calls["n"] += 1
        if calls["n"] == 3:
            parts = dict(parts, plan=torch.tensor(float("nan")))
            loss = loss + parts["plan"]
        return loss, parts

    monkeypatch.setattr(tasks.Task, "step", poisoned)
    with pytest.raises(NonFiniteLossError, match=r"non-finite loss at step 3: plan=nan"):
        train(_args(tiny_logs, tmp_path / "run", steps=5, checkpoint_every=1))
    assert load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 2  # last good state kept


def test_export_evaluation_reads_the_runs_sample_cache(tiny_logs, tmp_path, monkeypatch):
    """--evaluate reads the validation samples the run's --frame-cache holds (the same
    metrics as making them), and never creates a cache folder that is not there."""
    from pad_sim.train.export import evaluate_checkpoint
    from pad_sim.train.frame_cache import SampleCache

    cache, run = tmp_path / "cache", tmp_path / "run"
    train(_args(tiny_logs, run, steps=1, frame_cache=str(cache)))
    assert sorted(cache.rglob("*.npz"))  # the run wrote the samples it made
    first = evaluate_checkpoint(run / "last.pt")  # makes the validation samples it lacked
    files = sorted(cache.rglob("*.npz"))
    hits, saves = [], []
    load, save = SampleCache.load, SampleCache.save
    monkeypatch.setattr(SampleCache, "load", lambda self, key: hits.append(key) or load(self, key))
    monkeypatch.setattr(SampleCache, "save",
                        lambda self, key, *a, **k: saves.append(key) or save(self, key, *a, **k))
    cached = evaluate_checkpoint(run / "last.pt")
    assert hits and not saves and sorted(cache.rglob("*.npz")) == files and cached == first
    moved = tmp_path / "elsewhere"
    cache.rename(moved)  # the run's cache is not on this machine: samples are made
    hits.clear()
    made = evaluate_checkpoint(run / "last.pt")
    assert not hits and not cache.exists()
    assert made == cached


def test_torchrun_two_processes_produce_a_checkpoint(tiny_logs, tmp_path):
    out = tmp_path / "ddp"
    r = _run([sys.executable, "-m", "torch.distributed.run", "--standalone",
              "--nproc_per_node=2", "-m", "pad_sim.train", "--agent", "dense", "--expert-logs",
              str(tiny_logs), "--out", str(out), "--steps", "2", "--threads", "1", *TINY])
    assert r.returncode == 0, r.stderr[-3000:]
    ckpt = load_checkpoint(out / "last.pt", agent="dense")
    assert ckpt["step"] == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2
    # same result shape as a single-process run
    single = tmp_path / "single"
    train(_args(tiny_logs, single, steps=1))
    one = load_checkpoint(single / "last.pt")
    assert one["model"].keys() == ckpt["model"].keys()
    assert all(one["model"][k].shape == v.shape for k, v in ckpt["model"].items())


def test_export_writes_weights_and_a_verifiable_card(tiny_logs, tmp_path):
    from pad_sim.agents.cards import sha256_of
    from pad_sim.train.export import ExportArgs, evaluate_checkpoint, export

    run = tmp_path / "run"
    train(_args(tiny_logs, run, steps=1, agent="road-mask"))
    metrics = evaluate_checkpoint(run / "last.pt")
    assert 0 < metrics["val_sparsity"] < 1 and metrics["val_cv_l2_3s_m"] >= 0
    assert metrics["val_plan_l2_3s_m"] >= 0 and 0 <= metrics["val_expert_rank_frac"] <= 1
    assert "val_frames" not in metrics
    # --evaluate-frames: evenly spaced frames of the split; all of them = the whole split
    from pad_sim.train.dataset import FrameDataset, split_logs

    val = split_logs(tiny_logs, 5)[1]
    n = len(FrameDataset(val, num_negatives=1, seed=0, with_negatives=False))
    every = evaluate_checkpoint(run / "last.pt", frames=n + 5)
    assert every.pop("val_frames") == n and every == pytest.approx(metrics, rel=1e-6)
    two = evaluate_checkpoint(run / "last.pt", frames=2)
    assert two["val_frames"] == 2
    with pytest.raises(ValueError, match="evaluate_frames must be >= 0"):
        ExportArgs(checkpoint="x", name="road-mask", evaluate_frames=-1)
    agents = tmp_path / "agents"
    common = dict(checkpoint=str(run / "last.pt"), name="road-mask", out_dir=str(agents),
                  data_command="python -m pad_sim.envs.record ...",
                  train_command="python -m pad_sim.train")
    weights, card_path = export(metrics=metrics, args=ExportArgs(**common,
                                                                 data_seeds="highway 0:5"))
    # the next version after the archived ones (1-4, 6) when out_dir has no card yet
    assert (weights, card_path) == (agents / "road-mask" / "v7.pt", agents / "road-mask.toml")
    card = tomllib.loads(card_path.read_text())
    assert card["sha256"] == sha256_of(weights) and card["weights"] == "road-mask/v7.pt"
    prov = card["provenance"]  # the exporting commit and the package versions
    assert card["version"] == 7 and len(prov["commit"]) == 40 and prov["versions"]["torch"]
    assert card["model"]["mask"] == "road" and card["training"]["train_steps"] == 1
    assert card["metrics"]["val_sparsity"] == pytest.approx(metrics["val_sparsity"])
    assert card["training"]["data_command"].startswith("python -m pad_sim.envs.record")
    assert card["training"]["data_seeds"] == "highway 0:5"
    # no planner terms in a card (they are planner specs'), and no per-version card
    assert not {"forecast_cost", "map_cost"} & set(card)
    assert [p.name for p in (agents / "road-mask").iterdir()] == ["v7.pt"]
    # a second export is version 8: v7's weights stay as they were, the card moves on
    v7 = weights.read_bytes()
    weights8, card8 = export(args=ExportArgs(**common))
    assert weights8 == agents / "road-mask" / "v8.pt" and card8 == card_path
    assert tomllib.loads(card_path.read_text())["version"] == 8 and weights.read_bytes() == v7
    from pad_sim.agents.cards import CardError, current_version, load_card
    from pad_sim.agents.learned import load_weights, make_learned

    assert current_version("road-mask", agents) == 8
    assert load_card(card_path).weights == "road-mask/v8.pt"
    # --version K: that version; a version's weights are never rewritten
    other = tmp_path / "other"
    w3, c3 = export(args=ExportArgs(**{**common, "out_dir": str(other)}, version=3))
    assert w3 == other / "road-mask" / "v3.pt" and load_card(c3).version == 3
    with pytest.raises(FileExistsError, match=r"v8\.pt already exists: versions are not "
                                              r"rewritten; pass --version K"):
        export(args=ExportArgs(**common, version=8))
    with pytest.raises(ValueError, match="version must be >= 0"):
        ExportArgs(checkpoint="x.pt", name="road-mask", version=-1)
    assert parse(ExportArgs, ["--checkpoint", "x.pt", "--name", "dense", "--version",
                              "4"]).version == 4
    for gone in ("planner", "forecast_cost_weight"):
        with pytest.raises(TypeError, match=gone):
            ExportArgs(checkpoint="x.pt", name="road-mask", **{gone: 1.0})
    # the agents' loader accepts the card and verifies the sha256; terms come from a spec
    from pad_sim.agents.forecast_cost import ForecastCost
    from pad_sim.agents.spec import PlannerSpec

    spec = PlannerSpec(name="road-mask-fc", network="road-mask", forecast=ForecastCost(weight=3.0))
    agent = make_learned(name="road-mask", spec=spec, card=card_path)
    assert agent.name == "road-mask-fc" and agent.forecast_cost.weight == 3.0
    assert make_learned(name="road-mask", card=card_path).forecast_cost == ForecastCost()
    model = load_weights(load_card(card_path), card_path)
    assert model.config.mask == "road"
    # --beside: the next version in the archive layout, the shipped card (v8) untouched
    shipped = card_path.read_bytes()
    w9, c9 = export(args=ExportArgs(**common, beside=True))
    assert (w9, c9) == (agents / "road-mask" / "v9.pt", agents / "road-mask" / "v9.toml")
    assert card_path.read_bytes() == shipped and current_version("road-mask", agents) == 8
    assert load_card(c9).weights == "v9.pt" and load_card(c9).sha256 == sha256_of(w9)
    assert make_learned(name="road-mask", card=c9).model.config.mask == "road"
    w10, c10 = export(args=ExportArgs(**common, beside=True))  # beside ones count as versions
    assert c10 == agents / "road-mask" / "v10.toml" and load_card(c10).version == 10
    weights8.write_bytes(weights8.read_bytes()[:-10])
    with pytest.raises(CardError, match="sha256"):
        load_weights(load_card(card_path), card_path)


def test_command_chain_follows_init_and_seg_checkpoints(tiny_logs, tmp_path):
    from pad_sim.train.export import command_chain

    dense, seg, vm = tmp_path / "dense", tmp_path / "seg", tmp_path / "vm"
    train(_args(tiny_logs, dense, steps=1))
    train(_args(tiny_logs, seg, steps=1, agent="vehicle-seg"))
    train(_args(tiny_logs, vm, steps=1, agent="vehicle-mask", init=str(dense / "last.pt"),
                seg_checkpoint=str(seg / "last.pt")))
    cmds = tmp_path / "commands.txt"
    lines = [f"python -m pad_sim.train --agent vehicle-seg --out {seg}",
             f"python -m pad_sim.train --agent dense --out {dense}",
             f"python -m pad_sim.train --agent vehicle-mask --out {vm} --init {dense}/last.pt"]
    cmds.write_text("\n".join(lines) + "\n")
    assert command_chain(vm / "last.pt", cmds) == " && ".join([lines[1], lines[0], lines[2]])
    cmds.write_text(lines[2] + "\n")
    with pytest.raises(ValueError, match="no command line with --out"):
        command_chain(vm / "last.pt", cmds)


def test_init_from_a_shipped_card_starts_from_its_verified_weights(tiny_logs, tmp_path):
    """--init CARD.toml: a chain whose runs/ is gone starts again from the weights it shipped
    (sha256 verified); the export's command chain takes the card's recorded chain."""
    from pad_sim.train.checkpoint import CheckpointError, load_init
    from pad_sim.train.export import ExportArgs, command_chain, export

    dense = tmp_path / "dense"
    train(_args(tiny_logs, dense, steps=1))
    weights, card = export(args=ExportArgs(
        checkpoint=str(dense / "last.pt"), name="dense", out_dir=str(tmp_path / "agents"),
        data_command="python -m pad_sim.envs.record ...",
        train_command=f"python -m pad_sim.train --agent dense --out {dense}"))
    shipped = load_checkpoint(dense / "last.pt")["model"]
    init = load_init(card)
    assert init["agent"] == "dense" and init["step"] == 1
    assert init["model"].keys() == shipped.keys()
    assert all(torch.equal(init["model"][k], v) for k, v in shipped.items())
    vm = tmp_path / "vm"
    train(_args(tiny_logs, vm, steps=1, agent="road-mask", init=str(card)))
    assert load_checkpoint(vm / "last.pt")["train_config"]["init"] == str(card)
    cmds = tmp_path / "commands.txt"
    mine = f"python -m pad_sim.train --agent road-mask --out {vm} --init {card}"
    cmds.write_text(mine + "\n")
    assert command_chain(vm / "last.pt", cmds) == (
        f"python -m pad_sim.train --agent dense --out {dense} && {mine}")
    weights.write_bytes(weights.read_bytes()[:-10])  # a damaged shipped file is refused by name
    with pytest.raises(CheckpointError, match="sha256"):
        load_init(card)


def test_init_names_a_weights_version(tmp_path, monkeypatch):
    """--init NAME@vK: the card of that version (the shipped one, or an archived one from git
    history), its weights verified; a version that does not exist, or history out of reach, is
    refused by name."""
    from pad_sim.agents import cards
    from pad_sim.agents.learned import load_weights
    from pad_sim.train.checkpoint import CheckpointError, is_card_init, load_init

    assert is_card_init("agents/dense.toml") and is_card_init("dense@v4")
    assert not is_card_init("runs/dense/last.pt") and not is_card_init(None)
    monkeypatch.setenv("PAD_CACHE", str(tmp_path / "cache"))
    shipped = cards.load_card(cards.card_path("dense"))
    init = load_init("dense@v7")
    assert init["agent"] == "dense" and init["card"] == shipped
    assert init["step"] == shipped.training.train_steps > 0
    want = load_weights(shipped, cards.card_path("dense")).state_dict()
    assert init["model"].keys() == want.keys()
    assert all(torch.equal(init["model"][k], v) for k, v in want.items())
    with pytest.raises(CheckpointError, match=r"--init dense@v5: agent 'dense' has no version 5 "
                                              r"\(v5 was not kept"):
        load_init("dense@v5")
    if cards.archive_reachable():
        old = load_init("dense@v4")
        assert old["card"].version == 4 and old["card"].sha256 != shipped.sha256
        # v4 had no occupancy header (v6 added it): v7's keys less the header's
        assert set(old["model"]) == {k for k in want if not k.startswith("occupancy.")}
    monkeypatch.setenv("PAD_CACHE", str(tmp_path / "empty"))
    monkeypatch.setattr(cards, "archive_reachable", lambda *a, **k: False)
    with pytest.raises(CheckpointError, match=rf"--init dense@v3: version 3 of 'dense' is not "
                                              rf"shipped; it lives in git history at commit "
                                              rf"{cards.ARCHIVE_COMMIT}"):
        load_init("dense@v3")


def test_a_vehicle_mask_fine_tune_from_its_card_keeps_the_cards_segmentation_net(tiny_logs,
                                                                                   tmp_path):
    """--init a vehicle-mask card without --seg-checkpoint: the frozen segmentation net is the
    card's, bit for bit, after training; a card without one (dense) or a checkpoint init
    without --seg-checkpoint is refused by name."""
    from pad_sim.train.checkpoint import CheckpointError
    from pad_sim.train.export import ExportArgs, export

    seg, vm, ft = tmp_path / "seg", tmp_path / "vm", tmp_path / "ft"
    train(_args(tiny_logs, seg, steps=1, agent="vehicle-seg"))
    train(_args(tiny_logs, vm, steps=1, agent="vehicle-mask", seg_checkpoint=str(seg / "last.pt")))
    cmd = "python -m pad_sim.train --agent vehicle-mask --out x"
    _, card = export(args=ExportArgs(checkpoint=str(vm / "last.pt"), name="vehicle-mask",
                                     out_dir=str(tmp_path / "agents"), data_command="record ...",
                                     train_command=cmd))
    train(_args(tiny_logs, ft, steps=2, agent="vehicle-mask", init=str(card)))
    before = load_checkpoint(vm / "last.pt")["model"]
    after = load_checkpoint(ft / "last.pt")["model"]
    seg_keys = [k for k in before if k.startswith("vehicle_net.")]
    assert seg_keys and all(torch.equal(before[k], after[k]) for k in seg_keys)
    assert any(not torch.equal(before[k], after[k]) for k in before if k not in seg_keys)
    from pad_sim.train.export import evaluate_checkpoint

    assert evaluate_checkpoint(ft / "last.pt", frames=2)["val_frames"] == 2  # export --evaluate
    with pytest.raises(ValueError, match="seg_checkpoint is required for agent vehicle-mask"):
        _args(tiny_logs, ft, agent="vehicle-mask", init=str(vm / "last.pt"))
    dense = tmp_path / "dense"
    train(_args(tiny_logs, dense, steps=1))
    _, dense_card = export(args=ExportArgs(checkpoint=str(dense / "last.pt"), name="dense",
                                           out_dir=str(tmp_path / "agents"),
                                           data_command="record ...", train_command=cmd))
    with pytest.raises(CheckpointError, match="holds no segmentation net for vehicle-mask"):
        train(_args(tiny_logs, tmp_path / "bad", steps=1, agent="vehicle-mask",
                    init=str(dense_card)))


def test_open_loop_checkpoints_script(tiny_logs, tmp_path):
    """benchmarks/open_loop_checkpoints.py on a fresh checkpoint (subprocess, tiny budget). On the
    synthetic logs every vehicle drives straight at constant speed: constant-velocity and the
    expert replay the logged future, so both score L2 = 0 and each planner's paired difference
    is its own L2."""
    train(_args(tiny_logs, tmp_path / "run"))
    out = tmp_path / "records.jsonl"
    r = _run([sys.executable, "-m", "pad_sim.diagnostics.open_loop_checkpoints",
              "--logs", str(tiny_logs), "--agent", "expert", "--checkpoint",
              f"tiny={tmp_path / 'run' / 'last.pt'}", "--every", "2", "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    records = [json.loads(x) for x in out.read_text().splitlines()]
    assert {x["agent"] for x in records} == {"constant-velocity", "expert", "tiny"}
    by = {(x["agent"], x["seed"]): x["metrics"] for x in records}
    for seed in (0, 4, 9):
        assert by[("constant-velocity", seed)]["l2_3s"] == pytest.approx(0.0, abs=1e-3)
        assert by[("expert", seed)]["l2_3s"] == pytest.approx(0.0, abs=1e-6)
        assert by[("tiny", seed)]["frames"] == 3  # frames 0, 5, .., 25: every 2nd
    tiny = [m for (a, _), m in by.items() if a == "tiny"]
    mean = sum(m["l2_3s"] * m["frames"] for m in tiny) / sum(m["frames"] for m in tiny)
    last = r.stdout.strip().splitlines()[-1]
    assert last == f"worst_paired_l2_3s_diff_m: {mean:.3f}" and mean > 0.01
    r = _run([sys.executable, "-m", "pad_sim.diagnostics.open_loop_checkpoints",
              "--logs", str(tiny_logs), "--checkpoint", "no-path"])
    assert r.returncode == 2 and "LABEL=PATH" in r.stderr


def test_bf16_auto_needs_a_cpu_with_native_bf16():
    """--bf16 auto autocasts only where the CPU has bf16 instructions: emulated bf16 made a dense
    step 8.8x slower on an AVX2 machine."""
    from pad_sim.train.loop import cpu_has_native_bf16

    avx2 = "flags\t\t: fpu sse sse2 avx avx2 fma\n"
    assert not cpu_has_native_bf16(avx2) and not cpu_has_native_bf16("")
    assert cpu_has_native_bf16(avx2.replace("fma", "fma avx512f avx512_bf16"))
    assert cpu_has_native_bf16(avx2.replace("fma", "fma amx_bf16 amx_tile"))
    assert not cpu_has_native_bf16("flags : avx512f avx512bw")  # AVX-512 without its bf16 part


def test_train_step_speed_benchmark_runs(tiny_logs):
    """benchmarks/train_step_speed.py in a subprocess, tiny budget: both step modes and the
    sample time are measured, and the ratio line parses."""
    p = _run([sys.executable, "benchmarks/train_step_speed.py", "--logs", str(tiny_logs),
              "--repeats", "1", "--batch-size", "1", "--negatives", "8"])
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.strip().splitlines()
    assert any(line.startswith("fp32 step") for line in lines), p.stdout
    assert lines[-1].startswith("bf16_over_fp32: ") and float(lines[-1].split()[-1]) > 0


def _weights(path):
    return load_checkpoint(path)["model"]


def test_same_seed_same_run_and_a_resumed_run_is_the_uninterrupted_one(tiny_logs, tmp_path,
                                                                      monkeypatch):
    """Training is a function of its arguments on one machine: the same seed gives the same
    weights and losses, another seed other weights, and a run killed after its step-2
    checkpoint and resumed ends where the uninterrupted run does (the recipe runner resumes
    interrupted stages)."""
    import pad_sim.train.loop as loop

    kw = dict(agent="sa-nmp", steps=4, attention_noise_end=0.0)
    train(_args(tiny_logs, tmp_path / "a", **kw))
    train(_args(tiny_logs, tmp_path / "b", **kw))
    train(_args(tiny_logs, tmp_path / "c", seed=1, **kw))

    class Killed(Exception):
        pass

    real = loop.save_checkpoint

    def save_then_die(path, **state):
        real(path, **state)
        if state["step"] == 2:
            raise Killed

    monkeypatch.setattr(loop, "save_checkpoint", save_then_die)
    with pytest.raises(Killed):
        train(_args(tiny_logs, tmp_path / "d", **kw))
    monkeypatch.setattr(loop, "save_checkpoint", real)
    assert load_checkpoint(tmp_path / "d" / "last.pt")["step"] == 2
    train(_args(tiny_logs, tmp_path / "d", resume=True, **kw))
    a, b, c, d = (_weights(tmp_path / x / "last.pt") for x in "abcd")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    assert all(torch.equal(a[k], d[k]) for k in a), [k for k in a if not torch.equal(a[k], d[k])]

    def losses(x):
        rows = [json.loads(r) for r in (tmp_path / x / "train.jsonl").read_text().splitlines()]
        return [(r["step"], r["train_loss"]) for r in rows if "train_loss" in r]

    assert losses("a") == losses("b") and losses("a") != losses("c")
