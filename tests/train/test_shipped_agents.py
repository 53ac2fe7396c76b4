"""The shipped weights under agents/: every learned agent has a card whose weights verify and
load, the cards name the exact commands, and all weights together stay small."""

from __future__ import annotations

import re

import pytest

from pad_sim.agents.learned import AGENTS_DIR, EXPECTED, load_card, load_weights
from pad_sim.bench.suite import load_suite, suite_names

SHIPPED = sorted(EXPECTED)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_card_verifies_and_loads(name):
    path = AGENTS_DIR / f"{name}.toml"
    card = load_card(path)
    assert card.name == name
    model = load_weights(card, path)  # checks the sha256
    assert model.config.mask == EXPECTED[name]["mask"]
    t = card.training
    assert "python -m pad_sim.train" in t.train_command and f"--agent {card.agent}" in (
        t.train_command)
    assert "python -m pad_sim.envs.record" in t.data_command
    assert t.train_steps and t.train_steps > 0
    assert "val_plan_l2_3s_m" in card.metrics and "val_sparsity" in card.metrics


def test_all_weights_together_are_small():
    total = sum(p.stat().st_size for p in AGENTS_DIR.rglob("*.pt"))
    assert 0 < total < 50e6


@pytest.mark.parametrize("name", SHIPPED)
def test_training_seeds_are_disjoint_from_every_suite(name):
    """The expert logs an agent learned from never share a seed with a benchmark episode."""
    card = load_card(AGENTS_DIR / f"{name}.toml")
    ranges = re.findall(r"--seeds (\d+):(\d+)", card.training.data_command)
    assert ranges, card.training.data_command
    train_seeds = set().union(*(range(int(a), int(b)) for a, b in ranges))
    for suite_name in suite_names():
        suite = load_suite(suite_name)
        bench = {s for spec in suite.scenarios for s in suite.seeds(spec)}
        assert not train_seeds & bench, (name, suite_name, sorted(train_seeds & bench)[:5])


def test_train_agents_script_names_its_choices(tmp_path):
    """scripts/train_agents.sh (how the shipped weights were made) refuses what it does not know
    with exit status 2 and says what it takes, before it trains or exports anything."""
    import os
    import subprocess

    script = AGENTS_DIR.parent / "scripts" / "train_agents.sh"
    env = dict(os.environ, RUNS=str(tmp_path / "runs"), LOGS=str(tmp_path / "logs"))
    for args, says in ((["bogus"], "usage"), (["train", "sa-nmpp"], "unknown agent sa-nmpp"),
                       (["export", "densee"], "unknown agent densee")):
        p = subprocess.run(["bash", str(script), *args], capture_output=True, text=True,
                           env=env, timeout=60)
        assert p.returncode == 2 and says in p.stderr, (args, p.returncode, p.stderr)
    assert not (tmp_path / "runs" / "sa-nmpp").exists()
