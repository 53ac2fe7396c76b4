"""The seed protocol: splits disjoint, every shipped suite inside its split (the once-per-release
`final` suite in FINAL), training data too."""

from __future__ import annotations

import itertools
import tomllib

import pytest

from pad_sim.bench.suite import SUITES_DIR, load_suite
from pad_sim.config import REPO_ROOT
from pad_sim.splits import FINAL, SPLITS, SUITE_SPLIT, TEST, TRAIN, split_of


def test_splits_are_disjoint_and_named():
    for (a, ra), (b, rb) in itertools.combinations(SPLITS.items(), 2):
        assert not set(ra) & set(rb), (a, b)
    assert split_of(0) == "demo" and split_of(105) == "test" and split_of(500) == "dev"
    assert split_of(1000) == "train" and split_of(399) == "test" and split_of(400) == "final"
    assert split_of(499) == "final" and (TEST.start, TEST.stop) == (100, 400)
    assert (FINAL.start, FINAL.stop) == (400, 500)
    with pytest.raises(ValueError, match="no split"):
        split_of(-1)


def test_every_shipped_suite_draws_from_its_split():
    names = sorted(p.stem for p in SUITES_DIR.glob("*.toml"))
    assert set(names) == set(SUITE_SPLIT), "a new suite needs its split in pad_sim.splits"
    for name in names:
        suite = load_suite(name)
        split = SPLITS[SUITE_SPLIT[name]]
        for spec in suite.scenarios:
            assert all(s in split for s in suite.seeds(spec)), (name, spec.name)
    test = load_suite("test")
    assert all(len(test.seeds(spec)) >= 25 for spec in test.scenarios)
    assert {spec.family for spec in test.scenarios} == {"highway", "merge", "roundabout",
                                                       "intersection"}


def test_shipped_training_data_are_train_seeds():
    import re

    cards = sorted((REPO_ROOT / "agents").glob("*.toml"))
    assert len(cards) == 6
    for path in cards:  # the recorded seed ranges (pad_sim.train.recipes records them)
        training = tomllib.loads(path.read_text())["training"]
        text = training["data_command"] + " " + training["data_seeds"]
        ranges = [range(int(a), int(b)) for a, b in re.findall(r"\b(\d{3,}):(\d{3,})\b", text)]
        assert ranges, path.name
        assert all(s in TRAIN for r in ranges for s in r), (path.name, ranges)
    dense = tomllib.loads((REPO_ROOT / "agents" / "dense.toml").read_text())["training"]
    assert "1040:1290" in dense["data_command"] and "1040:1390" in dense["data_seeds"]  # v3


def test_the_final_suite_is_25_seeds_per_family_all_in_final():
    final = load_suite("final")
    assert SUITE_SPLIT["final"] == "final"
    assert {spec.family for spec in final.scenarios} == {"highway", "merge", "roundabout",
                                                        "intersection"}
    for spec in final.scenarios:
        assert final.seeds(spec) == list(range(400, 425)), spec.name
        assert all(split_of(s) == "final" and s in FINAL for s in final.seeds(spec))
    study = load_suite("final-study")  # the attention study's pre-registered final: all of it
    for spec in study.scenarios:
        assert study.seeds(spec) == list(FINAL), spec.name
    others = {s for name in SUITE_SPLIT if SUITE_SPLIT[name] != "final"
              for spec in load_suite(name).scenarios for s in load_suite(name).seeds(spec)}
    assert not others & set(FINAL)  # no suite of another split touches the final seeds
