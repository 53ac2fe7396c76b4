"""pad_sim.diagnostics.before_after and safety_table: paired differences and safety rates with
known answers, and their entry points."""

from __future__ import annotations

import json
import subprocess
import sys

from pad_sim.diagnostics import before_after, safety_table


def _rec(agent, mode, seed, **metrics):
    return {"key": f"{agent}|{mode}|highway|{seed}", "agent": agent, "mode": mode,
            "scenario": "highway", "seed": seed, "status": "ok", "metrics": metrics}


def test_pairs_by_episode_and_knows_the_answer(tmp_path):
    before = [_rec("a", "closed-reactive", s, collision_at_fault=float(s % 2)) for s in range(6)]
    after = [_rec("a", "closed-reactive", s, collision_at_fault=0.0) for s in range(6)]
    after.append(_rec("a", "closed-reactive", 99, collision_at_fault=1.0))  # unpaired: left out
    mean, low, high, n = before_after.paired(before, after, "a", "closed-reactive",
                                             "collision_at_fault")
    assert n == 6 and abs(mean + 0.5) < 1e-12 and low <= mean <= high <= 0.0
    assert before_after.paired(before, after, "a", "open", "l2_3s") is None
    for name, rows in (("b.jsonl", before), ("c.jsonl", after)):
        (tmp_path / name).write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.before_after",
                          str(tmp_path / "b.jsonl"), str(tmp_path / "c.jsonl"),
                          "--out", str(tmp_path / "tables" / "t.md")], capture_output=True,
                         text=True, check=True).stdout
    assert "| `a` |" in out and "-0.500" in out
    assert (tmp_path / "tables" / "t.md").read_text().strip() == out.strip()


def test_safety_table_rates_and_cis():
    recs = [_rec("a", "closed-reactive", s, collision_at_fault=float(s == 0), collision=1.0,
                 off_road=0.0, wrong_way=0.0, progress_ratio=0.9) for s in range(4)]
    recs.append(dict(_rec("a", "closed-reactive", 9), status="failed"))  # not counted
    (row,) = safety_table.rows(recs)
    assert row["episodes"] == 4 and row["mode"] == "closed-reactive"
    assert row["collision_at_fault"][0] == 0.25 and row["off_road"] == (0.0, 0.0, 0.0)
    assert row["collision_at_fault"][1] <= 0.25 <= row["collision_at_fault"][2]
    assert abs(row["progress_ratio"][0] - 0.9) < 1e-12
    assert "0.250 [" in safety_table.table(recs)
    for r in recs:
        r["family"] = "merge" if r["seed"] % 2 else "highway"
    by = {row["family"]: row for row in safety_table.rows(recs, per_family=True)}
    assert set(by) == {"highway", "merge"} and by["highway"]["collision_at_fault"][0] == 0.5


def test_safety_table_pairs_two_agents_by_episode():
    a = [_rec("a", "closed-reactive", s, collision_at_fault=float(s < 2), collision=1.0,
              off_road=0.0, wrong_way=0.0, progress_ratio=0.5) for s in range(4)]
    b = [_rec("b", "closed-reactive", s, collision_at_fault=0.0, collision=1.0,
              off_road=float(s == 0), wrong_way=0.0, progress_ratio=0.75) for s in range(5)]
    (row,) = safety_table.paired_rows(a + b, [("b", "a")])
    assert row["pairs"] == 4  # seed 4 has no record of a: not paired
    assert row["collision_at_fault"][0] == -0.5 and row["collision"] == (0.0, 0.0, 0.0)
    assert row["off_road"][0] == 0.25 and row["progress_ratio"][0] == 0.25
    assert row["collision_at_fault"][1] <= -0.5 <= row["collision_at_fault"][2]
    assert "`b` - `a` | closed-reactive | 4 | -0.500 [" in safety_table.paired_table(
        a + b, [("b", "a")])
    assert safety_table.paired_rows(a + b, [("a", "nobody")]) == []


def test_safety_table_entry_point_prints_and_writes_the_table(tmp_path):
    recs = [_rec("a", "closed-reactive", s, collision_at_fault=float(s == 0), collision=1.0,
                 off_road=0.0, wrong_way=0.0, progress_ratio=0.9) for s in range(4)]
    recs += [_rec("b", "closed-reactive", s, collision_at_fault=0.0, collision=1.0,
                  off_road=0.0, wrong_way=0.0, progress_ratio=0.8) for s in range(4)]
    (tmp_path / "r.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    cmd = [sys.executable, "-m", "pad_sim.diagnostics.safety_table", str(tmp_path / "r.jsonl")]
    out = subprocess.run([*cmd, "--out", str(tmp_path / "t" / "s.md")], capture_output=True,
                         text=True, check=True).stdout
    assert "| `a` | closed-reactive | 4 | 0.250 [" in out
    assert (tmp_path / "t" / "s.md").read_text().strip() == out.strip()
    paired = subprocess.run([*cmd, "--paired", "b:a"], capture_output=True, text=True,
                            check=True).stdout
    assert "| `b` - `a` | closed-reactive | 4 | -0.250 [" in paired
    bad = subprocess.run([*cmd, "--paired", "b"], capture_output=True, text=True)
    assert bad.returncode == 2 and "AGENT:REFERENCE" in bad.stderr
