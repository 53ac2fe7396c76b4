"""Provenance: records name their commit, package versions and weights; mixed records are
flagged by the report; --resume on another commit refuses unless told to mix."""

from __future__ import annotations

import re
import subprocess

import pytest

from pad_sim import provenance as P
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
    sa = P.for_agent("sa-nmp")
    assert re.fullmatch(r"[0-9a-f]{64}", sa["weights_sha256"]) and sa["weights_version"] >= 2
    assert P.for_agent("sa-nmp@v1")["weights_version"] == 1
    assert P.for_agent("expert")["weights_sha256"] is None
    # a card given by its path (an export outside agents/): its weights, and its path
    card = P.PACKAGE_ROOT / "agents" / "road-mask.toml"
    by_path = P.for_agent("road-mask", card=card)
    assert by_path["card"] == str(card)
    assert by_path["weights_sha256"] == P.for_agent("road-mask")["weights_sha256"]
    assert by_path["commit"] == prov["commit"] and "card" not in P.for_agent("road-mask")


def test_outside_a_checkout_the_commit_is_none(tmp_path):
    assert P.code_state(tmp_path) == {"commit": None, "dirty": None}
    # a git repository that is not pad-sim's (e.g. site-packages inside some other checkout)
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "other"\n')
    assert P.code_state(tmp_path) == {"commit": None, "dirty": None}


def test_report_flags_records_from_two_commits(tmp_path):
    now = P.for_agent("constant-velocity")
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
    now = P.for_agent("constant-velocity")
    old = [rec("constant-velocity", 0, None), rec("constant-velocity", 1, None)]
    assert not P.is_mixed(old) and P.states(old) == {P.UNKNOWN: 2}
    both = [*old, rec("constant-velocity", 2, now)]
    assert P.is_mixed(both)
    assert any(line.startswith(f"- 2 record(s): {P.UNKNOWN}") for line in P.report_lines(both))
    # one agent name with two weights is mixed too
    sa = P.for_agent("sa-nmp")
    assert P.is_mixed([rec("sa-nmp", 0, sa), rec("sa-nmp", 1, {**sa, "weights_sha256": "f" * 64})])


@pytest.mark.parametrize("prov", ["other-commit", "none"])
def test_resume_on_another_commit_refuses(tmp_path, prov):
    now = P.for_agent("constant-velocity")
    with RecordWriter(tmp_path / "records.jsonl") as w:
        w.write(rec("constant-velocity", 0, other_commit(now) if prov != "none" else None))
    with pytest.raises(ValueError, match="--allow-mixed"):
        run_benchmark(agents=["constant-velocity"], modes=["open"], suite=load_suite("smoke"),
                      out=tmp_path, resume=True, progress=False, log=lambda _: None)
    assert P.resume_conflicts([rec("constant-velocity", 0, now)], ["constant-velocity"]) == []
    dirty = {**now, "dirty": not now["dirty"]}  # same commit: allowed
    assert P.resume_conflicts([rec("constant-velocity", 0, dirty)], ["constant-velocity"]) == []
    sa = P.for_agent("sa-nmp")
    assert P.resume_conflicts([rec("sa-nmp", 0, P.for_agent("sa-nmp@v1"))], ["sa-nmp"]) and \
        not P.resume_conflicts([rec("sa-nmp", 0, sa)], ["sa-nmp"])
