"""The attention study's pre-registered analysis (docs/attention-study.md): the primary tests
T1 - T3, Holm's correction over them, the verdicts on H1 - H3, Fig. 4 and the descriptive tables
(Tables II and III), from benchmark records.

``python -m pad_sim.diagnostics.attention_study --manifest STUDY.toml --out DIR`` writes
``DIR/study.json`` (every number), ``DIR/study.md`` (the tables and verdicts) and
``DIR/fig4.png``. The manifest names each configuration's records, one entry per training seed
(seed k of one configuration is paired with seed k of another)::

    open_suite = "test"            # T1 and T3's open-loop L2 at 3 s; the descriptive tables
    closed_suite = "final-study"   # T2 and T3's reactive at-fault rate
    [configurations.sa-nmp]
    agent = "sa-nmp"               # the agent's name in the records (default: the table's name)
    seeds = ["runs/study/s0/bench/sa-nmp/records.jsonl.gz", "runs/study/s1/...", "..."]
    [[tables]]                     # optional: a sweep, one row per configuration
    name = "Table II: lambda_A"
    parameter = "lambda_A"
    rows = [{ value = "4.0", configuration = "sa-nmp" }, ...]

A seed's entry is a records file or a glob of them (its records of every mode and suite). Paths
are relative to the manifest. Every record used must have status ``ok`` and both planners of a
pair the same episodes (and, in open loop, the same frames): otherwise the error names them.

The rules, as the pre-registration states them (the reading of each is in the docstrings):
T1 is a hierarchical paired bootstrap non-inferiority test (margin 0.10 m, 10,000 resamples,
generator seed 0), T2 the exact McNemar test on the pooled discordant pairs with the same
bootstrap's interval on the rate difference, T3 an exact one-sided permutation test of
Spearman's rho over the eight configurations; Holm over the six at alpha 0.05.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.bench.records import read_records
from pad_sim.config import load_toml
from pad_sim.stats import (
    holm,
    mcnemar_detectable_difference,
    mcnemar_exact,
    paired_bootstrap_means,
    spearman_permutation_test,
)

__all__ = ["CONFIGURATIONS", "Manifest", "analyse", "load_manifest", "main"]

CONFIGURATIONS = ("dense", "sa-nmp", "road-mask", "vehicle-mask", "proximity-mask", "nmp",
                  "dense-width", "dense-depth")
"""The eight configurations of the pre-registration (T3 ranks all of them)."""
PAIRS = {"T1a": ("sa-nmp", "dense-width"), "T1b": ("sa-nmp", "dense-depth"),
         "T2a": ("sa-nmp", "road-mask"), "T2b": ("sa-nmp", "vehicle-mask"),
         "T2c": ("sa-nmp", "proximity-mask")}
"""Each paired primary test: (the planner, its comparator)."""
FAMILY = ("T1a", "T1b", "T2a", "T2b", "T2c", "T3")
"""The six tests of Holm's family."""
DELTA_M = 0.10
"""T1's non-inferiority margin on open-loop L2 at 3 s [m]."""
ALPHA = 0.05
"""The family-wise alpha."""
N_BOOT = 10_000
BOOT_SEED = 0
REACTIVE, NONREACTIVE, OPEN = "closed-reactive", "closed-nonreactive", "open"


@dataclass(frozen=True)
class Table:
    """A descriptive sweep table: one row per (parameter value, configuration)."""

    name: str
    parameter: str
    rows: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Manifest:
    """What :func:`load_manifest` reads: each configuration's agent name and, per training seed,
    its record files."""

    configurations: dict[str, tuple[tuple[Path, ...], ...]]
    agents: dict[str, str]
    open_suite: str = "test"
    closed_suite: str = "final-study"
    tables: tuple[Table, ...] = ()


def _strict(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid: {sorted(allowed)}")


def load_manifest(path: str | Path) -> Manifest:
    """Read a study manifest (module docstring); errors name the key or the file."""
    path = Path(path)
    data = load_toml(path)
    _strict(data, {"open_suite", "closed_suite", "configurations", "tables"}, str(path))
    configs = data.get("configurations")
    if not isinstance(configs, dict) or not configs:
        raise ValueError(f"{path}: needs [configurations.NAME] tables with `seeds`")
    files: dict[str, tuple[tuple[Path, ...], ...]] = {}
    agents: dict[str, str] = {}
    for name, table in configs.items():
        where = f"{path}: configurations.{name}"
        if not isinstance(table, dict):
            raise ValueError(f"{where}: expected a table")
        _strict(table, {"agent", "seeds"}, where)
        seeds = table.get("seeds")
        if not isinstance(seeds, list) or not seeds or not all(isinstance(s, str) for s in seeds):
            raise ValueError(f"{where}: `seeds` must be a non-empty list of paths or globs, one "
                             f"per training seed")
        per_seed = []
        for k, pattern in enumerate(seeds):
            full = pattern if Path(pattern).is_absolute() else str(path.parent / pattern)
            found = tuple(sorted(Path(p) for p in glob.glob(full)))
            if not found:
                raise ValueError(f"{where}: seeds[{k}] = {pattern!r} matches no file")
            per_seed.append(found)
        files[name] = tuple(per_seed)
        agents[name] = str(table.get("agent", name))
    tables = []
    for i, table in enumerate(data.get("tables", [])):
        where = f"{path}: tables[{i}]"
        _strict(table, {"name", "parameter", "rows"}, where)
        rows = []
        for j, row in enumerate(table.get("rows", [])):
            _strict(row, {"value", "configuration"}, f"{where}.rows[{j}]")
            if row.get("configuration") not in files:
                raise ValueError(f"{where}.rows[{j}]: configuration "
                                 f"{row.get('configuration')!r} is not in [configurations]")
            rows.append((str(row.get("value")), str(row["configuration"])))
        tables.append(Table(str(table.get("name", f"table {i}")),
                            str(table.get("parameter", "")), tuple(rows)))
    return Manifest(files, agents, str(data.get("open_suite", "test")),
                    str(data.get("closed_suite", "final-study")), tuple(tables))


Episodes = dict[tuple[str, str, int], dict[str, Any]]
"""One seed's records of one mode and suite, by (family, scenario, scenario seed)."""


def episodes(records: Sequence[dict[str, Any]], agent: str, mode: str, suite: str,
             where: str) -> Episodes:
    """The records of ``agent`` in ``mode`` on ``suite``, by episode; a record that did not
    finish (status other than ``ok``) or a repeated episode is an error naming it."""
    out: Episodes = {}
    for r in records:
        if r.get("agent") != agent or r.get("mode") != mode or \
                r.get("config", {}).get("suite") != suite:
            continue
        key = (str(r.get("family")), str(r.get("scenario")), int(r.get("seed")))
        if r.get("status") != "ok":
            raise ValueError(f"{where}: {r.get('key')} has status {r.get('status')!r}: a study "
                             f"drops no episode; rerun it (bench resumes)")
        if key in out:
            raise ValueError(f"{where}: episode {key} of {agent} {mode} appears twice")
        out[key] = r
    return out


def _paired(a: Episodes, b: Episodes, where: str) -> list[tuple[dict, dict]]:
    if set(a) != set(b):
        only_a, only_b = sorted(set(a) - set(b))[:3], sorted(set(b) - set(a))[:3]
        raise ValueError(f"{where}: the two planners ran different episodes (only in the first: "
                         f"{only_a}, only in the second: {only_b})")
    if not a:
        raise ValueError(f"{where}: no episodes")
    return [(a[k], b[k]) for k in sorted(a)]


def _l2_and_frames(rec: dict[str, Any]) -> tuple[float, float]:
    m = rec["metrics"]
    return float(m["l2_3s"]), float(m["frames"])


def _interval(boots: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def t1(a_seeds: Sequence[Episodes], b_seeds: Sequence[Episodes], *, delta: float = DELTA_M,
       n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> dict[str, Any]:
    """Non-inferiority on open-loop L2 at 3 s: d = the planner's L2 minus the comparator's, per
    frame (an episode's records hold its mean over its frames, so an episode is its d weighted
    by its frames; both planners must have scored the same frames). The estimate is the mean of
    d over every frame of every seed pair; p = the share of hierarchical bootstrap resamples
    whose mean d is >= ``delta`` (H0: mean d >= delta)."""
    diffs, weights = [], []
    for k, (a, b) in enumerate(zip(a_seeds, b_seeds, strict=True)):
        d, w = [], []
        for ra, rb in _paired(a, b, f"T1 seed pair {k}"):
            (la, fa), (lb, fb) = _l2_and_frames(ra), _l2_and_frames(rb)
            if fa != fb:
                raise ValueError(f"T1 seed pair {k}: {ra['key']} scored {fa:g} frames, "
                                 f"{rb['key']} {fb:g}: open loop pairs the same frames")
            d.append(la - lb)
            w.append(fa)
        diffs.append(d)
        weights.append(w)
    estimate, boots = paired_bootstrap_means(diffs, weights, n_boot=n_boot, seed=seed)
    lo, hi = _interval(boots)
    return {"estimate_m": estimate, "ci95_m": [lo, hi], "delta_m": delta,
            "p": float(np.mean(boots >= delta)), "seed_pairs": len(diffs),
            "episodes": int(sum(len(d) for d in diffs)),
            "frames": float(sum(sum(w) for w in weights))}


def t2(a_seeds: Sequence[Episodes], b_seeds: Sequence[Episodes], *, n_boot: int = N_BOOT,
       seed: int = BOOT_SEED, family_size: int = len(FAMILY)) -> dict[str, Any]:
    """At fault in reactive traffic, paired by episode and seed index, pooled over the seed
    pairs: b = the planner at fault and the comparator not, c = the reverse; p = the exact
    two-sided McNemar test of b against c. The interval is the hierarchical bootstrap's on the
    rate difference (planner minus comparator). The detectable difference at the observed
    discordant share is given at Holm's first step (alpha / family size, the one the decision
    uses) and at its last (alpha)."""
    b = c = 0
    diffs = []
    for k, (a, o) in enumerate(zip(a_seeds, b_seeds, strict=True)):
        d = []
        for ra, ro in _paired(a, o, f"T2 seed pair {k}"):
            fa = bool(ra["metrics"]["collision_at_fault"])
            fo = bool(ro["metrics"]["collision_at_fault"])
            b += fa and not fo
            c += fo and not fa
            d.append(float(fa) - float(fo))
        diffs.append(d)
    estimate, boots = paired_bootstrap_means(diffs, n_boot=n_boot, seed=seed)
    n = int(sum(len(d) for d in diffs))
    share = (b + c) / n
    detect = {a: (mcnemar_detectable_difference(n, share, alpha=a) if b + c else math.nan)
              for a in (ALPHA / family_size, ALPHA)}
    return {"b": int(b), "c": int(c), "p": mcnemar_exact(int(b), int(c)), "pairs": n,
            "rate_difference": estimate, "ci95": list(_interval(boots)),
            "discordant_share": share, "detectable_difference": detect[ALPHA / family_size],
            "detectable_difference_at_alpha": detect[ALPHA]}


def frame_mean(recs: Sequence[dict[str, Any]], key: str, where: str = "metrics") -> float:
    """The frame-weighted mean of ``rec[where][key]`` over open-loop records."""
    w = np.array([float(r["metrics"]["frames"]) for r in recs])
    v = np.array([float(r[where][key]) for r in recs])
    return float((v * w).sum() / w.sum())


def summary(seeds: Sequence[dict[str, Episodes]], *, n_boot: int = N_BOOT,
            seed: int = BOOT_SEED) -> dict[str, Any]:
    """One configuration's seed means with hierarchical bootstrap intervals: open-loop L2 at
    3 s (frame-weighted), sparsity and total GFLOPs per plan (frame-weighted, no interval), and
    the at-fault rate of each closed loop present. ``seeds[k]`` maps "open" / "reactive" /
    "nonreactive" / "final-reactive" to that seed's episodes."""
    out: dict[str, Any] = {"seeds": len(seeds)}
    if all(s.get("open") for s in seeds):
        recs = [list(s["open"].values()) for s in seeds]
        est, boots = paired_bootstrap_means(
            [[_l2_and_frames(r)[0] for r in rs] for rs in recs],
            [[_l2_and_frames(r)[1] for r in rs] for rs in recs], n_boot=n_boot, seed=seed)
        out["l2_3s_m"] = {"mean": est, "ci95": list(_interval(boots)),
                          "per_seed": [frame_mean(rs, "l2_3s") for rs in recs]}
        for key in ("total_gflops", "sparsity"):
            if all(key in r.get("stats", {}) for rs in recs for r in rs):
                out[key] = float(np.mean([frame_mean(rs, key, "stats") for rs in recs]))
    for name in ("reactive", "nonreactive", "final-reactive"):
        if all(s.get(name) for s in seeds):
            vals = [[float(bool(r["metrics"]["collision_at_fault"])) for r in s[name].values()]
                    for s in seeds]
            est, boots = paired_bootstrap_means(vals, n_boot=n_boot, seed=seed)
            out[f"at_fault_{name}"] = {"mean": est, "ci95": list(_interval(boots)),
                                       "per_seed": [float(np.mean(v)) for v in vals]}
    return out


def decide(tests: dict[str, dict[str, Any]], adjusted: dict[str, float], *,
           delta: float = DELTA_M, alpha: float = ALPHA) -> dict[str, Any]:
    """The verdicts by the pre-registered decision rules (docs/attention-study.md):

    - H1 *supported* when T1a and T1b are both significant; *refuted* when for either the lower
      end of the 95% interval of mean d is above ``delta``; else *inconclusive*.
    - H2, per static mask: *refuted* when its T2 is significant with b > c; *supported* when it
      is not significant and the upper end of the 95% seed interval of the rate difference is
      below the detectable difference at the observed discordant share (at Holm's first step);
      else *inconclusive*. A significant test whose interval includes 0 is flagged as not
      robust over training seeds.
    - H3 *supported* when T3 is significant, else *not supported*.
    """
    sig = {k: adjusted[k] < alpha for k in adjusted}
    if sig["T1a"] and sig["T1b"]:
        h1 = "supported"
    elif any(tests[k]["ci95_m"][0] > delta for k in ("T1a", "T1b")):
        h1 = "refuted"
    else:
        h1 = "inconclusive"
    h2: dict[str, dict[str, Any]] = {}
    for k in ("T2a", "T2b", "T2c"):
        t = tests[k]
        if sig[k] and t["b"] > t["c"]:
            verdict = "refuted"
        elif not sig[k] and t["ci95"][1] < t["detectable_difference"]:
            verdict = "supported"
        else:
            verdict = "inconclusive"
        robust = not (sig[k] and t["ci95"][0] <= 0.0 <= t["ci95"][1])
        h2[PAIRS[k][1]] = {"test": k, "verdict": verdict, "robust_over_seeds": robust}
    h3 = "supported" if sig["T3"] else "not supported"
    return {"H1": h1, "H2": h2, "H3": h3, "significant": sig}


def _load_seed(files: Sequence[Path], agent: str, manifest: Manifest, where: str
               ) -> dict[str, Episodes]:
    recs = [r for f in files for r in read_records(f)]
    o, c = manifest.open_suite, manifest.closed_suite
    return {"open": episodes(recs, agent, OPEN, o, where),
            "reactive": episodes(recs, agent, REACTIVE, o, where),
            "nonreactive": episodes(recs, agent, NONREACTIVE, o, where),
            "final-reactive": episodes(recs, agent, REACTIVE, c, where)}


def analyse(manifest: Manifest, *, n_boot: int = N_BOOT, seed: int = BOOT_SEED
            ) -> dict[str, Any]:
    """Every number of the study from its records: the per-configuration summaries, the six
    primary tests where their configurations are there, Holm over them and, when all six ran,
    the verdicts (else ``"verdicts": None`` and what is missing)."""
    data = {name: [_load_seed(files, manifest.agents[name], manifest,
                              f"configurations.{name}.seeds[{k}]")
                   for k, files in enumerate(per_seed)]
            for name, per_seed in manifest.configurations.items()}
    result: dict[str, Any] = {
        "open_suite": manifest.open_suite, "closed_suite": manifest.closed_suite,
        "n_boot": n_boot, "bootstrap_seed": seed, "delta_m": DELTA_M, "alpha": ALPHA,
        "configurations": {name: summary(s, n_boot=n_boot, seed=seed)
                           for name, s in data.items()},
        "tests": {}, "missing": []}
    for k, (a, b) in PAIRS.items():
        if a not in data or b not in data:
            result["missing"].append(f"{k} needs {a} and {b}")
            continue
        n = min(len(data[a]), len(data[b]))
        part = "open" if k.startswith("T1") else "final-reactive"
        if not all(s[part] for s in data[a][:n] + data[b][:n]):
            suite = manifest.open_suite if part == "open" else manifest.closed_suite
            result["missing"].append(f"{k} needs {a}'s and {b}'s "
                                     f"{'open-loop' if part == 'open' else 'reactive'} records "
                                     f"on {suite} at every seed")
            continue
        if k.startswith("T1"):
            result["tests"][k] = t1([s["open"] for s in data[a][:n]],
                                    [s["open"] for s in data[b][:n]], n_boot=n_boot, seed=seed)
        else:
            result["tests"][k] = t2([s["final-reactive"] for s in data[a][:n]],
                                    [s["final-reactive"] for s in data[b][:n]],
                                    n_boot=n_boot, seed=seed)
        result["tests"][k].update(planner=a, comparator=b)
    absent = [c for c in CONFIGURATIONS if c not in data]
    summ = result["configurations"]
    if absent:
        result["missing"].append(f"T3 needs every configuration; absent: {absent}")
    elif not all("l2_3s_m" in summ[c] and "at_fault_final-reactive" in summ[c]
                 for c in CONFIGURATIONS):
        result["missing"].append("T3 needs each configuration's open-loop and final reactive "
                                 "records")
    else:
        rho, p = spearman_permutation_test(
            [summ[c]["l2_3s_m"]["mean"] for c in CONFIGURATIONS],
            [summ[c]["at_fault_final-reactive"]["mean"] for c in CONFIGURATIONS])
        result["tests"]["T3"] = {"rho": rho, "p": p, "configurations": list(CONFIGURATIONS)}
    if all(k in result["tests"] for k in FAMILY):
        adj = holm([result["tests"][k]["p"] for k in FAMILY])
        result["holm"] = dict(zip(FAMILY, map(float, adj), strict=True))
        result["verdicts"] = decide(result["tests"], result["holm"])
    else:
        result["holm"] = None
        result["verdicts"] = None
    return result


def _ci(x: dict[str, Any] | None, fmt: str = "{:.3f}") -> str:
    if not x:
        return "-"
    return f"{fmt.format(x['mean'])} [{fmt.format(x['ci95'][0])}, {fmt.format(x['ci95'][1])}]"


def report(result: dict[str, Any], manifest: Manifest) -> str:
    """The study's Markdown: configurations, the six tests with Holm, verdicts, tables."""
    lines = ["# The attention study: results of the pre-registered analysis", "",
             f"Open loop and descriptive closed loops on `{result['open_suite']}`, the primary "
             f"closed-loop endpoint on `{result['closed_suite']}`; hierarchical bootstrap over "
             f"seed pairs and episodes, {result['n_boot']} resamples (seed "
             f"{result['bootstrap_seed']}), 95% intervals. "
             "`python -m pad_sim.diagnostics.attention_study` (docs/attention-study.md).", "",
             "| configuration | seeds | total GFLOPs | sparsity | L2 at 3 s [m] | at fault, "
             "reactive | at fault, non-reactive | at fault, reactive (primary suite) |",
             "|---|---:|---:|---:|---|---|---|---|"]
    for name, s in result["configurations"].items():
        g = f"{s['total_gflops']:.3f}" if "total_gflops" in s else "-"
        sp = f"{s['sparsity']:.3f}" if "sparsity" in s else "-"
        lines.append(f"| `{name}` | {s['seeds']} | {g} | {sp} | {_ci(s.get('l2_3s_m'))} | "
                     f"{_ci(s.get('at_fault_reactive'))} | {_ci(s.get('at_fault_nonreactive'))}"
                     f" | {_ci(s.get('at_fault_final-reactive'))} |")
    lines += ["", "## The primary tests", "",
              "| test | compared | estimate [95% interval] | counts | p | Holm p |",
              "|---|---|---|---|---:|---:|"]
    holm_p = result.get("holm") or {}
    for k in FAMILY:
        t = result["tests"].get(k)
        if t is None:
            lines.append(f"| {k} | - | not run | | | |")
            continue
        adj = f"{holm_p[k]:.4f}" if k in holm_p else "-"
        if k.startswith("T1"):
            lines.append(f"| {k} | `{t['planner']}` - `{t['comparator']}`, L2 at 3 s | "
                         f"{t['estimate_m']:+.3f} m [{t['ci95_m'][0]:+.3f}, {t['ci95_m'][1]:+.3f}]"
                         f" | {t['episodes']} episodes x seed pairs, margin {t['delta_m']} m | "
                         f"{t['p']:.4f} | {adj} |")
        elif k.startswith("T2"):
            lines.append(f"| {k} | `{t['planner']}` - `{t['comparator']}`, at fault | "
                         f"{t['rate_difference']:+.3f} [{t['ci95'][0]:+.3f}, {t['ci95'][1]:+.3f}]"
                         f" | b = {t['b']}, c = {t['c']} of {t['pairs']}; detectable "
                         f"{t['detectable_difference']:.3f} | {t['p']:.4f} | {adj} |")
        else:
            lines.append(f"| T3 | open-loop vs closed-loop ranking, 8 configurations | rho = "
                         f"{t['rho']:+.3f} | | {t['p']:.4f} | {adj} |")
    v = result.get("verdicts")
    lines += ["", "## Verdicts", ""]
    if v is None:
        lines += ["Not all six tests ran, so no verdict: " + "; ".join(result["missing"]) + "."]
    else:
        lines += [f"- **H1** (equal compute, open-loop L2): {v['H1']}."]
        for mask, h in v["H2"].items():
            note = "" if h["robust_over_seeds"] else " (significant over episodes, not robust " \
                                                     "over training seeds)"
            lines.append(f"- **H2** against `{mask}` ({h['test']}): {h['verdict']}{note}.")
        lines.append(f"- **H3** (open-loop ranking predicts closed-loop): {v['H3']}.")
    for table in manifest.tables:
        lines += ["", f"## {table.name}", "",
                  f"| {table.parameter} | configuration | sparsity | L2 at 3 s [m] | at fault, "
                  "reactive | at fault, non-reactive |", "|---|---|---:|---|---|---|"]
        for value, name in table.rows:
            s = result["configurations"][name]
            sp = f"{s['sparsity']:.3f}" if "sparsity" in s else "-"
            lines.append(f"| {value} | `{name}` | {sp} | {_ci(s.get('l2_3s_m'))} | "
                         f"{_ci(s.get('at_fault_reactive'))} | "
                         f"{_ci(s.get('at_fault_nonreactive'))} |")
    return "\n".join(lines) + "\n"


def fig4(result: dict[str, Any], path: str | Path) -> Path:
    """Fig. 4: open-loop L2 at 3 s and the primary suite's reactive at-fault rate against total
    GFLOPs per plan, one point per configuration with its 95% seed interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    panels = (("l2_3s_m", "open-loop L2 at 3 s [m]"),
              ("at_fault_final-reactive", "at fault, reactive (primary suite)"))
    for ax, (key, label) in zip(axes, panels, strict=True):
        for name, s in result["configurations"].items():
            if key not in s or "total_gflops" not in s:
                continue
            m, (lo, hi) = s[key]["mean"], s[key]["ci95"]
            ax.errorbar([s["total_gflops"]], [m], yerr=[[m - lo], [hi - m]], fmt="o",
                        capsize=3)
            ax.annotate(name, (s["total_gflops"], m), textcoords="offset points",
                        xytext=(4, 4), fontsize=8)
        ax.set_xlabel("total GFLOPs per plan")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 4: metric against compute (95% intervals over seeds and episodes)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.attention_study",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--manifest", required=True, help="the study's TOML (module docstring)")
    ap.add_argument("--out", required=True, help="folder for study.json, study.md, fig4.png")
    ap.add_argument("--n-boot", type=int, default=N_BOOT,
                    help=f"bootstrap resamples (the pre-registration's {N_BOOT})")
    args = ap.parse_args(argv)
    try:
        manifest = load_manifest(args.manifest)
        result = analyse(manifest, n_boot=args.n_boot)
    except ValueError as e:
        print(f"attention_study: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "study.md").write_text(report(result, manifest))
    fig4(result, out / "fig4.png")
    print(f"wrote {out / 'study.md'}, study.json and fig4.png"
          + ("" if result["verdicts"] else f" (no verdict: {'; '.join(result['missing'])})"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
