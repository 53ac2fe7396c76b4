"""The layering (pyproject.toml [tool.importlinter]) holds, and breaks on a forbidden import."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINT = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([LINT, str(tree / "pyproject.toml"), "--no-cache"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory) -> Path:
    """A copy of the package and its contracts, to break on purpose."""
    tree = tmp_path_factory.mktemp("layering")
    shutil.copytree(ROOT / "pad_sim", tree / "pad_sim",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


def test_import_pad_sim_and_its_env_import_neither_torch_nor_ray():
    code = ("import sys, gymnasium, pad_sim, pad_sim.agents, pad_sim.envs.pad_env; "
            "gymnasium.make('PAD-v0'); "
            "bad = sorted({'torch', 'ray'} & set(sys.modules)); "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_the_contracts_hold_on_the_tree(tree_copy):
    out = _lint(tree_copy)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "broken" in out.stdout and " 0 broken" in out.stdout


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("pad_sim/envs/events.py", "import torch", "never import torch"),
    ("pad_sim/grid.py", "import pad_sim.bench.records", "layers"),
    ("pad_sim/envs/labels.py", "from pad_sim.agents import registry", "layers"),
    ("pad_sim/bench/suite.py", "from pad_sim.agents.learned import LearnedAgent",
     "public interface"),
])
def test_a_forbidden_import_breaks_a_contract(tree_copy, module, line, contract):
    path = tree_copy / module
    original = path.read_text()
    path.write_text(original + f"\n{line}  # noqa\n")
    try:
        out = _lint(tree_copy)
    finally:
        path.write_text(original)
    assert out.returncode != 0
    broken = out.stdout[out.stdout.index("Broken contracts"):]
    assert contract in broken, broken
