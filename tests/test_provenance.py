"""Provenance: records name their commit, package versions and weights; mixed records are
flagged by the report; --resume on another commit refuses unless told to mix."""

from __future__ import annotations

import re
import subprocess

import pytest

from pad_sim import provenance as P
from pad_sim.agents.cards import ARCHIVE_COMMIT, archive_reachable
from pad_sim.agents.factory import agent_provenance
from pad_sim.bench import report
from pad_sim.bench.records import RecordWriter, record_key
from pad_sim.bench.runner import run_benchmark
from pad_sim.bench.suite import load_suite


def rec(agent, seed, prov, **metrics):
    r = {"key": record_key(agent, "open", "highway", seed), "agent": agent, "mode": "open",
         "scenario": "highway", "family": "highway", "seed": seed, "status": "ok",
         "error": None, "metrics": {"collision": 0.0, "frames": 1.0, **metrics}, "stats": {},
         "timing": {}, "config": {}}
    if prov is not None:
        r["provenance"] = prov
    return r


def other_commit(prov, commit="0" * 40):
    return {**prov, "commit": commit}


def test_this_process_names_its_commit_versions_and_weights():
    prov = P.run_provenance()
    head = subprocess.run(["git", "-C", str(P.PACKAGE_ROOT), "rev-parse", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    assert prov["commit"] == head and isinstance(prov["dirty"], bool)
    assert set(prov["versions"]) == set(P.PACKAGES) and prov["versions"]["torch"]
    sa = agent_provenance("sa-nmp")
    assert re.fullmatch(r"[0-9a-f]{64}", sa["weights_sha256"]) and sa["weights_version"] == 7
    assert {k: v for k, v in sa.items() if not k.startswith("weights_")} == prov
    assert agent_provenance("sa-nmp-driving") == sa  # a planner spec runs its network's weights
    assert agent_provenance("expert") == {**prov, **P.NO_WEIGHTS}
    # a card given by its path (an export outside agents/): its weights, and its path
    card = P.PACKAGE_ROOT / "agents" / "road-mask.toml"
    by_path = agent_provenance("road-mask", card=card)
    assert by_path["card"] == str(card)
    assert by_path["weights_sha256"] == agent_provenance("road-mask")["weights_sha256"]
    assert by_path["commit"] == prov["commit"] and "card" not in agent_provenance("road-mask")


def test_with_weights_adds_the_weights_to_this_process_state():
    prov = P.run_provenance()
    assert P.with_weights() == P.with_weights(None) == {
        **prov, "weights_sha256": None, "weights_version": None}
    w = {"weights_sha256": "a" * 64, "weights_version": 3}
    out = P.with_weights(w)
    assert out == {**prov, **w}
    out["versions"]["torch"] = "changed"  # a copy: the process state is not touched
    assert P.run_provenance()["versions"]["torch"] == prov["versions"]["torch"] != "changed"


def test_provenance_imports_no_agents_module():
    """The agents layer finds the weights (with_weights takes them): provenance sits below it."""
    import ast

    tree = ast.parse((P.PACKAGE_ROOT / "pad_sim" / "provenance.py").read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | {
        a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported and not {m for m in imported if m and m.startswith("pad_sim")}


@pytest.mark.skipif(not archive_reachable(),
                    reason=f"git history at {ARCHIVE_COMMIT[:12]} is not reachable")
def test_an_archived_version_names_its_own_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("PAD_CACHE", str(tmp_path))
    old = agent_provenance("sa-nmp@v4")
    assert old["weights_version"] == 4
    assert old["weights_sha256"] == (
        "3b5eb46e4091baf57dbd44cd20bd2cc15a8946940f7c5b46493b9d059fde3fc5")
    assert P.resume_conflicts([rec("sa-nmp@v4", 0, old)], {"sa-nmp@v4": old}) == []


def test_outside_a_checkout_the_commit_is_none(tmp_path):
    assert P.code_state(tmp_path) == {"commit": None, "dirty": None}
    # a git repository that is not pad-sim's (e.g. site-packages inside some other checkout)
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "other"\n')
    assert P.code_state(tmp_path) == {"commit": None, "dirty": None}


def test_report_flags_records_from_two_commits(tmp_path):
    now = agent_provenance("constant-velocity")
    same = [rec("constant-velocity", s, now) for s in range(2)]
    assert not P.is_mixed(same)
    assert "Mixed" not in "\n".join(P.report_lines(same))
    mixed = [rec("constant-velocity", 0, now), rec("constant-velocity", 1, other_commit(now))]
    assert P.is_mixed(mixed)
    rows = report.summarise(mixed)
    assert rows[0]["provenance"]["mixed"] and len(rows[0]["provenance"]["states"]) == 2
    text = report.write_report(mixed, rows, tmp_path).read_text()
    header = text.split("## Agents side by side")[0]
    assert "**Mixed records: 2 code state(s)" in header and "000000000000" in header


def test_records_without_provenance_are_unknown_and_mixed_with_known_ones():
    now = agent_provenance("constant-velocity")
    old = [rec("constant-velocity", 0, None), rec("constant-velocity", 1, None)]
    assert not P.is_mixed(old) and P.states(old) == {P.UNKNOWN: 2}
    both = [*old, rec("constant-velocity", 2, now)]
    assert P.is_mixed(both)
    assert any(line.startswith(f"- 2 record(s): {P.UNKNOWN}") for line in P.report_lines(both))
    # one agent name with two weights is mixed too
    sa = agent_provenance("sa-nmp")
    assert P.is_mixed([rec("sa-nmp", 0, sa), rec("sa-nmp", 1, {**sa, "weights_sha256": "f" * 64})])


@pytest.mark.parametrize("prov", ["other-commit", "none"])
def test_resume_on_another_commit_refuses(tmp_path, prov):
    now = agent_provenance("constant-velocity")
    with RecordWriter(tmp_path / "records.jsonl") as w:
        w.write(rec("constant-velocity", 0, other_commit(now) if prov != "none" else None))
    with pytest.raises(ValueError, match="--allow-mixed"):
        run_benchmark(agents=["constant-velocity"], modes=["open"], suite=load_suite("smoke"),
                      out=tmp_path, resume=True, progress=False, log=lambda _: None)
    mine = {"constant-velocity": now}
    assert P.resume_conflicts([rec("constant-velocity", 0, now)], mine) == []
    dirty = {**now, "dirty": not now["dirty"]}  # same commit: allowed
    assert P.resume_conflicts([rec("constant-velocity", 0, dirty)], mine) == []
    assert P.resume_conflicts([rec("constant-velocity", 0, other_commit(now))], mine) == [
        f"1 record(s) from {P._code_key(other_commit(now))} (this run: {P._code_key(now)})"]
    sa = agent_provenance("sa-nmp")
    old = {**sa, "weights_sha256": "f" * 64, "weights_version": 4}
    assert P.resume_conflicts([rec("sa-nmp", 0, old), rec("sa-nmp", 1, old)],
                              {"sa-nmp": sa}) == [
        f"2 record(s) of sa-nmp with weights {'f' * 12} (this run: {sa['weights_sha256'][:12]})"]
    assert not P.resume_conflicts([rec("sa-nmp", 0, sa)], {"sa-nmp": sa})
    # records of an agent this run does not write are not compared
    assert not P.resume_conflicts([rec("sa-nmp", 0, old)], mine)
