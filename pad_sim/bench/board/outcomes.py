"""Episode outcomes and per-episode distributions, as the board filters and plots them.

An ``ok`` record's outcome flags (:func:`outcome_flags`; several may hold at once):

- ``collided``: metric ``collision`` > 0 (closed loop: the ego box overlapped another vehicle's;
  open loop: some planning frame's plan collided with the logged traffic);
- ``at-fault``: ``collision_at_fault`` > 0 (closed loop only);
- ``off-road``: ``off_road`` > 0;
- ``stalled``: closed loop, progress ratio below :data:`~pad_sim.bench.metrics.PROGRESS_THRESHOLD`
  (the score's "making progress" multiplier) without a collision or leaving the road;
- ``ok``: none of the above.

A ``failed`` or ``excluded`` record has the single flag ``failed`` / ``excluded``. Its one-word
summary, used to pair episodes across runs, is :func:`outcome_label` (the first of at-fault,
collided, off-road, stalled, ok that holds).
"""

from __future__ import annotations

import math
from typing import Any

from pad_sim.bench.metrics import PROGRESS_THRESHOLD

OUTCOMES = ("ok", "collided", "at-fault", "off-road", "stalled")
"""The outcome filter's choices, in the order the board lists them."""
OUTCOME_TITLES = {"ok": "ok", "collided": "collided", "at-fault": "at fault",
                  "off-road": "off road", "stalled": "stalled", "failed": "failed (crashed)",
                  "excluded": "excluded"}
FAILURES = frozenset({"collided", "at-fault", "off-road", "stalled", "failed"})
"""Outcome labels that count as a failure when two runs are compared."""

HISTOGRAM_METRICS = (
    # (metric, title, unit)
    ("progress_ratio", "progress ratio", ""),
    ("score", "score", ""),
    ("min_ttc_s", "min TTC", "s"),
    ("mean_speed_mps", "mean speed", "m/s"),
    ("l2_3s", "L2 at 3 s (open loop)", "m"),
    ("traffic_divergence_max_m", "max traffic divergence", "m"),
)
"""Metrics the index plots a per-episode histogram of (those some record holds)."""
HISTOGRAM_BINS = 10


def _pos(metrics: dict[str, Any], name: str) -> bool:
    v = metrics.get(name)
    return v is not None and isinstance(v, int | float) and math.isfinite(v) and v > 0


def outcome_flags(record: dict[str, Any]) -> list[str]:
    """The outcome flags of a record (see the module docstring), in :data:`OUTCOMES` order."""
    if record.get("status") != "ok":
        return [str(record.get("status"))]
    m = record.get("metrics") or {}
    flags = []
    if _pos(m, "collision"):
        flags.append("collided")
    if _pos(m, "collision_at_fault"):
        flags.append("at-fault")
    if _pos(m, "off_road"):
        flags.append("off-road")
    progress = m.get("progress_ratio")
    if (record.get("mode") != "open" and not flags and isinstance(progress, int | float)
            and math.isfinite(progress) and progress < PROGRESS_THRESHOLD):
        flags.append("stalled")
    return flags or ["ok"]


def outcome_label(record: dict[str, Any]) -> str:
    """One word for a record's outcome: failed / excluded, else the first flag of at-fault,
    collided, off-road, stalled that holds, else ok."""
    flags = outcome_flags(record)
    for name in ("failed", "excluded", "at-fault", "collided", "off-road", "stalled"):
        if name in flags:
            return name
    return "ok"


def histogram_bins(records: list[dict[str, Any]], bins: int = HISTOGRAM_BINS
                   ) -> list[dict[str, Any]]:
    """For each of :data:`HISTOGRAM_METRICS` that some ``ok`` record holds a finite value of:
    ``{metric, title, unit, edges}`` with ``bins`` equal bins from the smallest to the largest
    value (one bin ``[v, v]`` when all are equal). The page counts the filtered episodes into
    them, so the bins stay put while the filters change."""
    out = []
    for name, title, unit in HISTOGRAM_METRICS:
        vals = [float(r["metrics"][name]) for r in records
                if r.get("status") == "ok" and isinstance(r.get("metrics", {}).get(name),
                                                          int | float)
                and math.isfinite(r["metrics"][name])]
        if not vals:
            continue
        lo, hi = min(vals), max(vals)
        n = bins if hi > lo else 1
        edges = [lo + (hi - lo) * i / n for i in range(n)] + [hi]
        out.append({"metric": name, "title": title, "unit": unit,
                    "edges": edges})
    return out


def bin_counts(values: list[float], edges: list[float]) -> list[int]:
    """How many ``values`` fall in each bin of ``edges`` (the last bin closed; values outside
    [edges[0], edges[-1]] are not counted): what the page's script computes, for tests."""
    n = len(edges) - 1
    counts = [0] * n
    lo, hi = edges[0], edges[-1]
    for v in values:
        if not (lo <= v <= hi):
            continue
        i = n - 1 if hi == lo else min(int((v - lo) / (hi - lo) * n), n - 1)
        counts[i] += 1
    return counts


__all__ = ["FAILURES", "HISTOGRAM_METRICS", "OUTCOMES", "OUTCOME_TITLES", "bin_counts",
           "histogram_bins", "outcome_flags", "outcome_label"]
