"""The speed scripts of issue 31 run end to end on tiny budgets (subprocesses): the plan
profile's tables and its JSON, the env step profile's parts, the throughput table per worker
count. No timing is asserted: only what the scripts print and write."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pad_sim.config import REPO_ROOT

BENCH = REPO_ROOT / "benchmarks"


def _run(args: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                       check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    return p


def _table(text: str, heading: str) -> dict[str, list[str]]:
    """The markdown table under the line starting with ``heading``: {first cell: other cells}."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(heading))
    rows = {}
    for line in lines[start + 1:]:
        if not line.strip():
            if rows:
                break
            continue
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not set(cells[0]) <= {"-"}:
            rows[cells[0]] = cells[1:]
    return rows


def test_plan_profile_tiny(tmp_path):
    out = tmp_path / "profile.json"
    p = _run([str(BENCH / "plan_profile.py"), "--agent", "sa-nmp", "--agent", "dense-driving",
              "--repeats", "1", "--frames", "1", "--out", str(out)])
    for heading in ("### golden frame", "### 1 smoke-episode frames"):
        rows = _table(p.stdout, heading)
        assert rows["part [ms]"] == ["`sa-nmp`", "`dense-driving`"]
        # the parts each agent runs, and only those: sa-nmp has a mask net and no forecast
        # terms; dense-driving no mask net, the occupancy header and both added terms
        sa, dd = ({k.strip("*"): float(v[i].strip("*+")) for k, v in rows.items()
                   if k != "part [ms]"} for i in (0, 1))
        assert sa["mask net"] > 0 and sa["forecast boxes"] == 0 and sa["occupancy header"] == 0
        assert dd["mask net"] == 0 and dd["occupancy header"] > 0 and dd["forecast boxes"] > 0
        assert sa["detection header"] == 0 < dd["detection header"]  # only where it is used
        for col in (sa, dd):
            assert col["sampling"] > 0 and col["scoring"] > 0 and col["whole plan"] > 0
            parts = sum(v for k, v in col.items() if not k.startswith(("parts'", "whole",
                                                                       "gap", "plan /")))
            assert abs(parts - col["parts' sum"]) < 0.05  # the sum row sums the part rows
        assert sa["plan / `sa-nmp`'s"] == 1.0
    raw = json.loads(out.read_text())
    assert raw["repeats"] == 1 and set(raw["timings_ms"]) == {
        "golden frame", "1 smoke-episode frames (mean per frame)"}
    assert set(raw["timings_ms"]["golden frame"]) == {"sa-nmp", "dense-driving"}
    assert len(raw["timings_ms"]["golden frame"]["sa-nmp"]["plan"]) == 1


def test_env_step_profile_tiny():
    p = _run([str(BENCH / "env_speed.py"), "--profile", "--vehicles", "6", "--rounds", "1",
              "--steps", "2", "--privileged"])
    rows = _table(p.stdout, "| part |")
    assert rows["road.act (IDM / MOBIL)"][0] == "highway-env"
    assert rows["LiDAR ray casting"][0] == "PAD"
    assert float(rows["expert rollout (copy, setup)"][1]) > 0  # privileged: the rollout ran
    assert float(rows["expert rollout: road.act"][1]) > 0  # its traffic counted apart
    assert float(rows["**whole step, plain**"][1].strip("*")) > 0
    assert "6 IDM vehicles, privileged, median of 2 steps" in p.stdout


def test_traffic_act_prints_both_roads_and_the_ratios():
    p = _run([str(BENCH / "traffic_act.py"), "--vehicles", "6", "--rounds", "2", "--steps", "2"])
    assert "6 vehicles, 2 rounds x 2 steps" in p.stdout
    for kind in ("plain", "pad"):
        assert any(line.split()[:2] == [kind, "road.act"] for line in p.stdout.splitlines())
    ratios = dict(line.split(": ") for line in p.stdout.splitlines() if "_over_" in line)
    assert set(ratios) == {"act_pad_over_plain", "step_pad_over_plain"}
    assert all(float(v) > 0 for v in ratios.values())


def test_backend_throughput_table_per_worker_count():
    p = _run([str(BENCH / "backend_throughput.py"), "--quick", "--episodes", "1", "--workers",
              "1", "--workers", "2"])
    rows = [line for line in p.stdout.splitlines() if line.startswith("| ")]
    assert [r.split("|")[1:3] for r in rows[1:]] == [[" inline ", " 1 "], [" process ", " 1 "],
                                                     [" process ", " 2 "]]
    assert rows[1].split("|")[-2].strip() == "1.00"  # inline over itself
    assert p.stdout.strip().splitlines()[-1].startswith("process_over_inline_throughput: ")


def test_plan_profile_against_a_baseline_revision(tmp_path):
    """--baseline HEAD: the committed code side by side with the working tree, checked to plan
    the same, with the before / after tables and the summary of ratios."""
    if subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True,
                      check=False).returncode:
        pytest.skip("not a git checkout")
    p = _run([str(BENCH / "plan_profile.py"), "--agent", "sa-nmp", "--agent", "sa-nmp-driving",
              "--repeats", "2", "--frames", "0", "--baseline", "HEAD", "--out",
              str(tmp_path / "p.json")])
    assert "checked: every agent's trajectory, cost volume and candidate costs equal HEAD's" \
        in p.stdout
    assert _table(p.stdout, "### golden frame: median of 2 rounds, 1 torch thread, before (HEAD)")
    rows = _table(p.stdout, "### golden frame: median of 2 rounds, 1 torch thread, whole plans")
    assert list(rows) == ["agent", "`sa-nmp`", "`sa-nmp-driving`"]
    assert rows["`sa-nmp-driving`"][-1].endswith(" of `sa-nmp`")
    assert rows["`sa-nmp`"][-1] == ""  # its reference, dense, is not in the run
    assert set(json.loads((tmp_path / "p.json").read_text())["timings_ms"]["golden frame"]) == {
        "sa-nmp", "sa-nmp-driving", "HEAD:sa-nmp", "HEAD:sa-nmp-driving"}
