"""Tiny expert logs for the training tests.

``tiny_logs`` (session-scoped): a folder of a few short logs. It uses the ENV recorder
(``python -m pad_sim.envs.record``, short episodes) when PAD_TRAIN_TEST_RECORDER=1, else
hand-built straight-road logs (``train_fixtures.synthetic_log``): a 3-lane road along +x, the ego
and three other vehicles at constant speeds. Both go through the same ``frames.observe`` path.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from train_fixtures import synthetic_log


@pytest.fixture(scope="session")
def tiny_logs(tmp_path_factory) -> Path:
    """Folder with 5 tiny logs: seeds 0-3 (train), 4 (validation, seed % 5 == 4), plus one
    log where the expert collided (seed 9, must be excluded)."""
    root = tmp_path_factory.mktemp("logs")
    if os.environ.get("PAD_TRAIN_TEST_RECORDER") == "1":
        subprocess.run(
            [sys.executable, "-m", "pad_sim.envs.record", "--scenario", "highway", "--seeds", "0:5",
             "--out", str(root), "--set", "duration_s=6"],
            check=True,
        )
    else:
        for seed in range(5):
            synthetic_log(seed).save(root / f"highway_{seed:03d}.npz")
    synthetic_log(9, collide=True).save(root / "highway_009.npz")
    return root
