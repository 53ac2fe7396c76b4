"""End to end on the real PAD-v0 with the smoke suite: the CLI in a subprocess (pdm-closed too),
resume after kill -9, and Ctrl-C (no traceback, the records kept, the resume command printed and
working)."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time

import pytest

from pad_sim.bench.records import read_records
from pad_sim.bench.suite import load_suite
from pad_sim.config import REPO_ROOT

SMOKE = load_suite("smoke")


def _default_sigint() -> None:
    # a shell's background job (`pytest ... &`) ignores SIGINT, and an ignored SIGINT is
    # inherited: the CLI would never see the test's Ctrl-C
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pad_sim.bench", *args], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


def test_cli_smoke(tmp_path):
    out = tmp_path / "run"
    spec = tmp_path / "dense-map.toml"
    spec.write_text('name = "dense-map"\nnetwork = "dense"\n[map]\nweight = 2.0\n')
    p = cli("--agent", "constant-velocity", "--agent", str(spec), "--suite", "smoke",
            "--episodes", "1", "--out", str(out), "--no-progress")
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert "constant-velocity" in stdout and "dense-map" in stdout and "at fault" in stdout
    rows = json.loads((out / "summary.json").read_text())
    modes = {r["mode"] for r in rows if r["scenario"] == "all"}
    assert modes == {"open", "closed-nonreactive", "closed-reactive"}
    assert {r["agent"] for r in rows} == {"constant-velocity", "dense-map"}
    records = read_records(out / "records.jsonl")
    assert len(records) == 6 and all(r["status"] in ("ok", "excluded") for r in records), records
    # records key on the spec's name and carry the spec; the agent without weights carries None
    want = {"constant-velocity": None, "dense-map": {
        "name": "dense-map", "network": "dense", "description": "",
        "forecast": {"weight": 0.0, "score_threshold": 0.3, "margin_m": 2.5, "growth_mps": 0.0,
                     "occupancy_weight": 0.0},
        "map": {"weight": 2.0, "margin_m": 0.5, "threshold": 0.5}}}
    assert all(r["planner"] == want[r["agent"]] for r in records)
    assert {r["stats"].get("map_cost_weight") for r in records if r["agent"] == "dense-map"
            and r["status"] == "ok"} == {2.0}
    run = json.loads((out / "run.json").read_text())
    weights = run["provenance"]["agents"]
    assert weights["constant-velocity"] == {"weights_sha256": None, "weights_version": None}
    assert weights["dense-map"]["weights_version"] == 7
    assert {r["provenance"]["weights_sha256"] for r in records if r["agent"] == "dense-map"} == {
        weights["dense-map"]["weights_sha256"]}
    assert (out / "report.md").exists() and (out / "rates.png").exists()
    assert (out / "logs" / "highway-0.npz").exists()


def test_cli_smoke_pdm_closed(tmp_path):
    out = tmp_path / "run"
    p = cli("--agent", "pdm-closed", "--agent", "constant-velocity", "--suite", "smoke",
            "--episodes", "1", "--mode", "closed-reactive", "--mode", "closed-nonreactive",
            "--out", str(out), "--no-progress", "--no-board")
    _, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    records = [r for r in read_records(out / "records.jsonl") if r["agent"] == "pdm-closed"]
    assert {r["mode"] for r in records} == {"closed-reactive", "closed-nonreactive"}
    assert all(r["status"] == "ok" and r["metrics"]["progress_ratio"] > 0.5 for r in records)
    text = (out / "report.md").read_text()
    section = text.split("## Paired against `constant-velocity`")[1].split("## ")[0]
    assert "| `pdm-closed` |" in section


def test_resume_after_kill_9(tmp_path):
    out = tmp_path / "run"
    args = ("--agent", "constant-velocity", "--agent", "expert", "--mode", "closed-reactive",
            "--suite", "smoke", "--episodes", "4", "--out", str(out), "--no-progress")
    p = cli(*args, start_new_session=True)
    path = out / "records.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and p.poll() is None:
        if path.exists() and path.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run finished before it could be killed"
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    before = read_records(path)
    assert 2 <= len(before) < 8
    q = cli(*args, "--resume")
    _, stderr = q.communicate(timeout=300)
    assert q.returncode == 0, stderr
    after = read_records(path)
    keys = [r["key"] for r in after]
    assert len(keys) == len(set(keys)) == 8  # 2 agents x 4 seeds, no duplicates
    assert after[: len(before)] == before  # finished episodes kept as they were


@pytest.mark.parametrize("backend", ["process", "inline"])
def test_ctrl_c_keeps_the_records_and_ends_with_the_resume_command(tmp_path, backend):
    out = tmp_path / "run"
    args = ["--agent", "constant-velocity", "--agent", "expert", "--mode", "closed-reactive",
            "--suite", "smoke", "--episodes", "4", "--backend", backend, "--workers", "2",
            "--out", str(out), "--no-progress", "--no-board"]
    p = cli(*args, start_new_session=True)
    path = out / "records.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and p.poll() is None:
        if path.exists() and path.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run finished before it could be interrupted"
    os.killpg(p.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole process group
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    before = read_records(path)
    assert 2 <= len(before) < 8
    lines = stderr.strip().splitlines()
    assert lines[-2] == (f"interrupted: the {len(before)} records written so far are kept in "
                         f"{path}; resume with:")
    resume = lines[-1]
    assert resume == "python -m pad_sim.bench " + shlex.join(
        [*(a for a in args if a not in ("--out", str(out))), "--out", str(out), "--resume"])
    if backend == "inline":
        return  # the process backend's run resumes below
    command = shlex.split(resume)
    assert command[:3] == ["python", "-m", "pad_sim.bench"]
    q = cli(*command[3:])
    _, stderr = q.communicate(timeout=300)
    assert q.returncode == 0, stderr
    after = read_records(path)
    assert len({r["key"] for r in after}) == len(after) == 8
    assert after[: len(before)] == before
