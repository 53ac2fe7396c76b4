"""The attention study's pre-registered analysis on hand-built records with known answers: T1's
non-inferiority, T2's exact McNemar on pooled pairs, T3's exact permutation test, Holm over the
six, the decision rules, the manifest's errors and the CLI end to end."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pad_sim.bench.records import RecordWriter
from pad_sim.config import REPO_ROOT
from pad_sim.diagnostics import attention_study as S
from pad_sim.stats import holm, mcnemar_exact

FAMILIES = ("highway", "merge", "roundabout", "intersection")


def _rec(agent: str, mode: str, suite: str, family: str, seed: int, **metrics) -> dict:
    return {"agent": agent, "mode": mode, "family": family, "scenario": family, "seed": seed,
            "key": f"{agent}|{mode}|{family}|{seed}", "status": "ok", "error": None,
            "config": {"suite": suite}, "metrics": metrics,
            "stats": {"total_gflops": 0.2 if agent == "sa-nmp" else 0.4, "sparsity": 0.5}}


def _records(agent: str, l2: float, faults: set[int], *, n: int = 40, frames: int = 10,
             final_faults: set[int] | None = None) -> list[dict]:
    """``n`` episodes per mode (10 per family): open loop on `test` with L2 ``l2`` everywhere,
    both closed loops on `test` at fault where the episode index is in ``faults``, and the
    reactive loop on `final-study` at fault in ``final_faults`` (default ``faults``)."""
    final_faults = faults if final_faults is None else final_faults
    out = []
    for i in range(n):
        fam, seed = FAMILIES[i % 4], 200 + i  # test's seeds; final-study's are 400 on
        out.append(_rec(agent, "open", "test", fam, seed, l2_3s=l2, frames=float(frames)))
        for mode in ("closed-reactive", "closed-nonreactive"):
            out.append(_rec(agent, mode, "test", fam, seed, collision_at_fault=float(i in faults)))
        out.append(_rec(agent, "closed-reactive", "final-study", fam, 200 + seed,
                        collision_at_fault=float(i in final_faults)))
    return out


def _write(tmp: Path, name: str, seeds: list[list[dict]]) -> list[str]:
    paths = []
    for k, recs in enumerate(seeds):
        path = tmp / name / f"s{k}.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        with RecordWriter(path) as w:
            for r in recs:
                w.write(r)
        paths.append(str(path.relative_to(tmp)))
    return paths


# the eight configurations: open-loop L2 and final at-fault episodes chosen so the rankings agree
L2 = {"dense": 2.00, "sa-nmp": 2.05, "road-mask": 2.10, "vehicle-mask": 2.15,
      "proximity-mask": 2.20, "nmp": 2.25, "dense-width": 2.30, "dense-depth": 2.35}
FAULTS = {name: set(range(i + 1)) for i, name in enumerate(L2)}  # 1, 2, ... 8 episodes at fault


def _study(tmp: Path, *, l2=L2, faults=FAULTS, seeds: int = 3, tables: str = "") -> Path:
    lines = ['open_suite = "test"', 'closed_suite = "final-study"']
    for name in l2:
        paths = _write(tmp, name, [_records(name, l2[name], faults[name]) for _ in range(seeds)])
        lines += [f"[configurations.{name}]", f"seeds = {json.dumps(paths)}"]
    (tmp / "study.toml").write_text("\n".join(lines) + "\n" + tables)
    return tmp / "study.toml"


def test_the_primary_tests_have_their_known_answers(tmp_path):
    result = S.analyse(S.load_manifest(_study(tmp_path)), n_boot=200)
    t1a, t1b = result["tests"]["T1a"], result["tests"]["T1b"]
    # sa-nmp's L2 is 0.25 / 0.30 m below both controls on every frame: far inside the margin
    assert t1a["estimate_m"] == pytest.approx(2.05 - 2.30)
    assert t1b["estimate_m"] == pytest.approx(2.05 - 2.35)
    assert t1a["p"] == 0.0 and t1a["ci95_m"] == pytest.approx([-0.25, -0.25])
    assert t1a["episodes"] == 3 * 40 and t1a["frames"] == 3 * 40 * 10
    # T2: sa-nmp at fault in episodes {0, 1}, road-mask in {0, 1, 2}: per seed pair c = 1, b = 0
    t2a = result["tests"]["T2a"]
    assert (t2a["b"], t2a["c"], t2a["pairs"]) == (0, 3, 120)
    assert t2a["p"] == mcnemar_exact(0, 3)
    assert t2a["rate_difference"] == pytest.approx(-3 / 120)
    assert t2a["discordant_share"] == pytest.approx(3 / 120)
    # T3: the two rankings agree exactly
    assert result["tests"]["T3"]["rho"] == pytest.approx(1.0)
    assert result["tests"]["T3"]["p"] == pytest.approx(1 / math.factorial(8))
    adj = holm([result["tests"][k]["p"] for k in S.FAMILY])
    assert list(result["holm"].values()) == pytest.approx(list(adj))
    v = result["verdicts"]
    assert v["H1"] == "supported" and v["H3"] == "supported"
    # 3 discordant pairs of 120 can never reach significance at alpha / 6: nothing is
    # detectable, so H2 cannot be "supported" against the road mask, only inconclusive
    assert math.isnan(t2a["detectable_difference"])
    assert v["H2"]["road-mask"]["verdict"] == "inconclusive"
    s = result["configurations"]["sa-nmp"]
    assert s["l2_3s_m"]["mean"] == pytest.approx(2.05) and s["total_gflops"] == pytest.approx(0.2)
    assert s["at_fault_final-reactive"]["mean"] == pytest.approx(2 / 40)


def test_h1_refuted_and_h2_refuted_when_the_data_say_so(tmp_path):
    l2 = dict(L2, **{"sa-nmp": 2.60})  # 0.30 / 0.25 m worse than the controls: beyond the margin
    faults = dict(FAULTS, **{"sa-nmp": set(range(20))})  # at fault in half of every suite
    result = S.analyse(S.load_manifest(_study(tmp_path, l2=l2, faults=faults)), n_boot=300)
    assert result["tests"]["T1a"]["ci95_m"][0] > S.DELTA_M and result["tests"]["T1a"]["p"] == 1.0
    assert result["verdicts"]["H1"] == "refuted"
    t2b = result["tests"]["T2b"]  # vehicle-mask at fault in {0..3}: b = 16 per pair, c = 0
    assert (t2b["b"], t2b["c"]) == (48, 0)
    assert result["verdicts"]["H2"]["vehicle-mask"] == {"test": "T2b", "verdict": "refuted",
                                                       "robust_over_seeds": True}


def test_between_margin_and_significance_h1_is_inconclusive():
    tests = {"T1a": {"ci95_m": [0.05, 0.15]}, "T1b": {"ci95_m": [-0.1, 0.05]},
             "T2a": {"b": 3, "c": 1, "ci95": [-0.01, 0.03], "detectable_difference": 0.02},
             "T2b": {"b": 9, "c": 1, "ci95": [-0.002, 0.02], "detectable_difference": 0.02},
             "T2c": {"b": 0, "c": 0, "ci95": [0.0, 0.0], "detectable_difference": math.nan}}
    adjusted = {"T1a": 0.2, "T1b": 0.01, "T2a": 0.6, "T2b": 0.03, "T2c": 1.0, "T3": 0.5}
    v = S.decide(tests, adjusted)
    assert v["H1"] == "inconclusive" and v["H3"] == "not supported"
    assert v["H2"]["road-mask"]["verdict"] == "inconclusive"  # 0.03 is not below 0.02
    # not significant, and the interval's upper end below what the design detects: supported
    tests["T2a"]["ci95"] = [-0.01, 0.015]
    assert S.decide(tests, adjusted)["H2"]["road-mask"]["verdict"] == "supported"
    # significant with b > c, but the seed interval spans 0: refuted, flagged as not robust
    assert v["H2"]["vehicle-mask"] == {"test": "T2b", "verdict": "refuted",
                                      "robust_over_seeds": False}
    # no discordant pair at all: nothing detectable, so never "supported"
    assert v["H2"]["proximity-mask"]["verdict"] == "inconclusive"


def test_a_partial_study_reports_what_it_can_and_gives_no_verdict(tmp_path):
    l2 = {k: L2[k] for k in ("dense", "sa-nmp", "road-mask")}
    result = S.analyse(S.load_manifest(_study(tmp_path, l2=l2, seeds=1)), n_boot=100)
    assert set(result["tests"]) == {"T2a"} and result["verdicts"] is None
    assert any("T1a needs sa-nmp and dense-width" in m for m in result["missing"])
    assert any("absent" in m for m in result["missing"])
    text = S.report(result, S.load_manifest(tmp_path / "study.toml"))
    assert "no verdict" in text and "| T1a | - | not run |" in text
    # a configuration without its primary-suite runs yet: that test is missing, not an error
    recs = [r for r in _records("road-mask", 2.1, set()) if r["config"]["suite"] == "test"]
    (path,) = _write(tmp_path, "road-test-only", [recs])
    manifest = S.load_manifest(tmp_path / "study.toml")
    manifest.configurations["road-mask"] = ((tmp_path / path,),)
    result = S.analyse(manifest, n_boot=50)
    assert "T2a" not in result["tests"]
    assert any(m.startswith("T2a needs sa-nmp's and road-mask's reactive records on "
                            "final-study") for m in result["missing"])


def test_unpaired_or_unfinished_episodes_are_errors(tmp_path):
    sa = _records("sa-nmp", 2.0, set())
    road = [r for r in _records("road-mask", 2.0, set()) if r["seed"] != 401]
    a = S.episodes(sa, "sa-nmp", "closed-reactive", "final-study", "x")
    b = S.episodes(road, "road-mask", "closed-reactive", "final-study", "x")
    with pytest.raises(ValueError, match=r"different episodes .*'merge', 'merge', 401"):
        S.t2([a], [b])
    broken = [dict(r, status="error") if r["seed"] == 202 else r for r in sa]
    with pytest.raises(ValueError, match="status 'error'"):
        S.episodes(broken, "sa-nmp", "open", "test", "configurations.sa-nmp.seeds[0]")
    other = [dict(r, metrics=dict(r["metrics"], frames=9.0)) if r["mode"] == "open" else r
             for r in _records("dense-width", 2.0, set())]
    with pytest.raises(ValueError, match="scored 10 frames"):
        S.t1([S.episodes(sa, "sa-nmp", "open", "test", "x")],
             [S.episodes(other, "dense-width", "open", "test", "x")])


def test_manifest_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[configurations.dense]\nseeds = ["nothing/*.jsonl"]\n')
    with pytest.raises(ValueError, match=r"seeds\[0\] = 'nothing/\*.jsonl' matches no file"):
        S.load_manifest(bad)
    bad.write_text('suite = "test"\n[configurations.dense]\nseeds = []\n')
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['suite'\]"):
        S.load_manifest(bad)
    _study(tmp_path, l2={"dense": 2.0}, seeds=1)
    text = (tmp_path / "study.toml").read_text()
    (tmp_path / "study.toml").write_text(
        text + '[[tables]]\nname = "II"\nrows = [{ value = "1", configuration = "nope" }]\n')
    with pytest.raises(ValueError, match="configuration 'nope' is not in"):
        S.load_manifest(tmp_path / "study.toml")


def test_cli_writes_the_report_the_numbers_and_fig4(tmp_path):
    tables = ('[[tables]]\nname = "Table II: lambda_A"\nparameter = "lambda_A"\n'
              'rows = [{ value = "4.0", configuration = "sa-nmp" }]\n')
    manifest = _study(tmp_path, tables=tables, seeds=2)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.attention_study",
                           "--manifest", str(manifest), "--out", str(out), "--n-boot", "200"],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "study.json").read_text())
    assert result["verdicts"]["H1"] == "supported" and result["n_boot"] == 200
    md = (out / "study.md").read_text()
    assert "## Table II: lambda_A" in md and "- **H3** (open-loop ranking predicts" in md
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([sys.executable, "-m", "pad_sim.diagnostics.attention_study",
                          "--manifest", str(tmp_path / "none.toml"), "--out", str(out)],
                         capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert bad.returncode == 2 and "config file not found" in bad.stderr
    assert np.isfinite(result["tests"]["T3"]["rho"])
