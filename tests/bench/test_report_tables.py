"""The report's tables with known answers: intervals on every rate (at fault and progress
included), the sample-size warning, the side-by-side at-fault column, the compact terminal
summary, the line relating a run to the README's table, the open-vs-closed plot's real
reason for an undefined rank correlation and the pairing against the rule-based reference."""

from __future__ import annotations

import gzip
import json
from collections import Counter

import matplotlib.axes
import pytest

from pad_sim.bench import report
from pad_sim.config import REPO_ROOT


def rec(agent, mode, seed, *, scenario="highway", suite="smoke", **metrics):
    return {"key": f"{agent}|{mode}|{scenario}|{seed}", "agent": agent, "mode": mode,
            "scenario": scenario, "family": scenario, "seed": seed, "status": "ok",
            "metrics": metrics, "stats": {}, "config": {"suite": suite}}


def closed(agent, seed, at_fault, progress, off_road=0.0, **kw):
    return rec(agent, "closed-reactive", seed, collision=at_fault, collision_at_fault=at_fault,
               off_road=off_road, progress_ratio=progress, **kw)


def test_every_rate_has_its_interval():
    records = [closed("a", 0, 1.0, 0.5), closed("a", 1, 0.0, 1.0), closed("a", 2, 0.0, 1.0)]
    (row, _) = report.summarise(records)  # pooled and highway: the same three episodes
    header, cells = report.table_rows([row])
    cell = dict(zip(header, cells[0], strict=True))
    # bootstrap over 3 episodes: all three resampled at fault is 1/27 > 2.5%, none 8/27
    assert cell["collision_at_fault_rate"] == "0.333 [0.000, 1.000]"
    assert cell["off_road_rate"] == "0.000 [0.000, 0.000]"
    assert cell["progress_ratio"] == "0.833 [0.500, 1.000]"
    assert cell["collision_rate"] == "0.333 [0.000, 1.000]"
    assert cell["episodes"] == "3*"  # fewer than 10: marked


def test_sample_size_warning_counts_the_small_cells():
    records = [closed("a", s, 0.0, 1.0) for s in range(10)]  # highway: 10 episodes
    records += [closed("a", s, 0.0, 1.0, scenario="merge") for s in range(9)]  # merge: 9
    rows = report.summarise(records)
    by = {r["scenario"]: r for r in rows}
    assert (by["all"]["few_episodes"], by["highway"]["few_episodes"],
            by["merge"]["few_episodes"]) == (False, False, True)
    header, cells = report.table_rows(rows, scenario=None)
    assert [c[header.index("episodes")] for c in cells] == ["19", "10", "9*"]
    text = " ".join(report.sample_size_lines(rows))
    assert "1 of 2 family / agent / mode cells have fewer than 10 episodes (as few as 9)" in text
    assert "rough" in text and "pooled" not in text
    assert report.sample_size_lines(report.summarise(records[:10])) == []


def test_side_by_side_has_at_fault_progress_and_off_road():
    rows = [{"agent": "a", "mode": "closed-reactive", "scenario": "all", "episodes": 12,
             "collision_at_fault_rate": 0.25, "collision_at_fault_rate_ci_low": 0.0,
             "collision_at_fault_rate_ci_high": 0.5, "progress_ratio": 0.9,
             "progress_ratio_ci_low": 0.8, "progress_ratio_ci_high": 0.95,
             "off_road_rate": 0.0, "off_road_rate_ci_low": 0.0, "off_road_rate_ci_high": 0.0},
            {"agent": "b", "mode": "closed-nonreactive", "scenario": "all", "episodes": 4,
             "collision_at_fault_rate": 0.5, "collision_at_fault_rate_ci_low": 0.25,
             "collision_at_fault_rate_ci_high": 0.75}]
    lines = report.side_by_side_table(rows).splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    a = dict(zip(head, (c.strip() for c in lines[2].strip("|").split("|")), strict=True))
    b = dict(zip(head, (c.strip() for c in lines[3].strip("|").split("|")), strict=True))
    assert a["closed-reactive: at fault"] == "0.250 [0.000, 0.500]"
    assert a["closed-reactive: progress"] == "0.900 [0.800, 0.950]"
    assert a["closed-reactive: off road"] == "0.000 [0.000, 0.000]"
    assert a["closed-nonreactive: at fault"] == "-" and a["agent"] == "`a`"
    assert b["closed-nonreactive: at fault"] == "0.500 [0.250, 0.750]"
    assert b["agent"] == "`b`*"  # 4 episodes: rough


def test_terminal_summary_is_compact():
    long_name = "my-own-planner-with-a-very-long-spec-name-driving"
    rows = [{"agent": "sa-nmp-driving", "mode": "closed-nonreactive", "scenario": "all",
             "episodes": 100, "collision_rate": 0.062, "collision_at_fault_rate": 0.0625,
             "off_road_rate": 0.02, "progress_ratio": 0.878},
            {"agent": "sa-nmp-driving", "mode": "open", "scenario": "all", "episodes": 97,
             "collision_rate": 0.01, "l2_3s": 3.184},
            {"agent": long_name, "mode": "closed-reactive", "scenario": "all", "episodes": 2,
             "collision_rate": 0.5, "collision_at_fault_rate": 0.5, "off_road_rate": 0.0,
             "progress_ratio": 1.0},
            {"agent": "sa-nmp-driving", "mode": "open", "scenario": "merge", "episodes": 25}]
    text = report.terminal_table(rows)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= report.TERMINAL_WIDTH
    assert lines[0].split() == ["agent", "mode", "n", "collision", "at", "fault", "off", "road",
                                "progress", "L2@3s"]
    assert lines[2].split() == ["sa-nmp-driving", "closed-nonreactive", "100", "0.062", "0.062",
                                "0.020", "0.878", "-"]
    assert lines[3].split() == ["sa-nmp-driving", "open", "97", "0.010", "-", "-", "-", "3.18"]
    assert lines[4].split()[0].endswith("...") and lines[4].split()[2] == "2*"
    assert len(lines) == 7 and "rough" in lines[-1]  # 3 rows (merge left out) + 2 notes
    assert max(len(line) for line in report.terminal_table(rows, scenario=None).splitlines()
               ) <= report.TERMINAL_WIDTH


def test_readme_relation_known_answers():
    smoke = [rec("sa-nmp", "closed-reactive", 0)]
    text = report.readme_relation(smoke)
    assert "This run's suite is `smoke`, not `test`, so its numbers are not comparable" in text
    assert "`sa-nmp` is the learned cost alone (the paper's planner), not the README's " \
           "`sa-nmp-driving`" in text
    assert report.README_RECORDS in text

    def full(agent, n=100):
        return [rec(agent, m, s, suite="test") for m in ("open", "closed-reactive")
                for s in range(n)]

    same = report.readme_relation(full("sa-nmp-driving") + full("constant-velocity"))
    assert "This run is on the same suite, and `sa-nmp-driving`, `constant-velocity` are in " \
           "that table: those rows are comparable" in same
    assert "subset" not in same and "not comparable" not in same
    old_names = report.readme_relation(full("dense+forecast10o1+map10m0@v7"))
    assert "`dense+forecast10o1+map10m0@v7` is in that table" in old_names
    few = report.readme_relation(full("dense-driving", 2) + full("sa-nmp"))
    assert "as few as 2 of the README's 100 episodes" in few
    assert "`sa-nmp` is not in the README's table" in few
    none = report.readme_relation(full("expert", 1))
    assert "none of its agents is in that table, so its numbers are not comparable" in none


def test_readme_relation_matches_the_readme_and_its_records():
    path = REPO_ROOT / report.README_RECORDS / "records.jsonl.gz"
    readme = REPO_ROOT / "README.md"
    if not path.exists() or not readme.exists():
        pytest.skip("no checkout: the README's records are not installed")
    with gzip.open(path, "rt") as f:
        records = [json.loads(line) for line in f]
    assert {r["config"]["suite"] for r in records} == {report.README_SUITE}
    counts = Counter((r["agent"], r["mode"]) for r in records)
    assert set(counts.values()) == {report.README_EPISODES}
    assert {a for a, _ in counts} <= set(report.README_AGENTS)
    rows = set(report.README_AGENTS[a] for a, _ in counts)
    results = readme.read_text().split("## Results", 1)[1]
    assert rows == {name for name in set(report.README_AGENTS.values())
                    if f"| `{name}` |" in results} and len(rows) == 7
    text = report.readme_relation(records)
    assert "those rows are comparable" in text and "subset" not in text


def test_open_vs_closed_gives_the_real_reason(tmp_path, monkeypatch):
    rows = []
    for i, a in enumerate("abc"):  # three agents, no open-loop collision at all
        rows += [{"agent": a, "mode": "open", "scenario": "all", "collision_rate": 0.0,
                  "l2_3s": 1.0 + i},
                 {"agent": a, "mode": "closed-reactive", "scenario": "all",
                  "collision_rate": i / 10, "score": 0.9 - i / 10}]
    corr = report.open_vs_closed(rows)
    assert corr["why_collision"] == "every open-loop collision rate is 0"
    assert corr["why_l2_vs_score"] is None and corr["spearman_l2_vs_score"] == pytest.approx(-1)
    text = " ".join(report.open_vs_closed_lines(corr))
    assert "rho (collision rate) = n/a (every open-loop collision rate is 0)" in text
    assert "vs closed score) = -1.00." in text and "< 3 agents" not in text
    titles = []
    real = matplotlib.axes.Axes.set_title

    def spy(self, label, *a, **k):
        titles.append(label)
        return real(self, label, *a, **k)

    monkeypatch.setattr(matplotlib.axes.Axes, "set_title", spy)
    report.plot_open_vs_closed(corr, tmp_path / "ovc.png")
    assert titles == ["Spearman rho = n/a (every open-loop collision rate is 0)",
                      "Spearman rho = -1.00"]
    scores = [dict(r, score=0.5) if r["mode"] != "open" else r for r in rows]
    assert report.open_vs_closed(scores)["why_l2_vs_score"] == \
        "every closed-reactive score is 0.5"
    two = report.open_vs_closed(rows[:4])
    assert two["why_collision"] == "2 agent(s) have both; a rank correlation needs 3"


def test_paired_against_the_rule_based_reference_when_it_runs(tmp_path):
    cv, pdm = "constant-velocity", "pdm-closed"
    records = [  # closed-reactive at fault: cv on all 3 seeds, pdm-closed on none, a on 0 and 1
        *(closed(cv, s, 1.0, 0.5) for s in range(3)),
        *(closed(pdm, s, 0.0, 1.0) for s in range(3)),
        *(closed("a", s, 1.0 if s < 2 else 0.0, 1.0) for s in range(3)),
        # closed-nonreactive: a never collides, pdm-closed always: -1 on both pairs
        *(rec(pdm, "closed-nonreactive", s, collision=1.0) for s in range(2)),
        *(rec("a", "closed-nonreactive", s, collision=0.0) for s in range(2)),
    ]
    diffs = {(d["agent"], d["mode"]): d for d in report.paired_differences(records, reference=pdm)}
    assert set(diffs) == {(cv, "closed-reactive"), ("a", "closed-reactive"),
                          ("a", "closed-nonreactive")}
    r = diffs[("a", "closed-reactive")]  # a minus pdm-closed: 1, 1, 0
    assert r["pairs"] == 3 and r["diff"] == pytest.approx(2 / 3)
    assert 0.0 <= r["diff_ci_low"] <= r["diff"] <= r["diff_ci_high"] <= 1.0
    assert (diffs[(cv, "closed-reactive")]["diff"], diffs[("a", "closed-nonreactive")]["diff"]) \
        == (1.0, -1.0)
    text = report.write_report(records, report.summarise(records), tmp_path).read_text()
    ours = text.split(f"## Paired against `{pdm}` (the rule-based reference)")[1].split("## ")[0]
    assert "| `a` | - | -1.000 [-1.000, -1.000] (2) **better** | +0.667 [" in ours
    assert f"`{cv}`" not in ours.split("|---")[1]  # its pair is in the section before
    theirs = text.split(f"## Paired against `{cv}` (the naive baseline)")[1].split("## ")[0]
    assert f"| `{pdm}` | - | - | -1.000 [-1.000, -1.000] (3) **better** |" in theirs
    assert "| `a` | - | - | -0.333 [" in theirs
    # without pdm-closed's records there is no such section
    only = [x for x in records if x["agent"] != pdm]
    assert "rule-based reference" not in report.write_report(
        only, report.summarise(only), tmp_path / "b").read_text()
    assert report.REFERENCE_AGENTS == (cv, pdm)
