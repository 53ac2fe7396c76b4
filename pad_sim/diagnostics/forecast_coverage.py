"""Where do the forecast boxes stop covering the cars? Open-loop coverage on expert logs.

    python -m pad_sim.diagnostics.forecast_coverage --logs DEV_LOGS --agent dense [--card CARD] \\
        [--every 16] [--margin 2.5] [--out coverage.jsonl]

For every ``--every``-th scored planning frame of each log (judge on **dev** logs:
``pad_sim.splits``), each agent's network runs as in the benchmark's open loop and its detection
header's boxes at t = 1..T (score >= 0.3,
:func:`pad_sim.agents.forecast_cost.decode_detections`) are rendered as the forecast cost
renders them (:func:`~pad_sim.agents.forecast_cost.render_occupancy`), with no margin (*core*)
and grown by ``--margin`` m (*grown*, the planner's 2.5 m). Per frame:

- ``covered_core`` / ``covered_grown``: the share of the cells of the actors' true future boxes
  that the boxes cover;
- ``road_in_grown``: the share of the other road cells the grown boxes raise (how much a margin
  dilutes the actors' percentile);
- ``actor_pct`` / ``forecast_pct``: the actors' percentile on the model's own cost, and with the
  grown boxes added at weight 10 (what a planner spec with ``[forecast] weight = 10`` plans on).

Per seen actor (a LiDAR return in the input) and future step: the share of its true box's cells
the core boxes cover, ``cover_t``, split by its distance from the ego now (within 20 m, 20 - 40,
beyond). Prints per agent the family medians over frames and the mean coverage per step and
distance band. ``--out FILE`` writes one record per frame (``"kind": "frame"``) and per actor
(``"kind": "actor"``), each with provenance (:func:`pad_sim.agents.agent_provenance`); nothing
is written without it. ``--records FILE`` prints the tables of such records again.

A forecast box can only mark a car where it puts it. Low core coverage with little road in the
grown boxes means the boxes are in the wrong place, not too small.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

from pad_sim import cost_diagnostics as cd
from pad_sim.agents import agent_label, agent_provenance, make_agent
from pad_sim.agents.boxes import anchor_boxes
from pad_sim.agents.forecast_cost import decode_detections, render_occupancy, slice_spread
from pad_sim.bench.runner import env_config
from pad_sim.diagnostics.common import (
    add_threads_argument,
    log_frames,
    read_jsonl,
    set_threads,
    write_jsonl,
)
from pad_sim.episode_log import load
from pad_sim.sampler import ego_motion

BANDS_M = ((0.0, 20.0), (20.0, 40.0), (40.0, float("inf")))
"""Distance bands of the per-actor table [m], from the ego now."""
SCORE_THRESHOLD = 0.3
"""Boxes scoring below this are not rendered (the forecast cost's default)."""


def frame_coverage(agent, anchors, obs, info, grid, margin_m: float):
    """``(frame record, actor records)`` of one frame (module docstring), ``anchors`` the
    agent's :func:`pad_sim.agents.boxes.anchor_boxes`; None without actor cells."""
    out = agent.forward(obs, ego_motion(info))
    cost = out["cost_volume"][0].float().numpy().astype(np.float64)
    steps = cost.shape[0]
    boxes, scores = decode_detections(out["cls_logits"][0].float().numpy(),
                                      out["reg"][0].float().numpy(), anchors, SCORE_THRESHOLD)
    labels = info["labels"]
    truth = np.asarray(labels["actor_future_boxes"], np.float64).reshape(-1, steps, 5)
    actors = cd.box_cells(truth, grid)
    if not actors.any():
        return None
    road = obs[list(info["channel_names"]).index("drivable")] > 0.5
    core = render_occupancy(boxes[:, 1:], scores, grid) > 0
    grown = render_occupancy(boxes[:, 1:], scores, grid, margin_m)
    others = np.broadcast_to(road, cost.shape) & ~actors
    frame = {"covered_core": float(core[actors].mean()),
             "covered_grown": float((grown > 0)[actors].mean()),
             "road_in_grown": float((grown > 0)[others].mean()),
             "actor_pct": cd.actor_percentile(cost, actors, road),
             "forecast_pct": cd.actor_percentile(
                 cost + 10.0 * slice_spread(cost)[:, None, None] * grown, actors, road)}
    now = np.asarray(labels["actor_boxes"], np.float64).reshape(-1, 5)
    seen = np.asarray(labels["actor_lidar_points"]) > 0
    per_actor = []
    for k in np.flatnonzero(seen):
        cells = cd.box_cells(truth[k][None], grid)
        if not cells.any():
            continue
        per_actor.append({"distance_m": float(np.hypot(*now[k, :2])),
                          "cover_t": [float(core[t][cells[t]].mean()) if cells[t].any() else None
                                      for t in range(steps)]})
    return frame, per_actor


def print_tables(rows: list[dict], names: list[str]) -> None:
    """Print the per-family frame table and the per-step, per-distance coverage table of
    ``rows`` (records), agents in ``names`` order."""
    keys = ("actor_pct", "forecast_pct", "covered_core", "covered_grown", "road_in_grown")
    print("| agent | family | frames | " + " | ".join(keys) + " |")
    print("|---|---|---|" + "---|" * len(keys))
    frames = [r for r in rows if r["kind"] == "frame"]
    for name in names:
        for family in sorted({r["family"] for r in frames}) + ["all"]:
            sel = [r for r in frames if r["agent"] == name and family in ("all", r["family"])]
            if sel:
                vals = " | ".join(f"{np.median([r[k] for r in sel]):.{1 if 'pct' in k else 2}f}"
                                  for k in keys)
                print(f"| `{name}` | {family} | {len(sel)} | {vals} |")
    actors = [r for r in rows if r["kind"] == "actor"]
    if not actors:
        return
    steps = len(actors[0]["cover_t"])
    print()
    print("| agent | family | distance | actors | " + " | ".join(
        f"cover {0.5 * (t + 1):g} s" for t in range(steps)) + " |")
    print("|---|---|---|---|" + "---|" * steps)
    for name in names:
        for family in sorted({r["family"] for r in actors}):
            for lo, hi in BANDS_M:
                sel = [r for r in actors if r["agent"] == name and r["family"] == family
                       and lo <= r["distance_m"] < hi]
                if not sel:
                    continue
                cells = []
                for t in range(steps):
                    v = [r["cover_t"][t] for r in sel if r["cover_t"][t] is not None]
                    cells.append(f"{np.mean(v):.2f}" if v else "-")
                band = f"{lo:g} - {hi:g} m" if np.isfinite(hi) else f"{lo:g} m and beyond"
                print(f"| `{name}` | {family} | {band} | {len(sel)} | " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--logs", type=Path, help="expert logs (*.npz)")
    src.add_argument("--records", type=Path, help="print the tables of earlier --out records")
    ap.add_argument("--agent", action="append", default=[])
    ap.add_argument("--card", action="append", default=[], type=Path)
    ap.add_argument("--every", type=int, default=16)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--margin", type=float, default=2.5, help="the grown boxes' margin [m]")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the frame and actor records here (JSONL); nothing is written "
                         "without it")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    if args.records is not None:
        rows = read_jsonl(args.records)
        print_tables(rows, list(dict.fromkeys(r["agent"] for r in rows)))
        return 0
    if not args.agent and not args.card:
        ap.error("give at least one --agent or --card")
    set_threads(args)
    agents = [(agent_label(n), make_agent(n), agent_provenance(n)) for n in args.agent]
    for card in args.card:
        name = tomllib.loads(card.read_text())["name"]
        agents.append((str(card), make_agent(name, card=card), agent_provenance(name, card=card)))
    anchors = [anchor_boxes(agent.config) for _, agent, _ in agents]
    rows: list[dict] = []
    paths = sorted(args.logs.glob("*.npz"))[: args.limit or None]
    for i, path in enumerate(paths):
        print(f"[forecast_coverage] log {i + 1}/{len(paths)}", file=sys.stderr, flush=True)
        log = load(path)
        family = str(log.meta.get("scenario"))
        grid = env_config(family, {}).grid
        for step, obs, info in log_frames(log, args.every, empty=False):
            for (label, agent, prov), anchor in zip(agents, anchors, strict=True):
                got = frame_coverage(agent, anchor, obs, info, grid, args.margin)
                if got is None:
                    continue
                base = {"agent": label, "log": path.name, "family": family, "step": step}
                rows.append({"kind": "frame", **base, **got[0], "provenance": prov})
                rows += [{"kind": "actor", **base, **a, "provenance": prov} for a in got[1]]
    if args.out is not None:
        write_jsonl(args.out, rows)
    print_tables(rows, [label for label, _, _ in agents])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
