"""Summary, report and plots from the episode records.

``summarise(records)`` -> the rows of ``summary.json``: one per agent x mode over all scenarios
(``scenario == "all"``) and one per agent x mode x scenario. Rows are sorted (agent, mode,
scenario) and are computed from the records sorted by key, so they are identical whichever
backend or completion order produced the records (timing columns aside: TIMING_COLUMNS).

Row columns: agent, mode, scenario, episodes (ok records), failures, excluded; then each metric
``m`` as ``m`` (mean), ``m_ci_low``, ``m_ci_high`` (bootstrap 95%, :func:`metrics.bootstrap_ci`):
``collision_rate``, ``lane_violation_rate`` (both modes); open: ``l2_1s``, ``l2_2s``, ``l2_3s``
(frame-weighted over logs), ``frames``; closed: ``collision_at_fault_rate``, ``off_road_rate``,
``comfort_rate``, ``progress_ratio``, ``route_completion``, ``min_ttc_s``, ``mean_speed_mps``,
``score``; per-plan means ``backbone_gflops``, ``sparsity`` and the timings ``backbone_latency_ms``,
``planning_latency_ms``; ``few_episodes``: fewer than :data:`MIN_EPISODES` ok episodes, so the
row's intervals are rough; ``provenance`` (:func:`pad_sim.provenance.summary_of`: the code /
package / weights states of the row's records with their counts, and whether they are mixed).
Columns that do not apply to a mode are null. The report's header lists the provenance states
and says so when the records are mixed (records without provenance count as ``unknown``), then
how the run relates to the README's tables (:func:`readme_relation`) and which cells have too
few episodes for their intervals (:func:`sample_size_lines`). :func:`terminal_table` is the
compact end-of-run summary (at most :data:`TERMINAL_WIDTH` characters a line).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import spearmanr

from pad_sim import provenance
from pad_sim.bench import media, sanity
from pad_sim.bench import metrics as M
from pad_sim.bench.paired_tests import exact_tests_lines
from pad_sim.bench.records import MODES, clean, sorted_records
from pad_sim.mask_coverage import MASK_COVERAGE_KEYS

SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.md"

# summary column -> (record metric, modes it applies to)
RATE_COLUMNS = {
    "collision_rate": ("collision", ("open", "closed")),
    "lane_violation_rate": ("lane_violation", ("open", "closed")),
    "l2_1s": ("l2_1s", ("open",)),
    "l2_2s": ("l2_2s", ("open",)),
    "l2_3s": ("l2_3s", ("open",)),
    "collision_at_fault_rate": ("collision_at_fault", ("closed",)),
    "off_road_rate": ("off_road", ("closed",)),
    "comfort_rate": ("comfortable", ("closed",)),
    "progress_ratio": ("progress_ratio", ("closed",)),
    "route_completion": ("route_completion", ("closed",)),
    "min_ttc_s": ("min_ttc_s", ("closed",)),
    "mean_speed_mps": ("mean_speed_mps", ("closed",)),
    "score": ("score", ("closed",)),
    "traffic_divergence_mean_m": ("traffic_divergence_mean_m", ("closed",)),
    "traffic_departed_share": ("traffic_departed_share", ("closed",)),
}
STAT_COLUMNS = ("backbone_gflops", "mask_net_gflops", "total_gflops", "sparsity")
TIMING_COLUMNS = ("planning_latency_ms", "backbone_latency_ms")
"""Wall-clock columns: differ between runs and backends; everything else is reproducible."""
MIN_EPISODES = 10
"""A row (agent x mode x family, or pooled) with fewer ok episodes has rough intervals: a
bootstrap over a handful of episodes understates the uncertainty. The report says so."""
ROUGH_MARK = "*"
"""Marks the episode count of a row with fewer than :data:`MIN_EPISODES` in the tables."""


def _kind(mode: str) -> str:
    return "open" if mode == "open" else "closed"


def summarise(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows of summary.json (see the module docstring)."""
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for r in sorted_records(records):
        groups[(r["agent"], r["mode"], r["scenario"])].append(r)
        groups[(r["agent"], r["mode"], "all")].append(r)
    mode_order = {m: i for i, m in enumerate(MODES)}
    keys = sorted(groups, key=lambda k: (k[0], mode_order.get(k[1], 99), k[2] != "all", k[2]))
    return [_row(k, groups[k]) for k in keys]


def _row(key: tuple[str, str, str], recs: list[dict]) -> dict[str, Any]:
    agent, mode, scenario = key
    ok = [r for r in recs if r["status"] == "ok"]
    row: dict[str, Any] = {
        "agent": agent, "mode": mode, "scenario": scenario, "episodes": len(ok),
        "failures": sum(r["status"] == "failed" for r in recs),
        "excluded": sum(r["status"] == "excluded" for r in recs),
    }
    kind = _kind(mode)
    weights = (np.array([r["metrics"].get("frames") or 0.0 for r in ok], dtype=np.float64)
               if kind == "open" else None)
    if kind == "open":
        row["frames"] = int(weights.sum()) if len(ok) else 0
    for col, (metric, kinds) in RATE_COLUMNS.items():
        if kind in kinds:
            vals = np.array([_num(r["metrics"].get(metric)) for r in ok], dtype=np.float64)
            mean, lo, hi = M.bootstrap_ci(vals, weights)
        else:
            mean = lo = hi = math.nan
        row[col], row[f"{col}_ci_low"], row[f"{col}_ci_high"] = mean, lo, hi
    for col in STAT_COLUMNS:
        vals = [_num(r["stats"].get(col)) for r in ok]
        row[col] = _nanmean(vals)
    for col in TIMING_COLUMNS:
        row[col] = _nanmean([_num(r.get("timing", {}).get(col)) for r in ok])
    row["few_episodes"] = len(ok) < MIN_EPISODES
    row["provenance"] = provenance.summary_of(recs)
    return clean(row)


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _nanmean(vals: list[float]) -> float:
    a = np.asarray(vals, dtype=np.float64)
    return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan


def failures(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Failed and excluded records, canonical order."""
    return [r for r in sorted_records(records) if r["status"] != "ok"]


# --- text -----------------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _ci(row: dict, col: str, digits: int = 3) -> str:
    v = row.get(col)
    if v is None:
        return "-"
    lo, hi = row.get(f"{col}_ci_low"), row.get(f"{col}_ci_high")
    return f"{v:.{digits}f} [{_fmt(lo, digits)}, {_fmt(hi, digits)}]"


TABLE_COLUMNS = (
    ("agent", None), ("mode", None), ("scenario", None), ("episodes", None), ("failures", None),
    ("excluded", None), ("collision_rate", "ci"), ("lane_violation_rate", "ci"),
    ("l2_3s", "ci"), ("collision_at_fault_rate", "ci"), ("off_road_rate", "ci"),
    ("progress_ratio", "ci"), ("score", "ci"), ("backbone_gflops", 3), ("sparsity", 3),
    ("backbone_latency_ms", 2), ("planning_latency_ms", 3),
)
"""(column, how) of the report's tables: ``"ci"``: mean [95% CI]; an int: that many digits."""


def _episodes(row: dict) -> str:
    """The episode count, marked :data:`ROUGH_MARK` when it is below :data:`MIN_EPISODES`."""
    n = row.get("episodes")
    return "-" if n is None else f"{n}{ROUGH_MARK if n < MIN_EPISODES else ''}"


def table_rows(rows: list[dict], *, scenario: str | None = "all") -> tuple[list[str], list[list]]:
    """(header, cells) of the summary table; ``scenario`` filters rows (None = every row)."""
    header = [c for c, _ in TABLE_COLUMNS]
    cells = []
    for r in rows:
        if scenario is not None and r["scenario"] != scenario:
            continue
        line = []
        for col, how in TABLE_COLUMNS:
            if col == "episodes":
                line.append(_episodes(r))
            elif how == "ci":
                line.append(_ci(r, col))
            elif isinstance(how, int):
                line.append(_fmt(r.get(col), how))
            else:
                line.append(_fmt(r.get(col)))
        cells.append(line)
    return header, cells


TERMINAL_WIDTH = 100
"""The end-of-run summary's lines are at most this many characters."""
TERMINAL_COLUMNS = (
    ("collision", "collision_rate", 3), ("at fault", "collision_at_fault_rate", 3),
    ("off road", "off_road_rate", 3), ("progress", "progress_ratio", 3), ("L2@3s", "l2_3s", 2),
)
"""(heading, summary column, digits) of :func:`terminal_table` after agent, mode and n."""


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


def terminal_table(rows: list[dict], *, scenario: str | None = "all") -> str:
    """The compact end-of-run summary, one line per row (pooled rows by default): agent, mode,
    ``n`` (ok episodes, :data:`ROUGH_MARK` below :data:`MIN_EPISODES`), collision, at fault,
    off road, progress and L2 at 3 s (means; ``-`` where a column does not apply to the mode),
    then where the intervals are. Every line is at most :data:`TERMINAL_WIDTH` characters
    (long agent names are cut with ``...``)."""
    shown = [r for r in rows if scenario is None or r["scenario"] == scenario]
    fixed = ["mode", "n", *(h for h, _, _ in TERMINAL_COLUMNS)]
    cells = [[r["mode"], _episodes(r), *(_fmt(r.get(c), d) for _, c, d in TERMINAL_COLUMNS)]
             for r in shown]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h)
              for i, h in enumerate(fixed)]
    if scenario is None:
        fixed.insert(1, "scenario")
        widths.insert(1, max(len("scenario"), *(len(r["scenario"]) for r in shown)))
        for c, r in zip(cells, shown, strict=True):
            c.insert(1, r["scenario"])
    room = TERMINAL_WIDTH - sum(widths) - 2 * len(widths)
    agent_w = max(len("agent"), min(room, max((len(r["agent"]) for r in shown), default=5)))
    header = ["agent", *fixed]
    widths = [agent_w, *widths]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    for r, c in zip(shown, cells, strict=True):
        line = [_clip(r["agent"], agent_w), *c]
        lines.append("  ".join(x.ljust(w) for x, w in zip(line, widths, strict=True)).rstrip())
    lines.append("means; 95% intervals, every metric and each family: report.md")
    if any(r.get("episodes") is not None and r["episodes"] < MIN_EPISODES for r in shown):
        lines.append(f"{ROUGH_MARK} fewer than {MIN_EPISODES} episodes: rough intervals")
    return "\n".join(lines)


def markdown_table(rows: list[dict], *, scenario: str | None = "all") -> str:
    header, cells = table_rows(rows, scenario=scenario)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(c) + " |" for c in cells]
    return "\n".join(out)


# --- plots ----------------------------------------------------------------------------------
def plot_rates(rows: list[dict], path: Path) -> Path:
    """Bar chart: collision and lane-violation rates per agent and mode, 95% CI error bars."""
    matplotlib.use("Agg")  # files, no display: chosen when drawing, not on import
    rows = [r for r in rows if r["scenario"] == "all"]
    agents = sorted({r["agent"] for r in rows})
    modes = [m for m in MODES if any(r["mode"] == m for r in rows)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), squeeze=False)
    width = 0.8 / max(len(modes), 1)
    for ax, col in zip(axes[0], ("collision_rate", "lane_violation_rate"), strict=True):
        for j, mode in enumerate(modes):
            xs, ys, err = [], [], [[], []]
            for i, a in enumerate(agents):
                r = next((r for r in rows if r["agent"] == a and r["mode"] == mode), None)
                if r is None or r.get(col) is None:
                    continue
                xs.append(i + (j - (len(modes) - 1) / 2) * width)
                ys.append(r[col])
                below, above = error_bar(r, col)
                err[0].append(below)
                err[1].append(above)
            ax.bar(xs, ys, width, yerr=err, capsize=3, label=mode)
        ax.set_xticks(range(len(agents)), agents, rotation=20)
        ax.set_ylabel(col.replace("_", " "))
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{col.replace('_', ' ')} (95% bootstrap CI)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def error_bar(row: dict, col: str) -> tuple[float, float]:
    """(below, above) lengths of the CI error bar of ``row[col]``: mean minus the CI's low end
    and high end minus mean, from the true bounds (a bound of 0.0 is a bound; only a missing
    one, None, gives a zero-length side)."""
    v = row[col]
    lo, hi = row.get(f"{col}_ci_low"), row.get(f"{col}_ci_high")
    return (max(v - (v if lo is None else lo), 0.0), max((v if hi is None else hi) - v, 0.0))


OPEN_VS_CLOSED_MIN_AGENTS = 3
"""The open-vs-closed plot is drawn only with at least this many agents in both modes (a rank
correlation needs them; fewer points say nothing)."""


def open_vs_closed(rows: list[dict]) -> dict[str, Any]:
    """Per agent: open-loop collision rate and L2 at 3 s vs the closed-loop (reactive, else
    non-reactive) collision rate and score; Spearman rank correlations over agents (NaN with
    fewer than 3 agents with both, or when one side is the same for every agent) and, for each,
    the reason it is NaN (``why_collision``, ``why_l2_vs_score``: :func:`rank_reason`; None
    when it is a number)."""
    allrows = {(r["agent"], r["mode"]): r for r in rows if r["scenario"] == "all"}
    agents = sorted({a for a, _ in allrows})
    closed_mode = ("closed-reactive" if any(m == "closed-reactive" for _, m in allrows)
                   else "closed-nonreactive")
    pts = []
    for a in agents:
        o, c = allrows.get((a, "open")), allrows.get((a, closed_mode))
        if o and c and o.get("collision_rate") is not None and c.get("collision_rate") is not None:
            pts.append({"agent": a, "open_collision_rate": o["collision_rate"],
                        "open_l2_3s": o.get("l2_3s"), "closed_collision_rate": c["collision_rate"],
                        "closed_score": c.get("score")})

    def rho(x: str, y: str) -> float:
        if rank_reason(pts, x, y, closed_mode) is not None:
            return math.nan
        xs, ys = zip(*((p[x], p[y]) for p in pts if p[x] is not None and p[y] is not None),
                     strict=True)
        return float(spearmanr(xs, ys).statistic)

    return {"closed_mode": closed_mode, "points": pts,
            "spearman_collision": rho("open_collision_rate", "closed_collision_rate"),
            "spearman_l2_vs_score": rho("open_l2_3s", "closed_score"),
            "why_collision": rank_reason(pts, "open_collision_rate", "closed_collision_rate",
                                         closed_mode),
            "why_l2_vs_score": rank_reason(pts, "open_l2_3s", "closed_score", closed_mode)}


RANK_LABELS = {"open_collision_rate": "open-loop collision rate", "open_l2_3s":
               "open-loop L2 at 3 s", "closed_collision_rate": "{mode} collision rate",
               "closed_score": "{mode} score"}
"""What :func:`rank_reason` calls each point field (``{mode}``: the closed mode)."""


def rank_reason(points: list[dict[str, Any]], x: str, y: str, closed_mode: str) -> str | None:
    """Why the Spearman correlation of ``x`` and ``y`` over ``points`` cannot be computed, as a
    phrase (``"every open-loop collision rate is 0"``, ``"2 agents have both; a rank
    correlation needs 3"``), or None when it can."""
    both = [(p[x], p[y]) for p in points if p[x] is not None and p[y] is not None]
    if len(both) < OPEN_VS_CLOSED_MIN_AGENTS:
        return (f"{len(both)} agent(s) have both; a rank correlation needs "
                f"{OPEN_VS_CLOSED_MIN_AGENTS}")
    for k, name in ((0, x), (1, y)):
        values = {v[k] for v in both}
        if len(values) < 2:
            label = RANK_LABELS.get(name, name).format(mode=closed_mode)
            return f"every {label} is {next(iter(values)):g}"
    return None


def _rho_text(r: float, why: str | None) -> str:
    return f"{r:.2f}" if why is None and not math.isnan(r) else f"n/a ({why or 'undefined'})"


def plot_open_vs_closed(corr: dict[str, Any], path: Path) -> Path:
    """Scatter: open-loop vs closed-loop per agent, Spearman rho in the titles (or why it is
    not defined: :func:`rank_reason`)."""
    matplotlib.use("Agg")  # files, no display: chosen when drawing, not on import
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    specs = (("open_collision_rate", "closed_collision_rate", "spearman_collision",
              "why_collision"),
             ("open_l2_3s", "closed_score", "spearman_l2_vs_score", "why_l2_vs_score"))
    for ax, (x, y, rk, why) in zip(axes, specs, strict=True):
        for p in corr["points"]:
            if p[x] is None or p[y] is None:
                continue
            ax.scatter(p[x], p[y])
            ax.annotate(p["agent"], (p[x], p[y]), fontsize=8, xytext=(3, 3),
                        textcoords="offset points")
        ax.set_xlabel(f"open loop: {x.removeprefix('open_')}")
        ax.set_ylabel(f"{corr['closed_mode']}: {y.removeprefix('closed_')}")
        ax.set_title(f"Spearman rho = {_rho_text(corr[rk], corr.get(why))}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- what the numbers can be compared with --------------------------------------------------
README_RECORDS = "benchmarks/results/v7-test-uni"
"""The record folder the README's results table comes from."""
README_SUITE = "test"
README_AGENTS = {
    "constant-velocity": "constant-velocity",
    **{f"{n}-driving": f"{n}-driving" for n in
       ("sa-nmp", "dense", "nmp", "road-mask", "vehicle-mask", "proximity-mask")},
    **{f"{n}+forecast10o1+map10m0@v7": f"{n}-driving" for n in
       ("sa-nmp", "dense", "nmp", "road-mask", "vehicle-mask", "proximity-mask")},
}
"""Record agent name -> its row in the README's table (the README's own records name the
driving specs in the old grammar, ``NAME+forecast10o1+map10m0@v7``)."""
README_EPISODES = 100
"""Episodes per agent and mode in the README's run (25 seeds x 4 families)."""


def readme_relation(records: Iterable[dict[str, Any]], suite_name: str = "") -> str:
    """One paragraph: whether this run's suite and agents are those of the README's table
    (:data:`README_RECORDS`: the ``test`` suite, the six ``NAME-driving`` specs and
    ``constant-velocity``, every mode) and so whether its numbers can be set beside it. A
    learned network named alone (``sa-nmp``) is the paper's planner, its learned cost alone,
    not the README's ``sa-nmp-driving``."""
    recs = list(records)
    suites = sorted({str((r.get("config") or {}).get("suite") or suite_name) for r in recs}
                    - {""}) or ([suite_name] if suite_name else [])
    agents = list(dict.fromkeys(r["agent"] for r in recs))
    theirs = ("the README's results table comes from the `test` suite with the six "
              "`NAME-driving` planner specs and `constant-velocity`, every mode, "
              f"{README_EPISODES} episodes per agent and mode ({README_RECORDS})")
    same = [a for a in agents if a in README_AGENTS]
    other = [a for a in agents if a not in README_AGENTS]
    plain = [a for a in other if f"{a}-driving" in README_AGENTS]
    why_plain = (f" {', '.join(f'`{a}`' for a in plain)} "
                 f"{'is' if len(plain) == 1 else 'are'} the learned cost alone (the paper's "
                 "planner), not the README's "
                 f"{', '.join(f'`{a}-driving`' for a in plain)}." if plain else "")
    if suites != [README_SUITE]:
        named = ", ".join(f"`{x}`" for x in suites) or "unknown"
        return (f"**Compared with the README**: {theirs}. This run's suite is {named}, not "
                f"`{README_SUITE}`, so its numbers are not comparable with the README's."
                + why_plain)
    if not same:
        return (f"**Compared with the README**: {theirs}. This run is on `{README_SUITE}` but "
                "none of its agents is in that table, so its numbers are not comparable with "
                f"the README's rows.{why_plain}")
    counts: dict[tuple[str, str], int] = defaultdict(int)
    for r in recs:
        if r["agent"] in README_AGENTS:
            counts[(r["agent"], r["mode"])] += 1
    fewest = min(counts.values())
    sample = ("" if fewest >= README_EPISODES else
              f" It has as few as {fewest} of the README's {README_EPISODES} episodes per agent "
              "and mode: a subset, comparable in expectation only, with wider intervals.")
    rows = ", ".join(f"`{a}`" for a in same)
    rest = ("" if not other else
            f" {', '.join(f'`{a}`' for a in other)} "
            f"{'is' if len(other) == 1 else 'are'} not in the README's table.{why_plain}")
    return (f"**Compared with the README**: {theirs}. This run is on the same suite, and "
            f"{rows} {'is' if len(same) == 1 else 'are'} in that table: those rows are "
            "comparable with the README's (a difference beyond the intervals is a change of "
            f"code or weights: see the provenance above).{sample}{rest}")


def sample_size_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The report's warning about small samples: how many rows (agent x mode x family, and
    pooled) have fewer than :data:`MIN_EPISODES` ok episodes, so their intervals are rough
    (marked :data:`ROUGH_MARK` in the tables); nothing when none has."""
    cells = [r for r in rows if r["scenario"] != "all"]
    few = [r for r in cells if (r.get("episodes") or 0) < MIN_EPISODES]
    pooled = [r for r in rows if r["scenario"] == "all" and (r.get("episodes") or 0)
              < MIN_EPISODES]
    if not few and not pooled:
        return []
    least = min(r.get("episodes") or 0 for r in [*few, *pooled])
    return [f"**Small samples**: {len(few)} of {len(cells)} family / agent / mode cells"
            + (f" and {len(pooled)} pooled rows" if pooled else "")
            + f" have fewer than {MIN_EPISODES} episodes (as few as {least}): their 95% "
            "intervals are rough (a bootstrap over a few episodes understates the "
            f"uncertainty). Their episode counts are marked `{ROUGH_MARK}`; run more "
            "episodes (`--episodes N`) before reading differences between them.", ""]


# --- files ----------------------------------------------------------------------------------
def write_summary(rows: list[dict], out: Path) -> Path:
    path = Path(out) / SUMMARY_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(rows, indent=1, sort_keys=True, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


SIDE_BY_SIDE = (
    ("open", "l2_3s", "open: L2 at 3 s [m]", 2),
    ("open", "collision_rate", "open: collision", 3),
    ("open", "lane_violation_rate", "open: lane viol.", 3),
    ("closed-nonreactive", "collision_rate", "closed-nonreactive: collision", 3),
    ("closed-reactive", "collision_rate", "closed-reactive: collision", 3),
    ("closed-reactive", "lane_violation_rate", "closed-reactive: lane viol.", 3),
    ("closed-reactive", "score", "closed-reactive: score", 3),
    ("closed-nonreactive", "collision_at_fault_rate", "closed-nonreactive: at fault", 3),
    ("closed-reactive", "collision_at_fault_rate", "closed-reactive: at fault", 3),
    ("closed-reactive", "off_road_rate", "closed-reactive: off road", 3),
    ("closed-reactive", "progress_ratio", "closed-reactive: progress", 3),
)
"""(mode, column, heading, digits) of :func:`side_by_side_table`, each with its 95% CI (the
last four are the README's results columns)."""


def side_by_side_table(rows: list[dict], *, scenario: str = "all") -> str:
    """Markdown table with one line per agent and the modes side by side (open-loop L2, collision
    and lane violation; closed-loop collision in both traffic modes, reactive lane violation and
    score, at fault in both traffic modes, reactive off road and progress; each with its CI),
    then per-plan backbone GFLOPs, the mask network's GFLOPs (counted separately), their sum,
    sparsity and backbone ms (from the agent's closed-reactive row, else its first). A mode
    that was not run shows ``-``; an agent with a row of fewer than :data:`MIN_EPISODES`
    episodes is marked :data:`ROUGH_MARK`."""
    by = {(r["agent"], r["mode"]): r for r in rows if r["scenario"] == scenario}
    agents = list(dict.fromkeys(r["agent"] for r in rows if r["scenario"] == scenario))
    header = ["agent", *(h for _, _, h, _ in SIDE_BY_SIDE), "backbone GFLOPs",
              "mask-net GFLOPs", "total GFLOPs", "sparsity", "backbone ms"]
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for agent in agents:
        rough = any(r.get("episodes") is not None and r["episodes"] < MIN_EPISODES
                    for (a, _), r in by.items() if a == agent)
        cells = [f"`{agent}`{ROUGH_MARK if rough else ''}"]
        for mode, col, _, digits in SIDE_BY_SIDE:
            row = by.get((agent, mode))
            cells.append(_ci(row, col, digits) if row else "-")
        stats = by.get((agent, "closed-reactive")) or next(
            r for (a, _), r in by.items() if a == agent)
        cells += [_fmt(stats.get(k), 3) for k in STAT_COLUMNS]
        cells.append(_fmt(stats.get("backbone_latency_ms"), 1))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


PAIRED = (
    ("open", "l2_3s", "open: L2 at 3 s [m]", 2),
    ("closed-nonreactive", "collision", "closed-nonreactive: collision", 3),
    ("closed-reactive", "collision", "closed-reactive: collision", 3),
)
"""(mode, record metric, heading, digits) of :func:`paired_differences`."""
REFERENCE_AGENT = "constant-velocity"
RULE_BASED_REFERENCE_AGENT = "pdm-closed"
REFERENCE_AGENTS = (REFERENCE_AGENT, RULE_BASED_REFERENCE_AGENT)
"""The references every agent is paired against, each in its own report section when its
records are in the run: the naive baseline and the non-privileged rule-based planner
(PDM-Closed's recipe, :mod:`pad_sim.agents.pdm_closed`). A later reference's section leaves out
the earlier references (their pair is in the earlier section, with the sign flipped)."""
REFERENCE_TITLES = {REFERENCE_AGENT: "the naive baseline",
                    RULE_BASED_REFERENCE_AGENT: "the rule-based reference"}
PAPER_REFERENCE_AGENT = "sa-nmp"
"""The paper's comparison: the report also pairs every other learned agent against it."""


def paired_differences(records: Iterable[dict[str, Any]], *, reference: str = REFERENCE_AGENT,
                       ) -> list[dict[str, Any]]:
    """Each agent minus ``reference`` on the very same episodes: for every (mode, metric) of
    :data:`PAIRED`, the per-episode difference over the (scenario, seed) pairs where both
    records are ok, its mean (open loop: frame-weighted, as the rows) and a paired bootstrap 95%
    CI over pairs. Negative is better for every metric here. Pairing removes the variation
    between scenes that both agents share, so the interval is narrower than comparing the two
    rows' intervals. Rows: agent, mode, metric, pairs, diff, diff_ci_low, diff_ci_high."""
    ok = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r
          for r in sorted_records(records) if r["status"] == "ok"}
    metric_of = {mode: metric for mode, metric, _, _ in PAIRED}
    pairs: dict[tuple[str, str], tuple[list[float], list[float]]] = {}  # (agent, mode) -> d, w
    for (agent, mode, scenario, seed), r in ok.items():  # canonical order: reproducible CIs
        ref = ok.get((reference, mode, scenario, seed))
        if agent == reference or mode not in metric_of or ref is None:
            continue
        metric = metric_of[mode]
        v, v_ref = _num(r["metrics"].get(metric)), _num(ref["metrics"].get(metric))
        if math.isfinite(v) and math.isfinite(v_ref):
            diffs, weights = pairs.setdefault((agent, mode), ([], []))
            diffs.append(v - v_ref)
            weights.append((r["metrics"].get("frames") or 0.0) if mode == "open" else 1.0)
    agents = list(dict.fromkeys(a for a, *_ in ok if a != reference))
    out: list[dict[str, Any]] = []
    for agent in agents:
        for mode, metric, _, _ in PAIRED:
            if (agent, mode) not in pairs:
                continue
            diffs, weights = pairs[(agent, mode)]
            mean, lo, hi = M.bootstrap_ci(np.array(diffs), np.array(weights, dtype=np.float64))
            out.append(clean({"agent": agent, "mode": mode, "metric": metric,
                              "pairs": len(diffs), "diff": mean, "diff_ci_low": lo,
                              "diff_ci_high": hi}))
    return out


def paired_table(diffs: list[dict[str, Any]], *, reference: str = REFERENCE_AGENT) -> str:
    """Markdown table of :func:`paired_differences`: one line per agent, each cell
    ``diff [low, high] (pairs)``; a cell whose whole interval is below 0 is marked better."""
    by = {(d["agent"], d["mode"], d["metric"]): d for d in diffs}
    agents = list(dict.fromkeys(d["agent"] for d in diffs))
    header = ["agent", *(f"{h} minus `{reference}`" for _, _, h, _ in PAIRED)]
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for agent in agents:
        cells = [f"`{agent}`"]
        for mode, metric, _, digits in PAIRED:
            d = by.get((agent, mode, metric))
            if d is None:
                cells.append("-")
                continue
            verdict = (" **better**" if d["diff_ci_high"] < 0 else
                       " worse" if d["diff_ci_low"] > 0 else "")
            cells.append(f"{d['diff']:+.{digits}f} [{d['diff_ci_low']:+.{digits}f}, "
                         f"{d['diff_ci_high']:+.{digits}f}] ({d['pairs']}){verdict}")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def mask_coverage_rows(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per masked agent, its open-loop records' mask coverage
    (:data:`pad_sim.mask_coverage.MASK_COVERAGE_KEYS`), each averaged over the logs that have it,
    weighted by the log's frames; ``logs`` counts them. Agents without a mask have none."""
    sums: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    weights: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    logs: dict[str, int] = defaultdict(int)
    for r in sorted_records(records):
        if r["mode"] != "open" or r["status"] != "ok" or "mask_sparsity" not in r["metrics"]:
            continue
        logs[r["agent"]] += 1
        w = float(r["metrics"].get("frames") or 0.0)
        for k in MASK_COVERAGE_KEYS:
            v = _num(r["metrics"].get(k))
            if math.isfinite(v) and w > 0:
                sums[r["agent"]][k].append(v * w)
                weights[r["agent"]][k].append(w)
    return [{"agent": a, "logs": n,
             **{k: (sum(sums[a][k]) / sum(weights[a][k]) if weights[a][k] else math.nan)
                for k in MASK_COVERAGE_KEYS}} for a, n in logs.items()]


def mask_coverage_lines(records: Iterable[dict[str, Any]]) -> list[str]:
    """The report's mask coverage section (nothing when no masked agent ran open loop)."""
    rows = mask_coverage_rows(records)
    if not rows:
        return []
    out = ["## What the masks keep (open loop)", "",
           "Share of the cells a masked agent's mask keeps active, per region, over the open-loop "
           "frames (each log's share pooled over its cells, then averaged over logs by frames): "
           "the expert's 3 s path corridor (cells within 1.5 m of it; *far*: beyond 10 m), and "
           "the other cars' current and future boxes. Sparsity: the share of all cells off "
           "(`pad_sim.mask_coverage`).", "",
           "| agent | logs | " + " | ".join(MASK_COVERAGE_KEYS) + " |",
           "|---|---|" + "---|" * len(MASK_COVERAGE_KEYS)]
    for r in rows:
        out.append(f"| `{r['agent']}` | {r['logs']} | " + " | ".join(
            "-" if math.isnan(r[k]) else f"{r[k]:.3f}" for k in MASK_COVERAGE_KEYS) + " |")
    return out + [""]


def paired_sections(records: list[dict[str, Any]]) -> list[str]:
    """The report's "Paired against" sections, one per reference of :data:`REFERENCE_AGENTS`
    with pairs in ``records`` (a reference's section leaves out the references before it)."""
    lines: list[str] = []
    for k, ref in enumerate(REFERENCE_AGENTS):
        diffs = [d for d in paired_differences(records, reference=ref)
                 if d["agent"] not in REFERENCE_AGENTS[:k]]
        if not diffs:
            continue
        lines += [
            f"## Paired against `{ref}` ({REFERENCE_TITLES[ref]})", "",
            "Per-episode differences on the same logs / seeds (agent minus "
            f"`{ref}`; negative is better), mean [paired bootstrap 95% CI] "
            "(pairs). **better**: the whole interval is below zero; worse: above.", "",
            paired_table(diffs, reference=ref), "",
        ]
    return lines


IDENTITY_IGNORED = frozenset({"traffic_divergence_mean_m", "traffic_divergence_max_m",
                              "traffic_departed_share", *M.TIMING_METRICS})
"""Metrics left out when asking whether a reactive episode equals its non-reactive twin."""


def reactive_vs_nonreactive(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per agent, the (scenario, seed) pairs run ok in both closed modes: ``pairs``;
    ``identical``: pairs whose closed-loop metrics are equal (divergence and timing aside);
    ``quiet``: reactive episodes in which no other vehicle departed from the expert log's path
    by more than metrics.DEPARTED_THRESHOLD_M; ``identical_quiet``: pairs both identical and
    quiet; the reactive episodes' mean ``departed_share``, mean ``divergence_mean_m`` and
    largest ``divergence_max_m`` (None where the records predate the divergence metrics)."""
    ok = {(r["agent"], r["mode"], r["scenario"], int(r["seed"])): r
          for r in sorted_records(records) if r["status"] == "ok"}
    out = []
    for agent in dict.fromkeys(a for a, *_ in ok):
        pairs = identical = quiet = identical_quiet = 0
        share, mean_d, max_d = [], [], []
        for (a, mode, scenario, seed), rr in ok.items():
            nr = ok.get((a, "closed-nonreactive", scenario, seed))
            if a != agent or mode != "closed-reactive" or nr is None:
                continue
            pairs += 1
            same = ({k: v for k, v in rr["metrics"].items() if k not in IDENTITY_IGNORED}
                    == {k: v for k, v in nr["metrics"].items() if k not in IDENTITY_IGNORED})
            d = rr["metrics"].get("traffic_departed_share")
            calm = d is not None and d == 0.0
            identical += same
            quiet += calm
            identical_quiet += same and calm
            if d is not None:
                share.append(d)
                mean_d.append(_num(rr["metrics"].get("traffic_divergence_mean_m")))
                max_d.append(_num(rr["metrics"].get("traffic_divergence_max_m")))
        if pairs:
            out.append(clean({
                "agent": agent, "pairs": pairs, "identical": identical, "quiet": quiet,
                "identical_quiet": identical_quiet, "with_divergence": len(share),
                "departed_share": _nanmean(share) if share else None,
                "divergence_mean_m": _nanmean(mean_d) if mean_d else None,
                "divergence_max_m": float(np.nanmax(max_d)) if max_d and
                np.isfinite(max_d).any() else None}))
    return out


def reactive_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The report's section on closed-reactive vs closed-nonreactive (from
    :func:`reactive_vs_nonreactive`)."""
    if not rows:
        return []
    thr = M.DEPARTED_THRESHOLD_M
    lines = [
        "## Reactive vs non-reactive traffic", "",
        "In closed-nonreactive traffic every other vehicle replays the expert's log; in "
        "closed-reactive traffic the same drivers start from the same scene and react to the "
        "agent. Traffic divergence (per reactive episode) is how far the other vehicles' paths "
        "departed from that log (matched by vehicle id): when no vehicle departed, the agent "
        "met exactly the traffic of the replay, and both modes give the same episode.", "",
        f"| agent | pairs | identical metrics | no vehicle departed > {thr} m | both | "
        "share of vehicles departed | mean divergence [m] | max divergence [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['agent']}` | {r['pairs']} | {r['identical']} | {r['quiet']} | "
            f"{r['identical_quiet']} | {_fmt(r['departed_share'])} | "
            f"{_fmt(r['divergence_mean_m'], 2)} | {_fmt(r['divergence_max_m'], 2)} |")
    n_id = sum(r["identical"] for r in rows)
    n_both = sum(r["identical_quiet"] for r in rows)
    n_div = sum(r["with_divergence"] for r in rows)
    lines.append("")
    if n_div == 0:
        lines.append("These records predate the traffic divergence metrics: rerun to explain "
                     "the identical pairs.")
    else:
        n_pairs = sum(r["pairs"] for r in rows)
        lines.append(
            f"{n_id} of {n_pairs} pairs have identical metrics in both modes; in {n_both} of "
            f"them no other vehicle departed from the replayed path by more than {thr} m (the "
            "reactive drivers never had to react to this agent), which is why those rows "
            "match." + ("" if n_both == n_id else
                        f" The other {n_id - n_both} identical pairs had traffic that departed "
                        "without changing any metric of the ego."))
    return [*lines, ""]


def gallery_entries(records: Iterable[dict[str, Any]], out: Path) -> list[dict[str, Any]]:
    """Closed-loop episodes that collided or left the road, canonical order, with the media
    files the run wrote for them (paths relative to ``out``; None when absent): ``strip``
    (gallery/), ``video`` (videos/, mp4 or gif), ``log`` (episodes/)."""
    out = Path(out)
    entries = []
    for r in sorted_records(records):
        if r["status"] != "ok" or r["mode"] == "open" or not media.failed(r["metrics"]):
            continue
        stem = r["key"].replace("|", "_")
        found = {}
        for kind, folder, exts in (("strip", "gallery", (".png",)),
                                   ("video", "videos", (".mp4", ".gif")),
                                   ("log", "episodes", (".npz",))):
            hit = next((f"{folder}/{stem}{e}" for e in exts if (out / folder / f"{stem}{e}")
                        .exists()), None)
            found[kind] = hit
        what = [w for w, k in (("collision", "collision"), ("at fault", "collision_at_fault"),
                               ("off-road", "off_road")) if (r["metrics"].get(k) or 0) > 0]
        entries.append({"record": r, "stem": stem, "what": what, **found})
    return entries


def gallery_lines(entries: list[dict[str, Any]]) -> list[str]:
    """The report's failure gallery: per agent, each failed episode's strip and video."""
    lines = ["## Failure gallery", ""]
    if not entries:
        return [*lines, "No closed-loop episode collided or left the road.", ""]
    lines += ["Closed-loop episodes that collided or left the road, the last seconds of each "
              "(one panel per plan; the vehicle hit outlined in red).", ""]
    for agent in dict.fromkeys(e["record"]["agent"] for e in entries):
        lines += [f"### `{agent}`", ""]
        for e in (e for e in entries if e["record"]["agent"] == agent):
            r = e["record"]
            links = [f"[video]({e['video']})" if e["video"] else None,
                     f"[log]({e['log']})" if e["log"] else None]
            head = (f"- {r['mode']}, {r['scenario']} seed {r['seed']}: {', '.join(e['what'])}"
                    + (" — " + ", ".join(x for x in links if x) if any(links) else ""))
            lines.append(head)
            if e["strip"]:
                lines += ["", f"  ![{e['stem']}]({e['strip']})", ""]
        lines.append("")
    return lines


def expert_section(records: Iterable[dict[str, Any]]) -> list[str]:
    """``## The expert on the same episodes``: each family's expert rate of every event metric,
    flagged where the expert itself fails a metric (:func:`pad_sim.bench.sanity.expert_lines`);
    nothing without expert records."""
    lines = sanity.expert_lines(records)
    return ["## The expert on the same episodes", "", *lines, ""] if lines else []


def planner_lines(records: Iterable[dict[str, Any]]) -> list[str]:
    """The ``## Planners`` section: every learned planner's spec as the records carry it (its
    TOML: network, weights version, every cost-term field), once per agent name."""
    specs: dict[str, dict[str, Any]] = {}
    for r in records:
        if r.get("planner") and r["agent"] not in specs:
            specs[r["agent"]] = r["planner"]
    if not specs:
        return []
    lines = ["## Planners", "", "The planner spec of each learned agent (`--agent SPEC.toml` runs "
             "it again):", ""]
    for name, spec in sorted(specs.items()):
        lines += [f"### `{name}`", "", "```toml", spec_toml(spec).rstrip(), "```", ""]
    return lines


def spec_toml(spec: dict[str, Any]) -> str:
    """A record's ``planner`` dict as the TOML of a spec file (tables last)."""
    def value(v: Any) -> str:
        return json.dumps(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) \
            else repr(v)

    top = [f"{k} = {value(v)}" for k, v in spec.items() if not isinstance(v, dict)]
    tables = [f"\n[{k}]\n" + "\n".join(f"{kk} = {value(vv)}" for kk, vv in v.items())
              for k, v in spec.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


def write_report(records: list[dict], rows: list[dict], out: Path, *,
                 command: str = "", suite_name: str = "") -> Path:
    """summary.json, report.md and the PNG plots in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_summary(rows, out)
    plot_rates(rows, out / "rates.png")
    corr = open_vs_closed(rows)
    ovc = out / "open_vs_closed.png"
    if len(corr["points"]) >= OPEN_VS_CLOSED_MIN_AGENTS:
        plot_open_vs_closed(corr, ovc)
    else:
        ovc.unlink(missing_ok=True)  # a stale plot of an earlier report of this folder
    defs = M.metric_definitions()
    bad = failures(records)
    lines = [f"# PAD benchmark report{f': suite {suite_name}' if suite_name else ''}", ""]
    if command:
        lines += ["Command:", "", f"    {command}", ""]
    lines += provenance.report_lines(records)
    lines += [readme_relation(records, suite_name), ""]
    lines += sample_size_lines(rows)
    lines += planner_lines(records)
    lines += [
        "Rates are means over episodes (open loop: over planning frames of the expert logs, "
        "frame-weighted) with bootstrap 95% confidence intervals over episodes in brackets "
        f"({M.BOOTSTRAP_SAMPLES} resamples, seed {M.BOOTSTRAP_SEED}). "
        "`excluded`: expert logs in which the expert itself collided (open and "
        "closed-nonreactive only). `failures`: episodes that crashed or timed out.", "",
        "## Agents side by side", "", side_by_side_table(rows), "",
    ]
    lines += paired_sections(records)
    paper = [d for d in paired_differences(records, reference=PAPER_REFERENCE_AGENT)
             if d["agent"] not in REFERENCE_AGENTS]
    if paper:
        lines += [
            f"## Paired against `{PAPER_REFERENCE_AGENT}` (the paper's comparison)", "",
            f"Each agent minus `{PAPER_REFERENCE_AGENT}` on the same logs / seeds, as above: "
            f"positive: `{PAPER_REFERENCE_AGENT}` is better; **better**: the agent is better "
            f"than `{PAPER_REFERENCE_AGENT}` (the whole interval below zero); worse: "
            f"`{PAPER_REFERENCE_AGENT}` is better (above).", "",
            paired_table(paper, reference=PAPER_REFERENCE_AGENT), "",
        ]
    lines += exact_tests_lines(records, references=REFERENCE_AGENTS,
                               paper=PAPER_REFERENCE_AGENT)
    lines += mask_coverage_lines(records)
    lines += [
        "## All scenarios", "", markdown_table(rows, scenario="all"), "",
        "## Per scenario family", "", markdown_table(
            [r for r in rows if r["scenario"] != "all"], scenario=None), "",
        *reactive_lines(reactive_vs_nonreactive(records)),
        *expert_section(records),
        "## Plots", "", "![rates](rates.png)", "", *open_vs_closed_lines(corr), "",
        "## Metric definitions", "", "### Open loop (per planning frame of an expert log)", "",
    ]
    lines += [f"- **{k}**: {v}" for k, v in defs["open"].items()]
    lines += ["", "### Closed loop (per episode)", ""]
    lines += [f"- **{k}**: {v}" for k, v in defs["closed"].items()]
    lines += ["", "## Failed and excluded episodes", ""]
    if bad:
        lines += [f"- `{r['key']}` {r['status']}: {r['error']}" for r in bad]
    else:
        lines += ["none"]
    lines += ["", *gallery_lines(gallery_entries(records, out))]
    videos = sorted((out / "videos").glob("*")) if (out / "videos").exists() else []
    if videos:
        lines += ["", "## Videos", ""] + [f"- [{v.name}](videos/{v.name})" for v in videos]
    path = out / REPORT_FILE
    path.write_text("\n".join(lines) + "\n")
    return path


def open_vs_closed_lines(corr: dict[str, Any]) -> list[str]:
    """The open-vs-closed plot and its rank correlations (each a number or why it is not one:
    :func:`rank_reason`), or the sentence saying why there is no plot (fewer than
    OPEN_VS_CLOSED_MIN_AGENTS agents with both modes)."""
    n = len(corr["points"])
    if n < OPEN_VS_CLOSED_MIN_AGENTS:
        return [f"No open-vs-closed plot: {n} agent(s) ran both open loop and "
                f"{corr['closed_mode']}; a rank comparison needs at least "
                f"{OPEN_VS_CLOSED_MIN_AGENTS}."]
    return ["![open vs closed](open_vs_closed.png)", "",
            f"Open loop vs {corr['closed_mode']} over {n} agents: Spearman rho (collision rate) "
            f"= {_rho_text(corr['spearman_collision'], corr.get('why_collision'))}, rho (open "
            "L2 at 3 s vs closed score) = "
            f"{_rho_text(corr['spearman_l2_vs_score'], corr.get('why_l2_vs_score'))}."]


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = 2) -> Path:
    """Frames (H, W, 3) uint8 -> MP4 (H.264, yuv420p) or, without any ffmpeg, GIF:
    :func:`pad_sim.bench.media.write_video` (kept here for older callers)."""
    return media.write_video(frames, path, fps=fps)
