"""The runner on hand-built expert logs (cached under OUT/logs): open-loop scoring through the
real frame function, exclusion of logs where the expert collided, resume without duplicates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pad_sim.agents import Agent, Plan
from pad_sim.agents.registry import AGENTS, register_agent
from pad_sim.bench.records import FAILED_FILE, dumps, read_records, without_timing
from pad_sim.bench.runner import run_benchmark
from pad_sim.bench.suite import parse_suite
from pad_sim.conventions import PLAN_TIMES_S
from tests.bench.conftest import build_log, vehicle_track

SUITE = parse_suite({"name": "t", "episodes": 2, "scenarios": [
    {"family": "highway", "env": {"duration_s": 6.0}}]})


class SidestepAgent(Agent):
    """Plans straight ahead at the ego's speed, 1 m to the left per second."""

    name = "test-sidestep"

    def plan(self, obs, info):
        assert obs.ndim == 3 and obs.dtype == np.float32
        p = np.zeros((len(PLAN_TIMES_S), 3))
        p[:, 0] = info["ego_speed_mps"] * PLAN_TIMES_S
        p[:, 1] = PLAN_TIMES_S
        return Plan(trajectory=p, stats={"sidestep_m_per_s": 1.0})


class ProbeAgent(SidestepAgent):
    """The sidestep plan; notes the label and info keys it was given (class-level: the runner
    builds its own instance)."""

    name = "test-probe"
    seen: list[tuple[frozenset, frozenset]] = []

    def plan(self, obs, info):
        type(self).seen.append((frozenset(info), frozenset(info["labels"])))
        return super().plan(obs, info)


class PrivilegedProbeAgent(ProbeAgent):
    name = "test-probe-privileged"
    privileged = True
    seen: list[tuple[frozenset, frozenset]] = []


@pytest.fixture
def out(tmp_path):
    register_agent("test-sidestep", "test_runner:SidestepAgent")
    logs = tmp_path / "logs"
    build_log([vehicle_track(0.0, 0.0, 0.0, 10.0, 61)], meta={"seed": 0}).save(
        logs / "highway-0.npz")
    crash = np.zeros(61)
    crash[30:] = 1.0
    build_log([vehicle_track(0.0, 0.0, 0.0, 10.0, 61), vehicle_track(80.0, 0.0, np.pi, 10.0, 61)],
              events={"collision": crash}, meta={"seed": 1}).save(logs / "highway-1.npz")
    (tmp_path / "nr").mkdir()
    (tmp_path / "nr" / "logs").symlink_to(logs)
    yield tmp_path
    AGENTS.pop("test-sidestep", None)


def test_open_loop_on_cached_logs_and_exclusion(out):
    records = run_benchmark(agents=["test-sidestep"], modes=["open"], suite=SUITE, out=out,
                            progress=False, log=lambda s: None)
    # the non-reactive episode of the collided log is excluded too (never reaches the env)
    records += run_benchmark(agents=["test-sidestep"], modes=["closed-nonreactive"],
                             suite=SUITE.with_overrides(episodes=1, seed=1), out=out / "nr",
                             progress=False, log=lambda s: None)
    by = {r["key"]: r for r in records}
    ok = by["test-sidestep|open|highway|0"]
    assert ok["status"] == "ok", ok["error"]
    assert ok["metrics"]["frames"] == 7  # plan steps 0..30 with a 3 s future in 61 steps
    assert ok["metrics"]["l2_1s"] == pytest.approx(1.0)
    assert ok["metrics"]["l2_3s"] == pytest.approx(3.0)
    assert ok["metrics"]["collision"] == 0.0 and ok["metrics"]["lane_violation"] == 0.0
    assert ok["timing"]["plans"] == 7 and ok["config"]["env"] == {"duration_s": 6.0}
    # the plan's stats, averaged over the episode; no planner spec for a non-learned agent
    assert ok["stats"] == {"sidestep_m_per_s": 1.0} and ok["planner"] is None
    assert ok["agent"] == "test-sidestep"
    for mode in ("open", "closed-nonreactive"):
        ex = by[f"test-sidestep|{mode}|highway|1"]
        assert ex["status"] == "excluded" and "expert collided" in ex["error"]
    assert len(records) == 3


def test_resume_skips_finished_keys(out):
    kw = dict(agents=["test-sidestep"], modes=["open"], suite=SUITE, out=out, progress=False,
              log=lambda s: None)
    first = run_benchmark(**kw)
    path = out / "records.jsonl"
    before = path.read_bytes()
    with pytest.raises(ValueError, match="--resume"):
        run_benchmark(**kw)
    path.write_bytes(before + b'{"key": "torn')
    again = run_benchmark(**kw, resume=True)
    assert path.read_bytes() == before  # nothing rerun, torn tail removed
    assert [r["key"] for r in again] == [r["key"] for r in first]
    assert len({r["key"] for r in read_records(path)}) == len(read_records(path))


def test_retry_failed_reruns_only_the_failed_and_keeps_their_old_lines(out):
    kw = dict(agents=["test-sidestep"], modes=["open"], suite=SUITE, out=out, progress=False,
              log=lambda s: None)
    first = {r["key"]: r for r in run_benchmark(**kw)}
    path = out / "records.jsonl"
    key = "test-sidestep|open|highway|0"
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    for r in lines:
        if r["key"] == key:
            r.update(status="failed", error="boom", metrics={})
    path.write_text("".join(dumps(r) + "\n" for r in lines))
    kept = {r["key"]: r for r in run_benchmark(**kw, resume=True)}
    assert kept[key]["status"] == "failed"  # plain --resume keeps it
    with pytest.raises(ValueError, match="--resume"):
        run_benchmark(**kw, retry_failed=True)
    again = {r["key"]: r for r in run_benchmark(**kw, resume=True, retry_failed=True)}
    assert set(again) == set(first) and len(read_records(path)) == len(first)
    assert without_timing(again[key]) == without_timing(first[key])
    other = "test-sidestep|open|highway|1"
    assert again[other] == first[other]  # not rerun: the very same line
    aside = read_records(out / FAILED_FILE)
    assert [(r["key"], r["error"]) for r in aside] == [(key, "boom")]


def test_records_key_on_the_spec_name_and_carry_the_spec(out):
    from pad_sim.agents import PlannerSpec, agent_weights, named_planner_spec
    from pad_sim.bench.runner import _agent_of, plan_jobs

    own = PlannerSpec(name="dense-own", network="dense", description="dense's own cost")
    driving = named_planner_spec("sa-nmp-driving")
    jobs = plan_jobs(["sa-nmp-driving", own, "test-sidestep"], ["open"], SUITE)
    assert [(j.agent, j.planner, j.seed) for j in jobs] == [
        ("sa-nmp-driving", driving.to_dict(), 0), ("sa-nmp-driving", driving.to_dict(), 1),
        ("dense-own", own.to_dict(), 0), ("dense-own", own.to_dict(), 1),
        ("test-sidestep", None, 0), ("test-sidestep", None, 1)]
    # a worker rebuilds the very spec from the job's dict
    assert _agent_of(jobs[0]) == driving and _agent_of(jobs[2]) == own
    assert _agent_of(jobs[4]) == "test-sidestep"
    records = run_benchmark(agents=["sa-nmp-driving", own], modes=["open"],
                            suite=SUITE.with_overrides(episodes=1), out=out, progress=False,
                            log=lambda s: None)
    by = {r["agent"]: r for r in records}
    assert set(by) == {"sa-nmp-driving", "dense-own"}
    for name, spec, net in (("sa-nmp-driving", driving, "sa-nmp"), ("dense-own", own, "dense")):
        r = by[name]
        assert r["status"] == "ok", r["error"]
        assert r["key"] == f"{name}|open|highway|0" and r["planner"] == spec.to_dict()
        assert r["metrics"]["frames"] == 7
        assert r["provenance"]["weights_sha256"] == agent_weights(net)["weights_sha256"]
    assert by["sa-nmp-driving"]["stats"]["forecast_cost_weight"] == 10.0
    assert by["sa-nmp-driving"]["stats"]["map_cost_weight"] == 10.0
    assert by["sa-nmp-driving"]["stats"]["sparsity"] > 0.5  # the learned mask is sparse
    assert by["dense-own"]["stats"]["forecast_cost_weight"] == 0.0
    assert by["dense-own"]["stats"]["sparsity"] == 0.0


@pytest.mark.parametrize("mode", ["open", "closed-nonreactive"])
def test_a_non_privileged_agent_is_never_given_the_logged_future(out, mode):
    """Open loop and replayed traffic know every future from the log; only a privileged agent
    gets them (pad_sim.agents.agent_view): the others see the actors now and the map."""
    from pad_sim.agents.base import FUTURE_LABEL_KEYS, PRIVILEGED_INFO_KEYS

    register_agent("test-probe", "test_runner:ProbeAgent")
    register_agent("test-probe-privileged", "test_runner:PrivilegedProbeAgent")
    ProbeAgent.seen.clear()
    PrivilegedProbeAgent.seen.clear()
    try:
        records = run_benchmark(agents=["test-probe", "test-probe-privileged"], modes=[mode],
                                suite=SUITE.with_overrides(episodes=1), out=out / mode,
                                progress=False, log=lambda s: None)
    finally:
        AGENTS.pop("test-probe", None)
        AGENTS.pop("test-probe-privileged", None)
    assert {r["status"] for r in records} == {"ok"}, [r["error"] for r in records]
    assert ProbeAgent.seen and PrivilegedProbeAgent.seen
    for info_keys, label_keys in ProbeAgent.seen:
        assert not info_keys & set(PRIVILEGED_INFO_KEYS)
        assert not label_keys & set(FUTURE_LABEL_KEYS)
        assert {"actor_boxes", "actor_ids", "lane_polygons", "solid_lines"} <= label_keys
    for _info_keys, label_keys in PrivilegedProbeAgent.seen:
        assert set(FUTURE_LABEL_KEYS) <= label_keys
    # the same plans either way: the sidestep reads neither
    a, b = (next(r for r in records if r["agent"] == n) for n in ("test-probe",
                                                                 "test-probe-privileged"))
    def outcome(r):
        return {k: v for k, v in r["metrics"].items() if "latency" not in k}

    assert outcome(a) == outcome(b)


def test_agent_view_known_answer():
    from pad_sim.agents import agent_view

    info = {"ego_speed_mps": 3.0, "expert_plan": 1, "actor_crashed": 2,
            "labels": {"actor_boxes": 4, "expert_future": 5, "actor_future_boxes": 6,
                       "actor_future_valid": 7, "solid_lines": 8}}
    view = agent_view(info, SidestepAgent())
    assert view == {"ego_speed_mps": 3.0, "labels": {"actor_boxes": 4, "solid_lines": 8}}
    assert agent_view(info, PrivilegedProbeAgent()) is info
    # Agent.act plans on the view, whoever calls it
    ProbeAgent.seen.clear()
    ProbeAgent().act(np.zeros((1, 1, 1), np.float32), info)
    assert ProbeAgent.seen == [(frozenset({"ego_speed_mps", "labels"}),
                                frozenset({"actor_boxes", "solid_lines"}))]
    assert set(info["labels"]) == {"actor_boxes", "expert_future", "actor_future_boxes",
                                   "actor_future_valid", "solid_lines"}  # unchanged
