"""The attention study's pipeline end to end on a tiny budget: cards of a training seed ->
planner specs -> benchmark runs (subprocesses) -> the manifest -> the pre-registered analysis."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pad_sim.agents.cards import AGENTS_DIR, load_card
from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import attention_study, study_bench

SMOKE = REPO_ROOT / "benchmarks" / "smoke.toml"


@pytest.fixture
def cards(tmp_path):
    """A 'training seed' folder holding the shipped dense and sa-nmp cards (and weights)."""
    folder = tmp_path / "cards"
    folder.mkdir()
    for name in ("dense", "sa-nmp"):
        (folder / f"{name}.toml").write_bytes((AGENTS_DIR / f"{name}.toml").read_bytes())
        (folder / name).symlink_to(AGENTS_DIR / name)
    return folder


def test_specs_name_the_configuration_and_its_card(cards, tmp_path):
    specs = study_bench.write_specs(cards, 2, tmp_path / "out")
    assert set(specs) == {"dense", "sa-nmp"}
    text = specs["sa-nmp"].read_text()
    assert 'name = "sa-nmp"' in text and 'network = "sa-nmp"' in text
    assert f'card = "{(cards / "sa-nmp.toml").resolve()}"' in text
    assert specs["dense"] == tmp_path / "out" / "s2" / "specs" / "dense.toml"
    cmds = study_bench.bench_commands(specs, 2, tmp_path / "out", open_suite="test",
                                      closed_suite="final-study")
    assert [c[c.index("--suite") + 1:c.index("--suite") + 4] for c in cmds[:2]] == [
        ["test", "--mode", "all"], ["final-study", "--mode", "closed-reactive"]]
    assert cmds[1][-1] == str(tmp_path / "out" / "s2" / "dense" / "final-study")
    with pytest.raises(ValueError, match=r"no card for \['nmp'\]"):
        study_bench.write_specs(cards, 2, tmp_path / "out", ["nmp"])
    (cards / "broken.toml").write_text("name = 1\n")
    with pytest.raises(Exception, match="broken.toml"):
        study_bench.write_specs(cards, 2, tmp_path / "out")


def test_the_pipeline_runs_a_seed_and_the_analysis_reads_it(cards, tmp_path):
    # a second tiny suite, so that the open and the closed suites differ as test / final-study do
    closed = tmp_path / "smoke-closed.toml"
    closed.write_text(SMOKE.read_text().replace('name = "smoke"', 'name = "smoke-closed"')
                      .replace("seed = 0", "seed = 50").replace("episodes = 2", "episodes = 1"))
    out = tmp_path / "bench"
    proc = subprocess.run(
        [sys.executable, "-m", "pad_sim.diagnostics.study_bench", "--cards", str(cards),
         "--seed", "0", "--out", str(out), "--open-suite", "smoke", "--closed-suite",
         str(closed)], capture_output=True, text=True, cwd=REPO_ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    manifest = attention_study.load_manifest(out / "study.toml")
    assert manifest.open_suite == "smoke" and manifest.closed_suite == "smoke-closed"
    assert set(manifest.configurations) == {"dense", "sa-nmp"}
    result = attention_study.analyse(manifest, n_boot=50)
    assert result["verdicts"] is None and "T2a needs sa-nmp and road-mask" in result["missing"]
    s = result["configurations"]["sa-nmp"]
    assert s["seeds"] == 1 and s["l2_3s_m"]["mean"] > 0 and "at_fault_final-reactive" in s
    # the records name the configuration and carry the card they ran
    rec = json.loads((out / "s0" / "sa-nmp" / "smoke" / "records.jsonl").read_text()
                     .splitlines()[0])
    assert rec["agent"] == "sa-nmp"
    assert rec["provenance"]["weights_sha256"] == load_card(cards / "sa-nmp.toml").sha256
    # a second run resumes each finished run (nothing more runs) and writes the same manifest
    cmds = study_bench.bench_commands(study_bench.write_specs(cards, 0, out), 0, out,
                                      open_suite="smoke", closed_suite=str(closed))
    assert all("--resume" in c for c in cmds)
    before = (out / "study.toml").read_text()
    again = subprocess.run(
        [sys.executable, "-m", "pad_sim.diagnostics.study_bench", "--out", str(out),
         "--manifest-only", "--open-suite", "smoke", "--closed-suite", str(closed)],
        capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert again.returncode == 0, again.stderr
    assert (out / "study.toml").read_text() == before
