"""Before / after: the same agents on the same episodes, from two runs' records, paired.

    python -m pad_sim.diagnostics.before_after BEFORE/records.jsonl AFTER/records.jsonl \\
        [--out table.md]

For every agent, mode and metric below, the per-episode difference ``after - before`` over the
(scenario, seed) pairs both runs hold with status ok, its mean and a paired bootstrap 95% CI
(:func:`pad_sim.bench.metrics.bootstrap_ci`, resampling pairs; open loop weighted by frames, as
the report's rows). Prints a Markdown table (and writes it to ``--out FILE`` when given, nothing
otherwise); a cell whose whole interval lies on one side of zero is marked.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pad_sim.bench.metrics import bootstrap_ci
from pad_sim.bench.records import read_records
from pad_sim.diagnostics.common import emit_table

ROWS = (  # mode, metric, header, digits
    ("open", "l2_3s", "open: L2 at 3 s [m]", 2),
    ("closed-nonreactive", "collision_at_fault", "closed-nonreactive: at-fault collision", 3),
    ("closed-reactive", "collision_at_fault", "closed-reactive: at-fault collision", 3),
    ("closed-reactive", "off_road", "closed-reactive: off-road", 3),
    ("closed-reactive", "wrong_way", "closed-reactive: wrong way", 3),
    ("closed-reactive", "progress_ratio", "closed-reactive: progress ratio", 3),
    ("closed-reactive", "score", "closed-reactive: score", 3),
)


def paired(before: list[dict], after: list[dict], agent: str, mode: str, metric: str
           ) -> tuple[float, float, float, int] | None:
    """(mean, low, high, pairs) of after - before for one agent / mode / metric (None: no pair)."""
    def index(records):
        return {(r["scenario"], int(r["seed"])): r for r in records
                if r["agent"] == agent and r["mode"] == mode and r["status"] == "ok"}

    b, a = index(before), index(after)
    keys = sorted(set(b) & set(a))
    d, w = [], []
    for k in keys:
        vb, va = b[k]["metrics"].get(metric), a[k]["metrics"].get(metric)
        if vb is None or va is None or not (np.isfinite(vb) and np.isfinite(va)):
            continue
        d.append(va - vb)
        w.append(a[k]["metrics"].get("frames", 1.0) if mode == "open" else 1.0)
    if not d:
        return None
    mean, low, high = bootstrap_ci(np.array(d), np.array(w))
    return mean, low, high, len(d)


def table(before: list[dict], after: list[dict]) -> str:
    """The Markdown table: one row per agent both runs hold, one cell per entry of ROWS."""
    agents = sorted({r["agent"] for r in after} & {r["agent"] for r in before})
    head = ["agent", *(h for _, _, h, _ in ROWS)]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for agent in agents:
        cells = [f"`{agent}`"]
        for mode, metric, _, digits in ROWS:
            p = paired(before, after, agent, mode, metric)
            if p is None:
                cells.append("-")
                continue
            mean, low, high, n = p
            side = " (up)" if low > 0 else " (down)" if high < 0 else ""
            cells.append(f"{mean:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}] ({n}){side}")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    text = table(read_records(args.before), read_records(args.after))
    emit_table(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
