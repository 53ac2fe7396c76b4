"""Exact paired tests of closed-loop events between agents, with Holm's correction: the
report's "Exact paired tests" section (issue 30 item 6).

An at-fault collision or an off-road exit is a yes / no outcome per episode. Two agents driven
on the same (family, seed, mode) make a pair. Only the discordant pairs carry information: one
agent had the event and the other did not. :func:`exact_paired_tests` counts them and applies
the exact McNemar test (:func:`pad_sim.stats.mcnemar_exact`) to every comparison: each agent
against each reference present (the naive baseline and the rule-based planner), and each
learned agent against the paper's SA-NMP. Holm's step-down adjustment then runs over the whole
family of those tests (:func:`pad_sim.stats.holm`). With each test's pairs and observed
discordance, the row also says the smallest difference in rates the design detects at 80%
power (:func:`pad_sim.stats.mcnemar_detectable_difference`): a non-significant row with a
large detectable difference is a design too small to tell, not evidence of no difference.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from pad_sim.bench.records import sorted_records
from pad_sim.stats import discordant, holm, mcnemar_detectable_difference, mcnemar_exact

__all__ = ["EVENTS", "exact_paired_tests", "exact_tests_lines", "exact_tests_table"]

EVENTS = (
    ("closed-reactive", "collision_at_fault", "reactive: at fault"),
    ("closed-nonreactive", "collision_at_fault", "non-reactive: at fault"),
    ("closed-reactive", "off_road", "reactive: off-road"),
    ("closed-nonreactive", "off_road", "non-reactive: off-road"),
)
"""(mode, per-episode record metric, heading) of the tested outcomes."""
ALPHA = 0.05
"""The family-wise error rate Holm's adjustment holds."""


def _comparisons(agents: Sequence[str], references: Sequence[str], paper: str
                 ) -> list[tuple[str, str]]:
    """(agent, reference) pairs: every other agent against each reference present, then every
    agent not a reference against ``paper`` (when present)."""
    out: list[tuple[str, str]] = []
    for k, ref in enumerate(references):
        if ref in agents:
            out += [(a, ref) for a in agents if a != ref and a not in references[:k]]
    if paper in agents:
        out += [(a, paper) for a in agents if a != paper and a not in references]
    return out


def exact_paired_tests(records: Iterable[dict[str, Any]], *, references: Sequence[str],
                       paper: str) -> list[dict[str, Any]]:
    """One row per (comparison, event of :data:`EVENTS`) with pairs: agent, reference, mode,
    metric, pairs, agent_only, reference_only (discordant counts), p (exact McNemar), p_holm
    (Holm over every row), detectable (the smallest rate difference found at 80% power; nan
    when there is no discordance, or too few discordant pairs for any split to reach alpha)."""
    ok = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r
          for r in sorted_records(records) if r["status"] == "ok"}
    agents = list(dict.fromkeys(a for a, *_ in ok))
    rows: list[dict[str, Any]] = []
    for agent, ref in _comparisons(agents, references, paper):
        for mode, metric, _ in EVENTS:
            keys = sorted((s, seed) for a, m, s, seed in ok
                          if a == agent and m == mode and (ref, mode, s, seed) in ok)
            a_vals = [ok[(agent, mode, s, seed)]["metrics"].get(metric) for s, seed in keys]
            r_vals = [ok[(ref, mode, s, seed)]["metrics"].get(metric) for s, seed in keys]
            both = [(x, y) for x, y in zip(a_vals, r_vals, strict=True)
                    if x is not None and y is not None and math.isfinite(float(x))
                    and math.isfinite(float(y))]
            if not both:
                continue
            a_event = np.array([float(x) > 0 for x, _ in both])
            r_event = np.array([float(y) > 0 for _, y in both])
            b, c = discordant(a_event, r_event)
            n = len(both)
            rows.append({"agent": agent, "reference": ref, "mode": mode, "metric": metric,
                         "pairs": n, "agent_only": b, "reference_only": c,
                         "p": mcnemar_exact(b, c),
                         "detectable": (mcnemar_detectable_difference(n, (b + c) / n)
                                        if b + c else math.nan)})
    adjusted = holm([r["p"] for r in rows]) if rows else []
    for r, p in zip(rows, adjusted, strict=True):
        r["p_holm"] = float(p)
    return rows


def exact_tests_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per test, the discordant counts, p, Holm's p and the detectable
    difference; a row whose Holm p is at most :data:`ALPHA` is marked."""
    heading = {(m, k): h for m, k, h in EVENTS}
    out = ["| agent | against | outcome | pairs | agent only | against only | p (exact) | "
           "p (Holm) | detectable at 80% power |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mark = " **significant**" if r["p_holm"] <= ALPHA else ""
        det = "-" if math.isnan(r["detectable"]) else f"{r['detectable']:.2f}"
        out.append(f"| `{r['agent']}` | `{r['reference']}` | {heading[(r['mode'], r['metric'])]}"
                   f" | {r['pairs']} | {r['agent_only']} | {r['reference_only']} | "
                   f"{r['p']:.3g} | {r['p_holm']:.3g}{mark} | {det} |")
    return "\n".join(out)


def exact_tests_lines(records: list[dict[str, Any]], *, references: Sequence[str],
                      paper: str) -> list[str]:
    """The report section (nothing when no two agents share closed-loop episodes)."""
    rows = exact_paired_tests(records, references=references, paper=paper)
    if not rows:
        return []
    return [
        "## Exact paired tests (closed loop)", "",
        f"Per episode, did the agent have the event and did the one it is tested against? "
        f"Exact McNemar test on the discordant pairs; Holm's adjustment over all {len(rows)} "
        f"tests in this table (family-wise alpha {ALPHA}). *detectable*: the smallest "
        "difference in rates this many pairs with this discordance find at 80% power (`-`: "
        "no discordant pair, or too few for the exact test ever to reach the alpha). A row "
        "that is not significant and has a large detectable difference cannot tell the agents "
        "apart.", "",
        exact_tests_table(rows), "",
    ]
