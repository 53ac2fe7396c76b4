"""Issue 30 items 1-2: the gradient probe (python -m pad_sim.diagnostics.mask_gradients) and the
benchmark-side mask coverage (python -m pad_sim.diagnostics.mask_coverage) on a recorded log with
the shipped sa-nmp; the probe's table from known per-batch numbers."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import pytest

from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import mask_gradients as mg
from pad_sim.train.losses import MASK_TERMS


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=600)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe_logs")
    r = _run("pad_sim.envs.record", "--scenario", "highway", "--seeds", "1000:1001", "--out",
             str(root), "--set", "duration_s=5.5", "--set", "vehicles_count=8", "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    return root


def test_summarise_scales_the_sparsity_row_and_takes_medians():
    batches = [{**{f"mask_grad_{t}": 1.0 for t in MASK_TERMS},
                **{f"mask_grad_sign_{t}": 0.5 for t in MASK_TERMS}} for _ in range(3)]
    batches[0]["mask_grad_reweight"] = 4.0
    batches[1]["mask_grad_reweight"] = 8.0
    batches[2]["mask_grad_sign_plan"] = -1.0
    row = mg.summarise(batches, 2.0, 0.9)
    assert row["sparsity_norm"] == 2.0 and row["sparsity_norm_range"] == [2.0, 2.0]
    assert row["reweight_norm"] == 4.0 and row["reweight_norm_range"] == [1.0, 8.0]
    assert row["reweight_over_sparsity"] == 2.0
    assert row["reweight_over_sparsity_range"] == [0.5, 4.0]
    assert row["plan_over_detection"] == 0.5 and row["plan_sign"] == pytest.approx(0.0)
    assert row["gamma0"] == pytest.approx(0.1) and row["batches"] == 3
    assert "| 2 | 0.9 | 1 (+0.00) |" in mg.table([row])


def test_corridor_push_is_a_descent_steps_lift_of_the_corridor_in_gradient_sds():
    import numpy as np

    from pad_sim.train.tasks import corridor_push

    corridor = np.array([[[True, True], [False, False]]] * 3)
    grad = np.array([[[-1.0, -1.0], [1.0, 1.0]],   # descent raises the corridor: +2 sd
                     [[2.0, 2.0], [-2.0, -2.0]],   # lowers it: -2 sd, whatever the scale
                     [[0.5, 0.5], [0.5, 0.5]]])    # uniform: no direction, not counted
    assert corridor_push(grad, corridor) == pytest.approx(0.0)
    assert corridor_push(grad[:1], corridor[:1]) == pytest.approx(2.0)
    assert corridor_push(grad[1:], corridor[1:]) == pytest.approx(-2.0)
    no_corridor = np.zeros_like(corridor)
    assert corridor_push(grad, no_corridor) == 0.0
    # one corridor cell of four: (3 - (-1)) / sd
    g = np.array([[[-3.0, 1.0], [1.0, 1.0]]])
    c = np.array([[[True, False], [False, False]]])
    assert corridor_push(g, c) == pytest.approx(4.0 / g.std())


def test_the_probe_on_the_shipped_sa_nmp(logs, tmp_path):
    import re

    from pad_sim.agents.cards import card_path

    # the shipped card, copied out of agents/ with another version number: the record names
    # the --card's weights, not the shipped agent's
    shipped = card_path("sa-nmp")
    card = tmp_path / "card" / "sa-nmp.toml"
    card.parent.mkdir()
    card.write_text(re.sub(r"(?m)^version = \d+$", "version = 99", shipped.read_text()))
    weights = tmp_path / "card" / tomllib.loads(shipped.read_text())["weights"]
    weights.parent.mkdir(parents=True, exist_ok=True)
    weights.symlink_to(shipped.parent / tomllib.loads(shipped.read_text())["weights"])
    out = tmp_path / "probe.json"
    r = _run("pad_sim.diagnostics.mask_gradients", "--logs", str(logs), "--frames", "4",
             "--batch-size", "2", "--lambda-a", "2", "1", "--gamma1", "0.9", "0.5", "--out",
             str(out), "--card", str(card))
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["provenance"]["weights_version"] == 99
    assert len(data["frames"]) == 4 and data["loss_config"]["detach_reweight"] is False
    rows = data["rows"]
    # the defaults' row (LossConfig's lambda_A, gamma1 0.9), then each gamma1 x lambda_A
    assert [(r["lambda_a"], r["gamma1"]) for r in rows] == [(0.05, 0.9), (2.0, 0.9), (1.0, 0.9),
                                                            (2.0, 0.5), (1.0, 0.5)]
    assert rows[1]["sparsity_norm"] == pytest.approx(2 * rows[2]["sparsity_norm"], rel=1e-12)
    # where each term moves the mask: a number per term, the same for every lambda_A of a gamma1
    assert "plan: logits / A" in r.stdout
    # --keep probes a top-k mask at another budget; the shipped threshold mask has none
    bad = _run("pad_sim.diagnostics.mask_gradients", "--logs", str(logs), "--keep", "1.0")
    assert bad.returncode == 2 and "--keep needs a top-k mask" in bad.stderr
    bad = _run("pad_sim.diagnostics.mask_gradients", "--logs", str(logs), "--switch-tiles")
    assert bad.returncode == 2 and "--switch-tiles needs a top-k tile mask" in bad.stderr
    for t in MASK_TERMS:
        for key in (f"{t}_corridor", f"{t}_value_corridor"):
            assert all(-50 < row[key] < 50 for row in rows)
            assert rows[1][key] == rows[2][key]
    assert rows[1]["reweight_norm"] == rows[2]["reweight_norm"] == rows[0]["reweight_norm"]
    for row in rows:
        assert row["batches"] == 2 and row["sparsity_norm"] > 0
        # every per-cell loss is >= 0 and the mask rises with its logit: the reweighting and
        # the sparsity term push every cell they reach off
        assert row["reweight_sign"] == 1.0 and row["sparsity_sign"] == 1.0
        assert all(-1 <= row[f"{t}_sign"] <= 1 for t in MASK_TERMS)
    # gamma1 0.5 weighs the attended cells' losses less in the reweighting
    assert rows[3]["reweight_norm"] < rows[1]["reweight_norm"]
    assert "reweight / sparsity" in r.stdout


def test_mask_coverage_of_the_shipped_sa_nmp(logs, tmp_path):
    out = tmp_path / "cov.jsonl"
    r = _run("pad_sim.diagnostics.mask_coverage", "--logs", str(logs), "--every", "2", "--out",
             str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert rows[0]["kind"] == "header" and rows[0]["agent"] == "sa-nmp"
    frames = rows[1:]
    assert frames and all(r["family"] == "highway" for r in frames)
    for rec in frames:
        assert 0 <= rec["mask_corridor"] <= 1 and 0.5 < rec["mask_sparsity"] < 1
    assert "| all |" in r.stdout and "mask_corridor" in r.stdout
    dense = _run("pad_sim.diagnostics.mask_coverage", "--logs", str(logs), "--agent", "dense")
    assert dense.returncode == 2 and "has no mask" in dense.stderr
