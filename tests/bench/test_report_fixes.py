"""Report fixes: error bars from the true CI bounds (0.0 included), the open-vs-closed plot only
with >= 3 agents, the reactive-vs-non-reactive explanation from the divergence data, --help."""

from __future__ import annotations

import subprocess
import sys

import matplotlib.axes
import pytest

from pad_sim.bench import report
from pad_sim.config import REPO_ROOT


def row(agent, mode, **cols):
    return {"agent": agent, "mode": mode, "scenario": "all", **cols}


def test_error_bar_at_a_zero_bound():
    r = {"collision_rate": 0.25, "collision_rate_ci_low": 0.0, "collision_rate_ci_high": 0.5}
    assert report.error_bar(r, "collision_rate") == (0.25, 0.25)  # not (0, 0.25)
    assert report.error_bar({"collision_rate": 0.2, "collision_rate_ci_low": None,
                             "collision_rate_ci_high": None}, "collision_rate") == (0.0, 0.0)


def test_rates_plot_draws_the_true_bound(tmp_path, monkeypatch):
    drawn = []
    real_bar = matplotlib.axes.Axes.bar

    def spy(self, x, height, *args, yerr=None, **kw):
        drawn.append((list(height), [list(e) for e in yerr]))
        return real_bar(self, x, height, *args, yerr=yerr, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "bar", spy)
    rows = [row("a", "closed-reactive", collision_rate=0.25, collision_rate_ci_low=0.0,
                collision_rate_ci_high=0.5, lane_violation_rate=0.0,
                lane_violation_rate_ci_low=0.0, lane_violation_rate_ci_high=0.0)]
    report.plot_rates(rows, tmp_path / "rates.png")
    assert drawn[0] == ([0.25], [[0.25], [0.25]])  # the bar reaches down to the 0.0 bound
    assert drawn[1] == ([0.0], [[0.0], [0.0]])


def test_open_vs_closed_plot_needs_three_agents(tmp_path):
    def rows_for(agents):
        out = []
        for i, a in enumerate(agents):
            out += [row(a, "open", collision_rate=i / 10, l2_3s=float(i)),
                    row(a, "closed-reactive", collision_rate=i / 10, score=1 - i / 10)]
        return out

    two = report.open_vs_closed(rows_for("ab"))
    text = " ".join(report.open_vs_closed_lines(two))
    assert "No open-vs-closed plot: 2 agent(s)" in text and "at least 3" in text
    three = report.open_vs_closed(rows_for("abc"))
    assert report.open_vs_closed_lines(three)[0] == "![open vs closed](open_vs_closed.png)"


def rec(agent, mode, seed, **metrics):
    return {"key": f"{agent}|{mode}|highway|{seed}", "agent": agent, "mode": mode,
            "scenario": "highway", "family": "highway", "seed": seed, "status": "ok",
            "metrics": metrics}


def test_reactive_vs_nonreactive_known_answers():
    same = dict(collision=0.0, score=0.9)
    records = [
        # seed 0: identical, nobody departed; seed 1: traffic departed and the score changed;
        # seed 2: identical metrics although a vehicle departed
        rec("a", "closed-nonreactive", 0, **same, traffic_departed_share=0.0),
        rec("a", "closed-reactive", 0, **same, traffic_departed_share=0.0,
            traffic_divergence_mean_m=0.0, traffic_divergence_max_m=0.0),
        rec("a", "closed-nonreactive", 1, **same),
        rec("a", "closed-reactive", 1, collision=0.0, score=0.5, traffic_departed_share=0.5,
            traffic_divergence_mean_m=1.0, traffic_divergence_max_m=4.0),
        rec("a", "closed-nonreactive", 2, **same),
        rec("a", "closed-reactive", 2, **same, traffic_departed_share=0.25,
            traffic_divergence_mean_m=0.2, traffic_divergence_max_m=0.9),
        rec("a", "closed-reactive", 3, **same),  # no non-reactive twin: not a pair
    ]
    (r,) = report.reactive_vs_nonreactive(records)
    assert (r["pairs"], r["identical"], r["quiet"], r["identical_quiet"]) == (3, 2, 1, 1)
    assert r["departed_share"] == pytest.approx(0.25) and r["divergence_max_m"] == 4.0
    text = "\n".join(report.reactive_lines([r]))
    assert "2 of 3 pairs have identical metrics" in text and "in 1 of them no other" in text
    assert "| `a` | 3 | 2 | 1 | 1 | 0.250 | 0.40 | 4.00 |" in text
    old = [{**x, "metrics": {k: v for k, v in x["metrics"].items()
                             if not k.startswith("traffic_")}} for x in records]
    assert "predate" in "\n".join(report.reactive_lines(report.reactive_vs_nonreactive(old)))


def test_help_lists_the_agents_and_one_default():
    from pad_sim.agents import agent_names

    out = subprocess.run([sys.executable, "-m", "pad_sim.bench", "--help"], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=120).stdout
    for name in agent_names():
        assert f"  {name} " in out or out.rstrip().endswith(name), name
    agent_help = out.split("options:", 1)[1].split("--agent AGENT", 1)[1].split("--mode", 1)[0]
    assert "default ['sa-nmp']" in agent_help and "None" not in agent_help
    assert "--videos" in out and "failures" in out and "--cache-dir" in out
