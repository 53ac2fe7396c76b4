"""pad_sim.bench.sanity on synthetic records with known rates."""

from __future__ import annotations

import math

from pad_sim.bench.sanity import (
    CLOSED_EVENT_METRICS,
    OPEN_EVENT_METRICS,
    expert_lines,
    expert_rates,
)


def closed(agent: str, family: str, seed: int, status: str = "ok", **events: float) -> dict:
    metrics = {name: 0.0 for name in CLOSED_EVENT_METRICS}
    metrics.update(events)
    metrics["progress_m"] = 100.0  # not an event: never reported
    return {"agent": agent, "mode": "closed-reactive", "family": family, "scenario": family,
            "seed": seed, "status": status, "metrics": metrics}


def test_event_metrics_are_the_episode_events():
    assert CLOSED_EVENT_METRICS == ("collision", "collision_at_fault", "lane_violation",
                                    "off_road", "wrong_way")
    assert OPEN_EVENT_METRICS == ("collision", "lane_violation")


def test_rates_per_family_and_the_flag_above_5_percent():
    records = [closed("expert", "roundabout", s, lane_violation=float(s < 10)) for s in range(10)]
    # intersection: 1 of 20 episodes (5%: not above the limit), the rest clean
    records += [closed("expert", "intersection", s, lane_violation=float(s == 0))
                for s in range(20)]
    # other agents, failed episodes and NaN values do not count
    records += [closed("sa-nmp", "intersection", s, lane_violation=1.0) for s in range(5)]
    records += [closed("expert", "intersection", 99, status="failed", lane_violation=1.0)]
    records += [closed("expert", "intersection", 98, lane_violation=math.nan)]
    rates = expert_rates(records)
    assert rates[("closed-reactive", "roundabout")]["lane_violation"] == (1.0, 10)
    assert rates[("closed-reactive", "intersection")]["lane_violation"] == (0.05, 20)
    assert rates[("closed-reactive", "intersection")]["collision"] == (0.0, 21)
    assert "progress_m" not in rates[("closed-reactive", "roundabout")]
    lines = expert_lines(records)
    assert lines[0].startswith("Expert rate of every event metric")
    rb = next(x for x in lines if x.startswith("- closed-reactive, roundabout"))
    assert "(10 episodes)" in rb and "lane_violation 1.000 (FLAG)" in rb
    it = next(x for x in lines if x.startswith("- closed-reactive, intersection"))
    assert "lane_violation 0.050" in it and "FLAG" not in it
    flags = [x for x in lines if x.startswith("- FLAG")]
    assert flags == ["- FLAG lane_violation, closed-reactive, roundabout: the expert's rate is "
                     "1.000 > 0.05; a metric the expert fails does not discriminate"]


def test_open_loop_rates_are_frame_weighted():
    def open_rec(seed: int, frames: float, lane: float) -> dict:
        return {"agent": "expert", "mode": "open", "family": "merge", "seed": seed,
                "status": "ok", "metrics": {"frames": frames, "collision": 0.0,
                                            "lane_violation": lane, "l2_1s": 0.3}}

    records = [open_rec(0, 30.0, 0.0), open_rec(1, 10.0, 0.4)]
    rates = expert_rates(records)[("open", "merge")]
    assert rates["lane_violation"] == (0.1, 2)  # (30 * 0 + 10 * 0.4) / 40
    assert set(rates) == {"collision", "lane_violation"}
    (line,) = [x for x in expert_lines(records) if x.startswith("- open")]
    assert line == "- open, merge (2 logs): collision 0.000, lane_violation 0.100 (FLAG)"


def test_no_expert_records_no_lines():
    assert expert_lines([closed("sa-nmp", "highway", 0, collision=1.0)]) == []
    assert expert_lines([closed("expert", "highway", 0, status="failed")]) == []
    assert expert_lines([]) == []
