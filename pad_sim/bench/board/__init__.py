"""The results board: a static HTML site of one benchmark run, built from its records.

``build_board(OUT)`` writes ``OUT/board/``:

- ``index.html``: the summary table (one row per agent x mode, pooled over families; choose a
  family to see its rows) with 95% CIs, sortable by any column and filterable by agent, mode and
  scenario family; the plots; the reactive-vs-non-reactive traffic divergence table.
  The filters (agent, mode, family, outcome: :mod:`pad_sim.bench.board.outcomes`) are read from
  and written to the page's query string (``?agent=expert&outcome=collided``), so a filtered
  view can be linked; under the table, a histogram per metric of the episodes they select.
- ``episodes.html``: every record, same filters; ``episodes/<key>.html``: one episode's
  step-through viewer (a closed-loop episode whose log ``RUN/episodes/<key>.npz`` the run kept:
  :mod:`pad_sim.bench.board.episode_data`, written beside the page as ``<key>.viewer.js`` and
  drawn by ``static/viewer.js``; else a note that there is no log), video, metrics, event
  timeline (speed over time and event intervals, an SVG) and failure strip.
- ``compare.html`` and ``compare/<mode>_<scenario>_<seed>.html``: two agents (chosen on the
  page) side by side on the same seed.
- ``gallery.html``: every closed-loop collision and off-road episode, per agent.

The pages are plain files (Jinja2 templates rendered here; CSS and JavaScript in
``board/static/``; no CDN, no server): open ``index.html`` in a browser, or run
``python -m pad_sim.bench.board OUT`` to build and serve it. Videos, strips and plots are linked
from the run folder (``../videos/`` ...), so the board stays small; an episode's viewer data is a
script beside its page (``window.PAD_EPISODE = {...}``), so the pages work from ``file://`` too.

Several runs compared, episode by episode:
:func:`pad_sim.bench.board.compare_runs.build_comparison`.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

from jinja2 import DictLoader, Environment, select_autoescape

from pad_sim.bench import report
from pad_sim.bench.board.episode_data import PlansFileError, episode_data, read_plans
from pad_sim.bench.board.outcomes import (
    OUTCOME_TITLES,
    OUTCOMES,
    histogram_bins,
    outcome_flags,
)
from pad_sim.bench.board.templates import CSS, ERRORS_JS, JS, TEMPLATES
from pad_sim.bench.board.viewer_js import VIEWER_JS
from pad_sim.bench.media import failed
from pad_sim.bench.metrics import DEPARTED_THRESHOLD_M, PROGRESS_THRESHOLD
from pad_sim.bench.records import MODES, RECORDS_FILE, clean, read_records, sorted_records
from pad_sim.bench.runner import EPISODES_DIR, media_stem
from pad_sim.episode_log import LogError, load

BOARD_DIR = "board"

COLUMNS = (
    # (label, summary column, kind, digits, title)
    ("agent", "agent", "text", 0, "agent name"),
    ("mode", "mode", "text", 0, "open | closed-nonreactive | closed-reactive"),
    ("family", "scenario", "text", 0, "scenario family (all = pooled)"),
    ("episodes", "episodes", "int", 0, "ok records"),
    ("failed", "failures", "int", 0, "episodes that crashed or timed out"),
    ("excluded", "excluded", "int", 0, "expert logs in which the expert collided"),
    ("collision", "collision_rate", "ci", 3, "collision rate [95% CI]"),
    ("at fault", "collision_at_fault_rate", "num", 3, "at-fault collision rate"),
    ("lane viol.", "lane_violation_rate", "ci", 3, "lane-violation rate [95% CI]"),
    ("off-road", "off_road_rate", "num", 3, "off-road rate"),
    ("L2 3 s [m]", "l2_3s", "ci", 2, "open loop: L2 at 3 s [m] (value at t) [95% CI]"),
    ("progress", "progress_ratio", "num", 3, "progress ratio vs the expert"),
    ("score", "score", "ci", 3, "closed-loop composite score [95% CI]"),
    ("departed", "traffic_departed_share", "num", 3,
     "share of other vehicles departed > 0.5 m from the replayed log"),
    ("GFLOPs", "backbone_gflops", "num", 3, "mask-aware backbone GFLOPs per plan"),
    ("sparsity", "sparsity", "num", 3, "attention sparsity"),
)


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _cell(row: dict[str, Any], col: str, kind: str, digits: int) -> dict[str, str]:
    v = row.get(col)
    if kind == "ci" and v is not None:
        lo, hi = row.get(f"{col}_ci_low"), row.get(f"{col}_ci_high")
        text = (f"{v:.{digits}f} <span class='ci'>[{_fmt(lo, digits)}, {_fmt(hi, digits)}]"
                "</span>")
        return {"v": repr(float(v)), "text": text}
    if kind in ("num", "ci", "int"):
        return {"v": "" if v is None else repr(float(v)), "text": html.escape(_fmt(v, digits))}
    return {"v": html.escape(str(v)), "text": html.escape(str(v))}


def _rel(out: Path, rel: str | None, depth: int) -> str | None:
    """A run-folder path as seen from a board page ``depth`` folders below OUT/board."""
    return None if rel is None else "../" * (depth + 1) + rel


def _media(out: Path, stem: str) -> dict[str, str | None]:
    found = {}
    for kind, folder, exts in (("video", "videos", (".mp4", ".gif")),
                               ("strip", "gallery", (".png",))):
        found[kind] = next((f"{folder}/{stem}{e}" for e in exts
                            if (out / folder / f"{stem}{e}").exists()), None)
    return found


def timeline_svg(timeline: dict[str, Any], width: int = 640, height: int = 164) -> str:
    """An inline SVG of an episode: ego speed over time (line) and one band per event
    interval (collision red, off-road dark red, lane violation amber, wrong way orange), every
    band inside the plot (an event at the last step ends at its right edge); the legend under
    the time axis."""
    speed = timeline.get("speed_mps") or []
    dt = float(timeline.get("plan_dt_s") or 0.5)
    dur = max(float(timeline.get("duration_s") or 0.0), dt * max(len(speed) - 1, 1))
    left, right, top, bottom = 40, 10, 10, 46
    w, h = width - left - right, height - top - bottom
    vmax = max([1.0, *speed]) * 1.1
    colours = {"collision": "#e5322d", "collision_at_fault": "#9e1b17", "off_road": "#7a0c0c",
               "lane_violation": "#f0a500", "wrong_way": "#f06a00"}

    def x(t: float) -> float:
        return left + w * t / dur

    def y(v: float) -> float:
        return top + h * (1 - v / vmax)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'role="img" aria-label="timeline"><rect x="{left}" y="{top}" width="{w}" '
             f'height="{h}" fill="#fafafa" stroke="#ccc"/>']
    names = list(colours)
    for e in timeline.get("events", []):
        k = names.index(e["event"]) if e["event"] in names else 0
        x0 = min(x(e["start_s"]), left + w - 2)
        x1 = min(max(x(e["end_s"] + 0.1), x0 + 2), left + w)
        parts.append(f'<rect x="{x0:.1f}" y="{top + h - 8 - 8 * k}" width="{x1 - x0:.1f}" '
                     f'height="7" fill="{colours.get(e["event"], "#888")}">'
                     f'<title>{e["event"]} {e["start_s"]:.1f}-{e["end_s"]:.1f} s</title></rect>')
    if speed:
        pts = " ".join(f"{x(i * dt):.1f},{y(v):.1f}" for i, v in enumerate(speed))
        parts.append(f'<polyline points="{pts}" fill="none" stroke="#1f6fd1" stroke-width="2"/>')
    for t in range(0, int(dur) + 1, max(1, int(dur) // 8 or 1)):
        parts.append(f'<text x="{x(t):.1f}" y="{top + h + 12}" font-size="10" '
                     f'text-anchor="middle">{t}</text>')
    parts.append(f'<text x="{left + w / 2}" y="{top + h + 24}" font-size="10" '
                 'text-anchor="middle">time [s]</text>')
    parts.append(f'<text x="4" y="{top + 10}" font-size="10">{vmax:.0f} m/s</text>')
    parts.append(f'<text x="4" y="{top + h}" font-size="10">0</text>')
    legend = [("speed", "#1f6fd1"), *((n.replace("_", " "), c) for n, c in colours.items())]
    lx = left + 4
    for name, c in legend:
        parts.append(f'<rect x="{lx}" y="{height - 11}" width="9" height="9" fill="{c}"/>'
                     f'<text x="{lx + 12}" y="{height - 3}" font-size="10">{name}</text>')
        lx += 14 + 6 * len(name) + 8
    parts.append("</svg>")
    return "".join(parts)


def page_json(data: Any) -> str:
    """``data`` as JSON to embed in a page's script (NaN -> null; ``</`` escaped so no string
    can close a ``<script>`` element)."""
    return json.dumps(clean(data), allow_nan=False, separators=(",", ":")).replace("</", "<\\/")


def viewer_for(out: Path, record: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
    """(the viewer's data, None) for a closed-loop record whose log the run kept, else
    (None, why there is no viewer; None for an open-loop record, which has no episode log)."""
    if record["mode"] == "open":
        return None, None
    stem = media_stem(record["key"])
    path = out / EPISODES_DIR / f"{stem}.npz"
    if record.get("status") != "ok":
        return None, f"the episode {record.get('status')}, so it has no log."
    if not path.exists():
        return None, (f"{EPISODES_DIR}/{stem}.npz is not in the run folder (the run kept no "
                      "log of this episode), so there is nothing to step through.")
    try:
        log = load(path)
    except LogError as e:
        return None, f"{EPISODES_DIR}/{stem}.npz could not be read: {e}"
    plans, note = None, None
    plans_path = out / EPISODES_DIR / f"{stem}.plans.npz"
    if plans_path.exists():
        try:
            plans = read_plans(plans_path)
        except PlansFileError as e:
            note = f"the plans file was left out: {e}"
    data = episode_data(log, plans)
    data["note"] = note
    return data, None


EPISODE_VALUES = (("collision", 0), ("off_road", 0), ("lane_violation", 0), ("l2_3s", 2),
                  ("progress_ratio", 3), ("score", 3), ("traffic_departed_share", 3))


def build_board(out: str | Path) -> Path:
    """Write ``OUT/board/`` from ``OUT/records.jsonl`` (and the media files beside it);
    returns the path of ``index.html``."""
    out = Path(out)
    records = sorted_records(read_records(out / RECORDS_FILE))
    board = out / BOARD_DIR
    for sub in ("static", "episodes", "compare"):
        (board / sub).mkdir(parents=True, exist_ok=True)
    (board / "static" / "board.css").write_text(CSS)
    (board / "static" / "board.js").write_text(JS)
    (board / "static" / "viewer.js").write_text(VIEWER_JS)
    env = board_env()

    rows = report.summarise(records)
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    modes = [m for m in MODES if any(r["mode"] == m for r in rows)]
    families = sorted({r["scenario"] for r in records})
    run = _run_info(out)

    def write(path: Path, template: str, depth: int, **ctx: Any) -> None:
        path.write_text(env.get_template(template).render(root="../" * depth, **ctx))

    # episodes and their pages
    by_pair: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    episodes = []
    for r in records:
        stem = media_stem(r["key"])
        media = _media(out, stem)
        bad = r["status"] == "ok" and r["mode"] != "open" and failed(r["metrics"])
        page = f"episodes/{stem}.html"
        values = [{"v": "" if r["metrics"].get(k) is None else repr(float(r["metrics"][k])),
                   "text": _fmt(r["metrics"].get(k), d)} for k, d in EPISODE_VALUES]
        entry = {"agent": r["agent"], "mode": r["mode"], "scenario": r["scenario"],
                 "seed": r["seed"], "status": r["status"], "page": page, "cols": values,
                 "bad": bad, "stem": stem, **media, "record": r, "outcome": outcome_flags(r)}
        episodes.append(entry)
        by_pair.setdefault((r["mode"], r["scenario"], int(r["seed"])), []).append(entry)
    compare_pages = []
    for (mode, scenario, seed), group in sorted(by_pair.items()):
        href = None
        if len(group) >= 2:
            href = f"compare/{mode}_{scenario}_{seed}.html"
            compare_pages.append({"href": href, "mode": mode, "scenario": scenario,
                                  "seed": seed, "n": len(group),
                                  "videos": sum(e["video"] is not None for e in group)})
            panels = [{"agent": e["agent"], "page": "../" + e["page"],
                       "video": _rel(out, e["video"], 1), "strip": _rel(out, e["strip"], 1),
                       "metrics": [(k, v["text"]) for (k, _), v in
                                   zip(EPISODE_VALUES, e["cols"], strict=True)]}
                      for e in group]
            with_video = [p["agent"] for p in panels if p["video"]] or [p["agent"]
                                                                        for p in panels]
            left = with_video[0]
            right = next((a for a in with_video[1:]), next(p["agent"] for p in panels
                                                           if p["agent"] != left))
            write(board / href, "compare.html", 1, mode=mode, scenario=scenario, seed=seed,
                  panels=panels, left=left, right=right)
        for e in group:
            e["compare"] = "../" + href if href else None
    for e in episodes:
        r = e["record"]
        tl = r.get("timeline")
        viewer, no_log = viewer_for(out, r)
        data_js = board / "episodes" / f"{e['stem']}.viewer.js"
        if viewer:
            data_js.write_text(f"window.PAD_EPISODE = {page_json(viewer)};\n")
        else:
            data_js.unlink(missing_ok=True)
        write(board / e["page"], "episode.html", 1, r=r, video=_rel(out, e["video"], 1),
              viewer=viewer, viewer_js=data_js.name, no_log=no_log,
              strip=_rel(out, e["strip"], 1), compare=e["compare"],
              timeline=timeline_svg(tl) if tl else None, events=(tl or {}).get("events", []),
              metrics=[(k, _fmt(v)) for k, v in sorted(r["metrics"].items())],
              stats=[(k, _fmt(v)) for k, v in sorted(r.get("stats", {}).items())])

    # summary
    table = [{"agent": r["agent"], "mode": r["mode"], "scenario": r["scenario"],
              "cells": [_cell(r, col, kind, d) for _, col, kind, d, _ in COLUMNS]}
             for r in rows]
    columns = [{"label": label, "title": title, "left": kind == "text"}
               for label, _, kind, _, title in COLUMNS]
    outcomes = [(o, OUTCOME_TITLES[o]) for o in OUTCOMES]
    bins = histogram_bins(records)
    hist_episodes = [{"agent": r["agent"], "mode": r["mode"], "scenario": r["scenario"],
                      "outcome": " ".join(outcome_flags(r)),
                      "m": {b["metric"]: r["metrics"].get(b["metric"]) for b in bins}}
                     for r in records if r["status"] == "ok"]
    corr = report.open_vs_closed(rows)
    ovc_lines = report.open_vs_closed_lines(corr)
    ovc = (len(corr["points"]) >= report.OPEN_VS_CLOSED_MIN_AGENTS
           and (out / "open_vs_closed.png").exists())
    write(board / "index.html", "index.html", 0, rows=table, columns=columns, agents=agents,
          modes=modes, families=families, command=run.get("command"),
          n_records=len(records), n_ok=sum(r["status"] == "ok" for r in records),
          n_failed=sum(r["status"] == "failed" for r in records),
          n_excluded=sum(r["status"] == "excluded" for r in records),
          open_vs_closed=ovc, open_vs_closed_text=ovc_lines[-1],
          reactive=report.reactive_vs_nonreactive(records), threshold=DEPARTED_THRESHOLD_M,
          outcomes=outcomes, hist_bins=bins, n_hist=len(hist_episodes),
          hist_json=page_json({"bins": bins, "episodes": hist_episodes}),
          rates_png=(out / "rates.png").exists())
    write(board / "episodes.html", "episodes.html", 0, episodes=episodes, agents=agents,
          modes=modes, families=families, outcomes=outcomes, outcome_doc=OUTCOME_DOC)
    write(board / "compare.html", "compare_index.html", 0, pages=compare_pages)
    gallery = report.gallery_entries(records, out)
    groups = []
    for agent in dict.fromkeys(g["record"]["agent"] for g in gallery):
        groups.append((agent, [{
            "page": f"episodes/{g['stem']}.html", "mode": g["record"]["mode"],
            "scenario": g["record"]["scenario"], "seed": g["record"]["seed"], "what": g["what"],
            "video": _rel(out, g["video"], 0), "strip": _rel(out, g["strip"], 0),
            "stem": g["stem"]} for g in gallery if g["record"]["agent"] == agent]))
    write(board / "gallery.html", "gallery.html", 0, groups=groups)
    return board / "index.html"


OUTCOME_DOC = ("collided (the ego hit a vehicle; open loop: a planned path did), at fault, "
               f"off road, stalled (closed loop: progress ratio under {PROGRESS_THRESHOLD}, no "
               "collision, on the road), ok (none of these).")


def board_env() -> Environment:
    """The Jinja2 environment of the board's templates (also the runs comparison's)."""
    env = Environment(loader=DictLoader(TEMPLATES), autoescape=select_autoescape(["html"]),
                      trim_blocks=True, lstrip_blocks=True)
    env.globals["fmt"] = _fmt
    env.globals["errors_js"] = ERRORS_JS
    return env


def _run_info(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return {}


__all__ = ["BOARD_DIR", "board_env", "build_board", "page_json", "timeline_svg", "viewer_for"]
