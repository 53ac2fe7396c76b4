"""pad_sim.diagnostics.forecast_sweep: the variants are planner spec files in the run's folder,
and one smoke episode of the benchmark runs them beside the agent."""

from __future__ import annotations

import json
import subprocess
import sys

from pad_sim.agents import load_planner_spec
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.diagnostics.forecast_sweep import variant_specs, write_specs


def test_variant_specs_name_and_hold_every_term(tmp_path):
    specs = variant_specs(["dense", "sa-nmp"], [4.0, 10.0], [0.0, 0.75])
    assert [s.name for s in specs] == [
        "dense-forecast4", "dense-forecast4g0.75", "dense-forecast10", "dense-forecast10g0.75",
        "sa-nmp-forecast4", "sa-nmp-forecast4g0.75", "sa-nmp-forecast10",
        "sa-nmp-forecast10g0.75"]
    assert specs[1].network == "dense" and specs[1].forecast == ForecastCost(weight=4.0,
                                                                             growth_mps=0.75)
    assert not specs[1].map.enabled and specs[1].version is None
    paths = write_specs(specs, tmp_path / "planners")
    assert [load_planner_spec(p) for p in paths] == specs  # the files read back as written


def test_sweep_runs_the_spec_files_beside_the_agent(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pad_sim.diagnostics.forecast_sweep", "--weights", "4",
           "--growths", "0,1", "--agents", "dense", "--", "--suite", "smoke", "--mode",
           "closed-reactive", "--episodes", "1", "--no-progress"]
    p = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert sorted(f.name for f in (out / "planners").iterdir()) == [
        "dense-forecast4.toml", "dense-forecast4g1.toml"]
    recs = {json.loads(x)["agent"]: json.loads(x)
            for x in (out / "records.jsonl").read_text().splitlines()}
    assert set(recs) == {"dense", "dense-forecast4", "dense-forecast4g1"}
    assert recs["dense-forecast4g1"]["planner"]["forecast"]["growth_mps"] == 1.0
    assert recs["dense-forecast4"]["planner"]["forecast"]["weight"] == 4.0
    sha = recs["dense"]["provenance"]["weights_sha256"]
    assert sha and recs["dense-forecast4"]["provenance"]["weights_sha256"] == sha
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--out" in bad.stderr
