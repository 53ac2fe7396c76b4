"""The shipped weights under agents/: every learned agent has a card whose weights verify and
load, the cards name the exact commands, and all weights together stay small. (That the commands
are the recipe's and its seeds are disjoint from every suite: tests/train/test_recipes.py.)"""

from __future__ import annotations

import pytest

from pad_sim.agents.learned import AGENTS_DIR, EXPECTED, load_card, load_weights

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
    """Each version's weights (``agents/<name>/v<k>.pt`` of every agent) stay under 16 MB and all
    of them together under 64 MB: the repository ships every version (v7: 12.4 MB, its wider
    occupancy header; v1 - v4: 7.6 MB each)."""
    per_version: dict[str, int] = {}
    for p in AGENTS_DIR.rglob("*.pt"):
        per_version[p.stem] = per_version.get(p.stem, 0) + p.stat().st_size
    assert per_version and all(0 < size < 16e6 for size in per_version.values()), per_version
    assert sum(per_version.values()) < 64e6
