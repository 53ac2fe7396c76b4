"""Records (crash-safe JSONL), suites (strict schema), summary rows and report files."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import pytest

from pad_sim.bench import report
from pad_sim.bench.records import (
    RecordWriter,
    dumps,
    read_records,
    record_key,
    resolve_records_path,
)
from pad_sim.bench.suite import load_suite, parse_suite, suite_names


def rec(agent, mode, scenario, seed, status="ok", **metrics):
    return {"key": record_key(agent, mode, scenario, seed), "agent": agent, "mode": mode,
            "scenario": scenario, "family": scenario, "seed": seed, "status": status,
            "error": None if status == "ok" else "why", "metrics": metrics, "stats": {},
            "timing": {"planning_latency_ms": 1.0}, "config": {}}


def test_writer_and_torn_last_line(tmp_path):
    path = tmp_path / "records.jsonl"
    with RecordWriter(path) as w:
        w.write(rec("a", "open", "highway", 0, collision=0.0))
        w.write(rec("a", "open", "highway", 1, collision=math.nan))
        with pytest.raises(ValueError, match="duplicate"):
            w.write(rec("a", "open", "highway", 1))
    good = path.read_bytes()
    path.write_bytes(good + b'{"key": "a|open|highway|2", "agent"')  # killed mid-write
    recs = read_records(path)
    assert [r["seed"] for r in recs] == [0, 1] and recs[1]["metrics"]["collision"] is None
    assert path.read_bytes() != good  # read-only by default
    read_records(path, repair=True)
    assert path.read_bytes() == good  # torn line truncated away
    path.write_bytes(b"not json\n" + good)
    with pytest.raises(ValueError, match="corrupt record on line 1"):
        read_records(path)


def test_gzipped_records_read_transparently(tmp_path):
    plain = tmp_path / "records.jsonl"
    with RecordWriter(plain) as w:
        w.write(rec("a", "open", "highway", 0, collision=0.0))
        w.write(rec("a", "open", "highway", 1, collision=1.0))
    expected = read_records(plain)
    gz = tmp_path / "records.jsonl.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes() + b'{"key": "torn'))  # torn last line too
    assert read_records(gz) == expected  # the .gz named directly
    plain.write_bytes(dumps(rec("b", "open", "highway", 5)).encode() + b"\n")
    assert [r["agent"] for r in read_records(plain)] == ["b"]  # the plain file wins when present
    plain.unlink()
    assert resolve_records_path(plain) == gz
    before = gz.read_bytes()
    assert read_records(plain, repair=True) == expected  # falls back to records.jsonl.gz
    assert gz.read_bytes() == before  # a gzipped file is never rewritten by repair
    assert read_records(tmp_path / "none" / "records.jsonl") == []


def test_kept_gzipped_record_file_reads_its_known_records():
    """benchmarks/results/oracle-crash-main holds only records.jsonl.gz: the oracle on `main`,
    reactive, at 7f4efad: 40 episodes, two collisions (roundabouts 104 and 106), none at fault
    (the numbers docs/planning-layer.md cites)."""
    folder = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "oracle-crash-main"
    assert not (folder / "records.jsonl").exists() and (folder / "records.jsonl.gz").exists()
    recs = {r["key"]: r for r in read_records(folder / "records.jsonl")}
    assert len(recs) == 40
    first = recs["privileged-cost|closed-reactive|highway|100"]
    assert first["status"] == "ok" and first["metrics"]["duration_s"] == 30.0
    assert first["provenance"]["commit"].startswith("7f4efad")
    collided = sorted(k for k, r in recs.items() if r["metrics"]["collision"])
    assert collided == ["privileged-cost|closed-reactive|roundabout|104",
                        "privileged-cost|closed-reactive|roundabout|106"]
    assert all(r["metrics"]["collision_at_fault"] == 0.0 for r in recs.values())


def test_dumps_is_canonical():
    a = dumps({"b": 1.0, "a": [1, (2, 3)], "c": float("inf")})
    assert a == '{"a":[1,[2,3]],"b":1.0,"c":null}'


def test_shipped_suites_load():
    assert {"default", "main", "smoke"} <= set(suite_names())
    for name in suite_names():
        s = load_suite(name)
        assert s.name == name
    main = load_suite("main")
    assert {s.family for s in main.scenarios} == {"highway", "merge", "roundabout", "intersection"}
    smoke = load_suite("smoke").with_overrides(episodes=1, seed=7)
    assert smoke.seeds(smoke.scenarios[0]) == [7]


def test_suite_schema_is_strict():
    ok = {"name": "x", "scenarios": [{"family": "highway"}]}
    assert parse_suite(ok).scenarios[0].name == "highway"
    with pytest.raises(ValueError, match="seeds"):
        parse_suite({**ok, "seeds": [1]})
    with pytest.raises(ValueError, match="famliy"):
        parse_suite({"name": "x", "scenarios": [{"famliy": "highway"}]})
    with pytest.raises(ValueError, match="valid: "):
        parse_suite({"name": "x", "scenarios": [{"family": "moon"}]})
    with pytest.raises(ValueError, match="duplicate"):
        parse_suite({"name": "x", "scenarios": [{"family": "highway"}, {"family": "highway"}]})
    with pytest.raises(ValueError, match="traffic"):
        parse_suite({"name": "x", "scenarios": [{"family": "highway", "env": {"traffic": "x"}}]})
    with pytest.raises(ValueError, match="valid suites"):
        load_suite("no-such-suite")


def test_summary_rows_and_report(tmp_path):
    records = [
        rec("expert", "open", "highway", 0, collision=0.0, lane_violation=0.0, l2_3s=0.0,
            frames=10.0),
        rec("expert", "open", "merge", 0, collision=0.5, lane_violation=0.0, l2_3s=1.0,
            frames=30.0),
        rec("expert", "open", "merge", 1, status="excluded"),
        rec("expert", "closed-reactive", "highway", 0, collision=1.0, lane_violation=0.0,
            collision_at_fault=1.0, score=0.0),
        rec("expert", "closed-reactive", "highway", 1, status="failed"),
    ]
    rows = report.summarise(list(reversed(records)))
    assert rows == report.summarise(records)  # order of records does not matter
    by = {(r["agent"], r["mode"], r["scenario"]): r for r in rows}
    allopen = by[("expert", "open", "all")]
    assert allopen["episodes"] == 2 and allopen["excluded"] == 1 and allopen["frames"] == 40
    assert allopen["collision_rate"] == pytest.approx(0.5 * 30 / 40)  # frame-weighted
    assert allopen["l2_3s"] == pytest.approx(0.75)
    assert allopen["collision_rate_ci_low"] <= allopen["collision_rate"]
    assert allopen["score"] is None  # closed-loop column on an open row
    closed = by[("expert", "closed-reactive", "all")]
    assert closed["failures"] == 1 and closed["episodes"] == 1 and closed["l2_3s"] is None
    for key in ("agent", "mode", "scenario", "episodes", "collision_rate", "lane_violation_rate",
                "l2_3s", "collision_rate_ci_low", "collision_rate_ci_high", "failures"):
        assert key in closed
    path = report.write_report(records, rows, tmp_path, command="python -m pad_sim.bench")
    text = path.read_text()
    assert "| expert | open | all |" in text and "Metric definitions" in text
    assert "value AT t" in text and "excluded" in text
    assert json.loads((tmp_path / "summary.json").read_text()) == rows
    assert (tmp_path / "rates.png").stat().st_size > 1000
    assert not (tmp_path / "open_vs_closed.png").exists()  # one agent: a sentence instead
    assert "No open-vs-closed plot: 1 agent(s)" in text
    assert "expert" in report.terminal_table(rows)
    assert "## Agents side by side" in text


def test_side_by_side_table_known_cells():
    rows = [
        {"agent": "a", "mode": "open", "scenario": "all", "l2_3s": 1.234, "l2_3s_ci_low": 1.0,
         "l2_3s_ci_high": 1.5, "collision_rate": 0.0, "collision_rate_ci_low": 0.0,
         "collision_rate_ci_high": 0.0},
        {"agent": "a", "mode": "closed-reactive", "scenario": "all", "collision_rate": 0.25,
         "collision_rate_ci_low": 0.0, "collision_rate_ci_high": 0.5, "score": None,
         "backbone_gflops": 0.1764, "mask_net_gflops": 0.0341, "total_gflops": 0.2105,
         "sparsity": 0.93, "backbone_latency_ms": 8.26},
        {"agent": "a", "mode": "closed-reactive", "scenario": "merge", "collision_rate": 1.0},
        {"agent": "b", "mode": "closed-nonreactive", "scenario": "all", "collision_rate": 0.5,
         "collision_rate_ci_low": 0.25, "collision_rate_ci_high": 0.75},
    ]
    lines = report.side_by_side_table(rows).splitlines()
    assert len(lines) == 4  # header, rule, one line per agent (the merge row is not "all")
    a = [c.strip() for c in lines[2].strip("|").split("|")]
    assert a[:2] == ["`a`", "1.23 [1.00, 1.50]"]
    assert a[5] == "0.250 [0.000, 0.500]"  # closed-reactive collision
    assert a[4] == "-" and a[7] == "-"  # closed-nonreactive not run; score missing
    assert a[-5:] == ["0.176", "0.034", "0.210", "0.930", "8.3"]
    b = [c.strip() for c in lines[3].strip("|").split("|")]
    assert b[4] == "0.500 [0.250, 0.750]" and b[1] == "-"


def test_open_vs_closed_rank_correlation():
    rows = []
    for i, a in enumerate(["a", "b", "c", "d"]):
        rows.append({"agent": a, "mode": "open", "scenario": "all", "collision_rate": i / 10,
                     "l2_3s": float(i)})
        rows.append({"agent": a, "mode": "closed-reactive", "scenario": "all",
                     "collision_rate": (3 - i) / 10, "score": 1 - i / 10})
    corr = report.open_vs_closed(rows)
    assert corr["spearman_collision"] == pytest.approx(-1.0)
    assert corr["spearman_l2_vs_score"] == pytest.approx(-1.0)


def test_write_video_gif_or_mp4(tmp_path):
    import numpy as np

    frames = [np.full((32, 48, 3), i * 40, dtype=np.uint8) for i in range(4)]
    path = report.write_video(frames, tmp_path / "v.mp4")
    assert path.exists() and path.stat().st_size > 0 and path.suffix in (".mp4", ".gif")


def test_paired_differences_known_answers():
    cv, a = "constant-velocity", "a"
    records = [
        # open loop: frame-weighted paired mean: (2 * -1 + 6 * -3) / 8 = -2.5
        rec(cv, "open", "highway", 0, l2_3s=4.0, frames=2),
        rec(a, "open", "highway", 0, l2_3s=3.0, frames=2),
        rec(cv, "open", "merge", 0, l2_3s=5.0, frames=6),
        rec(a, "open", "merge", 0, l2_3s=2.0, frames=6),
        rec(a, "open", "merge", 1, l2_3s=9.0, frames=6),  # no reference record: unpaired
        # closed loop: a collides in 0 of 3, cv in 3 of 3 (one cv pair failed: left out)
        *(rec(cv, "closed-reactive", "highway", s, collision=1.0) for s in range(3)),
        *(rec(a, "closed-reactive", "highway", s, collision=0.0) for s in range(4)),
        rec(cv, "closed-reactive", "highway", 3, status="failed"),
    ]
    diffs = {(d["agent"], d["mode"]): d for d in report.paired_differences(records)}
    assert set(diffs) == {("a", "open"), ("a", "closed-reactive")}  # cv is the reference
    o = diffs[("a", "open")]
    assert o["pairs"] == 2 and o["diff"] == pytest.approx(-2.5)
    assert -3.0 <= o["diff_ci_low"] <= o["diff"] <= o["diff_ci_high"] <= -1.0
    c = diffs[("a", "closed-reactive")]
    assert (c["pairs"], c["diff"], c["diff_ci_low"], c["diff_ci_high"]) == (3, -1.0, -1.0, -1.0)
    table = report.paired_table(report.paired_differences(records)).splitlines()
    cells = [x.strip() for x in table[2].strip("|").split("|")]
    assert cells[0] == "`a`" and cells[1].startswith("-2.50 [") and cells[1].endswith("**better**")
    assert cells[2] == "-" and cells[3] == "-1.000 [-1.000, -1.000] (3) **better**"


def test_report_pairs_every_learned_agent_against_sa_nmp(tmp_path):
    cv, sa, d = "constant-velocity", "sa-nmp", "dense"
    records = [  # closed-reactive collisions: cv 1, sa-nmp 0 and dense 1 on both seeds
        *(rec(cv, "closed-reactive", "highway", s, collision=1.0) for s in range(2)),
        *(rec(sa, "closed-reactive", "highway", s, collision=0.0) for s in range(2)),
        *(rec(d, "closed-reactive", "highway", s, collision=1.0) for s in range(2)),
    ]
    paper = report.paired_differences(records, reference=sa)
    assert {(x["agent"], x["diff"]) for x in paper} == {(cv, 1.0), (d, 1.0)}
    text = report.write_report(records, report.summarise(records), tmp_path).read_text()
    section = text.split("## Paired against `sa-nmp` (the paper's comparison)")[1]
    section = section.split("## ")[0]
    assert "| `dense` | - | - | +1.000 [+1.000, +1.000] (2) worse |" in section
    assert "`constant-velocity`" not in section.split("|---")[1]  # only learned agents
    # without sa-nmp among the agents there is no such section
    only = [r for r in records if r["agent"] != sa]
    assert "the paper's comparison" not in report.write_report(
        only, report.summarise(only), tmp_path / "b").read_text()
