"""The non-editable package: a wheel built from the checkout carries the scenario presets, the
suites and every agent card and weights version, and finds them with no checkout around."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from pad_sim.config import REPO_ROOT

pytestmark = pytest.mark.slow


def _copy_sources(dst: Path) -> None:
    """What a build reads (a copy: the build writes build/ and *.egg-info/ beside it)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "results", "*.egg-info")
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md"):
        shutil.copy2(REPO_ROOT / name, dst / name)
    for name in ("pad_sim", "envs", "benchmarks", "agents"):
        shutil.copytree(REPO_ROOT / name, dst / name, ignore=ignore)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    out = tmp_path_factory.mktemp("wheel")
    _copy_sources(src)
    cmd = [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-w", str(out), "-q"]
    if importlib.util.find_spec("setuptools") is not None:
        cmd.append("--no-build-isolation")  # offline and fast: the venv has setuptools
    subprocess.run(cmd, check=True, timeout=600, capture_output=True)
    (whl,) = out.glob("pad_sim-*.whl")
    return whl


def test_wheel_holds_presets_suites_cards_and_weights(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    data = "pad_sim/_data/"
    want = {data + p.relative_to(REPO_ROOT).as_posix() for p in [
        *(REPO_ROOT / "envs").glob("*.toml"), *(REPO_ROOT / "benchmarks").glob("*.toml"),
        *(REPO_ROOT / "agents").glob("*.toml"), *(REPO_ROOT / "agents").glob("*/v*.*")]}
    assert {data + "envs/highway.toml", data + "benchmarks/smoke.toml",
            data + "agents/sa-nmp.toml", data + "agents/sa-nmp/v1.pt"} <= want
    assert want <= names, sorted(want - names)
    assert "pad_sim/train/recipes.toml" in names  # the training chain, as data
    assert "pad_sim/train/recipes_v5.toml" in names  # the measured v5 chain, not shipped
    assert "pad_sim/train/recipes_v4.toml" in names  # the chain of the v4 weights
    assert "pad_sim/train/recipes_v6.toml" in names  # the chain of the v6 weights
    assert "pad_sim/train/recipes_v3.toml" in names  # the chain of the v3 weights
    assert "pad_sim/train/recipes_v2.toml" in names  # the chain of the v2 weights
    assert not any("results/" in n or n.endswith("_speed.py") for n in names)


def test_installed_package_finds_its_data_without_a_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = (
        "from pad_sim.config import data_dir\n"
        "from pad_sim.agents import make_agent\n"
        "from pad_sim.bench.suite import load_suite\n"
        "from pad_sim.envs.config import make_config\n"
        "from pad_sim.provenance import run_provenance\n"
        "assert all('_data' in str(data_dir(n)) for n in ('envs', 'agents', 'benchmarks'))\n"
        "load_suite('smoke'); make_config('intersection')\n"
        "assert make_agent('sa-nmp@v1').config.plan_ego is False\n"
        "assert run_provenance()['commit'] is None\n"
        "print('ok')\n")
    env = {**os.environ, "PYTHONPATH": str(site)}
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]
