"""How well do the learned agents' detection headers find and forecast the cars near the ego?

    python -m pad_sim.diagnostics.forecast_errors --logs DEV_LOGS --agent dense --agent sa-nmp \\
        [--card path/to/card.toml] [--every 32] [--radius 20] [--out errors.jsonl]

For every ``--every``-th scored planning frame of each expert log (judge on **dev** logs:
``pad_sim.splits``), each agent's network runs on the frame as in the benchmark's open loop, and
its detection header's boxes (score >= the forecast cost's threshold, 0.3:
:func:`pad_sim.agents.forecast_cost.decode_detections`) are matched to every labelled actor
whose centre is within ``--radius`` m of the ego now and on the raster. An actor is *detected*
when a box's centre now is within 2 m of it. For a detected actor whose 3 s label is valid, the
*3 s error* is the distance from the box's 3 s centre to the actor's; it is also split along
the actor's heading and across it, and set beside a constant-velocity reference that
extrapolates the same detection's own first second (:func:`constant_velocity_point`). Prints
per agent and family the actors, the detected share, the median 3 s errors (absolute: total,
along, across, constant velocity; and along, signed: negative is behind the car), and the
detected share apart for the actors *seen* (at least one LiDAR return in the input,
``labels["actor_lidar_points"]``) and for those with none, which no sensor-based model can find.
``--out FILE`` writes one JSON record per actor, with provenance
(:func:`pad_sim.agents.agent_provenance`); nothing is written without it.

The forecast cost (a planner spec's ``[forecast]``) can only mark a car where these boxes put it,
so this separates the two ways it fails: a missed car, or a car found now and forecast elsewhere.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

from pad_sim.agents import agent_label, agent_provenance, make_agent
from pad_sim.agents.boxes import anchor_boxes
from pad_sim.agents.forecast_cost import ForecastCost, decode_detections
from pad_sim.bench import metrics as M
from pad_sim.bench.runner import env_config
from pad_sim.diagnostics.common import add_threads_argument, set_threads, write_jsonl
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import load
from pad_sim.sampler import ego_motion

MATCH_M = 2.0
"""A detection's centre now within this of an actor's centre [m] claims it."""


CV_FROM_STEP = 2
"""The constant-velocity reference extrapolates a detection's own motion from t = 0 to this
index of its boxes (t = 0, 0.5, 1.0 s, ...: 1 s) out to its last step."""


def track_components(error_xy: np.ndarray, heading: float) -> tuple[float, float]:
    """``(along, cross)`` [m]: a position error split along the true box's heading (positive:
    ahead of the car) and across it (positive: to its left)."""
    c, s = np.cos(heading), np.sin(heading)
    return (float(error_xy[0] * c + error_xy[1] * s), float(-error_xy[0] * s + error_xy[1] * c))


def constant_velocity_point(box_track: np.ndarray, from_step: int) -> np.ndarray:
    """``(2,)``: where a detection ``(T+1, 5)`` (t = 0 .. T at the plan interval) would be at its
    last step if it kept the mean velocity of its own boxes from step 0 to ``from_step``."""
    track = np.asarray(box_track, dtype=np.float64)
    velocity = (track[from_step, :2] - track[0, :2]) / from_step
    return track[0, :2] + velocity * (len(track) - 1)


def match_actors(boxes: np.ndarray, actors_now: np.ndarray, actors_future: np.ndarray,
                 radius_m: float, grid, lidar_points: np.ndarray | None = None
                 ) -> list[dict[str, float]]:
    """One row per actor within ``radius_m`` of the ego and on the raster now (centre inside
    the grid): ``distance_m``, ``detected`` (0/1), ``error_3s_m`` (NaN unless detected with a
    valid last future box) and ``lidar_points`` (the actor's LiDAR returns in the input, from
    ``lidar_points`` ``(A,)``; -1 when not given). ``boxes`` ``(K, T+1, 5)`` are detections
    (t = 0 .. T), ``actors_now`` ``(A, 5)`` and ``actors_future`` ``(A, T, 5)`` the labels."""
    rows = []
    points = np.full(len(actors_now), -1) if lidar_points is None else np.asarray(lidar_points)
    for now, future, pts in zip(actors_now, actors_future, points, strict=True):
        dist = float(np.hypot(now[0], now[1]))
        if (dist > radius_m or not grid.x_min_m < now[0] < grid.x_max_m
                or not abs(now[1]) < grid.y_half_m):
            continue
        detected, error = 0.0, float("nan")
        along = cross = cv_error = float("nan")
        if len(boxes):
            d = np.hypot(boxes[:, 0, 0] - now[0], boxes[:, 0, 1] - now[1])
            k = int(np.argmin(d))
            if d[k] < MATCH_M:
                detected = 1.0
                if np.isfinite(future[-1]).all():
                    miss = boxes[k, -1, :2] - future[-1, :2]
                    error = float(np.hypot(*miss))
                    along, cross = track_components(miss, future[-1, 2])
                    cv = constant_velocity_point(boxes[k], CV_FROM_STEP)
                    cv_error = float(np.hypot(*(cv - future[-1, :2])))
        rows.append({"distance_m": dist, "detected": detected, "error_3s_m": error,
                     "along_3s_m": along, "cross_3s_m": cross, "cv_error_3s_m": cv_error,
                     "lidar_points": int(pts)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=Path, required=True)
    ap.add_argument("--agent", action="append", default=[])
    ap.add_argument("--card", action="append", default=[], type=Path,
                    help="an agent card (TOML) outside agents/, e.g. an export to --out-dir")
    ap.add_argument("--every", type=int, default=32)
    ap.add_argument("--radius", type=float, default=20.0, help="actors within this of the ego [m]")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the per-actor records here (JSONL); nothing is written without it")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    if not args.agent and not args.card:
        ap.error("give at least one --agent or --card")
    paths = sorted(args.logs.glob("*.npz"))
    if not paths:
        ap.error(f"no expert logs (*.npz) in {args.logs}")
    threshold = ForecastCost().score_threshold
    specs = [(agent_label(name), name, None) for name in args.agent]
    specs += [(str(card), tomllib.loads(card.read_text())["name"], card) for card in args.card]
    rows = []
    for label, name, card in specs:
        agent = make_agent(name, card=card) if card else make_agent(name)
        anchors = anchor_boxes(agent.config)
        prov = agent_provenance(name, card=card)
        for i, path in enumerate(paths):
            print(f"[forecast_errors] {label}: log {i + 1}/{len(paths)}", file=sys.stderr,
                  flush=True)
            log = load(path)
            family = str(log.meta.get("scenario"))
            cfg, cache = env_config(family, {}), FrameCache()
            for step in M.open_loop_steps(log)[:: args.every]:
                obs, info = observe(log, int(step), cfg, cache)
                out = agent.forward(obs, ego_motion(info))
                boxes, _ = decode_detections(out["cls_logits"][0].float().numpy(),
                                             out["reg"][0].float().numpy(), anchors, threshold)
                now = np.asarray(info["labels"]["actor_boxes"], dtype=np.float64).reshape(-1, 5)
                future = np.asarray(info["labels"]["actor_future_boxes"], dtype=np.float64)
                for row in match_actors(boxes, now, future.reshape(len(now), -1, 5),
                                        args.radius, cfg.grid,
                                        info["labels"]["actor_lidar_points"]):
                    rows.append({"agent": label, "log": path.name, "family": family,
                                 "step": int(step), **row, "provenance": prov})
    if args.out is not None:
        write_jsonl(args.out, rows)
    print(f"| agent | family | actors within {args.radius:g} m | detected | median 3 s error [m] "
          "| along | along, signed | across | constant velocity | seen: actors | detected "
          "| no LiDAR return: actors | detected |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, _, _ in specs:
        for family in sorted({r["family"] for r in rows}) + ["all"]:
            sel = [r for r in rows if r["agent"] == name and family in ("all", r["family"])]
            if not sel:
                continue
            errors = [r for r in sel if np.isfinite(r["error_3s_m"])]
            medians = [f"{np.median([abs(r[key]) for r in errors]):.1f}" if errors else "-"
                       for key in ("error_3s_m", "along_3s_m", "cross_3s_m", "cv_error_3s_m")]
            medians.insert(2, f"{np.median([r['along_3s_m'] for r in errors]):+.1f}"
                           if errors else "-")
            split = []
            for part in ([r for r in sel if r["lidar_points"] > 0],
                         [r for r in sel if r["lidar_points"] == 0]):
                share = f"{np.mean([r['detected'] for r in part]):.2f}" if part else "-"
                split += [str(len(part)), share]
            detected = np.mean([r["detected"] for r in sel])
            print(f"| `{name}` | {family} | {len(sel)} | {detected:.2f} | "
                  + " | ".join(medians) + " | "
                  + " | ".join(split) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
