"""Every diagnostic runs as ``python -m pad_sim.diagnostics.NAME`` and every speed benchmark as
``python benchmarks/NAME.py`` (subprocesses, tiny budgets); nothing imports through ``sys.path``
edits; the golden frame says where its log is missing."""

from __future__ import annotations

import importlib
import pkgutil
import re
import subprocess
import sys

import pytest

import pad_sim.diagnostics
from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import golden_frame

HELPERS = {"common", "golden_frame"}
"""Modules of pad_sim.diagnostics that are shared code, not entry points."""
DIAGNOSTICS = sorted(m.name for m in pkgutil.iter_modules(pad_sim.diagnostics.__path__)
                     if m.name not in HELPERS)
BENCHMARKS = sorted(p.stem for p in (REPO_ROOT / "benchmarks").glob("*.py"))


def _run(cmd: list[str], timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def test_the_diagnostics_are_the_documented_ones():
    assert DIAGNOSTICS == ["attention_study", "before_after", "cost", "detection_ap",
                           "expert_safety", "failure_taxonomy",
                           "forecast_coverage", "forecast_errors", "forecast_sweep",
                           "lattice", "lead_response", "mask_coverage", "mask_gradients",
                           "matched_compute", "open_loop_checkpoints",
                           "oracle_wrong_way", "safety_table", "study_bench"]
    for name in DIAGNOSTICS:  # the package docstring lists each one
        assert f"pad_sim.diagnostics.{name}`" in pad_sim.diagnostics.__doc__, name


@pytest.mark.parametrize("name", DIAGNOSTICS)
def test_diagnostic_entry_point_parses_its_command_line(name):
    assert callable(importlib.import_module(f"pad_sim.diagnostics.{name}").main)
    p = _run([sys.executable, "-m", f"pad_sim.diagnostics.{name}", "--help"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.startswith("usage: ")


@pytest.mark.parametrize("name", BENCHMARKS)
def test_speed_benchmark_parses_its_command_line(name):
    p = _run([sys.executable, str(REPO_ROOT / "benchmarks" / f"{name}.py"), "--help"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage: " in p.stdout


def test_expert_safety_on_one_seed():
    p = _run([sys.executable, "-m", "pad_sim.diagnostics.expert_safety", "--seeds", "0:1",
              "--families", "merge", "--drivers", "idm,yielding"])
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [line.split() for line in p.stdout.splitlines() if line.startswith("merge")]
    assert [r[1] for r in rows] == ["idm", "yielding"]
    assert all(r[2].endswith("/1") and r[3].endswith("/1") for r in rows)
    bad = _run([sys.executable, "-m", "pad_sim.diagnostics.expert_safety", "--seeds", "3:3"])
    assert bad.returncode != 0 and "HI > LO" in bad.stderr


def test_env_speed_tiny():
    p = _run([sys.executable, str(REPO_ROOT / "benchmarks" / "env_speed.py"), "--rounds", "1",
              "--steps", "2", "--vehicles", "4"])
    assert p.returncode == 0, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("pad_step_over_highway_step: ") and float(last.split()[-1]) > 0


def test_sampler_speed_tiny():
    p = _run([sys.executable, str(REPO_ROOT / "benchmarks" / "sampler_speed.py"), "--repeats",
              "3", "--num-samples", "50"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "N=50 " in p.stdout
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("sample_and_score_ms_median: ") and float(last.split()[-1]) > 0


def test_backend_throughput_tiny():
    p = _run([sys.executable, str(REPO_ROOT / "benchmarks" / "backend_throughput.py"), "--quick",
              "--episodes", "1", "--workers", "1"], timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines[:2]] == ["inline", "process"]
    assert all("failed=0" in line for line in lines[:2])
    assert lines[-1].startswith("process_over_inline_throughput: ")


def test_no_module_edits_sys_path():
    """Tests, scripts and the package import the installed package, never through sys.path."""
    edit = re.compile(r"sys\.path\.(insert|append|extend)\(|sys\.path\s*\+?=")
    found = [f"{path.relative_to(REPO_ROOT)}:{n}"
             for folder in ("pad_sim", "tests", "benchmarks")
             for path in sorted((REPO_ROOT / folder).rglob("*.py"))
             for n, line in enumerate(path.read_text().splitlines(), 1) if edit.search(line)]
    assert found == []


def test_golden_frame_names_a_missing_log(tmp_path):
    missing = tmp_path / "frame_log.npz"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        golden_frame.frame(missing)
    obs, info = golden_frame.frame()  # the checkout's log: the golden step, observed
    assert obs.ndim == 3 and info["ego_speed_mps"] > 0
