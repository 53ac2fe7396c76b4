"""Planner specs: TOML round trips, the six named driving specs, strict errors that name the file
and the key, and what ``make_agent`` / ``agent_label`` build from a name, a spec file, a
PlannerSpec and ``NAME@vK``."""

from __future__ import annotations

import dataclasses
import hashlib
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from pad_sim.agents import (
    PlannerSpec,
    UnknownAgentError,
    agent_label,
    agent_weights,
    load_planner_spec,
    make_agent,
    named_planner_spec,
    planner_spec_names,
    resolve_planner,
)
from pad_sim.agents import cards as cards_module
from pad_sim.agents import spec as spec_module
from pad_sim.agents.cards import ARCHIVE_COMMIT, CardError, archive_reachable
from pad_sim.agents.factory import split_version
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.agents.spec import PLANNERS_DIR, default_spec, spec_from_mapping
from pad_sim.train.export import to_toml

# the old grammar's NAME+forecast10o1+map10m0: forecast weight 10, growth 0, occupancy 1; map
# weight 10, margin 0 (the other fields at their defaults)
DRIVING_FORECAST = ForecastCost(weight=10.0, growth_mps=0.0, occupancy_weight=1.0)
DRIVING_MAP = MapCost(weight=10.0, margin_m=0.0)
needs_history = pytest.mark.skipif(
    not archive_reachable(), reason=f"git history at {ARCHIVE_COMMIT[:12]} is not reachable")


def _obs_info(agent):
    cfg = agent.config
    obs = np.random.default_rng(0).random((cfg.in_channels, *cfg.grid.shape)).astype(np.float32)
    return obs, {"ego_speed_mps": 8.0, "ego_curvature_1pm": 0.0}


def _write(path: Path, data: dict) -> Path:
    path.write_text(to_toml(data))
    return path


def test_a_spec_round_trips_through_its_dict_and_toml(tmp_path):
    spec = PlannerSpec(name="sa-nmp-mine", network="sa-nmp", version=4,
                       forecast=ForecastCost(weight=3.0, score_threshold=0.5, margin_m=1.0,
                                             growth_mps=0.75, occupancy_weight=2.0),
                       map=MapCost(weight=1.5, margin_m=0.25, threshold=0.4),
                       description="a test planner")
    data = spec.to_dict()
    assert data == {"name": "sa-nmp-mine", "network": "sa-nmp", "version": 4,
                    "description": "a test planner",
                    "forecast": {"weight": 3.0, "score_threshold": 0.5, "margin_m": 1.0,
                                 "growth_mps": 0.75, "occupancy_weight": 2.0},
                    "map": {"weight": 1.5, "margin_m": 0.25, "threshold": 0.4}}
    assert spec_from_mapping(data) == spec
    assert load_planner_spec(_write(tmp_path / "mine.toml", data)) == spec
    # no version: the shipped weights, and the dict leaves it out
    plain = dataclasses.replace(spec, version=None)
    assert "version" not in plain.to_dict() and spec_from_mapping(plain.to_dict()) == plain
    # absent tables: both terms off, the paper's planner
    bare = spec_from_mapping({"name": "x", "network": "dense"})
    assert bare.forecast == ForecastCost() and bare.map == MapCost() and not bare.adds_terms
    assert spec.adds_terms and bare == PlannerSpec(name="x", network="dense")


def test_every_named_spec_is_the_old_driving_variant():
    names = [f"{n}-driving" for n in SHIPPED_LEARNED]
    assert planner_spec_names() == sorted(names) and len(names) == 6
    for name in names:
        spec = named_planner_spec(name)
        assert spec.name == name and spec.network == name.removesuffix("-driving")
        assert spec.version is None and spec.description
        assert spec.forecast == DRIVING_FORECAST and spec.map == DRIVING_MAP
        assert load_planner_spec(PLANNERS_DIR / f"{name}.toml") == spec
    with pytest.raises(ValueError, match=r"unknown planner spec 'nobody'; named specs: \['dense"):
        named_planner_spec("nobody")


def test_a_named_specs_file_must_carry_its_own_name(tmp_path, monkeypatch):
    _write(tmp_path / "fast.toml", {"name": "slow", "network": "dense"})
    monkeypatch.setattr(spec_module, "PLANNERS_DIR", tmp_path)
    with pytest.raises(ValueError, match=r"fast\.toml: name 'slow' differs from the file's"):
        named_planner_spec("fast")


@pytest.mark.parametrize(("data", "match"), [
    ({"name": "x", "network": "dense", "forcast": {}}, r"unknown key\(s\) \['forcast'\]"),
    ({"name": "x", "network": "dense", "forecast": {"wieght": 1.0}}, r"\[forecast\].*wieght"),
    ({"name": "x", "network": "dense", "map": {"margin": 1.0}}, r"\[map\].*margin"),
    ({"name": "x", "network": "dense", "map": {"weight": -1.0}}, 
     r"MapCost\.weight must be finite and >= 0"),
    ({"name": "x", "network": "expert"}, r"network 'expert' is not a learned agent"),
    ({"name": "x", "network": "vehicle-seg"}, r"network 'vehicle-seg' is not a learned agent"),
    ({"name": "x"}, r"missing key\(s\) \['network'\]"),
    ({"name": "Big Name", "network": "dense"}, r"name must be lowercase"),
    ({"name": "x", "network": "dense", "version": 0}, r"version must be an int >= 1"),
    ({"name": "x", "network": "dense", "version": "7"}, r"version must be an int >= 1"),
])
def test_bad_spec_files_name_the_file_and_the_key(tmp_path, data, match):
    path = _write(tmp_path / "bad.toml", data)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}[ :].*{match}"):
        load_planner_spec(path)
    with pytest.raises(ValueError, match=match):
        make_agent(str(path))


def test_a_missing_spec_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="planner spec file not found: "
                                         + re.escape(str(tmp_path / "none.toml"))):
        make_agent(str(tmp_path / "none.toml"))


def test_make_agent_on_a_spec_file_and_on_a_planner_spec(tmp_path):
    spec = PlannerSpec(name="sa-nmp-drive-too", network="sa-nmp", forecast=DRIVING_FORECAST,
                       map=DRIVING_MAP)
    path = _write(tmp_path / "drive.toml", spec.to_dict())
    named = make_agent("sa-nmp-driving")
    from_file, from_spec = make_agent(str(path)), make_agent(spec)
    obs, info = _obs_info(named)
    want = named.act(obs, info)
    for agent in (from_file, from_spec):
        assert agent.name == "sa-nmp-drive-too"
        assert agent.forecast_cost == DRIVING_FORECAST and agent.map_cost == DRIVING_MAP
        got = agent.act(obs, info)  # the same terms on the same weights: the same plan
        np.testing.assert_array_equal(got.trajectory, want.trajectory)
        np.testing.assert_array_equal(got.cost_volume, want.cost_volume)
    # both terms off is the paper's planner: sa-nmp's own plan and cost
    own = make_agent(PlannerSpec(name="mine", network="sa-nmp")).act(obs, info)
    paper = make_agent("sa-nmp").act(obs, info)
    np.testing.assert_array_equal(own.trajectory, paper.trajectory)
    np.testing.assert_array_equal(own.cost_volume, paper.learned_cost_volume)
    np.testing.assert_array_equal(want.learned_cost_volume, paper.learned_cost_volume)
    assert (want.cost_volume >= want.learned_cost_volume).all()
    assert (want.cost_volume > want.learned_cost_volume).any()


def test_resolve_planner_and_agent_label(tmp_path):
    assert resolve_planner("expert") == ("expert", None)
    assert resolve_planner("sa-nmp") == ("sa-nmp", default_spec("sa-nmp"))
    assert resolve_planner("sa-nmp@v4") == (
        "sa-nmp", PlannerSpec(name="sa-nmp@v4", network="sa-nmp", version=4,
                              description=default_spec("sa-nmp").description))
    name, spec = resolve_planner("dense-driving@v6")
    assert (name, spec.name, spec.version, spec.forecast) == (
        "dense", "dense-driving@v6", 6, DRIVING_FORECAST)
    path = _write(tmp_path / "file-name.toml", {"name": "in-the-file", "network": "nmp"})
    spec = PlannerSpec(name="in-python", network="road-mask")
    labels = {"expert": "expert", "constant-velocity": "constant-velocity",
              "sa-nmp": "sa-nmp", "sa-nmp@v4": "sa-nmp@v4", "sa-nmp-driving": "sa-nmp-driving",
              "sa-nmp-driving@v4": "sa-nmp-driving@v4", str(path): "in-the-file"}
    for agent, label in labels.items():
        assert agent_label(agent) == label, agent
    assert agent_label(spec) == "in-python"
    with pytest.raises(UnknownAgentError, match=r"unknown agent 'nobody'; agents: \[.*'expert'"
                                                r".*planner specs: \[.*'sa-nmp-driving'"):
        agent_label("nobody")
    with pytest.raises(ValueError, match="agent 'expert' has no weights, so no version 2"):
        agent_label("expert@v2")
    with pytest.raises(TypeError, match="got int"):
        resolve_planner(7)


def test_split_version():
    assert split_version("sa-nmp") == ("sa-nmp", None)
    assert split_version("sa-nmp@v12") == ("sa-nmp", 12)
    assert split_version("sa-nmp-driving@v4") == ("sa-nmp-driving", 4)
    for bad in ("sa-nmp@1", "sa-nmp@v0", "sa-nmp@v", "@v1"):
        with pytest.raises(ValueError, match="NAME@vK"):
            split_version(bad)


def test_a_specs_weights_are_its_networks():
    v7 = agent_weights("sa-nmp")
    assert v7["weights_version"] == 7 and len(v7["weights_sha256"]) == 64
    assert agent_weights(PlannerSpec(name="x", network="sa-nmp", map=DRIVING_MAP)) == v7
    assert agent_weights("sa-nmp@v7") == v7
    assert agent_weights("expert") == {"weights_sha256": None, "weights_version": None}


@needs_history
def test_an_archived_version_loads_from_history_and_plans(tmp_path, monkeypatch):
    monkeypatch.setenv("PAD_CACHE", str(tmp_path / "cache"))
    old = make_agent("sa-nmp@v4")
    assert old.name == "sa-nmp@v4" and not old.config.occupancy_head
    weights = agent_weights("sa-nmp@v4")
    assert weights == {"weights_version": 4, "weights_sha256":
                       "3b5eb46e4091baf57dbd44cd20bd2cc15a8946940f7c5b46493b9d059fde3fc5"}
    assert weights["weights_sha256"] != agent_weights("sa-nmp")["weights_sha256"]
    obs, info = _obs_info(old)
    old.reset(info)
    plan = old.act(obs, info)
    assert plan.trajectory.shape == (6, 3) and np.isfinite(plan.trajectory).all()
    assert plan.attention is not None and plan.stats["sparsity"] > 0
    # v4 has no occupancy header: the driving spec's probabilities cannot run on it
    with pytest.raises(ValueError, match="occupancy header"):
        make_agent("sa-nmp-driving@v4")


def test_without_history_an_archived_version_says_which_commit(tmp_path, monkeypatch):
    from pad_sim.agents import factory

    monkeypatch.setenv("PAD_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(cards_module, "archive_reachable", lambda *a, **k: False)
    monkeypatch.setattr(factory, "_WEIGHTS", {})  # agent_weights remembers what it read
    with pytest.raises(CardError, match=rf"version 2 of 'dense' is not shipped; it lives in git "
                                        rf"history at commit {ARCHIVE_COMMIT}"):
        make_agent("dense@v2")
    assert agent_weights("dense@v2") == {"weights_sha256": None, "weights_version": None}
    assert not factory._WEIGHTS  # an answer out of reach is not remembered


def test_a_spec_runs_a_card_outside_agents(tmp_path, monkeypatch):
    """A training seed's or a candidate's card (outside agents/) runs through a spec file: the
    card's own weights, named in the agent's provenance, and the same after the round trip a
    benchmark job makes through the spec's dict (what a worker process is given)."""
    from pad_sim.agents.cards import AGENTS_DIR, load_card
    from pad_sim.bench.runner import _agent_of, plan_jobs
    from pad_sim.bench.suite import load_suite

    shipped = AGENTS_DIR / "dense.toml"
    card = load_card(shipped)
    (tmp_path / "cards" / "dense").mkdir(parents=True)
    shutil.copy(shipped, tmp_path / "cards" / "dense.toml")
    shutil.copy(AGENTS_DIR / card.weights, tmp_path / "cards" / card.weights)
    (tmp_path / "specs").mkdir()
    path = _write(tmp_path / "specs" / "dense-s1.toml",
                  {"name": "dense-s1", "network": "dense", "card": "../cards/dense.toml"})
    monkeypatch.chdir(tmp_path / "specs")  # the card is read from the spec file's folder ...
    spec = load_planner_spec(path)
    monkeypatch.chdir(tmp_path)  # ... whatever the working directory is later
    assert spec.card == str((tmp_path / "cards" / "dense.toml").resolve())
    assert spec_from_mapping(spec.to_dict()) == spec
    weights = agent_weights(str(path))
    assert weights == {"card": spec.card, "weights_sha256": card.sha256,
                       "weights_version": card.version}
    agent, shipped_agent = make_agent(str(path)), make_agent("dense")
    assert agent.name == "dense-s1"
    obs, info = _obs_info(agent)
    np.testing.assert_array_equal(agent.act(obs, info).trajectory,
                                  shipped_agent.act(obs, info).trajectory)
    job = plan_jobs([str(path)], ["closed-reactive"], load_suite("smoke"))[0]
    assert job.agent == "dense-s1" and _agent_of(job) == spec
    # a card whose weights differ from the shipped ones plans with its own
    state = {k: v * 0 for k, v in make_agent("dense").model.state_dict().items()}
    torch.save(state, tmp_path / "cards" / card.weights)
    text = (tmp_path / "cards" / "dense.toml").read_text().replace(
        card.sha256, hashlib.sha256((tmp_path / "cards" / card.weights).read_bytes()).hexdigest())
    (tmp_path / "cards" / "dense.toml").write_text(text)
    zeroed = make_agent(str(path))
    assert all(not v.any() for v in zeroed.model.state_dict().values() if v.is_floating_point())
    with pytest.raises(ValueError, match="a version or a card, not both"):
        PlannerSpec(name="x", network="dense", version=7, card=spec.card)
    with pytest.raises(ValueError, match="no weights version 4"):
        spec.with_version(4)
    with pytest.raises(ValueError, match="card must be a path"):
        PlannerSpec(name="x", network="dense", card="")
