"""Closed-loop safety rates with bootstrap CIs, per agent and mode, from a run's records.

    python -m pad_sim.diagnostics.safety_table RUN/records.jsonl [--agent NAME ...] [--per-family]
    python -m pad_sim.diagnostics.safety_table RUN/records.jsonl --paired AGENT:REFERENCE ...

For every agent and closed-loop mode: episodes, and the mean over episodes with a bootstrap 95%
CI (:func:`pad_sim.bench.metrics.bootstrap_ci`, episodes resampled) of at-fault collision,
any collision, off-road, wrong way and the progress ratio against the expert. These are the
planning layer's acceptance numbers (docs/planning_layer.md): the oracle must stay at or under
2% at fault and off-road, never drive the wrong way, and reach 0.85 of the expert's progress.

``--paired AGENT:REFERENCE`` (repeatable) prints instead, per closed-loop mode, AGENT minus
REFERENCE on the very same episodes (the (scenario, seed) pairs both ran, ok) for each of those
metrics: the mean difference and its paired bootstrap 95% CI over pairs (e.g. an agent with a
planner addition against the same weights without it).

Prints the Markdown table; ``--out FILE`` also writes it there (nothing is written without it).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from pad_sim.bench.metrics import bootstrap_ci
from pad_sim.bench.records import read_records
from pad_sim.diagnostics.common import emit_table

COLUMNS = (  # metric, header, digits
    ("collision_at_fault", "at-fault collision", 3),
    ("collision", "collision", 3),
    ("off_road", "off-road", 3),
    ("wrong_way", "wrong way", 3),
    ("progress_ratio", "progress ratio", 3),
)
MODES = ("closed-nonreactive", "closed-reactive")


def rows(records: list[dict], agents: list[str] | None = None, *, per_family: bool = False
         ) -> list[dict]:
    """One row per (agent, mode[, family]): episodes and ``(mean, low, high)`` per metric of
    COLUMNS (``family`` is "all" unless ``per_family``)."""
    ok = [r for r in records if r["status"] == "ok" and r["mode"] in MODES]
    names = agents or sorted({r["agent"] for r in ok})
    families = sorted({r.get("family", "") for r in ok}) if per_family else ["all"]
    out = []
    for agent, mode, family in itertools.product(names, MODES, families):
        sel = [r for r in ok if r["agent"] == agent and r["mode"] == mode
               and family in ("all", r.get("family"))]
        if not sel:
            continue
        row = {"agent": agent, "mode": mode, "family": family, "episodes": len(sel)}
        for metric, _, _ in COLUMNS:
            v = np.array([r["metrics"].get(metric, np.nan) for r in sel], dtype=np.float64)
            row[metric] = bootstrap_ci(v)
        out.append(row)
    return out


def table(records: list[dict], agents: list[str] | None = None, *, per_family: bool = False
          ) -> str:
    """The Markdown table of :func:`rows`: ``mean [low, high]`` per metric."""
    head = ["agent", "mode", *(["family"] if per_family else []), "episodes",
            *(h for _, h, _ in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows(records, agents, per_family=per_family):
        cells = [f"`{row['agent']}`", row["mode"], *([row["family"]] if per_family else []),
                 str(row["episodes"])]
        for metric, _, d in COLUMNS:
            m, lo, hi = row[metric]
            cells.append("-" if not np.isfinite(m) else f"{m:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_rows(records: list[dict], pairs: list[tuple[str, str]]) -> list[dict]:
    """One row per (agent, reference, mode): the pairs count and ``(mean, low, high)`` of the
    per-episode difference agent minus reference for each metric of COLUMNS."""
    ok = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r
          for r in records if r["status"] == "ok" and r["mode"] in MODES}
    out = []
    for (agent, ref), mode in itertools.product(pairs, MODES):
        keys = sorted((s, e) for a, m, s, e in ok if a == agent and m == mode
                      and (ref, mode, s, e) in ok)
        if not keys:
            continue
        row = {"agent": agent, "reference": ref, "mode": mode, "pairs": len(keys)}
        for metric, _, _ in COLUMNS:
            d = np.array([ok[(agent, mode, *k)]["metrics"].get(metric, np.nan)
                          - ok[(ref, mode, *k)]["metrics"].get(metric, np.nan) for k in keys],
                         dtype=np.float64)
            row[metric] = bootstrap_ci(d)
        out.append(row)
    return out


def paired_table(records: list[dict], pairs: list[tuple[str, str]]) -> str:
    """The Markdown table of :func:`paired_rows`: signed ``mean [low, high]`` per metric."""
    head = ["agent minus reference", "mode", "pairs", *(h for _, h, _ in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in paired_rows(records, pairs):
        cells = [f"`{row['agent']}` - `{row['reference']}`", row["mode"], str(row["pairs"])]
        for metric, _, d in COLUMNS:
            m, lo, hi = row[metric]
            cells.append("-" if not np.isfinite(m) else f"{m:+.{d}f} [{lo:+.{d}f}, {hi:+.{d}f}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _pair(text: str) -> tuple[str, str]:
    agent, sep, ref = text.partition(":")
    if not (sep and agent and ref):
        raise argparse.ArgumentTypeError(f"--paired takes AGENT:REFERENCE, got {text!r}")
    return agent, ref


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("records", type=Path)
    ap.add_argument("--agent", action="append", default=None)
    ap.add_argument("--per-family", action="store_true", help="one row per scenario family")
    ap.add_argument("--paired", action="append", default=[], type=_pair,
                    metavar="AGENT:REFERENCE", help="AGENT minus REFERENCE, paired by episode")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    records = read_records(args.records)
    text = (paired_table(records, args.paired) if args.paired
            else table(records, args.agent, per_family=args.per_family))
    emit_table(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
