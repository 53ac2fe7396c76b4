"""Agent cards: the shipped cards (one version each), where every version's card lives, and the
archived versions copied out of git history at ARCHIVE_COMMIT (skipped where it is out of reach)."""

from __future__ import annotations

import re
import subprocess

import pytest

from pad_sim.agents import cards
from pad_sim.agents.cards import (
    AGENTS_DIR,
    ARCHIVE_COMMIT,
    ARCHIVED_VERSIONS,
    EXPECTED,
    NOT_KEPT,
    CardError,
    archive_reachable,
    archived_card,
    archived_versions,
    card_info,
    card_path,
    current_version,
    load_card,
    sha256_of,
)
from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.config import REPO_ROOT

SHIPPED = sorted(EXPECTED)
CURRENT = 7
needs_history = pytest.mark.skipif(
    not archive_reachable(), reason=f"git history at {ARCHIVE_COMMIT[:12]} is not reachable")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder for the archived cards (PAD_CACHE)."""
    monkeypatch.setenv("PAD_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_the_learned_agents_are_the_cards_expected_networks():
    assert SHIPPED == sorted(SHIPPED_LEARNED) == sorted(
        ["dense", "nmp", "road-mask", "vehicle-mask", "sa-nmp", "proximity-mask"])
    assert EXPECTED["sa-nmp"] == {"mask": "learned", "backbone": "cross-scale"}
    assert EXPECTED["nmp"] == {"mask": "none", "backbone": "nmp"}


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_card_is_the_current_version_and_verifies(name):
    from pad_sim.agents.learned import load_weights

    path = AGENTS_DIR / f"{name}.toml"
    assert card_path(name) == card_path(name, CURRENT) == path
    assert current_version(name) == CURRENT
    card = load_card(path)
    assert card.name == name and card.version == CURRENT
    assert card.weights == f"{name}/v{CURRENT}.pt"
    assert sha256_of(path.parent / card.weights) == card.sha256
    assert re.fullmatch(r"[0-9a-f]{40}", card.provenance["commit"])
    assert card_info(name) == {"path": str(path), "sha256": card.sha256, "version": CURRENT}
    assert load_weights(card, path).config.mask == EXPECTED[name]["mask"]
    # agents/ holds one version: the card and its weights, nothing else of this agent
    assert sorted(p.name for p in (AGENTS_DIR / name).iterdir()) == [f"v{CURRENT}.pt"]


def test_current_version_reads_the_card(tmp_path):
    (tmp_path / "sa-nmp.toml").write_text('name = "sa-nmp"\nversion = 3\n')
    (tmp_path / "dense.toml").write_text('name = "dense"\n')  # a card from before versions
    assert current_version("sa-nmp", tmp_path) == 3
    assert current_version("dense", tmp_path) is None
    assert current_version("nmp", tmp_path) is None  # no card
    assert current_version("expert") is None


def test_versions_are_archived_not_kept_or_current():
    assert ARCHIVED_VERSIONS == (1, 2, 3, 4, 6, 8) and set(NOT_KEPT) == {5}
    # below the shipped version each one is archived or was not kept; above it, a version
    # exported beside the shipped one, for the agents that have it
    older = [v for v in ARCHIVED_VERSIONS if v < CURRENT]
    assert sorted([*older, *NOT_KEPT, CURRENT]) == list(range(1, CURRENT + 1))
    assert archived_versions("dense") == (1, 2, 3, 4, 6, 8)
    assert archived_versions("sa-nmp") == (1, 2, 3, 4, 6)
    with pytest.raises(ValueError, match=r"no version 99; versions: \[1, 2, 3, 4, 6, 7\]"):
        card_path("sa-nmp", 99)
    with pytest.raises(ValueError, match=r"no version 8; versions: \[1, 2, 3, 4, 6, 7\]"):
        card_path("sa-nmp", 8)  # v8 was exported beside v7 for dense only
    with pytest.raises(ValueError, match="v5 was not kept: the occupancy header"):
        card_path("dense", 5)
    assert card_info("expert") is None and card_info("sa-nmp", 99) is None


def test_archive_reachable_needs_a_checkout_with_the_commit(tmp_path):
    assert not archive_reachable(root=tmp_path)  # no git checkout
    assert not archive_reachable("0" * 40)  # no such commit here


def test_without_history_an_archived_version_names_the_commit(cache, monkeypatch):
    monkeypatch.setattr(cards, "archive_reachable", lambda *a, **k: False)
    with pytest.raises(CardError, match=rf"version 4 of 'sa-nmp' is not shipped; it lives in "
                                        rf"git history at commit {ARCHIVE_COMMIT}.*"
                                        rf"git checkout {ARCHIVE_COMMIT[:12]}"):
        card_path("sa-nmp", 4)
    assert card_info("sa-nmp", 4) is None
    assert not cache.exists()  # nothing half-copied


@needs_history
def test_an_archived_version_is_copied_out_of_history_into_the_cache(cache, monkeypatch):
    path = card_path("sa-nmp", 4)
    assert path == cache / "archive" / ARCHIVE_COMMIT[:12] / "sa-nmp" / "v4.toml"
    want = subprocess.run(["git", "-C", str(REPO_ROOT), "show",
                           f"{ARCHIVE_COMMIT}:agents/sa-nmp/v4.toml"],
                          capture_output=True, check=True).stdout
    assert path.read_bytes() == want
    card = load_card(path)
    assert card.version == 4 and card.weights == "v4.pt" and not card.model.occupancy_head
    assert card.sha256 == "3b5eb46e4091baf57dbd44cd20bd2cc15a8946940f7c5b46493b9d059fde3fc5"
    assert sha256_of(path.parent / "v4.pt") == card.sha256
    assert card_info("sa-nmp", 4) == {"path": str(path), "sha256": card.sha256, "version": 4}
    assert card.sha256 != card_info("sa-nmp")["sha256"]
    # a second use reads the cache, without git
    monkeypatch.setattr(cards, "archive_reachable", lambda *a, **k: False)
    assert archived_card("sa-nmp", 4) == path


@needs_history
def test_each_archived_version_is_read_at_its_own_commit(cache, monkeypatch, tmp_path):
    """ARCHIVES maps a version to the commit that holds it (a version exported beside the
    shipped one lives at the commit that added it): the copy comes from that commit, into that
    commit's cache folder, and the hint names it."""
    head = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # v7 is in HEAD's tree as the shipped card's weights; as an archived version it is found at
    # ARCHIVE_COMMIT (whose tree has agents/<name>/v7.toml), once ARCHIVES names it
    monkeypatch.setitem(cards.ARCHIVES, 7, ARCHIVE_COMMIT)
    empty = tmp_path / "agents"  # no shipped card: v7 is not the current version here
    empty.mkdir()
    path = card_path("dense", 7, empty)
    assert path == cache / "archive" / ARCHIVE_COMMIT[:12] / "dense" / "v7.toml"
    assert load_card(path).sha256 == load_card(AGENTS_DIR / "dense.toml").sha256
    # v8 of dense was exported beside v7 and lives at its own commit, not at ARCHIVE_COMMIT
    path = card_path("dense", 8)
    assert path == cache / "archive" / cards.ARCHIVES[8][:12] / "dense" / "v8.toml"
    card = load_card(path)
    assert card.version == 8 and card.weights == "v8.pt" and card.model.plan_upsample == "resize"
    assert card.sha256 == "ad9adec4b83aa6d31969076cfeb23ad505d7bd35e42d29a2726569feebdd344f"
    assert sha256_of(path.parent / "v8.pt") == card.sha256
    monkeypatch.setitem(cards.ARCHIVES, 9, head)  # a version at a commit without its files
    with pytest.raises(CardError, match=rf"version 9 of 'dense' is not shipped; it lives in git "
                                        rf"history at commit {head}.*git show failed"):
        card_path("dense", 9, empty)
    assert not (cache / "archive" / head[:12] / "dense" / "v9.toml").exists()
