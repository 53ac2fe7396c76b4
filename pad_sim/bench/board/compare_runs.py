"""Runs compared episode by episode: ``python -m pad_sim.bench.board RUN1 RUN2 [...] --out DIR``.

For every two runs A and B (in the order given), episodes are paired:

- by (agent label, mode, scenario, seed) for each agent label both runs hold;
- and, for the agent labels only one of the two holds (say ``sa-nmp@v4`` in A, ``sa-nmp`` in B),
  by (mode, scenario, seed) for each pair of such labels (one from A, one from B).

Each pair compares the two records' outcome labels
(:func:`pad_sim.bench.board.outcomes.outcome_label`): a pair is *discordant* when they differ,
*worse in B* when only B's is a failure (:data:`~pad_sim.bench.board.outcomes.FAILURES`),
*better in B* when only A's is, else *different*. ``DIR/index.html`` has a summary per (run
pair, agent pair, mode) (pairs, discordant, worse / better in B, mean score difference B - A,
episodes left unpaired) and every pair, filterable (run pair, agent pair, mode, discordant) with
the filters in the query string, each side linked to its episode page on its run's board
(rebuilt by :func:`build_comparison`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from itertools import combinations
from pathlib import Path
from typing import Any

from pad_sim.bench.board import board_env, build_board
from pad_sim.bench.board.outcomes import FAILURES, outcome_label
from pad_sim.bench.board.templates import CSS, JS
from pad_sim.bench.records import RECORDS_FILE, read_records, resolve_records_path, sorted_records
from pad_sim.bench.runner import media_stem

COMPARE_FILE = "index.html"


def run_labels(runs: Sequence[Path]) -> list[str]:
    """A short distinct label per run folder: its name, or more of its path where names repeat,
    else ``name#i``."""
    runs = [Path(r).resolve() for r in runs]
    labels = [r.name for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{r.parent.name}/{r.name}" for r in runs]
    if len(set(labels)) < len(labels):
        labels = [f"{lab}#{i + 1}" for i, lab in enumerate(labels)]
    return labels


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _pair(run_a: str, run_b: str, a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    oa, ob = outcome_label(a), outcome_label(b)
    fa, fb = oa in FAILURES, ob in FAILURES
    change = ("same" if oa == ob else "worse in B" if fb and not fa
              else "better in B" if fa and not fb else "different")
    sa, sb = _num(a["metrics"].get("score")), _num(b["metrics"].get("score"))
    return {"run_a": run_a, "run_b": run_b, "agent_a": a["agent"], "agent_b": b["agent"],
            "mode": a["mode"], "scenario": a["scenario"], "seed": int(a["seed"]),
            "outcome_a": oa, "outcome_b": ob, "discordant": oa != ob, "change": change,
            "score_a": sa, "score_b": sb,
            "score_diff": None if sa is None or sb is None else sb - sa,
            "progress_a": _num(a["metrics"].get("progress_ratio")),
            "progress_b": _num(b["metrics"].get("progress_ratio")),
            "key_a": a["key"], "key_b": b["key"]}


def pair_runs(runs: Sequence[tuple[str, list[dict[str, Any]]]]
              ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(pairs, unpaired) of ``[(label, records), ...]`` (see the module docstring). ``unpaired``
    lists, per run pair and side, the records that had no partner: ``{run_a, run_b, side,
    key}``."""
    pairs: list[dict[str, Any]] = []
    unpaired: list[dict[str, Any]] = []
    for (la, ra), (lb, rb) in combinations(runs, 2):
        ra, rb = sorted_records(ra), sorted_records(rb)
        index_b = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r for r in rb}
        index_a = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r for r in ra}
        agents_a = list(dict.fromkeys(r["agent"] for r in ra))
        agents_b = list(dict.fromkeys(r["agent"] for r in rb))
        common = [a for a in agents_a if a in agents_b]
        only_a = [a for a in agents_a if a not in agents_b]
        only_b = [b for b in agents_b if b not in agents_a]
        used_b: set[str] = set()
        used_a: set[str] = set()
        for r in ra:
            if r["agent"] in common:
                other = index_b.get((r["agent"], r["mode"], r["scenario"], int(r["seed"])))
                if other is not None:
                    pairs.append(_pair(la, lb, r, other))
                    used_a.add(r["key"])
                    used_b.add(other["key"])
        for a in only_a:
            for b in only_b:
                for r in ra:
                    if r["agent"] != a:
                        continue
                    other = index_b.get((b, r["mode"], r["scenario"], int(r["seed"])))
                    if other is not None:
                        pairs.append(_pair(la, lb, r, other))
                        used_a.add(r["key"])
                        used_b.add(other["key"])
        unpaired += [{"run_a": la, "run_b": lb, "side": "A", "key": k}
                     for k in (r["key"] for r in index_a.values()) if k not in used_a]
        unpaired += [{"run_a": la, "run_b": lb, "side": "B", "key": k}
                     for k in (r["key"] for r in index_b.values()) if k not in used_b]
    return pairs, unpaired


def summarise_pairs(pairs: list[dict[str, Any]], unpaired: list[dict[str, Any]] | None = None
                    ) -> list[dict[str, Any]]:
    """One row per (run pair, agent pair, mode): ``pairs``, ``discordant``, ``worse_in_b``,
    ``better_in_b``, ``different``, ``mean_score_diff`` (B - A over pairs with both scores),
    and per run pair the count of ``unpaired`` records (on the rows of that run pair)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for p in pairs:
        groups.setdefault((p["run_a"], p["run_b"], p["agent_a"], p["agent_b"], p["mode"]),
                          []).append(p)
    left = {}
    for u in unpaired or []:
        left[(u["run_a"], u["run_b"])] = left.get((u["run_a"], u["run_b"]), 0) + 1
    rows = []
    for (run_a, run_b, agent_a, agent_b, mode), ps in groups.items():
        diffs = [p["score_diff"] for p in ps if p["score_diff"] is not None]
        rows.append({"run_a": run_a, "run_b": run_b, "agent_a": agent_a, "agent_b": agent_b,
                     "mode": mode, "pairs": len(ps),
                     "discordant": sum(p["discordant"] for p in ps),
                     "worse_in_b": sum(p["change"] == "worse in B" for p in ps),
                     "better_in_b": sum(p["change"] == "better in B" for p in ps),
                     "different": sum(p["change"] == "different" for p in ps),
                     "mean_score_diff": sum(diffs) / len(diffs) if diffs else None,
                     "unpaired": left.get((run_a, run_b), 0)})
    return rows


def build_comparison(runs: Sequence[str | Path], out: str | Path, *,
                     build_boards: bool = True) -> Path:
    """Write ``out/index.html`` comparing the runs (two or more folders holding records) and
    return its path; with ``build_boards`` each run's own board is rebuilt first, so every
    pair links to both episodes' pages. Raises ValueError for fewer than two runs or a folder
    without records."""
    runs = [Path(r) for r in runs]
    if len(runs) < 2:
        raise ValueError("a comparison needs two or more run folders")
    labels = run_labels(runs)
    loaded = []
    for run, label in zip(runs, labels, strict=True):
        path = resolve_records_path(run / RECORDS_FILE)
        if not path.exists():
            raise ValueError(f"{run} has no {RECORDS_FILE} (or {RECORDS_FILE}.gz): not a "
                             "benchmark output folder")
        loaded.append((label, read_records(path)))
        if build_boards:
            build_board(run)
    out = Path(out)
    (out / "static").mkdir(parents=True, exist_ok=True)
    (out / "static" / "board.css").write_text(CSS)
    (out / "static" / "board.js").write_text(JS)
    pairs, unpaired = pair_runs(loaded)
    summary = summarise_pairs(pairs, unpaired)
    folder = dict(zip(labels, runs, strict=True))

    def page(label: str, key: str) -> str | None:
        target = folder[label] / "board" / "episodes" / f"{media_stem(key)}.html"
        if not target.exists():
            return None
        return Path(os.path.relpath(target.resolve(), out.resolve())).as_posix()

    for p in pairs:
        p["page_a"], p["page_b"] = page(p["run_a"], p["key_a"]), page(p["run_b"], p["key_b"])
        p["run_pair"] = f"{p['run_a']} vs {p['run_b']}"
        p["agent_pair"] = (p["agent_a"] if p["agent_a"] == p["agent_b"]
                           else f"{p['agent_a']} vs {p['agent_b']}")
    for r in summary:
        r["run_pair"] = f"{r['run_a']} vs {r['run_b']}"
        r["agent_pair"] = (r["agent_a"] if r["agent_a"] == r["agent_b"]
                           else f"{r['agent_a']} vs {r['agent_b']}")
    info = [{"label": label, "path": str(run.resolve()), "records": len(recs),
             "board": Path(os.path.relpath((run / "board" / "index.html").resolve(),
                                           out.resolve())).as_posix()
             if (run / "board" / "index.html").exists() else None,
             "commits": sorted({(r.get("provenance") or {}).get("commit") or "unknown"
                                for r in recs})}
            for (label, recs), run in zip(loaded, runs, strict=True)]
    html = board_env().get_template("compare_runs.html").render(
        root="", runs=info, pairs=pairs, summary=summary, n_unpaired=len(unpaired),
        run_pairs=list(dict.fromkeys(p["run_pair"] for p in pairs)),
        agent_pairs=list(dict.fromkeys(p["agent_pair"] for p in pairs)),
        modes=list(dict.fromkeys(p["mode"] for p in pairs)),
        n_discordant=sum(p["discordant"] for p in pairs))
    path = out / COMPARE_FILE
    path.write_text(html)
    return path


__all__ = ["COMPARE_FILE", "build_comparison", "pair_runs", "run_labels", "summarise_pairs"]
