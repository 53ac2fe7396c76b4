"""The model's forecasts rendered into its cost volume: known answers on hand-built boxes, the
detection decoding against the encoder, and the planner that uses them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents.boxes import anchor_boxes, encode_boxes
from pad_sim.agents.forecast_cost import ForecastCost, decode_detections, render_occupancy
from pad_sim.agents.learned import CardError, load_card, make_learned
from pad_sim.agents.sanmp import SANMP
from pad_sim.grid import GridSpec
from tests.agents.conftest import tiny_config
from tests.agents.test_learned import INFO, SMALL, _card, _obs

GRID = GridSpec(x_min_m=-10.0, x_max_m=30.0, y_half_m=10.0, resolution_m=0.5)


def test_occupancy_of_hand_built_boxes():
    # a 4 m x 2 m box at (10, 2) heading 0, score 0.8, and at step 1 the same box turned 90 deg
    boxes = np.array([[[10.0, 2.0, 0.0, 4.0, 2.0], [10.0, 2.0, np.pi / 2, 4.0, 2.0]]])
    occ = render_occupancy(boxes, np.array([0.8]), GRID)
    xy = GRID.pixel_centres()
    inside0 = (np.abs(xy[..., 0] - 10) <= 2) & (np.abs(xy[..., 1] - 2) <= 1)
    inside1 = (np.abs(xy[..., 0] - 10) <= 1) & (np.abs(xy[..., 1] - 2) <= 2)
    np.testing.assert_array_equal(occ[0], np.where(inside0, 0.8, 0.0))
    np.testing.assert_array_equal(occ[1], np.where(inside1, 0.8, 0.0))
    assert occ[0].sum() == pytest.approx(0.8 * 8 * 4)  # 4 m x 2 m at 0.5 m/px: 32 pixels
    # grown by 1 m on every side: 6 m x 4 m
    grown = render_occupancy(boxes[:, :1], np.array([1.0]), GRID, margin_m=1.0)
    assert grown.sum() == pytest.approx(12 * 8)
    # overlapping boxes: the highest score, never a sum; a box off the grid and a NaN box: nothing
    two = np.array([[[10.0, 2.0, 0.0, 4.0, 2.0]], [[10.5, 2.0, 0.0, 4.0, 2.0]],
                    [[90.0, 0.0, 0.0, 4.0, 2.0]], [[np.nan, 0.0, 0.0, 4.0, 2.0]]])
    occ2 = render_occupancy(two, np.array([0.4, 0.9, 1.0, 1.0]), GRID)
    assert occ2.max() == 0.9 and set(np.unique(occ2)) == {0.0, 0.4, 0.9}
    with pytest.raises(ValueError, match="boxes must be"):
        render_occupancy(np.zeros((2, 5)), np.zeros(2), GRID)


def test_apply_scales_the_penalty_by_the_slice_spread():
    cost = np.zeros((2, *GRID.shape), np.float32)
    cost[0] = np.linspace(0.0, 10.0, cost[0].size).reshape(GRID.shape)  # spread 0.9 * 10 = 9
    boxes = np.array([[[10.0, 2.0, 0.0, 4.0, 2.0], [10.0, 2.0, 0.0, 4.0, 2.0]]])
    out, occ = ForecastCost(weight=2.0, margin_m=0.0).apply(cost, boxes, np.array([0.5]), GRID)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0] - cost[0], 2.0 * 9.0 * occ[0], rtol=1e-5)
    np.testing.assert_allclose(out[1] - cost[1], 2.0 * 1e-6 * occ[1], atol=1e-9)  # flat slice
    assert occ[0].max() == 0.5
    with pytest.raises(ValueError, match="weight"):
        ForecastCost(weight=-1.0)
    with pytest.raises(ValueError, match="score_threshold"):
        ForecastCost(score_threshold=1.0)


def test_decode_detections_inverts_the_encoder():
    cfg = tiny_config(mask="none")
    anchors = anchor_boxes(cfg)  # (A, h, w, 5)
    a_n, h, w, _ = anchors.shape
    t1 = cfg.horizon + 1
    logits = np.full((a_n, h, w), -5.0)
    logits[1, 2, 3] = 2.0  # one confident anchor
    box = np.array([[3.0 + 0.5 * t, -1.0, 0.2, 4.5, 1.9] for t in range(t1)])
    reg = np.zeros((a_n, t1, 6, h, w))
    reg[1, :, :, 2, 3] = encode_boxes(torch.from_numpy(box),
                                      torch.from_numpy(anchors[1, 2, 3])[None]).numpy()
    boxes, scores = decode_detections(logits, reg, anchors, 0.3)
    assert boxes.shape == (1, t1, 5) and scores == pytest.approx([1 / (1 + np.exp(-2.0))])
    np.testing.assert_allclose(boxes[0], box, atol=1e-9)
    none, s0 = decode_detections(logits, reg, anchors, 0.95)
    assert none.shape == (0, t1, 5) and s0.shape == (0,)


def test_learned_agent_plans_on_its_forecasts_when_asked(tmp_path: Path):
    torch.manual_seed(0)
    model = SANMP(config=tiny_config())
    plain = make_learned(name="sa-nmp", model=model, sampler_config=SMALL)
    plan0 = plain.act(_obs(), INFO)
    assert plain.last_occupancy is None
    np.testing.assert_array_equal(plain.last_cost_volume, plain.last_learned_cost_volume)
    fc = ForecastCost(weight=5.0, score_threshold=0.0)  # every anchor: occupancy everywhere
    agent = make_learned(name="sa-nmp", model=model, sampler_config=SMALL, forecast_cost=fc)
    agent.act(_obs(), INFO)
    np.testing.assert_array_equal(agent.last_learned_cost_volume, plain.last_learned_cost_volume)
    added = agent.last_cost_volume - agent.last_learned_cost_volume
    assert agent.last_occupancy.shape == added.shape and (added >= 0).all() and added.max() > 0
    from pad_sim.cost_volume import select

    trajs = agent.sampler.sample(INFO["ego_speed_mps"], 0.0)
    best, _ = select(agent.last_cost_volume, trajs, agent.config.grid, out_of_grid_cost=None)
    np.testing.assert_array_equal(agent.act(_obs(), INFO), best)
    assert plan0.shape == best.shape
    # from a card's [forecast_cost] table (strict), and off without one
    path = _card(tmp_path, forecast_cost={"weight": 2.0, "margin_m": 1.0})
    assert load_card(path).forecast_cost == ForecastCost(weight=2.0, margin_m=1.0)
    assert make_learned(name="sa-nmp", card=path).forecast_cost.weight == 2.0
    plain_dir, bad_dir = tmp_path / "plain", tmp_path / "bad"
    plain_dir.mkdir(), bad_dir.mkdir()
    assert load_card(_card(plain_dir)).forecast_cost == ForecastCost()
    with pytest.raises(CardError, match="forecast_cost"):
        load_card(_card(bad_dir, forecast_cost={"wieght": 2.0}))


def test_forecast_variants_are_agents_with_the_same_weights():
    from pad_sim.agents import agent_names
    from pad_sim.agents.registry import FORECAST_VARIANT, SHIPPED_LEARNED
    from pad_sim.agents.versions import card_info

    for name in SHIPPED_LEARNED:
        assert f"{name}+forecast" in agent_names()
        assert card_info(f"{name}+forecast") == card_info(name)
    assert card_info("sa-nmp+forecast@v1") == card_info("sa-nmp@v1")
    assert FORECAST_VARIANT.enabled


def test_forecast_variant_names_spell_the_weight_and_the_growth():
    from pad_sim.agents import make_agent
    from pad_sim.agents.versions import card_info, planner_variant

    assert planner_variant("dense+forecast3") == (
        "dense", {"forecast_cost": {"weight": 3.0, "growth_mps": 0.0}})
    assert planner_variant("sa-nmp+forecast10g1.5") == (
        "sa-nmp", {"forecast_cost": {"weight": 10.0, "growth_mps": 1.5}})
    for other in ("dense", "dense+forecastx", "dense+forecast3g", "+forecast3"):
        assert planner_variant(other) is None, other
    agent = make_agent("dense+forecast10g1.5@v1")
    assert agent.forecast_cost == ForecastCost(weight=10.0, growth_mps=1.5)
    assert card_info("dense+forecast10g1.5@v1") == card_info("dense@v1")
    for bad in ("expert+forecast3", "dense+forecast+forecast3"):
        with pytest.raises(ValueError, match="only learned agents"):
            make_agent(bad)
    with pytest.raises(ValueError, match="unknown agent"):
        make_agent("nobody+forecast3")


def test_margins_grow_with_the_horizon():
    fc = ForecastCost(weight=1.0, margin_m=0.5, growth_mps=2.0)
    np.testing.assert_allclose(fc.margins_m(3), [1.5, 2.5, 3.5])  # plan times 0.5, 1, 1.5 s
    # the same 4 m x 2 m box at three steps: 5 x 3 m, 7 x 5 m, 9 x 7 m
    boxes = np.repeat(np.array([[[10.0, 2.0, 0.0, 4.0, 2.0]]]), 3, axis=1)
    occ = render_occupancy(boxes, np.array([1.0]), GRID, fc.margins_m(3))
    assert [occ[t].sum() for t in range(3)] == pytest.approx([(7 * 2) * (5 * 2), (9 * 2) * (7 * 2),
                                                             (11 * 2) * (9 * 2)])
    with pytest.raises(ValueError, match="growth_mps"):
        ForecastCost(growth_mps=-1.0)


def test_sweep_script_runs_the_variants_beside_the_agent(tmp_path):
    """benchmarks/forecast_sweep.py in a subprocess, one smoke episode: the variant's records
    carry its weight and the agent's own card."""
    import json
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT

    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, str(REPO_ROOT / "benchmarks" / "forecast_sweep.py"), "--weights", "4",
         "--growths", "0,1", "--agents", "dense", "--", "--suite", "smoke", "--mode",
         "closed-reactive", "--episodes", "1", "--out", str(out), "--no-progress",
         "--backend", "process", "--workers", "1"],
        capture_output=True, text=True, timeout=600, cwd=REPO_ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    recs = {json.loads(x)["agent"]: json.loads(x)
            for x in (out / "records.jsonl").read_text().splitlines()}
    assert set(recs) == {"dense", "dense+forecast4", "dense+forecast4g1"}
    assert recs["dense+forecast4"]["stats"]["forecast_cost_weight"] == 4.0
    assert recs["dense+forecast4g1"]["stats"]["forecast_growth_mps"] == 1.0
    assert recs["dense"]["stats"]["forecast_cost_weight"] == 0.0
    sha = recs["dense"]["provenance"]["weights_sha256"]
    assert sha and recs["dense+forecast4"]["provenance"]["weights_sha256"] == sha


def test_occupancy_probabilities_add_in_spread_units_with_or_without_boxes():
    cost = np.zeros((2, *GRID.shape), np.float32)
    cost[0] = np.linspace(0.0, 10.0, cost[0].size).reshape(GRID.shape)  # spread 9
    cost[1] = 2.0 * cost[0]  # spread 18
    probs = np.zeros(cost.shape)
    probs[0, 3, 4], probs[1, 5, 6] = 0.5, 0.25
    no_boxes = np.zeros((0, 2, 5))
    out, occ = ForecastCost(occupancy_weight=4.0).apply(cost, no_boxes, np.zeros(0), GRID,
                                                        probabilities=probs)
    assert ForecastCost(occupancy_weight=4.0).enabled and not ForecastCost().enabled
    np.testing.assert_allclose(out - cost, [4.0 * 9.0 * probs[0], 4.0 * 18.0 * probs[1]],
                               rtol=1e-5)
    assert out[0, 3, 4] - cost[0, 3, 4] == pytest.approx(18.0, rel=1e-5)  # 4 * 9 * 0.5
    np.testing.assert_allclose(occ, 4.0 * probs)
    # beside the boxes: the two add, and the returned occupancy reads a box's score
    boxes = np.array([[[10.0, 2.0, 0.0, 4.0, 2.0], [10.0, 2.0, 0.0, 4.0, 2.0]]])
    both, occ2 = ForecastCost(weight=2.0, margin_m=0.0, occupancy_weight=4.0).apply(
        cost, boxes, np.array([0.5]), GRID, probabilities=probs)
    box_only, box_occ = ForecastCost(weight=2.0, margin_m=0.0).apply(
        cost, boxes, np.array([0.5]), GRID)
    np.testing.assert_allclose(both - box_only, out - cost, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(occ2, box_occ + 2.0 * probs)
    with pytest.raises(ValueError, match="probabilities"):
        ForecastCost(occupancy_weight=1.0).apply(cost, no_boxes, np.zeros(0), GRID)
    with pytest.raises(ValueError, match="must be"):
        ForecastCost(occupancy_weight=1.0).apply(cost, no_boxes, np.zeros(0), GRID,
                                                 probabilities=probs[:1])
    with pytest.raises(ValueError, match="occupancy_weight"):
        ForecastCost(occupancy_weight=float("nan"))


def test_learned_agent_plans_on_its_occupancy_header():
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(occupancy_head=True))
    fc = ForecastCost(occupancy_weight=3.0)
    agent = make_learned(name="sa-nmp", model=model, sampler_config=SMALL, forecast_cost=fc)
    agent.act(_obs(), INFO)
    from pad_sim.agents.forecast_cost import slice_spread
    from pad_sim.sampler import ego_motion

    with torch.no_grad():
        out = model.eval()(torch.from_numpy(_obs()[None]).float(),
                           ego_state=torch.tensor([ego_motion(INFO)], dtype=torch.float32))
    probs = torch.sigmoid(out["occupancy_logits"][0]).numpy()
    learned = agent.last_learned_cost_volume
    want = learned + slice_spread(learned)[:, None, None] * 3.0 * probs
    np.testing.assert_allclose(agent.last_cost_volume, want, rtol=1e-4, atol=1e-5)
    assert agent.stats()["forecast_occupancy_weight"] == 3.0
    # weights without the header cannot plan on it, and say so when the agent is built
    with pytest.raises(ValueError, match="occupancy header"):
        make_learned(name="sa-nmp", model=SANMP(config=tiny_config()), sampler_config=SMALL,
                     forecast_cost=fc)


def test_the_occupancy_header_runs_only_where_the_cost_adds_its_probabilities():
    """An agent on its own cost or the boxes alone skips the header (same plan and cost as with
    it computed); one with ``occupancy_weight`` > 0 runs it once a plan. ``forward`` alone
    still returns the logits."""
    torch.manual_seed(0)
    model = SANMP(config=tiny_config(occupancy_head=True))
    calls = []
    model.occupancy.register_forward_hook(lambda *_: calls.append(1))
    plans = {}
    for name, fc in (("own", ForecastCost()), ("boxes", ForecastCost(weight=10.0)),
                     ("probabilities", ForecastCost(occupancy_weight=3.0))):
        calls.clear()
        agent = make_learned(name="sa-nmp", model=model, sampler_config=SMALL, forecast_cost=fc)
        plans[name] = (agent.plan(_obs(), INFO), agent.last_cost_volume)
        assert len(calls) == (1 if name == "probabilities" else 0), name
    from pad_sim.sampler import ego_motion

    with torch.no_grad():  # the learned cost is the same whether the header ran or not
        out = model.eval()(torch.from_numpy(_obs()[None]).float(),
                           ego_state=torch.tensor([ego_motion(INFO)], dtype=torch.float32))
    np.testing.assert_array_equal(plans["own"][1], out["cost_volume"][0].numpy())
    calls.clear()
    assert agent.forward(_obs(), ego_motion(INFO))["occupancy_logits"] is not None and calls


def test_occupancy_variant_names_spell_the_probabilities_weight():
    from pad_sim.agents.versions import planner_variant

    assert planner_variant("dense+forecast10o5") == (
        "dense", {"forecast_cost": {"weight": 10.0, "growth_mps": 0.0, "occupancy_weight": 5.0}})
    assert planner_variant("dense+forecast0o5+map10m0.5") == (
        "dense", {"forecast_cost": {"weight": 0.0, "growth_mps": 0.0, "occupancy_weight": 5.0},
                  "map_cost": {"weight": 10.0, "margin_m": 0.5}})
    assert planner_variant("dense+forecast10g0.75o2")[1]["forecast_cost"] == {
        "weight": 10.0, "growth_mps": 0.75, "occupancy_weight": 2.0}
    for other in ("dense+forecasto5", "dense+forecast10o", "dense+forecast10o5g1"):
        assert planner_variant(other) is None, other


def test_plan_time_benchmark_smoke():
    """benchmarks/plan_time.py in a subprocess, two rounds: a row per agent, the first at 1.00."""
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT

    cmd = [sys.executable, str(REPO_ROOT / "benchmarks" / "plan_time.py"), "--agent", "dense",
           "--agent", "dense+forecast10o10", "--rounds", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [r for r in res.stdout.splitlines() if r.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == ["dense", "dense+forecast10o10"]
    assert rows[0].endswith("| 1.00 |") and float(rows[1].split("|")[2]) > 0
    bad = subprocess.run([*cmd[:2], "--agent", "dense", "--rounds", "0"], capture_output=True,
                         text=True, timeout=300, check=False)
    assert bad.returncode == 2 and "--rounds must be >= 1" in bad.stderr
