"""The lattice diagnostic (issue 29): its entry point, and every shipped agent's lattice on the
golden frame, pinned to its card's planning-header upsampling."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pad_sim.agents import make_agent
from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.cost_diagnostics import lattice_ratio
from pad_sim.diagnostics import golden_frame
from pad_sim.diagnostics.lattice import learned_slice

LATTICE_BAR = 0.05
"""Issue 29's bar: the phase pattern's std at most 5% of the slice's."""


def test_entry_point_writes_the_ratio_it_computes(tmp_path):
    out = tmp_path / "rows.jsonl"
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.lattice", "--agent", "dense",
                        "--out", str(out), "--table", str(tmp_path / "t.md")],
                       capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert rows[0]["kind"] == "header" and "dense" in rows[0]["agents"]
    (row,) = rows[1:]
    obs, info = golden_frame.frame()
    expected = lattice_ratio(learned_slice(make_agent("dense"), obs, info))
    assert row["family"] == "golden" and row["lattice_ratio"] == pytest.approx(expected)
    assert f"| dense | {expected:.3f} |" in (tmp_path / "t.md").read_text()


def test_a_missing_logs_folder_is_an_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.lattice", "--agent", "dense",
                        "--logs", str(tmp_path)], capture_output=True, text=True, timeout=120,
                       check=False)
    assert p.returncode == 2 and "no *.npz logs" in p.stderr


@pytest.mark.parametrize("name", SHIPPED_LEARNED)
def test_shipped_agent_lattice_follows_its_header(name):
    """A card with resize-convolution headers is under the bar on the golden frame; one with the
    paper's transposed convolutions is over it (v7: 0.20-0.38): when a card changes header,
    this test says whether the lattice went with it."""
    agent = make_agent(name)
    obs, info = golden_frame.frame()
    ratio = lattice_ratio(learned_slice(agent, obs, info))
    if agent.config.plan_upsample == "resize":
        assert ratio <= LATTICE_BAR, ratio
    else:
        assert ratio > LATTICE_BAR, ratio
