"""The shipped weights under agents/: every learned agent has a card whose weights verify and
load, the cards name the exact commands, and all weights together stay small. (That the commands
are the recipe's and its seeds are disjoint from every suite: tests/train/test_recipes.py.)"""

from __future__ import annotations

import pytest

from pad_sim.agents.cards import AGENTS_DIR, EXPECTED, load_card
from pad_sim.agents.learned import load_weights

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


def test_only_the_current_version_ships_and_it_is_small():
    """``agents/`` holds one card and one weights file per learned agent, the card's version,
    and all of them together stay under 16 MB (older versions live in git history)."""
    pts = sorted(AGENTS_DIR.rglob("*.pt"))
    assert sorted(p.parent.name for p in pts) == SHIPPED
    for p in pts:
        card = load_card(AGENTS_DIR / f"{p.parent.name}.toml")
        assert card.weights == f"{p.parent.name}/{p.name}" and p.stem == f"v{card.version}"
    assert not list(AGENTS_DIR.glob("*/*.toml"))  # no per-version cards
    assert 0 < sum(p.stat().st_size for p in pts) < 16e6
