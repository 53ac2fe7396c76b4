"""The expert as a sanity check of the event metrics: a metric the expert fails does not
discriminate.

:func:`expert_rates` takes a run's episode records (:mod:`pad_sim.bench.records`) and gives, per
(mode, family), the expert's rate of every event metric: the share of its ``ok`` closed-loop
episodes in which the event occurred, or, in open loop, the frame-weighted mean over its logs
(as the report weights open-loop rates). :func:`expert_lines` turns them into report lines
(markdown), flagging every rate above :data:`EXPERT_RATE_LIMIT`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from pad_sim.bench.metrics import CLOSED_LOOP_METRICS, OPEN_LOOP_METRICS
from pad_sim.episode_log import EVENT_NAMES

EXPERT_AGENT = "expert"
"""The agent name whose records are the reference."""
EXPERT_RATE_LIMIT = 0.05
"""An event metric whose expert rate is above this, in some family, is flagged."""
CLOSED_EVENT_METRICS = tuple(n for n in EVENT_NAMES if n in CLOSED_LOOP_METRICS)
"""The closed-loop metrics that are events (0/1 per episode)."""
OPEN_EVENT_METRICS = tuple(n for n in EVENT_NAMES if n in OPEN_LOOP_METRICS)
"""The open-loop metrics that are events (a share of waypoints per frame)."""


def _number(value: Any) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def expert_rates(records: Iterable[Mapping[str, Any]]
                 ) -> dict[tuple[str, str], dict[str, tuple[float, int]]]:
    """``{(mode, family): {metric: (rate, n)}}`` over the expert's ``ok`` records; ``n`` is the
    number of episodes (closed loop) or logs (open loop) with a value. Closed loop: the mean of
    the 0/1 values; open loop: the mean weighted by each log's ``frames``. Empty when no expert
    record is ``ok``."""
    sums: dict[tuple[str, str], dict[str, list[float]]] = {}
    for r in records:
        if r.get("agent") != EXPERT_AGENT or r.get("status") != "ok":
            continue
        mode = str(r.get("mode"))
        family = str(r.get("family") or r.get("scenario"))
        metrics = r.get("metrics") or {}
        names = OPEN_EVENT_METRICS if mode == "open" else CLOSED_EVENT_METRICS
        weight = _number(metrics.get("frames")) if mode == "open" else 1.0
        if weight is None or weight <= 0:
            continue
        acc = sums.setdefault((mode, family), {})
        for name in names:
            v = _number(metrics.get(name))
            if v is None:
                continue
            s = acc.setdefault(name, [0.0, 0.0, 0])
            s[0] += weight * v
            s[1] += weight
            s[2] += 1
    return {key: {name: (s[0] / s[1], int(s[2])) for name, s in acc.items() if s[1] > 0}
            for key, acc in sorted(sums.items())}


def expert_lines(records: Iterable[Mapping[str, Any]]) -> list[str]:
    """Report lines (markdown): per mode and family, the expert's rate of every event metric,
    and a flag on each rate above :data:`EXPERT_RATE_LIMIT` ("a metric the expert fails does
    not discriminate"). ``[]`` when the records hold no ``ok`` expert episode."""
    rates = expert_rates(records)
    if not rates:
        return []
    lines = [f"Expert rate of every event metric, per family (flagged above "
             f"{EXPERT_RATE_LIMIT:.0%}: a metric the expert fails does not discriminate):"]
    flags = []
    for (mode, family), by_metric in rates.items():
        n = max((k for _, k in by_metric.values()), default=0)
        unit = "logs" if mode == "open" else "episodes"
        parts = []
        for name, (rate, _k) in by_metric.items():
            mark = " (FLAG)" if rate > EXPERT_RATE_LIMIT else ""
            parts.append(f"{name} {rate:.3f}{mark}")
            if mark:
                flags.append(f"- FLAG {name}, {mode}, {family}: the expert's rate is {rate:.3f} "
                             f"> {EXPERT_RATE_LIMIT:.2f}; a metric the expert fails does not "
                             f"discriminate")
        lines.append(f"- {mode}, {family} ({n} {unit}): " + ", ".join(parts))
    return lines + flags
