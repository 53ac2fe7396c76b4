"""Failure taxonomy of a closed-loop benchmark run: every at-fault collision, off-road exit and
stall (progress ratio < 0.7) classified from its episode log, with counts and a gallery.

``python -m pad_sim.diagnostics.failure_taxonomy RUN [--out DIR]`` reads ``RUN/records.jsonl``
(or ``.gz``) and the logs ``RUN/episodes/<stem>.npz``, and writes ``DIR/taxonomy.jsonl`` (one row
per failed episode: key, agent, mode, family, seed, class and the numbers its rule used) and
``DIR/taxonomy.md`` (counts per agent, mode and family; one example per class with its video and
strip). ``DIR`` defaults to ``RUN``. A failure with no strip in ``RUN/gallery/`` (stalls get
none from the runner) has one drawn into ``DIR/gallery/`` for the examples (``--no-strips``: not).

The rules are docs/failure-taxonomy.md's "Classification rules", implemented by the pure
functions below over the log's arrays (:func:`classify_log` is the whole rule for one episode).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.conventions import State, wrap_angle
from pad_sim.episode_log import EpisodeLog, LogError, load
from pad_sim.geometry import world_to_ego

STALL_PROGRESS_RATIO = 0.7
"""A closed-loop episode stalls if its progress ratio is below this."""
WINDOW_S = 2.0
"""The window before an event in which lateral motion is measured [s]."""
LATERAL_MOVE_M = 1.0
"""A vehicle moved laterally if its lateral motion over the window exceeds this [m]."""
AHEAD_DEG = 30.0
"""Bearing (and relative heading) bound of 'ahead' / 'the same way' [deg]."""
BESIDE_MAX_DEG = 150.0
"""Upper bearing bound of 'beside' [deg] (beside: AHEAD_DEG < |bearing| <= this)."""
MOVING_MPS = 1.0
"""The ego is 'at speed' in a rear end at or above this [m/s]."""
RING_RADIUS_M = 32.0
"""An off-road exit within this distance of the roundabout's centre leaves the ring [m]."""
ROUNDABOUT_CENTRE = (0.0, 0.0)
"""The roundabout's centre in the world frame (pad_sim.envs.scenarios' network)."""
STOP_SPEED_MPS = 0.5
"""The ego is stopped below this speed [m/s]."""
STOP_MIN_S = 2.0
"""A stop counts if it lasts at least this long [s]."""
BLOCK_AHEAD_M = 20.0
BLOCK_HALF_WIDTH_M = 3.0
"""A vehicle is 'ahead' of a stopped ego if its centre is at 0 < x <= 20 m, |y| <= 3 m."""
JUNCTION_FAMILIES = ("intersection", "roundabout")

CLASSES = (
    "junction conflict",
    "lane change into a car",
    "cut-in not yielded to",
    "rear end at speed",
    "other collision",
    "leaving the ring",
    "other off-road",
    "struck (not at fault)",
    "stop-and-wait, nothing ahead",
    "stop-and-wait, behind traffic",
    "slow driving",
)
"""The classes, in the order of docs/failure-taxonomy.md's rules."""
KIND_OF = {**{c: "at-fault collision" for c in CLASSES[:5]},
           **{c: "off-road" for c in CLASSES[5:7]}, **{c: "stall" for c in CLASSES[7:]}}
"""Each class's failure kind."""


# --- geometry --------------------------------------------------------------------------------
@dataclass(frozen=True)
class LaneSegments:
    """Every centre-line segment of a map: start points ``(M, 2)``, unit directions ``(M, 2)``
    and lengths ``(M,)`` [m], world frame."""

    start: np.ndarray
    direction: np.ndarray
    length: np.ndarray

    @classmethod
    def of(cls, centerlines: Sequence[np.ndarray]) -> LaneSegments:
        """The segments of ``centerlines`` (polylines ``(K, 2)`` in driving direction);
        zero-length segments are dropped."""
        parts = [np.stack([c[:-1], c[1:]], 1) for c in centerlines if len(c) >= 2]
        seg = np.concatenate(parts) if parts else np.zeros((0, 2, 2))
        d = seg[:, 1] - seg[:, 0]
        n = np.linalg.norm(d, axis=1)
        keep = n > 1e-9
        return cls(seg[keep, 0], d[keep] / n[keep, None], n[keep])


def lane_directions(xy: np.ndarray, heading: np.ndarray, lanes: LaneSegments) -> np.ndarray:
    """Unit direction ``(K, 2)`` of the centre-line segment nearest to each point ``xy (K, 2)``
    among the segments within 90 degrees of the heading ``(K,)`` [rad] (the vehicle's heading
    itself where no segment qualifies)."""
    xy = np.asarray(xy, dtype=np.float64)
    h = np.stack([np.cos(heading), np.sin(heading)], -1)
    out = h.copy()
    if len(lanes.length) == 0:
        return out
    rel = xy[:, None, :] - lanes.start[None]                       # (K, M, 2)
    s = np.clip(np.einsum("kmi,mi->km", rel, lanes.direction), 0.0, lanes.length[None])
    foot = lanes.start[None] + s[..., None] * lanes.direction[None]
    dist = np.linalg.norm(xy[:, None, :] - foot, axis=-1)
    same_way = h @ lanes.direction.T > 0.0                          # (K, M)
    dist = np.where(same_way, dist, np.inf)
    best = np.argmin(dist, axis=1)
    ok = np.isfinite(dist[np.arange(len(xy)), best])
    out[ok] = lanes.direction[best[ok]]
    return out


def lateral_motion(xy: np.ndarray, heading: np.ndarray, lanes: LaneSegments) -> float:
    """Sideways distance travelled across the lanes' direction [m] (positive: to the left):
    ``sum_k cross(u_k, p_{k+1} - p_k)``, ``u_k`` the :func:`lane_directions` at the step's midpoint
    ``(p_k + p_{k+1}) / 2`` (at ``p_k`` a chord of a curved lane would count as lateral motion).
    Rows with a NaN position (vehicle absent) and the steps touching them are skipped; 0 for
    < 2 rows."""
    xy = np.asarray(xy, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    if len(xy) < 2:
        return 0.0
    d = xy[1:] - xy[:-1]
    ok = np.isfinite(d).all(1) & np.isfinite(heading[:-1])
    if not ok.any():
        return 0.0
    mid = 0.5 * (xy[:-1] + xy[1:])
    u = lane_directions(mid[ok], heading[:-1][ok], lanes)
    return float(np.sum(u[:, 0] * d[ok, 1] - u[:, 1] * d[ok, 0]))


def relative_pose(ego: np.ndarray, other: np.ndarray) -> dict[str, float]:
    """The other vehicle's pose relative to the ego (state rows): its centre in the ego frame
    ``dx, dy`` [m], its ``bearing_deg`` = atan2(dy, dx) and ``dpsi_deg`` = its heading minus the
    ego's, both wrapped to [-180, 180)."""
    dx, dy = world_to_ego(other[[State.X, State.Y]], ego[[State.X, State.Y]],
                          float(ego[State.HEADING]))
    dpsi = float(wrap_angle(other[State.HEADING] - ego[State.HEADING]))
    return {"dx": float(dx), "dy": float(dy),
            "bearing_deg": math.degrees(math.atan2(dy, dx)), "dpsi_deg": math.degrees(dpsi)}


# --- the rules -------------------------------------------------------------------------------
def classify_collision(family: str, bearing_deg: float, dpsi_deg: float, lat_ego_m: float,
                       lat_other_m: float, v_ego: float, v_other: float) -> str:
    """The class of an at-fault collision (rules 1-5, the first that holds)."""
    b, dpsi = abs(bearing_deg), abs(dpsi_deg)
    ego_moved, other_moved = abs(lat_ego_m) > LATERAL_MOVE_M, abs(lat_other_m) > LATERAL_MOVE_M
    if family in JUNCTION_FAMILIES and dpsi > AHEAD_DEG:
        return "junction conflict"
    if ego_moved and AHEAD_DEG < b <= BESIDE_MAX_DEG:
        return "lane change into a car"
    if other_moved and not ego_moved and dpsi <= AHEAD_DEG and b <= BESIDE_MAX_DEG:
        return "cut-in not yielded to"
    if b <= AHEAD_DEG and dpsi <= AHEAD_DEG and v_ego > v_other and v_ego >= MOVING_MPS:
        return "rear end at speed"
    return "other collision"


def classify_off_road(family: str, centre_distance_m: float) -> str:
    """The class of an off-road exit (rules 6-7) from the family and the ego's distance from the
    roundabout's centre at the exit [m]."""
    if family == "roundabout" and centre_distance_m <= RING_RADIUS_M:
        return "leaving the ring"
    return "other off-road"


def longest_run(mask: np.ndarray) -> tuple[int, int]:
    """``(start, length)`` of the longest run of True in ``mask`` (the first of equal runs);
    ``(0, 0)`` if none."""
    best, start, i = (0, 0), None, 0
    for i, m in enumerate(np.asarray(mask, dtype=bool)):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start > best[1]:
                best = (start, i - start)
            start = None
    if start is not None and len(mask) - start > best[1]:
        best = (start, len(mask) - start)
    return best


def vehicle_ahead(states: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per step ``(S,)``: some other present vehicle's centre is ahead of the ego, at
    ``0 < x <= BLOCK_AHEAD_M`` and ``|y| <= BLOCK_HALF_WIDTH_M`` in the ego frame."""
    out = np.zeros(len(states), dtype=bool)
    for k in range(len(states)):
        others = np.flatnonzero(valid[k])
        others = others[others != 0]
        if not len(others):
            continue
        e = states[k, 0]
        p = world_to_ego(states[k, others][:, [State.X, State.Y]], e[[State.X, State.Y]],
                         float(e[State.HEADING]))
        out[k] = bool(np.any((p[:, 0] > 0) & (p[:, 0] <= BLOCK_AHEAD_M)
                             & (np.abs(p[:, 1]) <= BLOCK_HALF_WIDTH_M)))
    return out


def classify_stall(struck: bool, stop_s: float, blocked_share: float) -> str:
    """The class of a stall (rules 8-11) from whether a collision (not at fault) ended it, the
    ego's longest stop [s] and the share of that stop's steps with a vehicle ahead."""
    if struck:
        return "struck (not at fault)"
    if stop_s >= STOP_MIN_S - 1e-9:
        return ("stop-and-wait, behind traffic" if blocked_share >= 0.5
                else "stop-and-wait, nothing ahead")
    return "slow driving"


def _first(flags: np.ndarray) -> int | None:
    idx = np.flatnonzero(np.nan_to_num(np.asarray(flags, dtype=np.float64)) > 0)
    return int(idx[0]) if len(idx) else None


def _window(log: EpisodeLog, vehicle: int, t: int, lanes: LaneSegments) -> float:
    w = int(round(WINDOW_S / log.sim_dt_s))
    rows = log.states[max(0, t - w):t + 1, vehicle]
    rows = np.where(log.valid[max(0, t - w):t + 1, vehicle, None], rows, np.nan)
    return lateral_motion(rows[:, [State.X, State.Y]], rows[:, State.HEADING], lanes)


def classify_log(log: EpisodeLog, family: str, progress_ratio: float) -> dict[str, Any] | None:
    """The failure class of one closed-loop episode and the numbers its rule used, or None if
    it did not fail (no at-fault collision, no off-road exit, progress ratio >= 0.7 or NaN)."""
    t_c = _first(log.event("collision_at_fault"))
    t_o = _first(log.event("off_road"))
    stalled = math.isfinite(progress_ratio) and progress_ratio < STALL_PROGRESS_RATIO
    if t_c is None and t_o is None and not stalled:
        return None
    lanes = LaneSegments.of(log.map.centerlines)
    dt = log.sim_dt_s
    row: dict[str, Any] = {"progress_ratio": round(float(progress_ratio), 4),
                           "at_fault_collision": t_c is not None, "off_road": t_o is not None}
    if t_c is not None and (t_o is None or t_c <= t_o):
        j = int(log.collided_with[t_c])
        ego, other = log.states[t_c, 0], log.states[t_c, j]
        pose = relative_pose(ego, other)
        lat_ego, lat_j = _window(log, 0, t_c, lanes), _window(log, j, t_c, lanes)
        v_ego, v_j = float(ego[State.SPEED]), float(other[State.SPEED])
        cls = classify_collision(family, pose["bearing_deg"], pose["dpsi_deg"], lat_ego, lat_j,
                                 v_ego, v_j)
        row.update(t_s=round(t_c * dt, 2), step=t_c, other=j,
                   **{k: round(v, 3) for k, v in pose.items()},
                   lat_ego_m=round(lat_ego, 3), lat_other_m=round(lat_j, 3),
                   v_ego_mps=round(v_ego, 3), v_other_mps=round(v_j, 3))
    elif t_o is not None:
        ego = log.states[t_o, 0]
        centre = float(np.hypot(ego[State.X] - ROUNDABOUT_CENTRE[0],
                                ego[State.Y] - ROUNDABOUT_CENTRE[1]))
        u = lane_directions(ego[None, [State.X, State.Y]], ego[None, State.HEADING], lanes)[0]
        rel = math.degrees(float(wrap_angle(ego[State.HEADING] - math.atan2(u[1], u[0]))))
        cls = classify_off_road(family, centre)
        row.update(t_s=round(t_o * dt, 2), step=t_o, centre_distance_m=round(centre, 3),
                   v_ego_mps=round(float(ego[State.SPEED]), 3),
                   heading_to_lane_deg=round(rel, 3),
                   lat_ego_m=round(_window(log, 0, t_o, lanes), 3))
    else:
        speed = log.states[:, 0, State.SPEED]
        start, n = longest_run(np.nan_to_num(speed, nan=np.inf) < STOP_SPEED_MPS)
        blocked = float(vehicle_ahead(log.states[start:start + n],
                                      log.valid[start:start + n]).mean()) if n else 0.0
        struck = _first(log.event("collision")) is not None
        cls = classify_stall(struck, n * dt, blocked)
        row.update(stop_s=round(n * dt, 2), stop_start_s=round(start * dt, 2),
                   blocked_share=round(blocked, 3),
                   mean_speed_mps=round(float(np.nanmean(speed)), 3),
                   duration_s=round((log.num_steps - 1) * dt, 2))
    return {"class": cls, "kind": KIND_OF[cls], **row}


# --- a run -----------------------------------------------------------------------------------
def _stem(key: str) -> str:
    from pad_sim.bench.runner import media_stem

    return media_stem(key)


def classify_run(run: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """``(rows, episodes, problems)`` of a run: a row per failed closed-loop episode (key,
    agent, mode, family, seed, class and its numbers), every closed-loop record with status ok
    as ``{agent, mode, family}``, and the keys that could not be classified (runner failures,
    missing or unreadable logs) with why."""
    from pad_sim.bench.records import read_records

    rows, episodes, problems = [], [], []
    for r in sorted(read_records(run / "records.jsonl"), key=lambda r: r["key"]):
        if not str(r.get("mode", "")).startswith("closed"):
            continue
        if r.get("status") != "ok":
            problems.append(f"{r['key']}: runner failure ({r.get('error')})")
            continue
        try:
            log = load(run / "episodes" / f"{_stem(r['key'])}.npz")
        except LogError as e:
            problems.append(f"{r['key']}: {e}")
            continue
        episodes.append({"agent": r["agent"], "mode": r["mode"], "family": r["family"]})
        pr = r.get("metrics", {}).get("progress_ratio")
        got = classify_log(log, r["family"], float("nan") if pr is None else float(pr))
        if got is not None:
            rows.append({"key": r["key"], "agent": r["agent"], "mode": r["mode"],
                         "family": r["family"], "seed": r["seed"], **got})
    return rows, episodes, problems


def _columns(episodes: list[dict[str, Any]]) -> list[tuple[str, str]]:
    return sorted({(e["agent"], e["mode"]) for e in episodes})


def counts_table(rows: list[dict[str, Any]], episodes: list[dict[str, Any]],
                 family: str | None = None) -> list[str]:
    """Markdown lines: one row per class (and the totals), one column per (agent, mode) of
    ``episodes``; only ``family``'s episodes if given."""
    if family is not None:
        rows = [r for r in rows if r["family"] == family]
        episodes = [e for e in episodes if e["family"] == family]
    cols = _columns(episodes)
    n = Counter((e["agent"], e["mode"]) for e in episodes)
    c = Counter((r["class"], r["agent"], r["mode"]) for r in rows)
    f = Counter((r["agent"], r["mode"]) for r in rows)
    head = "| class | " + " | ".join(f"{a} {m.removeprefix('closed-')}" for a, m in cols) + " |"
    out = [head, "|---|" + "---:|" * len(cols)]
    for cls in CLASSES:
        if any(c[(cls, a, m)] for a, m in cols):
            out.append(f"| {cls} | " + " | ".join(str(c[(cls, a, m)]) for a, m in cols) + " |")
    out.append("| **failures / episodes** | "
               + " | ".join(f"**{f[k]} / {n[k]}**" for k in cols) + " |")
    return out


def _strip(run: Path, out: Path, row: dict[str, Any], draw: bool) -> Path | None:
    from pad_sim.bench.runner import GALLERY_DIR

    stem = _stem(row["key"])
    for p in (run / GALLERY_DIR / f"{stem}.png", out / GALLERY_DIR / f"{stem}.png"):
        if p.exists():
            return p
    if not draw:
        return None
    from pad_sim.bench import media
    from pad_sim.bench.records import read_records
    from pad_sim.bench.runner import env_config

    rec = next(r for r in read_records(run / "records.jsonl") if r["key"] == row["key"])
    log = load(run / "episodes" / f"{stem}.npz")
    cfg = env_config(row["family"], dict(rec.get("config", {}).get("env", {})))
    title = (f"{row['agent']} | {row['mode']} | {row['family']} seed {row['seed']}: "
             f"{row['class']}")
    return media.save_png(media.failure_strip(log, cfg, title=title),
                          out / GALLERY_DIR / f"{stem}.png")


def examples(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """One example per class: its first row by (agent, mode, family, seed)."""
    out: dict[str, dict[str, Any]] = {}
    for r in sorted(rows, key=lambda r: (r["agent"], r["mode"], r["family"], r["seed"])):
        out.setdefault(r["class"], r)
    return out


def report(run: Path, out: Path, rows: list[dict[str, Any]], episodes: list[dict[str, Any]],
           problems: list[str], *, draw: bool = True) -> str:
    """taxonomy.md's text (counts overall and per family, one example per class)."""
    from pad_sim.bench.runner import VIDEOS_DIR

    lines = [f"# Failure taxonomy of {run}", "",
             f"{len(episodes)} closed-loop episodes classified, {len(rows)} failures "
             "(docs/failure-taxonomy.md's rules: at-fault collision, off-road exit, progress "
             f"ratio < {STALL_PROGRESS_RATIO}).", "", "## All families", "",
             *counts_table(rows, episodes)]
    for fam in sorted({e["family"] for e in episodes}):
        lines += ["", f"## {fam}", "", *counts_table(rows, episodes, fam)]
    lines += ["", "## One example per class", ""]
    for cls, r in sorted(examples(rows).items(), key=lambda kv: CLASSES.index(kv[0])):
        stem = _stem(r["key"])
        video = next((run / VIDEOS_DIR / f"{stem}{s}" for s in (".mp4", ".gif")
                      if (run / VIDEOS_DIR / f"{stem}{s}").exists()), None)
        strip = _strip(run, out, r, draw)
        nums = ", ".join(f"{k} {v}" for k, v in r.items()
                         if k not in ("key", "agent", "mode", "family", "seed", "class", "kind"))
        lines += [f"### {cls}", "", f"`{r['key']}`: {nums}", "",
                  f"- video: {video if video else 'none'}",
                  f"- strip: {strip if strip else 'none'}", ""]
    if problems:
        lines += ["## Not classified", "", *[f"- {p}" for p in problems], ""]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m pad_sim.diagnostics.failure_taxonomy",
        description="Classify every at-fault collision, off-road exit and stall of a "
                    "closed-loop benchmark run (docs/failure-taxonomy.md's rules).")
    ap.add_argument("run", type=Path, help="a benchmark run folder (records + episodes/)")
    ap.add_argument("--out", type=Path, default=None,
                    help="where taxonomy.jsonl and taxonomy.md go (default: RUN)")
    ap.add_argument("--strips", action=argparse.BooleanOptionalAction, default=True,
                    help="draw a strip for an example that has none in RUN/gallery")
    args = ap.parse_args(argv)
    run: Path = args.run
    out: Path = args.out or run
    if not run.is_dir():
        ap.error(f"{run}: no such run folder")
    rows, episodes, problems = classify_run(run)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "taxonomy.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    text = report(run, out, rows, episodes, problems, draw=args.strips)
    (out / "taxonomy.md").write_text(text)
    print("\n".join(counts_table(rows, episodes)))
    print(f"{len(episodes)} episodes, {len(rows)} failures -> {out / 'taxonomy.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
