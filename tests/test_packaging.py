"""The non-editable package: a wheel built from the checkout carries the scenario presets, the
suites, the shipped agent cards and weights and the named planner specs, and finds them with no
checkout around (where an archived weights version says which commit to check out)."""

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
            data + "agents/sa-nmp.toml", data + "agents/sa-nmp/v7.pt"} <= want
    assert want <= names, sorted(want - names)
    # one weights version ships: the older ones live in git history
    assert not any(n.startswith(data + "agents/") and n.endswith(("v1.pt", "v4.pt", "v6.pt"))
                   for n in names)
    specs = {f"pad_sim/planners/{n}-driving.toml" for n in
             ("dense", "nmp", "road-mask", "vehicle-mask", "sa-nmp", "proximity-mask")}
    assert {n for n in names if n.startswith("pad_sim/planners/")} == specs  # package data
    assert "pad_sim/train/recipes.toml" in names  # the training chain, as data
    assert not any(n.startswith("pad_sim/train/recipes_v") for n in names)  # frozen in history
    assert not any("results/" in n or n.endswith("_speed.py") for n in names)


def test_installed_package_finds_its_data_without_a_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = (
        "import numpy as np\n"
        "from pad_sim.config import data_dir\n"
        "from pad_sim.agents import make_agent, planner_spec_names\n"
        "from pad_sim.agents.cards import ARCHIVE_COMMIT, CardError\n"
        "from pad_sim.agents.spec import PLANNERS_DIR\n"
        "from pad_sim.bench.suite import load_suite\n"
        "from pad_sim.envs.config import make_config\n"
        "from pad_sim.provenance import run_provenance\n"
        f"site = {str(site)!r}\n"
        "assert all('_data' in str(data_dir(n)) for n in ('envs', 'agents', 'benchmarks'))\n"
        "assert str(PLANNERS_DIR).startswith(site), PLANNERS_DIR\n"
        "load_suite('smoke'); make_config('intersection')\n"
        "assert planner_spec_names() == ['dense-driving', 'nmp-driving', "
        "'proximity-mask-driving', 'road-mask-driving', 'sa-nmp-driving', "
        "'vehicle-mask-driving'], planner_spec_names()\n"
        "agent = make_agent('sa-nmp-driving')\n"
        "assert agent.name == 'sa-nmp-driving' and agent.forecast_cost.weight == 10.0\n"
        "assert agent.map_cost.weight == 10.0 and agent.config.occupancy_head\n"
        "c = agent.config\n"
        "obs = np.random.default_rng(0).random((c.in_channels, *c.grid.shape), np.float32)\n"
        "plan = agent.act(obs, {'ego_speed_mps': 8.0, 'ego_curvature_1pm': 0.0})\n"
        "assert plan.trajectory.shape == (6, 3) and plan.off_road is not None\n"
        "assert make_agent('sa-nmp@v7').name == 'sa-nmp@v7'\n"
        "try:\n"
        "    make_agent('sa-nmp@v4')\n"
        "    raise SystemExit('v4 loaded without a checkout')\n"
        "except CardError as e:\n"
        "    assert f'git checkout {ARCHIVE_COMMIT[:12]}' in str(e), e\n"
        "assert run_provenance()['commit'] is None\n"
        "print('ok')\n")
    env = {**os.environ, "PYTHONPATH": str(site), "PAD_CACHE": str(tmp_path / "cache")}
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]
