"""Do the learned cost volumes see the other cars? Open-loop diagnostics on expert logs.

    python -m pad_sim.diagnostics.cost --logs DEV_LOGS --agent sa-nmp --agent sa-nmp-driving \\
        [--agent my_planner.toml] [--card runs/try/agents/dense.toml] [--every 8] [--limit 8] \\
        [--out diag.jsonl]
    python -m pad_sim.diagnostics.cost --records diag.jsonl   # the tables again

For every ``--every``-th scored planning frame of each log (judge on **dev** logs:
``pad_sim.splits``), each agent plans as in the benchmark's open loop, and
:mod:`pad_sim.cost_diagnostics` measures its cost volume: the percentile of the cost at the
actors' future boxes among road cells (the observation's drivable channel), the percentile of
the off-road cells, and the rise of the cost at the actors' boxes against the same frame with
every other vehicle deleted from the input (LiDAR and all), in road-cost SDs.

Prints, per agent and family, the median over frames with a 95% bootstrap interval resampling
the logs (:func:`median_ci`), the same over the *seen* actors only (at least one LiDAR return
in the input, ``labels["actor_lidar_points"]``,
:func:`pad_sim.cost_diagnostics.seen_actor_percentile`; over the frames that have seen actor
cells), and a second table of the seen actors' percentile at each future step, apart for the
actors within :data:`NEAR_M` of the ego now and beyond (records: ``seen_near_pct_t``,
``seen_far_pct_t``, null where a step has no such cells).

``--agent`` takes whatever :func:`pad_sim.agents.make_agent` takes: a learned agent (its learned
cost alone), a named planner spec or a spec file (the cost with the spec's forecast and map
terms), each optionally ``@vK``; rows are labelled with :func:`pad_sim.agents.agent_label` (the
spec's name). ``--card PATH`` adds the learned agent of a card outside ``agents/`` (rows labelled
with the path). ``--out FILE`` writes one JSON record per agent and frame, each with
``provenance`` (:func:`pad_sim.agents.agent_provenance`; ``card``: the path of a ``--card``);
nothing is written without it.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

from pad_sim import cost_diagnostics as cd
from pad_sim.agents import agent_label, agent_provenance, make_agent
from pad_sim.bench.runner import env_config
from pad_sim.conventions import PLAN_DT_S
from pad_sim.diagnostics.common import (
    add_threads_argument,
    log_frames,
    read_jsonl,
    set_threads,
    write_jsonl,
)
from pad_sim.episode_log import load

NEAR_M = 20.0
"""The per-horizon table splits the seen actors at this distance from the ego now [m]."""


def frame_diagnostics(agent, obs, info, obs0, info0, cfg) -> dict[str, float]:
    """The measures of one frame (module docstring): ``agent`` plans on the frame as it is
    (``obs``, ``info``) and with every other vehicle deleted (``obs0``, ``info0``); ``cfg`` is the
    family's env config (its grid)."""
    cost = np.asarray(agent.plan(obs, info).cost_volume, dtype=np.float64)
    cost0 = np.asarray(agent.plan(obs0, info0).cost_volume, dtype=np.float64)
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
    ap.add_argument("--agent", action="append", default=[],
                    help="an agent, a named planner spec (NAME-driving), a spec .toml file, "
                         "each optionally @vK (repeat)")
    ap.add_argument("--card", action="append", default=[], type=Path,
                    help="an agent card (TOML) outside agents/, e.g. an export to --out-dir")
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None,
                    help="write the per-frame records here (JSONL); nothing is written without it")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    if args.records is not None:
        rows = read_jsonl(args.records)
        print_tables(rows, list(dict.fromkeys(r["agent"] for r in rows)))
        return 0
    if not args.agent and not args.card:
        ap.error("give at least one --agent or --card")
    agents = [(agent_label(a), make_agent(a), agent_provenance(a)) for a in args.agent]
    for card in args.card:
        network = tomllib.loads(card.read_text())["name"]
        agents.append((str(card), make_agent(network, card=card),
                       agent_provenance(network, card=card)))
    paths = sorted(args.logs.glob("*.npz"))[: args.limit or None]
    by_agent: dict[str, list[dict]] = {name: [] for name, _, _ in agents}
    for i, path in enumerate(paths):
        print(f"[cost_diagnostics] log {i + 1}/{len(paths)} ({len(agents)} agents)",
              file=sys.stderr, flush=True)
        log = load(path)
        family = str(log.meta.get("scenario"))
        cfg = env_config(family, {})
        frames = log_frames(log, args.every)
        for name, agent, prov in agents:
            for k, (step, *frame) in enumerate(frames):
                if k == 0:
                    agent.reset(frame[1])
                row = frame_diagnostics(agent, *frame, cfg)
                by_agent[name].append({"agent": name, "log": path.name, "family": family,
                                       "step": step, **row, "provenance": prov})
    rows = [r for name, _, _ in agents for r in by_agent[name]]  # agent by agent
    if args.out is not None:
        write_jsonl(args.out, rows)
    print_tables(rows, [name for name, _, _ in agents])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
