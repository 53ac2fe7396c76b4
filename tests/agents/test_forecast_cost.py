"""The model's forecasts rendered into its cost volume: known answers on hand-built boxes, the
detection decoding against the encoder, and the planner that uses them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents.boxes import anchor_boxes, encode_boxes
from pad_sim.agents.forecast_cost import ForecastCost, decode_detections, render_occupancy
from pad_sim.agents.learned import make_learned
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.sanmp import SANMP
from pad_sim.agents.spec import PlannerSpec, default_spec, load_planner_spec, spec_from_mapping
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


def _spec(**terms) -> PlannerSpec:
    return PlannerSpec(name="sa-nmp-test", network="sa-nmp", **terms)


def test_learned_agent_plans_on_its_forecasts_when_asked(tmp_path: Path):
    torch.manual_seed(0)
    model = SANMP(config=tiny_config())
    plain = make_learned(name="sa-nmp", model=model, sampler_config=SMALL)
    plan0 = plain.act(_obs(), INFO)
    assert plan0.occupancy is None and plain.name == "sa-nmp"
    np.testing.assert_array_equal(plan0.cost_volume, plan0.learned_cost_volume)
    fc = ForecastCost(weight=5.0, score_threshold=0.0)  # every anchor: occupancy everywhere
    agent = make_learned(name="sa-nmp", spec=_spec(forecast=fc), model=model,
                         sampler_config=SMALL)
    assert agent.name == "sa-nmp-test" and agent.forecast_cost == fc
    plan = agent.act(_obs(), INFO)
    np.testing.assert_array_equal(plan.learned_cost_volume, plan0.learned_cost_volume)
    added = plan.cost_volume - plan.learned_cost_volume
    assert plan.occupancy.shape == added.shape and (added >= 0).all() and added.max() > 0
    assert plan.stats["forecast_cost_weight"] == 5.0 and plan0.stats["forecast_cost_weight"] == 0
    from pad_sim.cost_volume import select

    trajs = agent.sampler.sample(INFO["ego_speed_mps"], 0.0)
    best, _ = select(plan.cost_volume, trajs, agent.config.grid, out_of_grid_cost=None)
    np.testing.assert_array_equal(agent.act(_obs(), INFO).trajectory, best)
    assert plan0.trajectory.shape == best.shape
    # a spec's [forecast] table (strict) on a card's weights; the card has no planner terms
    path = _card(tmp_path)
    spec = spec_from_mapping({"name": "sa-nmp-test", "network": "sa-nmp",
                              "forecast": {"weight": 2.0, "margin_m": 1.0}})
    assert spec.forecast == ForecastCost(weight=2.0, margin_m=1.0) and spec.map == MapCost()
    assert make_learned(name="sa-nmp", spec=spec, card=path).forecast_cost.weight == 2.0
    assert make_learned(name="sa-nmp", card=path).forecast_cost == ForecastCost()
    with pytest.raises(ValueError, match=r"\[forecast\].*wieght"):
        spec_from_mapping({"name": "x", "network": "sa-nmp", "forecast": {"wieght": 2.0}})
    with pytest.raises(ValueError, match="runs 'sa-nmp', not 'dense'"):
        make_learned(name="dense", spec=spec, model=SANMP(config=tiny_config(mask="none")))


def test_the_driving_specs_run_the_networks_own_weights():
    """``NAME-driving`` adds terms, never weights: it loads the card ``NAME`` loads."""
    from pad_sim.agents import agent_weights
    from pad_sim.agents.registry import SHIPPED_LEARNED

    for name in SHIPPED_LEARNED:
        own = agent_weights(name)
        assert own["weights_sha256"] and own["weights_version"] == 7
        assert agent_weights(f"{name}-driving") == own
        assert agent_weights(f"{name}-driving@v7") == own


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
    """pad_sim.diagnostics.forecast_sweep in a subprocess, one smoke episode: each variant is a
    spec file under the run's folder, its records carry the spec and its weight, and the agent's
    own card."""
    import json
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT

    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "pad_sim.diagnostics.forecast_sweep", "--weights", "4",
         "--growths", "0,1", "--agents", "dense", "--", "--suite", "smoke", "--mode",
         "closed-reactive", "--episodes", "1", "--out", str(out), "--no-progress",
         "--backend", "process", "--workers", "1"],
        capture_output=True, text=True, timeout=600, cwd=REPO_ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    recs = {json.loads(x)["agent"]: json.loads(x)
            for x in (out / "records.jsonl").read_text().splitlines()}
    assert set(recs) == {"dense", "dense-forecast4", "dense-forecast4g1"}
    assert sorted(f.name for f in (out / "planners").iterdir()) == [
        "dense-forecast4.toml", "dense-forecast4g1.toml"]
    spec = spec_from_mapping(recs["dense-forecast4g1"]["planner"])
    assert spec == load_planner_spec(out / "planners" / "dense-forecast4g1.toml")
    assert (spec.network, spec.forecast, spec.map) == (
        "dense", ForecastCost(weight=4.0, growth_mps=1.0), MapCost())
    assert recs["dense-forecast4"]["stats"]["forecast_cost_weight"] == 4.0
    assert recs["dense-forecast4g1"]["stats"]["forecast_growth_mps"] == 1.0
    assert recs["dense"]["stats"]["forecast_cost_weight"] == 0.0
    assert spec_from_mapping(recs["dense"]["planner"]) == default_spec("dense")
    sha = recs["dense"]["provenance"]["weights_sha256"]
    assert sha and recs["dense-forecast4"]["provenance"]["weights_sha256"] == sha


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
    agent = make_learned(name="sa-nmp", spec=_spec(forecast=fc), model=model,
                         sampler_config=SMALL)
    plan = agent.act(_obs(), INFO)
    from pad_sim.agents.forecast_cost import slice_spread
    from pad_sim.sampler import ego_motion

    with torch.no_grad():
        out = model.eval()(torch.from_numpy(_obs()[None]).float(),
                           ego_state=torch.tensor([ego_motion(INFO)], dtype=torch.float32))
    probs = torch.sigmoid(out["occupancy_logits"][0]).numpy()
    learned = plan.learned_cost_volume
    np.testing.assert_allclose(learned, out["cost_volume"][0].numpy(), rtol=1e-5, atol=1e-6)
    want = learned + slice_spread(learned)[:, None, None] * 3.0 * probs
    np.testing.assert_allclose(plan.cost_volume, want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(plan.occupancy, 3.0 * probs, rtol=1e-5, atol=1e-6)
    assert plan.stats["forecast_occupancy_weight"] == 3.0
    # weights without the header cannot plan on it, and say so when the agent is built
    with pytest.raises(ValueError, match="occupancy header"):
        make_learned(name="sa-nmp", spec=_spec(forecast=fc), model=SANMP(config=tiny_config()),
                     sampler_config=SMALL)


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
        agent = make_learned(name="sa-nmp", spec=_spec(forecast=fc), model=model,
                             sampler_config=SMALL)
        plans[name] = agent.plan(_obs(), INFO)
        assert len(calls) == (1 if name == "probabilities" else 0), name
    from pad_sim.sampler import ego_motion

    with torch.no_grad():  # the learned cost is the same whether the header ran or not
        out = model.eval()(torch.from_numpy(_obs()[None]).float(),
                           ego_state=torch.tensor([ego_motion(INFO)], dtype=torch.float32))
    np.testing.assert_array_equal(plans["own"].cost_volume, out["cost_volume"][0].numpy())
    np.testing.assert_array_equal(plans["own"].trajectory, plans["boxes"].candidates[
        int(np.argmin(plans["own"].candidate_costs))])
    calls.clear()
    assert agent.forward(_obs(), ego_motion(INFO))["occupancy_logits"] is not None and calls


def test_plan_time_benchmark_smoke(tmp_path):
    """benchmarks/plan_time.py in a subprocess, two rounds: a row per agent (a name and a spec
    file), the first at 1.00."""
    import subprocess
    import sys

    from pad_sim.config import REPO_ROOT

    spec = tmp_path / "dense-o10.toml"
    spec.write_text('name = "dense-o10"\nnetwork = "dense"\n[forecast]\nweight = 10.0\n'
                    'occupancy_weight = 10.0\n')
    cmd = [sys.executable, str(REPO_ROOT / "benchmarks" / "plan_time.py"), "--agent", "dense",
           "--agent", str(spec), "--rounds", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [r for r in res.stdout.splitlines() if r.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == ["dense", str(spec)]
    assert rows[0].endswith("| 1.00 |") and float(rows[1].split("|")[2]) > 0
    bad = subprocess.run([*cmd[:2], "--agent", "dense", "--rounds", "0"], capture_output=True,
                         text=True, timeout=300, check=False)
    assert bad.returncode == 2 and "--rounds must be >= 1" in bad.stderr
