"""The paper's Table IV: BEV detection AP of the learned agents, over the full grid and over the
attended region.

    python -m pad_sim.diagnostics.detection_ap --logs DIR --agent dense --agent sa-nmp \\
        [--region-agent sa-nmp] [--region-rule ignore] [--every 4] [--score-threshold 0.05] \\
        [--nms-iou 0.1] [--out ap.jsonl]

For every ``--every``-th scored planning frame of each expert log under ``--logs`` (the
benchmark's open-loop frames, :func:`pad_sim.diagnostics.common.log_frames`; judge on **dev**
or **test** logs, never tune on test: ``pad_sim.splits``), each agent's network runs on the
frame's raster (:meth:`pad_sim.agents.learned.LearnedAgent.forward`) and its detection header's
boxes now (t = 0) are decoded at a low score threshold, ``--score-threshold`` (0.05, so the
precision-recall curve runs to the header's full recall:
:func:`pad_sim.agents.forecast_cost.decode_detections`), and suppressed by rotated NMS at
``--nms-iou`` (0.1: the cars of these scenes never overlap, so two boxes overlapping by more
are one car). The ground truth is the frame's ``labels["actor_boxes"]``.

The AP (:func:`pad_sim.detection_ap.average_precision`: greedy matching by descending score,
each car matched once, all-point interpolation) is given at IoU 0.3 / 0.5 / 0.7

- on the **full** grid: the cars and the boxes whose centre lies on the raster;
- on the **attended region**: those whose centre lies in an active cell of the
  ``--region-agent``'s mask (default ``sa-nmp``, the learned attention) on the same frame, so
  that every agent, dense or masked, is scored on the same cars and cells, as the paper scores
  its dense model with the learned model's mask.

A car is in a region when its centre is (:func:`pad_sim.detection_ap.centres_in_mask`).
``--region-rule ignore`` (the default) scores the region by COCO's rule for a subset of the
objects (:func:`pad_sim.detection_ap.region_frame`): the cars outside are ignored, with the
boxes that match them, and a box matching no car is a false positive only when its centre is
inside; ``--region-rule cut`` keeps only the cars and the boxes centred inside
(:func:`pad_sim.detection_ap.filter_frame`), so a car inside whose box is centred just outside
is a miss, and the reverse a false positive: on a fragmented mask that edge dominates.

Prints one table over all frames and, for logs of several scenario families, one per family;
``--out`` writes one JSON record per agent, family (and ``"all"``), region and IoU (first a
header record with the provenance of the agents).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pad_sim.agents import agent_label, agent_provenance, make_agent
from pad_sim.agents.boxes import anchor_boxes
from pad_sim.agents.forecast_cost import decode_detections
from pad_sim.detection_ap import (
    Frame,
    average_precision,
    filter_frame,
    match_frame,
    pooled_ap,
    region_frame,
    rotated_nms,
)
from pad_sim.diagnostics.common import add_threads_argument, log_frames, set_threads
from pad_sim.episode_log import load
from pad_sim.sampler import ego_motion

IOU_THRESHOLDS = (0.3, 0.5, 0.7)
"""The paper's Table IV columns."""

REGIONS = ("full", "attended")


def detections_now(agent, obs: np.ndarray, info: dict, score_threshold: float,
                   nms_iou: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(boxes (K, 5), scores (K,), mask)``: the agent's t = 0 detections on one frame after
    rotated NMS (non-finite or degenerate boxes dropped), and its mask ``(h, w)`` bool (None
    for an agent without one)."""
    out = agent.forward(obs, ego_motion(info), occupancy=False)
    boxes, scores = decode_detections(out["cls_logits"][0].float().numpy(),
                                      out["reg"][0].float().numpy(), anchor_boxes(agent.config),
                                      score_threshold)
    now = boxes[:, 0, :] if len(boxes) else np.zeros((0, 5))
    ok = np.isfinite(now).all(axis=1) & (now[:, 3:] > 0).all(axis=1)
    now, scores = now[ok], scores[ok]
    keep = rotated_nms(now, scores, nms_iou)
    mask = out.get("mask")
    mask = None if mask is None else mask[0, 0].float().numpy() > 0.5
    return now[keep], scores[keep], mask


def ground_truth(info: dict) -> np.ndarray:
    """``(N, 5)``: the frame's labelled cars now, in the ego frame."""
    return np.asarray(info["labels"]["actor_boxes"], dtype=np.float64).reshape(-1, 5)


def _table(title: str, results: dict, names: list[str]) -> str:
    head = " | ".join(f"{region} @{t:g}" for region in REGIONS for t in IOU_THRESHOLDS)
    lines = [title, f"| agent | {head} | cars: full | attended | boxes counted "
             f"@{IOU_THRESHOLDS[0]:g}: full | attended |",
             "|---|" + "---|" * (len(REGIONS) * len(IOU_THRESHOLDS) + 4)]
    for name in names:
        res = results[name]
        cells = [f"{100 * res[r][t].ap:.1f}" if np.isfinite(res[r][t].ap) else "-"
                 for r in REGIONS for t in IOU_THRESHOLDS]
        counts = [str(res[r][IOU_THRESHOLDS[0]].n_gt) for r in REGIONS]
        counts += [str(res[r][IOU_THRESHOLDS[0]].n_pred) for r in REGIONS]
        lines.append(f"| `{name}` | " + " | ".join(cells + counts) + " |")
    return "\n".join(lines)


def _joined(matches: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One log's frames' ``(scores, tp)`` as one."""
    return (np.concatenate([np.zeros(0)] + [m[0] for m in matches]),
            np.concatenate([np.zeros(0, dtype=bool)] + [m[1] for m in matches]))


def bootstrap_differences(logs: list[dict[str, dict[str, list[Frame]]]], names: list[str],
                          reference: str, reps: int, rng: np.random.Generator
                          ) -> list[dict[str, object]]:
    """The AP differences with percentile 95% CIs from ``reps`` resamples of the logs (with
    replacement; a log's frames stay together, as they are not independent): per agent,
    attended minus full at each IoU (``"attended-full"``), and, when ``reference`` is scored,
    each other agent minus it in each region (``"minus-reference"``), paired (the same logs)."""
    matched = {(name, r, t): [_joined([match_frame(f, t) for f in log[name][r]]) for log in logs]
               for name in names for r in REGIONS for t in IOU_THRESHOLDS}
    n_gt = {r: [sum(int((~f.gt_ignore).sum()) for f in log[names[0]][r]) for log in logs]
            for r in REGIONS}

    def ap(key, idx):
        return pooled_ap([matched[key][i] for i in idx], [n_gt[key[1]][i] for i in idx]).ap

    every = np.arange(len(logs))
    draws = rng.integers(0, len(logs), size=(reps, len(logs)))
    pairs = [(name, "attended-full", t, (name, "attended", t), (name, "full", t))
             for name in names for t in IOU_THRESHOLDS]
    if reference in names:
        pairs += [(name, "minus-reference", f"{r} @{t:g}", (name, r, t), (reference, r, t))
                  for name in names if name != reference for r in REGIONS
                  for t in IOU_THRESHOLDS]
    out = []
    for name, kind, column, a, b in pairs:
        boot = np.array([ap(a, idx) - ap(b, idx) for idx in draws])
        lo, hi = np.nanpercentile(boot, [2.5, 97.5]) if np.isfinite(boot).any() else (np.nan,) * 2
        out.append({"agent": name, "comparison": kind, "column": column,
                    "reference": reference if kind == "minus-reference" else None,
                    "difference": ap(a, every) - ap(b, every), "ci95": [float(lo), float(hi)],
                    "resamples": reps})
    return out


def _diff_table(diffs: list[dict[str, object]], n_logs: int, reps: int) -> str:
    def cell(d):
        lo, hi = d["ci95"]
        return f"{100 * d['difference']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"

    lines = []
    for kind, title in (("attended-full", "attended minus full"),
                        ("minus-reference", "each agent minus the region agent")):
        rows = [d for d in diffs if d["comparison"] == kind]
        if not rows:
            continue
        columns = list(dict.fromkeys(d["column"] for d in rows))
        lines += [f"AP difference (points), {title}, 95% CI over {reps} resamples of the "
                  f"{n_logs} logs", "| agent | " + " | ".join(
                      f"@{c:g}" if isinstance(c, float) else c for c in columns) + " |",
                  "|---|" + "---|" * len(columns)]
        for name in dict.fromkeys(d["agent"] for d in rows):
            lines.append(f"| `{name}` | " + " | ".join(
                cell(d) for d in rows if d["agent"] == name) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.detection_ap",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--logs", required=True, help="folder of expert logs (*.npz, recursive)")
    ap.add_argument("--agent", action="append", default=[],
                    help="a learned agent to score (repeatable)")
    ap.add_argument("--region-agent", default="sa-nmp",
                    help="the agent whose mask is the attended region (default sa-nmp)")
    ap.add_argument("--region-rule", choices=("ignore", "cut"), default="ignore",
                    help="ignore the cars outside a region and the boxes on them (COCO's rule, "
                         "default), or cut cars and boxes by their centres")
    ap.add_argument("--every", type=int, default=4, help="every N-th scored planning frame")
    ap.add_argument("--score-threshold", type=float, default=0.05,
                    help="decode the boxes scoring at least this (default 0.05)")
    ap.add_argument("--nms-iou", type=float, default=0.1,
                    help="rotated NMS drops a box overlapping a higher one by more (default 0.1)")
    ap.add_argument("--bootstrap", type=int, default=1000,
                    help="resamples of the logs for the differences' 95%% CIs (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    ap.add_argument("--out", default=None, help="write the AP records here (JSONL)")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    if not args.agent:
        ap.error("give at least one --agent")
    if not 0.0 < args.score_threshold < 1.0:
        ap.error(f"--score-threshold must be in (0, 1), got {args.score_threshold}")
    paths = sorted(Path(args.logs).rglob("*.npz"))
    if not paths:
        print(f"detection_ap: no *.npz logs under {args.logs}", file=sys.stderr)
        return 2
    names = list(dict.fromkeys(args.agent))
    agents = {}
    for name in dict.fromkeys([*names, args.region_agent]):
        agent = make_agent(name)
        if getattr(agent, "model", None) is None or getattr(agent, "config", None) is None:
            print(f"detection_ap: {name} is not a learned agent (no detection header)",
                  file=sys.stderr)
            return 2
        agents[name] = agent
    grid = agents[args.region_agent].config.grid
    for name, agent in agents.items():
        if agent.config.grid != grid:
            print(f"detection_ap: {name}'s grid {agent.config.grid} is not "
                  f"{args.region_agent}'s {grid}", file=sys.stderr)
            return 2
    everywhere = np.ones((1, 1), dtype=bool)
    score_region = region_frame if args.region_rule == "ignore" else filter_frame
    frames: dict[str, dict[str, dict[str, list[Frame]]]] = {}  # family -> agent -> region
    logs: list[dict[str, dict[str, list[Frame]]]] = []  # per log: agent -> region -> frames
    n_frames = 0
    for i, path in enumerate(paths):
        print(f"[detection_ap] log {i + 1}/{len(paths)}: {path.name}", file=sys.stderr,
              flush=True)
        log = load(path)
        family = str(log.meta.get("scenario"))
        logs.append({name: {r: [] for r in REGIONS} for name in names})
        for _, obs, info in log_frames(log, max(1, args.every), empty=False):
            gt = ground_truth(info)
            dets = {name: detections_now(agent, obs, info, args.score_threshold, args.nms_iou)
                    for name, agent in agents.items()}
            region = dets[args.region_agent][2]
            if region is None:
                print(f"detection_ap: --region-agent {args.region_agent} has no mask",
                      file=sys.stderr)
                return 2
            n_frames += 1
            for name in names:
                boxes, scores, _ = dets[name]
                frame = Frame(boxes, scores, gt)
                per = frames.setdefault(family, {}).setdefault(name, {r: [] for r in REGIONS})
                for r, cells in (("full", everywhere), ("attended", region)):
                    scored = score_region(frame, cells, grid)
                    per[r].append(scored)
                    logs[-1][name][r].append(scored)
    if not n_frames:
        print("detection_ap: the logs have no scored planning frame", file=sys.stderr)
        return 2
    groups = {**frames, "all": {name: {r: [f for fam in frames.values() for f in fam[name][r]]
                                       for r in REGIONS} for name in names}}
    results = {g: {name: {r: {t: average_precision(by[name][r], t) for t in IOU_THRESHOLDS}
                          for r in REGIONS} for name in names} for g, by in groups.items()}
    print(_table(f"Detection AP (%) over {n_frames} frames, attended region = the "
                 f"{args.region_agent} mask (rule: {args.region_rule}), boxes: t = 0 after "
                 f"NMS (score >= {args.score_threshold:g}, NMS IoU {args.nms_iou:g})",
                 results["all"], names))
    diffs = []
    if args.bootstrap > 0:
        diffs = bootstrap_differences(logs, names, args.region_agent, args.bootstrap,
                                      np.random.default_rng(args.seed))
        print()
        print(_diff_table(diffs, len(logs), args.bootstrap))
    for family in sorted(frames) if len(frames) > 1 else ():
        print()
        print(_table(f"{family} ({len(frames[family][names[0]]['full'])} frames)",
                     results[family], names))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        head = {"kind": "header", "agents": names, "region_agent": args.region_agent,
                "region_rule": args.region_rule,
                "logs": str(args.logs), "every": args.every, "frames": n_frames,
                "score_threshold": args.score_threshold, "nms_iou": args.nms_iou,
                "interpolation": "all-point",
                "provenance": {name: agent_provenance(name) for name in agents}}
        records = [{"kind": "ap", "agent": name, "label": agent_label(name), "family": g,
                    "region": r, "iou": t, "ap": res.ap, "n_gt": res.n_gt,
                    "n_pred": res.n_pred, "n_tp": res.n_tp}
                   for g, by in results.items() for name in names for r in REGIONS
                   for t, res in by[name][r].items()]
        records += [{"kind": "difference", **d} for d in diffs]
        out.write_text("".join(json.dumps(r, default=str) + "\n" for r in [head, *records]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
