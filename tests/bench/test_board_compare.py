"""Runs compared episode by episode (``python -m pad_sim.bench.board RUN1 RUN2 ... --out DIR``):
the pairing with known answers, and the comparison page of two real tiny runs (smoke suite,
constant velocity and the expert, closed-reactive, 1 episode) plus a third made from the first
with known differences, in headless Chromium."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pad_sim.bench.board.__main__ import main
from pad_sim.bench.board.compare_runs import pair_runs, run_labels, summarise_pairs
from tests.bench.test_board_pages import attrs, chromium, tiny_run


def rec(agent, seed=0, mode="closed-reactive", scenario="highway", **metrics):
    return {"key": f"{agent}|{mode}|{scenario}|{seed}", "agent": agent, "mode": mode,
            "scenario": scenario, "seed": seed, "status": "ok",
            "metrics": {"collision": 0.0, "off_road": 0.0, "progress_ratio": 1.0, "score": 0.8,
                        **metrics}}


def test_pairs_by_agent_then_across_the_agents_one_run_lacks():
    a = [rec("cv", 0), rec("cv", 1), rec("sa-nmp@v4", 0), rec("sa-nmp@v4", 1, collision=1.0)]
    b = [rec("cv", 0, collision=1.0, collision_at_fault=1.0, score=0.0), rec("cv", 2),
         rec("sa-nmp", 0, progress_ratio=0.1, score=0.3), rec("sa-nmp", 1)]
    pairs, unpaired = pair_runs([("A", a), ("B", b)])
    got = {(p["agent_a"], p["agent_b"], p["seed"]): (p["outcome_a"], p["outcome_b"], p["change"])
           for p in pairs}
    assert got == {("cv", "cv", 0): ("ok", "at-fault", "worse in B"),
                   ("sa-nmp@v4", "sa-nmp", 0): ("ok", "stalled", "worse in B"),
                   ("sa-nmp@v4", "sa-nmp", 1): ("collided", "ok", "better in B")}
    assert sorted((u["side"], u["key"]) for u in unpaired) == [
        ("A", "cv|closed-reactive|highway|1"), ("B", "cv|closed-reactive|highway|2")]
    rows = {(r["agent_a"], r["agent_b"]): r for r in summarise_pairs(pairs, unpaired)}
    assert rows["cv", "cv"]["discordant"] == 1 and rows["cv", "cv"]["worse_in_b"] == 1
    assert rows["cv", "cv"]["mean_score_diff"] == pytest.approx(-0.8)
    v = rows["sa-nmp@v4", "sa-nmp"]
    assert (v["pairs"], v["discordant"], v["worse_in_b"], v["better_in_b"]) == (2, 2, 1, 1)
    assert v["unpaired"] == 2  # per run pair
    # three runs: every two of them, in the order given
    pairs3, _ = pair_runs([("A", a), ("B", b), ("C", a)])
    assert sorted({(p["run_a"], p["run_b"]) for p in pairs3}) == [("A", "B"), ("A", "C"),
                                                                  ("B", "C")]
    assert not any(p["discordant"] for p in pairs3 if (p["run_a"], p["run_b"]) == ("A", "C"))


def test_run_labels_are_distinct(tmp_path):
    assert run_labels([tmp_path / "x" / "run", tmp_path / "y" / "run"]) == ["x/run", "y/run"]
    assert run_labels([tmp_path / "a", tmp_path / "b"]) == ["a", "b"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run A and run C: the same real tiny run twice (deterministic: the same outcomes). Run B:
    A's records with constant velocity's episode made an at-fault collision and the expert
    renamed ``expert-b`` (so it pairs with A's expert across agent names)."""
    cache = tmp_path_factory.mktemp("cache")
    a, c = tmp_path_factory.mktemp("runA"), tmp_path_factory.mktemp("runC")
    records = tiny_run(a, cache)
    tiny_run(c, cache)
    b = tmp_path_factory.mktemp("runB")
    lines = []
    for r in records:
        r = json.loads(json.dumps(r))
        if r["agent"] == "constant-velocity":
            r["metrics"].update(collision=1.0, collision_at_fault=1.0, score=0.0)
        else:
            r["agent"], r["key"] = "expert-b", r["key"].replace("expert|", "expert-b|")
        lines.append(json.dumps(r))
    (b / "records.jsonl").write_text("\n".join(lines) + "\n")
    return a, b, c


def shown_rows(dom: str, table: str) -> list[dict[str, str]]:
    body = dom.split(f'id="{table}"', 1)[1].split("</table>", 1)[0]
    rows = [dict(re.findall(r'([\w-]+)="([^"]*)"', m))
            for m in re.findall(r"<tr ([^>]*)>", body)]
    return [r for r in rows if "hidden" not in r and "data-pair" in r]


def test_the_comparison_page_pairs_the_episodes(runs, tmp_path):
    a, b, c = runs
    out = tmp_path / "cmp"
    assert main([str(a), str(c), str(b), "--out", str(out), "--no-serve"]) == 0
    page = out / "index.html"
    dom, errors = chromium(page.as_uri(), tmp_path)
    assert errors == [] and 'data-board-ready="1"' in dom, errors
    rows = shown_rows(dom, "pairs")
    pairs = sorted((r["data-pair"], r["data-agent"], r["data-discordant"]) for r in rows)
    la, lb, lc = a.name, b.name, c.name
    cross = "expert vs expert-b"
    assert pairs == sorted([
        (f"{la} vs {lc}", "constant-velocity", "no"), (f"{la} vs {lc}", "expert", "no"),
        (f"{la} vs {lb}", "constant-velocity", "yes"), (f"{la} vs {lb}", cross, "no"),
        (f"{lc} vs {lb}", "constant-velocity", "yes"), (f"{lc} vs {lb}", cross, "no")])
    assert re.search(r'id="n-discordant">2<', dom) and re.search(r'id="n-pairs">6<', dom)
    # both sides link to their run's episode page, which exists (each run's board was rebuilt)
    links = re.findall(r'<a href="([^"]+/board/episodes/[^"]+\.html)">', dom)
    assert len(links) == 12 and all((out / link).resolve().exists() for link in links), links
    # filters from the URL: the discordant pairs of A vs B only
    dom, errors = chromium(page.as_uri() + f"?discordant=yes&runs={la}+vs+{lb}", tmp_path)
    assert errors == [], errors
    rows = shown_rows(dom, "pairs")
    assert [(r["data-pair"], r["data-agent"]) for r in rows] == [(f"{la} vs {lb}",
                                                                  "constant-velocity")]
    assert re.search(r'id="pairs-count">1<', dom)
    summary = shown_rows(dom, "summary")
    assert sorted(r["data-agent"] for r in summary) == ["constant-velocity", "expert vs expert-b"]
    assert attrs(dom, "summary")  # the summary table is there


def test_the_command_line(runs, tmp_path, capsys):
    a, b, _ = runs
    assert main([str(a), "--no-serve"]) == 0  # one run: its board, as before
    assert (a / "board" / "index.html").exists()
    for argv, message in (([str(a), str(b)], "needs --out DIR"),
                          ([str(a), "--out", str(tmp_path / "x")], "--out is for comparing"),
                          ([str(tmp_path / "nowhere")], "not a benchmark output folder")):
        with pytest.raises(SystemExit) as e:
            main([*argv, "--no-serve"])
        assert e.value.code == 2 and message in capsys.readouterr().err, argv
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit) as e:
        main([str(a), str(b), "--out", str(tmp_path / "file"), "--no-serve"])
    assert e.value.code == 2 and "is a file" in capsys.readouterr().err
    assert not Path(tmp_path / "x").exists()
