"""What a person looks at: annotated episode frames, MP4 videos and failure strips.

- :func:`write_video`: frames -> H.264 MP4 (yuv420p, ``+faststart``: browsers play it) through
  the ffmpeg binary bundled with ``imageio-ffmpeg`` (a pad-sim dependency), else an ``ffmpeg``
  on PATH; only without either a GIF (Pillow), and it says so (:data:`GIF_FALLBACK_WARNING`).
- :class:`FrameRecorder`: one frame per plan in the runner's closed loop (the observation the
  agent planned on, its plan, attention outline and the cost volume's slice at
  :data:`COST_SLICE_INDEX` in a side panel with a colour bar), annotated once the episode is
  over with the text line (agent, mode, family and seed, time, speed, the events so far) and a
  legend.
- :func:`failure_strip`: the last :data:`STRIP_SECONDS` of an episode that collided or left the
  road, drawn from its log (so it needs no video), the other vehicle it hit outlined in red.
"""

from __future__ import annotations

import shutil
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from pad_sim.agents import Plan
from pad_sim.conventions import PLAN_TIMES_S, State
from pad_sim.envs.frames import FrameCache, channel_names, observe
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.viz import ATTENTION_COLOUR, LEGEND, annotate, cost_panel, font, render_rgb

VIDEO_FPS = 2
"""One frame per plan: 2 Hz re-planning -> 2 frames per second of simulated time."""
COST_SLICE_INDEX = len(PLAN_TIMES_S) - 1
"""The cost volume's slice shown in videos: the last, t = 3 s."""
STRIP_SECONDS = 3.0
"""A failure strip shows this many seconds before the end of the episode."""
EVENTS_SHOWN = ("collision", "collision_at_fault", "off_road", "lane_violation", "wrong_way")
"""Events named in a frame's text line and in record timelines (flags of EVENT_NAMES)."""
GIF_FALLBACK_WARNING = ("no ffmpeg (neither imageio-ffmpeg's bundled binary nor one on PATH): "
                        "writing GIF instead of MP4")


# --- video files -----------------------------------------------------------------------------
def ffmpeg_exe() -> str | None:
    """imageio-ffmpeg's bundled ffmpeg, else ``ffmpeg`` on PATH, else None."""
    try:
        import imageio_ffmpeg  # lazy: optional at run time (then ffmpeg on PATH, or GIF)

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def _even(frames: list[np.ndarray]) -> list[np.ndarray]:
    """Pad every frame with white to one even (H, W) (yuv420p needs even sizes)."""
    h = max(f.shape[0] for f in frames)
    w = max(f.shape[1] for f in frames)
    h, w = h + h % 2, w + w % 2
    out = []
    for f in frames:
        f = np.asarray(f, dtype=np.uint8)[..., :3]
        if f.shape[:2] != (h, w):
            g = np.full((h, w, 3), 255, dtype=np.uint8)
            g[: f.shape[0], : f.shape[1]] = f
            f = g
        out.append(np.ascontiguousarray(f))
    return out


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = VIDEO_FPS) -> Path:
    """Frames ``(H, W, 3)`` uint8 -> ``path`` as MP4 (H.264, yuv420p) or, with no ffmpeg at
    all, a GIF next to it (with a warning). Returns the written path."""
    if not frames:
        raise ValueError("write_video: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = _even(frames)
    exe = ffmpeg_exe()
    if exe is not None:
        h, w = frames[0].shape[:2]
        target = path.with_suffix(".mp4")
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-an", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", "-preset", "veryfast", "-crf", "23",
               "-movflags", "+faststart", str(target)]
        proc = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames),
                              capture_output=True, check=False)
        if proc.returncode == 0:
            return target
        warnings.warn(f"ffmpeg failed ({proc.stderr.decode(errors='replace')[-300:]}); "
                      "writing GIF instead", stacklevel=2)
    else:
        warnings.warn(GIF_FALLBACK_WARNING, stacklevel=2)
    target = path.with_suffix(".gif")
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(target, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return target


# --- episode frames --------------------------------------------------------------------------
def events_so_far(log: EpisodeLog, step: int) -> list[str]:
    """``"collision 3.5 s"`` for each shown event that began at or before ``step`` (its first
    onset; an event that comes and goes is named once)."""
    out = []
    for name in EVENTS_SHOWN:
        col = np.nan_to_num(log.events[: step + 1, EVENT_NAMES.index(name)]) > 0
        if col.any():
            out.append(f"{name.replace('_', ' ')} {int(np.argmax(col)) * log.sim_dt_s:.1f} s")
    return out


def timeline(log: EpisodeLog) -> dict[str, Any]:
    """A compact, reproducible timeline of a closed-loop episode for records and the board:
    ``plan_dt_s``, ``speed_mps`` at every plan step, ``duration_s``, and ``events``: one
    ``{event, start_s, end_s}`` per interval of steps with the flag set; ``collided_with``: the
    id of the first vehicle the ego overlapped (or None)."""
    dt = log.sim_dt_s
    steps = np.asarray(log.plan_steps, dtype=np.int64)
    speed = log.states[steps, 0, State.SPEED] if len(steps) else np.zeros(0)
    events = []
    for name in EVENTS_SHOWN:
        on = np.nan_to_num(log.events[:, EVENT_NAMES.index(name)]) > 0
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            events.append({"event": name, "start_s": round(float(a * dt), 3),
                           "end_s": round(float((b - 1) * dt), 3)})
    hit = np.flatnonzero(np.asarray(log.collided_with) >= 0)
    return {"plan_dt_s": float(dt * log.meta.get("plan_every", 1)),
            "speed_mps": [round(float(v), 2) for v in np.nan_to_num(speed)],
            "duration_s": round(float(max(log.num_steps - 1, 0) * dt), 3),
            "events": sorted(events, key=lambda e: (e["start_s"], e["event"])),
            "collided_with": int(log.collided_with[hit[0]]) if len(hit) else None}


def failed(metrics: dict[str, Any]) -> bool:
    """An episode for the failure gallery / ``--videos failures``: it collided or left the
    road."""
    return bool((metrics.get("collision") or 0) > 0 or (metrics.get("off_road") or 0) > 0)


@dataclass
class _Frame:
    step: int
    speed_mps: float
    scene: np.ndarray
    side: np.ndarray | None


class FrameRecorder:
    """Collects one frame per plan in the closed loop; :meth:`frames` annotates them."""

    def __init__(self, *, agent: str, mode: str, family: str, seed: int, grid,
                 channel_names: tuple[str, ...]) -> None:
        self.head = f"{agent} | {mode} | {family} seed {seed}"
        self.grid, self.names = grid, channel_names
        self._frames: list[_Frame] = []
        self._note = ""

    def add(self, obs: np.ndarray, info: dict[str, Any], step: int, plan: Plan) -> None:
        """The frame of one plan: what the agent saw (``obs``), planned, attended to and
        scored (the :class:`~pad_sim.agents.Plan`)."""
        scene = render_rgb(obs, self.names, self.grid, plan=plan.trajectory,
                           actor_boxes=info["labels"]["actor_boxes"],
                           attention=plan.attention, scale=4)
        cv, side = plan.cost_volume, None
        if cv is not None and np.shape(cv)[-2:] == tuple(self.grid.shape):
            side = cost_panel(cv, COST_SLICE_INDEX, self.grid, scale=2, plan=plan.trajectory,
                              plan_times_s=PLAN_TIMES_S)
        elif cv is not None:
            self._note = "cost volume on another grid: not shown"
        self._frames.append(_Frame(step, float(info.get("ego_speed_mps", np.nan)), scene, side))

    def frames(self, log: EpisodeLog) -> list[np.ndarray]:
        """The annotated frames, given the episode's log (for the events so far)."""
        legend = [*LEGEND, ("attention (fill + outline)", ATTENTION_COLOUR)]
        width = max((f.scene.shape[1] + (f.side.shape[1] + 6 if f.side is not None else 0)
                     for f in self._frames), default=0) + 12
        out = []
        for f in self._frames:
            ev = events_so_far(log, f.step)
            lines = [f"{self.head} | t = {f.step * log.sim_dt_s:4.1f} s | "
                     f"{f.speed_mps:4.1f} m/s",
                     "events: " + (", ".join(ev) if ev else "none")
                     + (f"  ({self._note})" if self._note else "")]
            out.append(annotate(f.scene, lines, legend=legend, side=f.side, width=width))
        return out


# --- failure strips --------------------------------------------------------------------------
def strip_steps(log: EpisodeLog, seconds: float = STRIP_SECONDS) -> list[int]:
    """The plan steps in the last ``seconds`` of the episode, and its last step."""
    last = log.num_steps - 1
    first = last - int(round(seconds / log.sim_dt_s))
    steps = [int(s) for s in log.plan_steps if first <= s < last]
    return [*steps, last]


def failure_strip(log: EpisodeLog, cfg, *, title: str, scale: int = 2) -> np.ndarray:
    """The last seconds of an episode as one image: a panel per plan step (what the agent saw
    there, its plan, the vehicle it hit outlined in red), each with its time and events."""
    names = channel_names(cfg)
    cache = FrameCache()
    plan_at = {int(s): p for s, p in zip(log.plan_steps, log.plans, strict=True)}
    hit_ids = {int(i) for i in np.asarray(log.collided_with) if i >= 0}
    panels = []
    for step in strip_steps(log):
        obs, info = observe(log, step, cfg, cache)
        labels = info["labels"]
        ids = np.asarray(labels.get("actor_ids", []))
        boxes = np.asarray(labels["actor_boxes"])
        hit = boxes[np.isin(ids, list(hit_ids))] if len(ids) and hit_ids else None
        img = render_rgb(obs, names, cfg.grid, plan=plan_at.get(step),
                         actor_boxes=boxes, highlight_boxes=hit, scale=scale)
        ev = events_so_far(log, step)
        panels.append(annotate(img, [f"t = {step * log.sim_dt_s:.1f} s",
                                     ", ".join(e.rsplit(" ", 2)[0] for e in ev) or "-"],
                               legend=()))
    h = max(p.shape[0] for p in panels)
    gap, top = 4, 22
    out = np.full((top + h, sum(p.shape[1] for p in panels) + gap * (len(panels) - 1), 3), 255,
                  dtype=np.uint8)
    x = 0
    for p in panels:
        out[top:top + p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    pil = Image.fromarray(out)
    ImageDraw.Draw(pil).text((6, 3), title, fill=(0, 0, 0), font=font(14))
    return np.asarray(pil, dtype=np.uint8).copy()


def save_png(img: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(path)
    return path
