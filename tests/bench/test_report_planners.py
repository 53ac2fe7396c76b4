"""The report carries each learned planner's full spec, as a TOML file that runs it again."""

from __future__ import annotations

import re

from pad_sim.agents import load_planner_spec, named_planner_spec
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.agents.spec import PlannerSpec
from pad_sim.bench.report import planner_lines


def _record(agent, planner):
    return {"agent": agent, "planner": planner, "mode": "open"}


def test_the_planners_section_holds_each_spec_once_and_reloads_exactly(tmp_path):
    own = PlannerSpec(name="mine", network="dense", version=4,
                      forecast=ForecastCost(weight=3.5, growth_mps=0.25))
    driving = named_planner_spec("sa-nmp-driving")
    records = [_record("sa-nmp-driving", driving.to_dict()), _record("mine", own.to_dict()),
               _record("mine", own.to_dict()), _record("expert", None)]
    text = "\n".join(planner_lines(records))
    assert text.count("### `mine`") == 1 and "### `expert`" not in text
    blocks = dict(re.findall(r"### `([^`]+)`\n\n```toml\n(.*?)```", text, re.S))
    assert set(blocks) == {"mine", "sa-nmp-driving"}
    for name, want in (("mine", own), ("sa-nmp-driving", driving)):
        path = tmp_path / f"{name}.toml"
        path.write_text(blocks[name])
        assert load_planner_spec(path) == want  # every field, the version included


def test_no_section_without_learned_planners():
    assert planner_lines([_record("expert", None), _record("constant-velocity", None)]) == []


def test_the_report_has_the_expert_section_only_with_expert_records():
    from pad_sim.bench.report import expert_section

    rec = {"agent": "expert", "status": "ok", "mode": "closed-reactive", "family": "roundabout",
           "scenario": "roundabout", "metrics": {"lane_violation": 1.0, "collision": 0.0}}
    lines = expert_section([rec, dict(rec, metrics={"lane_violation": 1.0, "collision": 0.0})])
    assert lines[0] == "## The expert on the same episodes"
    text = "\n".join(lines)
    assert "roundabout" in text and "lane_violation" in text and "does not discriminate" in text
    assert expert_section([dict(rec, agent="dense")]) == []
