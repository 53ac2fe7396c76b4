"""The report's exact paired tests (pad_sim.bench.paired_tests): discordant counts by hand,
McNemar and Holm, the comparisons made, and the section in report.md."""

from __future__ import annotations

import math

import pytest

from pad_sim.bench import report
from pad_sim.bench.paired_tests import exact_paired_tests
from pad_sim.stats import holm, mcnemar_exact


def _rec(agent, seed, at_fault, off_road=0.0, mode="closed-reactive", status="ok"):
    return {"key": f"{agent}|{mode}|highway|{seed}", "agent": agent, "mode": mode,
            "scenario": "highway", "family": "highway", "error": "" if status == "ok" else "x",
            "seed": seed, "status": status, "stats": {}, "config": {"suite": "smoke"},
            "metrics": {"collision": at_fault, "collision_at_fault": at_fault,
                        "off_road": off_road, "progress_ratio": 1.0}}


def _run():
    cv_fault = {0, 1, 5}
    dense_fault = {0, 1, 2, 3, 4}
    sa_fault = {0, 7}
    out = []
    for s in range(10):
        out += [_rec("constant-velocity", s, float(s in cv_fault)),
                _rec("dense", s, float(s in dense_fault), off_road=float(s == 9)),
                _rec("sa-nmp", s, float(s in sa_fault), status="failed" if s == 3 else "ok")]
    out.append(_rec("dense", 10, 1.0))  # no partner: not a pair
    return out


def test_discordant_counts_and_tests_by_hand():
    rows = exact_paired_tests(_run(), references=("constant-velocity", "pdm-closed"),
                              paper="sa-nmp")
    by = {(r["agent"], r["reference"], r["metric"]): r for r in rows}
    # the comparisons: both agents against the baseline, dense against the paper's sa-nmp
    assert {(a, b) for a, b, _ in by} == {("dense", "constant-velocity"),
                                          ("sa-nmp", "constant-velocity"), ("dense", "sa-nmp")}
    d = by[("dense", "constant-velocity", "collision_at_fault")]
    assert (d["pairs"], d["agent_only"], d["reference_only"]) == (10, 3, 1)  # 2,3,4 vs 5
    assert d["p"] == pytest.approx(mcnemar_exact(3, 1)) == pytest.approx(0.625)
    s = by[("sa-nmp", "constant-velocity", "collision_at_fault")]
    assert (s["pairs"], s["agent_only"], s["reference_only"]) == (9, 1, 2)  # seed 3 failed
    x = by[("dense", "sa-nmp", "collision_at_fault")]
    assert (x["pairs"], x["agent_only"], x["reference_only"]) == (9, 3, 1)  # 1,2,4 vs 7
    off = by[("dense", "constant-velocity", "off_road")]
    assert (off["agent_only"], off["reference_only"]) == (1, 0)
    quiet = by[("sa-nmp", "constant-velocity", "off_road")]
    assert quiet["p"] == 1.0 and math.isnan(quiet["detectable"])
    assert [r["p_holm"] for r in rows] == pytest.approx(list(holm([r["p"] for r in rows])))
    assert all(r["mode"] == "closed-reactive" for r in rows)  # no non-reactive records


def test_the_report_has_the_section(tmp_path):
    records = _run()
    report.write_report(records, report.summarise(records), tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "## Exact paired tests (closed loop)" in text
    assert "| `dense` | `constant-velocity` | reactive: at fault | 10 | 3 | 1 |" in text
