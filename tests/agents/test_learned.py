"""Learned agents: planning through the cost volume, the Plan they return, stats, agent cards
and verified weights."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents import Plan, make_agent
from pad_sim.agents.cards import CardError, load_card, parse_card
from pad_sim.agents.flops import backbone_flops, mask_net_flops
from pad_sim.agents.learned import LearnedAgent, make_learned
from pad_sim.agents.sanmp import SANMP
from pad_sim.config import to_dict
from pad_sim.sampler import SamplerConfig, TrajectorySampler
from tests.agents.conftest import tiny_config

SMALL = SamplerConfig(num_samples=64)
INFO = {"ego_speed_mps": 8.0, "ego_curvature_1pm": 0.0}


def _obs(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).random((7, 32, 32)).astype(np.float32)


def _write_toml(data: dict, path: Path) -> None:
    from pad_sim.train.export import to_toml  # the TRAIN helper's writer: checks compatibility

    path.write_text(to_toml(data))


def _card(tmp_path: Path, name: str = "sa-nmp", mask: str = "learned", **extra) -> Path:
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(mask=mask))
    weights = tmp_path / f"{name}.pt"
    torch.save(model.state_dict(), weights)
    data = {
        "name": name,
        "weights": weights.name,
        "sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
        "model": to_dict(model.config),
        "training": {
            "data_command": "python -m pad_sim.envs.record --seeds 0:2",
            "train_command": f"python -m pad_sim.train --agent {name}",
            "seed": 0,
        },
        "planner": {"num_samples": 64, "seed": 3},
        **extra,
    }
    path = tmp_path / f"{name}.toml"
    _write_toml(data, path)
    return path


def test_plan_from_the_cost_volume_matches_select() -> None:
    from pad_sim.cost_volume import select

    cfg = tiny_config()
    agent = make_learned(name="sa-nmp", model=SANMP(config=cfg), sampler_config=SMALL)
    plan = agent.act(_obs(), INFO)
    assert isinstance(plan, Plan) and plan.latency_s > 0
    assert plan.trajectory.shape == (6, 3) and np.isfinite(plan.trajectory).all()
    assert plan.cost_volume.shape == (6, 32, 32)
    # the paper's planner: the learned cost alone, nothing added
    np.testing.assert_array_equal(plan.cost_volume, plan.learned_cost_volume)
    assert plan.occupancy is None and plan.off_road is None and plan.cost_terms is None
    assert plan.attention.shape == (16, 16)
    assert set(np.unique(plan.attention)) <= {0.0, 1.0}
    # a fresh sampler of the same seed draws the candidates the agent chose among
    trajs = TrajectorySampler(SMALL, 0).sample(INFO["ego_speed_mps"], 0.0)
    np.testing.assert_array_equal(plan.candidates, trajs)
    best, costs = select(plan.cost_volume, trajs, cfg.grid, out_of_grid_cost=None)
    np.testing.assert_array_equal(plan.trajectory, best)
    np.testing.assert_array_equal(plan.candidate_costs, costs)
    np.testing.assert_array_equal(plan.trajectory, trajs[int(np.argmin(costs))])
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.trajectory = best  # a Plan is a value
    st = plan.stats
    mask = torch.from_numpy(plan.attention)[None, None]
    assert st["sparsity"] == pytest.approx(1 - plan.attention.mean())
    assert st["backbone_gflops"] == pytest.approx(backbone_flops(agent.model, mask) / 1e9)
    # the attention U-Net's own cost, counted apart from the backbone, and the sum of both
    assert st["mask_net_gflops"] == pytest.approx(mask_net_flops(agent.model) / 1e9)
    assert st["mask_net_gflops"] > 0
    assert st["total_gflops"] == pytest.approx(st["backbone_gflops"] + st["mask_net_gflops"])


def test_dense_agent_stats_and_no_attention() -> None:
    agent = make_learned(name="dense", model=SANMP(config=tiny_config(mask="none")),
                         sampler_config=SMALL)
    plan = agent.act(_obs(), INFO)
    assert plan.attention is None
    st = plan.stats
    assert st["sparsity"] == 0.0
    assert st["backbone_gflops"] == pytest.approx(backbone_flops(agent.model, None) / 1e9)
    assert st["mask_net_gflops"] == 0.0  # no mask network
    assert st["total_gflops"] == st["backbone_gflops"]
    # the paper's planner adds no term: every term weight in its stats is 0
    assert [st[k] for k in ("forecast_cost_weight", "forecast_growth_mps",
                            "forecast_occupancy_weight", "map_cost_weight")] == [0.0] * 4
    with pytest.raises(ValueError, match="needs a model"):
        make_learned(name="sa-nmp", model=SANMP(config=tiny_config(mask="none")))
    with pytest.raises(ValueError, match="observation must be"):
        agent.act(np.zeros((7, 16, 16), np.float32), INFO)


def test_channels_last_gives_the_same_plan() -> None:
    torch.manual_seed(0)
    model = SANMP(config=tiny_config())
    a = LearnedAgent(model=model, config=model.config, sampler_config=SMALL)
    plan_a = a.act(_obs(1), INFO)
    b = LearnedAgent(model=model, config=model.config, sampler_config=SMALL, channels_last=True)
    plan_b = b.act(_obs(1), INFO)
    np.testing.assert_allclose(plan_b.trajectory, plan_a.trajectory)
    np.testing.assert_allclose(plan_b.cost_volume, plan_a.cost_volume, rtol=1e-5, atol=1e-5)


def test_card_round_trip_through_the_registry(tmp_path: Path) -> None:
    path = _card(tmp_path)
    card = load_card(path)
    assert card.name == "sa-nmp" and card.model == tiny_config() and card.training.seed == 0
    agent = make_agent("sa-nmp", card=path)
    assert agent.name == "sa-nmp" and not agent.model.training
    ref = SANMP(config=tiny_config())
    ref.load_state_dict(torch.load(tmp_path / "sa-nmp.pt", weights_only=True))
    for k, v in ref.state_dict().items():
        assert torch.equal(agent.model.state_dict()[k], v)
    # the card's [planner] table: 64 samples, sampler seed 3
    assert agent.sampler.cfg.num_samples == 64
    plan = agent.act(_obs(), INFO)
    np.testing.assert_array_equal(plan.candidates,
                                  TrajectorySampler(SMALL, 3).sample(INFO["ego_speed_mps"], 0.0))


def test_missing_card_says_how_to_train(tmp_path: Path) -> None:
    with pytest.raises(CardError, match=r"python -m pad_sim\.train --agent road-mask"):
        make_agent("road-mask", card=tmp_path / "nope.toml")


def test_corrupt_or_mismatched_weights(tmp_path: Path) -> None:
    path = _card(tmp_path)
    w = tmp_path / "sa-nmp.pt"
    w.write_bytes(w.read_bytes()[:-100])  # truncated
    with pytest.raises(CardError, match="sha256"):
        make_learned(name="sa-nmp", card=path)
    # a truncated file whose digest was (wrongly) recorded: the load itself fails clearly
    text = path.read_text()
    old = load_card(path).sha256
    path.write_text(text.replace(old, hashlib.sha256(w.read_bytes()).hexdigest()))
    with pytest.raises(CardError, match="cannot load weights"):
        make_learned(name="sa-nmp", card=path)
    (tmp_path / "sa-nmp.pt").unlink()
    with pytest.raises(CardError, match="missing"):
        make_learned(name="sa-nmp", card=path)


def test_weights_that_do_not_fit_the_config(tmp_path: Path) -> None:
    path = _card(tmp_path)
    other = SANMP(config=tiny_config(width=16))
    w = tmp_path / "sa-nmp.pt"
    torch.save(other.state_dict(), w)
    text = path.read_text().replace(
        load_card(path).sha256, hashlib.sha256(w.read_bytes()).hexdigest()
    )
    path.write_text(text)
    with pytest.raises(CardError, match="does not fit"):
        make_learned(name="sa-nmp", card=path)


def test_strict_card_validation(tmp_path: Path) -> None:
    good = load_card(_card(tmp_path))
    base = {
        "name": "sa-nmp",
        "weights": "sa-nmp.pt",
        "sha256": good.sha256,
        "model": to_dict(good.model),
        "training": {"data_command": "x", "train_command": "y", "seed": 0},
    }
    assert parse_card(base).name == "sa-nmp"
    with pytest.raises(CardError, match="unknown key"):
        parse_card({**base, "weigths": "a.pt"})
    with pytest.raises(CardError, match="missing key"):
        parse_card({k: v for k, v in base.items() if k != "sha256"})
    with pytest.raises(CardError, match="widht"):
        parse_card({**base, "model": {**base["model"], "widht": 3}})
    with pytest.raises(CardError, match="data_command"):
        parse_card({**base, "training": {"data_command": "", "train_command": "y", "seed": 0}})
    with pytest.raises(CardError, match="must have"):
        parse_card({**base, "name": "dense"})  # a learned-mask model under the dense name
    with pytest.raises(CardError, match="sha256"):
        parse_card({**base, "sha256": "abc"})
    with pytest.raises(CardError, match="weights"):
        parse_card({**base, "weights": "../elsewhere.pt"})
    with pytest.raises(CardError, match="planner"):
        parse_card({**base, "planner": {"num_smaples": 3}})
    # planner terms live in planner specs now (pad_sim.agents.spec), not in cards
    for old in ("forecast_cost", "map_cost"):
        with pytest.raises(CardError, match=rf"unknown key\(s\) \['{old}'\]"):
            parse_card({**base, old: {"weight": 2.0}})


@pytest.mark.parametrize(("mask", "tile"), [("learned", 1), ("learned", 4), ("proximity", 1),
                                           ("road", 1)])
def test_block_sparse_inference_gives_the_dense_masked_outputs(mask: str, tile: int) -> None:
    torch.manual_seed(1)
    model = SANMP(config=tiny_config(mask=mask, attention_tile=tile))
    sparse = LearnedAgent(model=model, config=model.config, sampler_config=SMALL)
    dense = LearnedAgent(model=model, config=model.config, sampler_config=SMALL, sparse=False)
    assert sparse.blocks_runner is not None and dense.blocks_runner is None
    obs = _obs(3)
    a, b = sparse.forward(obs, (8.0, 0.01)), dense.forward(obs, (8.0, 0.01))
    torch.testing.assert_close(a["cost_volume"], b["cost_volume"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a["cls_logits"], b["cls_logits"], atol=1e-5, rtol=1e-5)
    plan = sparse.act(obs, INFO)
    assert plan.stats["backbone_latency_ms"] > 0
    np.testing.assert_allclose(plan.cost_volume, dense.act(obs, INFO).cost_volume,
                               atol=1e-5, rtol=1e-5)
