"""pad_sim.diagnostics.forecast_sweep: the variants are planner spec files in the run's folder."""

from __future__ import annotations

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


def test_sweep_needs_the_benchmark_out_folder():
    """The spec files go into the run's folder, so a sweep without one stops before running
    (the run itself: tests/agents/test_forecast_cost.py::test_sweep_script_runs_the_variants_
    beside_the_agent)."""
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.forecast_sweep", "--weights",
                        "4", "--agents", "dense", "--", "--suite", "smoke"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "give the benchmark an --out" in p.stderr
    bad = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.forecast_sweep", "--weights",
                          "4,x"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "comma-separated numbers" in bad.stderr
