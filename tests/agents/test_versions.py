"""Versioned weights: every version of every shipped learned agent keeps its card and loads; the
current card is the newest version's; ``NAME@vK`` / ``version=K`` pick an older one."""

from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest

from pad_sim.agents import make_agent
from pad_sim.agents.learned import EXPECTED, load_card, load_weights
from pad_sim.agents.versions import (
    AGENTS_DIR,
    NOT_KEPT,
    card_info,
    card_path,
    split_spec,
    versions,
)

SHIPPED = sorted(EXPECTED)


def test_split_spec():
    assert split_spec("sa-nmp") == ("sa-nmp", None)
    assert split_spec("sa-nmp@v12") == ("sa-nmp", 12)
    for bad in ("sa-nmp@1", "sa-nmp@v0", "sa-nmp@v", "@v1"):
        with pytest.raises(ValueError, match="NAME@vK"):
            split_spec(bad)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_version_has_a_card_with_its_commit_and_loads(name):
    have = versions(name)
    # every version from 1 on, but those measured and not kept (NOT_KEPT), which say why
    assert sorted(set(have) | set(NOT_KEPT)) == list(range(1, max(have) + 1)), have
    assert not set(have) & set(NOT_KEPT) and len(have) >= 2, have
    for k in NOT_KEPT:
        with pytest.raises(ValueError, match=f"v{k} was not kept"):
            card_path(name, k)
    for k in have:
        path = card_path(name, k)
        card = load_card(path)
        assert card.version == k and card.weights == f"v{k}.pt"
        assert re.fullmatch(r"[0-9a-f]{40}", card.provenance["commit"])
        assert load_weights(card, path).config.mask == EXPECTED[name]["mask"]  # sha256 checked


@pytest.mark.parametrize("name", SHIPPED)
def test_current_card_is_the_newest_version(name):
    newest = versions(name)[-1]
    current = tomllib.loads((AGENTS_DIR / f"{name}.toml").read_text())
    card = tomllib.loads(card_path(name, newest).read_text())
    assert current.pop("weights") == f"{name}/v{newest}.pt" and card.pop("weights") == \
        f"v{newest}.pt"
    assert current == card
    assert card_info(name)["sha256"] == card_info(f"{name}@v{newest}")["sha256"]


def test_an_older_version_loads_and_plans():
    old = make_agent("sa-nmp@v1")
    assert make_agent("sa-nmp", version=1).model.state_dict().keys() == \
        old.model.state_dict().keys()
    cfg = old.config
    obs = np.random.default_rng(0).random((cfg.in_channels, *cfg.grid.shape)).astype(np.float32)
    info = {"ego_speed_mps": 8.0, "ego_curvature_1pm": 0.0}
    old.reset(info)
    plan = old.act(obs, info)
    assert plan.shape == (6, 3) and np.isfinite(plan).all()
    assert card_info("sa-nmp@v1")["sha256"] != card_info("sa-nmp")["sha256"]


def test_unknown_version_names_the_versions():
    with pytest.raises(ValueError, match=r"no version 99 .*versions: \[1, 2"):
        make_agent("sa-nmp@v99")
    assert card_info("expert") is None and card_info("sa-nmp@v99") is None
