"""Do the learned cost volumes see the other cars? Open-loop diagnostics on expert logs.

    python benchmarks/cost_diagnostics.py --logs DEV_LOGS --agent sa-nmp --agent dense \\
        [--card runs/try/agents/dense.toml] [--every 8] [--limit 8] [--out diag.jsonl]
    python benchmarks/cost_diagnostics.py --records diag.jsonl   # the tables again

For every ``--every``-th scored planning frame of each log (judge on **dev** logs:
``pad_sim.splits``), each agent plans as in the benchmark's open loop, and
:mod:`pad_sim.cost_diagnostics` measures its cost volume: the percentile of the cost at the
actors' future boxes among road cells (the observation's drivable channel), the percentile of
the off-road cells, and the rise of the cost at the actors' boxes against the same frame with
every other vehicle deleted from the input (LiDAR and all), in road-cost SDs. Prints the
median over frames per agent and family, with a 95% bootstrap interval resampling the logs
(issue 14's bar: actors at or above the 90th percentile), and the same over the *seen* actors
only, those with at least one LiDAR return in the input (``labels["actor_lidar_points"]``,
:func:`pad_sim.cost_diagnostics.seen_actor_percentile`; over the frames that have seen actor
cells). A second table gives the seen actors' percentile at each future step, apart for the
actors within 20 m of the ego now and beyond (records: ``seen_near_pct_t``, ``seen_far_pct_t``,
null where a step has no such cells). ``--card PATH`` adds an agent from a card outside
``agents/`` (an export to another ``--out-dir``, to diagnose weights before they ship); its rows
are labelled with the path.
``--forecast W`` (repeatable) adds, for each agent and card, its variant with the model's own
forecasts in the cost at weight W (``NAME+forecastW``, :mod:`pad_sim.agents.forecast_cost`),
labelled ``LABEL+forecastW``; ``WgG`` and ``WoO`` as the variant names spell them (boxes growing
by G m/s; the occupancy header's probabilities at weight O). Every ``--out`` record carries
``provenance``: the commit, dirty flag and package versions of this process and the weights'
sha256 and version (:mod:`pad_sim.provenance`, as benchmark records do; ``card``: the path of
a ``--card``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pad_sim import cost_diagnostics as cd
from pad_sim.agents import make_agent
from pad_sim.bench import metrics as M
from pad_sim.bench.runner import env_config
from pad_sim.conventions import PLAN_DT_S
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import load
from pad_sim.train.dataset import without_actors

NEAR_M = 20.0
"""The per-horizon table splits the seen actors at this distance from the ego now [m]."""


def add_threads_argument(ap: argparse.ArgumentParser) -> None:
    """``--threads`` (default 1), for this script and ``forecast_errors.py``."""
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1, as the benchmark's workers: several threads wait on "
                         "each other for a busy core, 14x slower beside a running job)")


def set_threads(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(max(1, args.threads))


def _forecast_spec(text: str) -> str:
    """``--forecast``'s value: ``W[gG][oO]`` (``10``, ``10g0.75``, ``0o10``), read by the agent
    variant grammar itself (:func:`pad_sim.agents.versions.planner_variant`) and written back
    with numbers as ``%g`` (``10.0`` -> ``10``), so labels match the benchmark's names."""
    from pad_sim.agents.versions import planner_variant

    parsed = planner_variant("agent+forecast" + text)
    terms = parsed[1] if parsed is not None else {}
    f = terms.get("forecast_cost")
    if not f or set(terms) != {"forecast_cost"}:
        raise argparse.ArgumentTypeError(f"--forecast {text!r}: write W, WgG or WoO (e.g. 10, "
                                         "10g0.75, 0o10)")
    return (f"{f['weight']:g}" + (f"g{f['growth_mps']:g}" if f["growth_mps"] else "")
            + (f"o{f['occupancy_weight']:g}" if "occupancy_weight" in f else ""))


def log_frames(log, every: int, *, empty: bool = True) -> list[tuple]:
    """``(step, obs, info, obs0, info0)`` of every ``every``-th scored planning frame of ``log``,
    observed as it is and with every other vehicle deleted (computed once, shared by agents;
    ``empty=False``: ``(step, obs, info)`` only, for callers that do not delete the cars)."""
    cfg = env_config(str(log.meta.get("scenario")), {})
    steps = M.open_loop_steps(log)[::every]
    cache = FrameCache()
    if not empty:
        return [(int(step), *observe(log, int(step), cfg, cache)) for step in steps]
    blank, cache0 = without_actors(log), FrameCache()
    return [(int(step), *observe(log, int(step), cfg, cache),
             *observe(blank, int(step), cfg, cache0)) for step in steps]


def frame_diagnostics(agent, obs, info, obs0, info0, cfg) -> dict[str, float]:
    agent.plan(obs, info)
    cost = np.asarray(agent.last_cost_volume, dtype=np.float64)
    agent.plan(obs0, info0)
    cost0 = np.asarray(agent.last_cost_volume, dtype=np.float64)
    road = obs[list(info.get("channel_names", ())).index("drivable")] > 0.5 \
        if "channel_names" in info else obs[-5] > 0.5
    boxes = np.asarray(info["labels"]["actor_future_boxes"], dtype=np.float64).reshape(
        -1, cost.shape[0], 5)
    seen = np.asarray(info["labels"]["actor_lidar_points"]) > 0
    now = np.asarray(info["labels"]["actor_boxes"], np.float64).reshape(-1, 5)
    near = np.hypot(now[:, 0], now[:, 1]) < NEAR_M
    # box_cells is a union over boxes: rasterise three disjoint groups once, join the rest
    near_cells, far_cells, unseen_cells = (cd.box_cells(boxes[part], cfg.grid)
                                           for part in (seen & near, seen & ~near, ~seen))
    seen_cells = near_cells | far_cells
    actors = seen_cells | unseen_cells
    by_t = {}
    for key, cells in (("seen_near_pct_t", near_cells), ("seen_far_pct_t", far_cells)):
        others = actors & ~cells  # every other actor's cells are neither target nor road
        by_t[key] = [_finite(cd.actor_percentile(cost[t:t + 1], cells[t:t + 1],
                                                 (road & ~others[t])[None]))
                     for t in range(cost.shape[0])]
    return {"actor_pct": cd.actor_percentile(cost, actors, road),
            "seen_actor_pct": cd.seen_actor_percentile(cost, seen_cells, unseen_cells, road),
            "offroad_pct": cd.offroad_percentile(cost, road),
            "actor_rise_sd": cd.actor_sensitivity(cost, cost0, actors, road),
            "actor_cells": int(actors.sum()), "seen_actor_cells": int(seen_cells.sum()), **by_t}


def median_ci(values, groups, *, n_boot: int = 2000, seed: int = 0,
              level: float = 0.95) -> tuple[float, float, float]:
    """(median, low, high): the median of ``values`` and its percentile bootstrap interval,
    resampling the ``groups`` (the logs: frames of one log are not independent) with
    replacement, seeded. NaN values are dropped; none left -> all NaN."""
    v, g = np.asarray(values, np.float64), np.asarray(groups)
    keep = np.isfinite(v)
    v, g = v[keep], g[keep]
    if not len(v):
        return float("nan"), float("nan"), float("nan")
    names = np.unique(g)
    members = [v[g == n] for n in names]
    rng = np.random.default_rng(seed)
    boots = [np.median(np.concatenate([members[i] for i in rng.integers(0, len(names),
                                                                         len(names))]))
             for _ in range(n_boot)]
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(np.median(v)), float(lo), float(hi)


def _with_ci(values, groups) -> str:
    m, lo, hi = median_ci(values, groups)
    return f"{m:.1f} [{lo:.1f}, {hi:.1f}]"


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def horizon_table(rows: list[dict], names: list[str], steps: int) -> list[str]:
    """Markdown lines: per agent, the seen actors' percentile at each future step (median over
    the frames that have such cells), for the actors within ``NEAR_M`` of the ego now and
    beyond."""
    head = " | ".join(f"{PLAN_DT_S * (t + 1):g} s" for t in range(steps))
    out = [f"| agent | seen actors | {head} |", "|---|---|" + "---|" * steps]
    for name in names:
        for key, label in (("seen_near_pct_t", f"within {NEAR_M:g} m"),
                           ("seen_far_pct_t", f"{NEAR_M:g} m and beyond")):
            cells = []
            for t in range(steps):
                vals = [r[key][t] for r in rows if r["agent"] == name and r[key][t] is not None]
                cells.append(f"{np.median(vals):.1f} ({len(vals)})" if vals else "-")
            out.append(f"| `{name}` | {label} | " + " | ".join(cells) + " |")
    return out


def print_tables(rows: list[dict], names: list[str]) -> None:
    """Print the per-family table and the per-step table of ``rows`` (records), agents in
    ``names`` order."""
    print("| agent | family | frames | actors' percentile (median [95% CI]) | seen actors' "
          "percentile (median [95% CI]; frames) | off-road percentile (median) | actor rise "
          "[road SD] (median) |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        for family in sorted({r["family"] for r in rows}) + ["all"]:
            sel = [r for r in rows if r["agent"] == name and family in ("all", r["family"])
                   and r["actor_cells"] > 0]
            if not sel:
                continue

            def med(key, sel=sel):
                return float(np.nanmedian([r[key] for r in sel]))

            seen = [r for r in sel if r.get("seen_actor_cells", 0) > 0]  # older records: none
            seen_med = (_with_ci([r["seen_actor_pct"] for r in seen], [r["log"] for r in seen])
                        + f"; {len(seen)}") if seen else "-"
            actors = _with_ci([r["actor_pct"] for r in sel], [r["log"] for r in sel])
            print(f"| `{name}` | {family} | {len(sel)} | {actors} | {seen_med} | "
                  f"{med('offroad_pct'):.1f} | {med('actor_rise_sd'):+.2f} |")
    if rows and "seen_near_pct_t" in rows[0]:
        print()
        steps = len(rows[0]["seen_near_pct_t"])
        print("\n".join(horizon_table(rows, names, steps)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--logs", type=Path, help="expert logs (*.npz) to diagnose")
    src.add_argument("--records", type=Path,
                     help="print the tables of earlier --out records instead, running nothing")
    ap.add_argument("--agent", action="append", default=[])
    ap.add_argument("--card", action="append", default=[], type=Path,
                    help="an agent card (TOML) outside agents/, e.g. an export to --out-dir")
    ap.add_argument("--forecast", action="append", default=[], type=_forecast_spec,
                    metavar="W[gG][oO]",
                    help="also each agent and card with its forecasts in the cost at weight W "
                         "(gG: boxes growing by G m/s; oO: the occupancy header's "
                         "probabilities at weight O)")
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    if args.records is not None:
        rows = [json.loads(line) for line in args.records.read_text().splitlines() if line]
        print_tables(rows, list(dict.fromkeys(r["agent"] for r in rows)))
        return 0
    if not args.agent and not args.card:
        ap.error("give at least one --agent or --card")
    import tomllib

    from pad_sim.agents.versions import split_spec
    from pad_sim.provenance import for_agent

    suffixes = ["", *(f"+forecast{w}" for w in args.forecast)]

    def variant(spec: str, suffix: str) -> str:  # dense@v3 + "+forecast10" -> dense+forecast10@v3
        name, version = split_spec(spec)
        return name + suffix + (f"@v{version}" if version is not None else "")

    agents = [(variant(n, x), make_agent(variant(n, x))) for n in args.agent for x in suffixes]
    provenance = {label: for_agent(label) for label, _ in agents}
    for card in args.card:
        data = tomllib.loads(card.read_text())
        agents += [(str(card) + x, make_agent(data["name"] + x, card=card)) for x in suffixes]
        provenance.update({str(card) + x: for_agent(data["name"] + x, card=card)
                           for x in suffixes})
    paths = sorted(args.logs.glob("*.npz"))[: args.limit or None]
    by_agent: dict[str, list[dict]] = {name: [] for name, _ in agents}
    for i, path in enumerate(paths):
        print(f"[cost_diagnostics] log {i + 1}/{len(paths)} ({len(agents)} agents)",
              file=sys.stderr, flush=True)
        log = load(path)
        family = str(log.meta.get("scenario"))
        cfg = env_config(family, {})
        frames = log_frames(log, args.every)
        for name, agent in agents:
            for k, (step, *frame) in enumerate(frames):
                if k == 0:
                    agent.reset(frame[1])
                row = frame_diagnostics(agent, *frame, cfg)
                by_agent[name].append({"agent": name, "log": path.name, "family": family,
                                       "step": step, **row, "provenance": provenance[name]})
    rows = [r for name, _ in agents for r in by_agent[name]]  # agent by agent, as before
    if args.out is not None:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print_tables(rows, [name for name, _ in agents])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
