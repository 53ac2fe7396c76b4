"""What a person looks at: annotated episode frames, MP4 videos and failure strips, and the
per-plan arrays the board's step-through viewer reads.

- :func:`write_video`: frames (any iterable, streamed) -> H.264 MP4 (yuv420p, ``+faststart``:
  browsers play it) through the ffmpeg binary bundled with ``imageio-ffmpeg`` (a pad-sim
  dependency), else an ``ffmpeg`` on PATH; only without either a GIF (Pillow), and it says so
  (:data:`GIF_FALLBACK_WARNING`).
- :class:`PlanTrace`: what each plan of a closed-loop episode was (its simulation step,
  trajectory, attention mask and the cost volume's slice at :data:`COST_SLICE_INDEX`),
  collected in the runner's loop and saved beside the episode's log
  (:data:`PLANS_SUFFIX`: the viewer's input).
- :func:`episode_frames`: one frame per **simulation step** (10 Hz), drawn from the episode's
  log (the map layers and LiDAR observed there, the other vehicles, the ego, the vehicle it
  hit outlined in red) with the last plan made so far held (moved into the current ego frame),
  its attention outline and its cost panel beside the scene; so a video ends on the episode's
  last step, the event's step when a collision ended it. Each frame has a header (agent, mode,
  family, seed, time, speed, when the shown plan was made), the events so far and a legend of
  what it shows (attention only for agents that have one). :func:`write_episode_video` writes
  them at the simulation's rate (:data:`VIDEO_FPS` for 0.1 s steps).
- :func:`failure_strip`: the last :data:`STRIP_SECONDS` of an episode that collided or left the
  road, drawn from its log (so it needs no video), the other vehicle it hit outlined in red,
  with a legend.
"""

from __future__ import annotations

import bisect
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pad_sim.agents import Plan
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, State
from pad_sim.envs.frames import FrameCache, channel_names, observe
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog
from pad_sim.geometry import poses_to_ego, poses_to_world
from pad_sim.viz import (
    ATTENTION_COLOUR,
    HIGHLIGHT_COLOUR,
    LEGEND,
    annotate,
    cost_panel,
    cost_slice,
    render_rgb,
)

VIDEO_FPS = 10
"""One frame per simulation step: 0.1 s steps -> 10 frames per second, real time."""
COST_SLICE_INDEX = len(PLAN_TIMES_S) - 1
"""The cost volume's slice shown in videos and kept per plan: the last, t = 3 s."""
STRIP_SECONDS = 3.0
"""A failure strip shows this many seconds before the end of the episode."""
EVENTS_SHOWN = ("collision", "collision_at_fault", "off_road", "lane_violation", "wrong_way")
"""Events named in a frame's text line and in record timelines (flags of EVENT_NAMES)."""
GIF_FALLBACK_WARNING = ("no ffmpeg (neither imageio-ffmpeg's bundled binary nor one on PATH): "
                        "writing GIF instead of MP4")
PLANS_SUFFIX = ".plans.npz"
"""``OUT/episodes/<stem>.plans.npz``: an episode's :class:`PlanTrace` beside its log
``<stem>.npz``."""
ATTENTION_LEGEND = ("attention (fill + outline)", ATTENTION_COLOUR)
HIT_LEGEND = ("vehicle hit", HIGHLIGHT_COLOUR)
FLOAT16_MAX = float(np.finfo(np.float16).max)


# --- video files -----------------------------------------------------------------------------
def ffmpeg_exe() -> str | None:
    """imageio-ffmpeg's bundled ffmpeg, else ``ffmpeg`` on PATH, else None."""
    try:
        import imageio_ffmpeg  # lazy: optional at run time (then ffmpeg on PATH, or GIF)

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def _fit(frame: np.ndarray, h: int, w: int) -> np.ndarray:
    """``frame`` (RGB or RGBA uint8) on a white ``(h, w, 3)`` canvas, top-left aligned."""
    f = np.asarray(frame, dtype=np.uint8)[..., :3]
    if f.shape[:2] == (h, w):
        return np.ascontiguousarray(f)
    g = np.full((h, w, 3), 255, dtype=np.uint8)
    fh, fw = min(f.shape[0], h), min(f.shape[1], w)
    g[:fh, :fw] = f[:fh, :fw]
    return g


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: int = VIDEO_FPS) -> Path:
    """Frames ``(H, W, 3)`` uint8 -> ``path`` as MP4 (H.264, yuv420p) or, with no ffmpeg at
    all, a GIF next to it (with a warning). Returns the written path. ``frames`` is streamed
    (a generator is never held in memory); the first frame's size, rounded up to even (yuv420p
    needs it), is the video's: later frames are padded with white (or cut) to it. An ffmpeg
    that fails is a RuntimeError with its message."""
    it: Iterator[np.ndarray] = iter(frames)
    first = next(it, None)
    if first is None:
        raise ValueError("write_video: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = first.shape[0] + first.shape[0] % 2, first.shape[1] + first.shape[1] % 2
    exe = ffmpeg_exe()
    if exe is not None:
        target = path.with_suffix(".mp4")
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-an", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", "-preset", "veryfast", "-crf", "23",
               "-movflags", "+faststart", str(target)]
        with tempfile.TemporaryFile() as err:  # a file: a full stderr pipe cannot block ffmpeg
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=err)
            try:
                for f in _chain(first, it):
                    proc.stdin.write(_fit(f, h, w).tobytes())
                proc.stdin.close()
            except BrokenPipeError:  # ffmpeg stopped early: its message follows
                pass
            if proc.wait() == 0:
                return target
            err.seek(0)
            raise RuntimeError(f"ffmpeg could not write {target}: "
                               f"{err.read().decode(errors='replace')[-300:]}")
    warnings.warn(GIF_FALLBACK_WARNING, stacklevel=2)
    target = path.with_suffix(".gif")
    imgs = [Image.fromarray(_fit(f, h, w)) for f in _chain(first, it)]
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


class PlanTrace:
    """Each plan of a closed-loop episode, in order: the simulation step it was made at, its
    trajectory, its attention mask (0/1) and its cost volume's slice at
    :data:`COST_SLICE_INDEX` (the last two where the agent has them). What the episode's video
    draws between plans and what :meth:`save` writes for the board's step-through viewer."""

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.trajectories: list[np.ndarray] = []
        self.attention: list[np.ndarray | None] = []
        self.cost_slices: list[np.ndarray | None] = []
        self.cost_slices_total = PLAN_STEPS
        """How many time slices the agent's cost volumes have (the shown one is the last)."""

    def __len__(self) -> int:
        return len(self.steps)

    def add(self, step: int, plan: Plan) -> None:
        """Keep what :meth:`save` writes of ``plan``, made at simulation step ``step``."""
        self.steps.append(int(step))
        self.trajectories.append(np.asarray(plan.trajectory, dtype=np.float32).copy())
        att = plan.attention
        self.attention.append(None if att is None else
                              (np.nan_to_num(np.asarray(att, dtype=np.float32)) > 0.5)
                              .astype(np.uint8))
        cv = plan.cost_volume
        if cv is None:
            self.cost_slices.append(None)
        else:
            self.cost_slices_total = int(np.shape(cv)[0])
            # float16 keeps the colour scale; costs beyond its range are clipped to it, not inf
            sl = np.clip(cost_slice(cv, COST_SLICE_INDEX), -FLOAT16_MAX, FLOAT16_MAX)
            self.cost_slices.append(sl.astype(np.float16))

    @staticmethod
    def _stack(items: list[np.ndarray | None], dtype) -> np.ndarray | None:
        """The items as one array when every plan has one of one shape, else None."""
        if not items or any(x is None for x in items) or len({x.shape for x in items}) != 1:
            return None
        return np.stack(items).astype(dtype)

    def arrays(self) -> dict[str, np.ndarray]:
        """``steps`` ``(P,)`` int64, ``trajectory`` ``(P, 6, 3)`` float32 and, when every plan
        has them, ``attention`` ``(P, h, w)`` uint8 0/1 and ``cost_slice`` ``(P, H, W)``
        float16 (the cost volume's slice :data:`COST_SLICE_INDEX`)."""
        out = {"steps": np.asarray(self.steps, dtype=np.int64),
               "trajectory": (np.stack(self.trajectories).astype(np.float32) if self.steps
                              else np.zeros((0, PLAN_STEPS, 3), dtype=np.float32))}
        att = self._stack(self.attention, np.uint8)
        cost = self._stack(self.cost_slices, np.float16)
        if att is not None:
            out["attention"] = att
        if cost is not None:
            out["cost_slice"] = cost
        return out

    def save(self, path: str | Path) -> Path:
        """:meth:`arrays` to ``path`` (compressed npz), atomically (temp file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with tmp.open("wb") as f:
            np.savez_compressed(f, **self.arrays())
        os.replace(tmp, path)
        return path

    @classmethod
    def from_log(cls, log: EpisodeLog) -> PlanTrace:
        """The trace of a log alone: its plans and their steps, no attention or cost."""
        trace = cls()
        for step, traj in zip(log.plan_steps, log.plans, strict=True):
            trace.add(int(step), Plan(trajectory=np.asarray(traj)))
        return trace


def held_plan(log: EpisodeLog, plan_step: int, step: int, trajectory: np.ndarray) -> np.ndarray:
    """The plan made at ``plan_step`` (ego frame then) in the ego frame at ``step``: where its
    waypoints lie as the ego drives on between plans."""
    then, now = log.states[plan_step, 0], log.states[step, 0]
    world = poses_to_world(np.asarray(trajectory, dtype=np.float64), then[:2],
                           float(then[State.HEADING]))
    return poses_to_ego(world, now[:2], float(now[State.HEADING]))


def frame_steps(log: EpisodeLog) -> list[int]:
    """The simulation steps a video draws: every step with an ego state, the last included."""
    return [int(s) for s in np.flatnonzero(log.valid[:, 0])]


def frame_lines(*, agent: str, mode: str, family: str, seed: int, time_s: float,
                speed_mps: float, plan_time_s: float | None, events: list[str],
                note: str = "") -> list[str]:
    """A video frame's text: who and where (agent, mode, family and seed), when (time, speed,
    when the plan shown was made) and the events so far."""
    made = "no plan yet" if plan_time_s is None else f"plan made at {plan_time_s:4.1f} s"
    return [f"{agent} | {mode} | {family} seed {seed}",
            f"t = {time_s:4.1f} s | speed {speed_mps:4.1f} m/s | {made}",
            "events: " + (", ".join(events) if events else "none")
            + (f"  ({note})" if note else "")]


def frame_legend(trace: PlanTrace, log: EpisodeLog) -> list[tuple[str, tuple[int, int, int]]]:
    """What an episode's frames show: :data:`pad_sim.viz.LEGEND`, the attention entry only
    when the agent has an attention mask, the hit vehicle only when the ego hit one."""
    legend = list(LEGEND)
    if any(a is not None for a in trace.attention):
        legend.append(ATTENTION_LEGEND)
    if (np.asarray(log.collided_with) >= 0).any():
        legend.append(HIT_LEGEND)
    return legend


def _hit_boxes(log: EpisodeLog, step: int, labels) -> np.ndarray | None:
    """The box of the vehicle the ego overlaps at ``step`` (None if none)."""
    hit = int(log.collided_with[step])
    ids = np.asarray(labels.get("actor_ids", []))
    if hit < 0 or not len(ids):
        return None
    boxes = np.asarray(labels["actor_boxes"])[ids == hit]
    return boxes if len(boxes) else None


def episode_frames(log: EpisodeLog, cfg, trace: PlanTrace, *, agent: str, mode: str,
                   family: str, seed: int, scale: int = 4) -> Iterator[np.ndarray]:
    """The annotated frames of an episode, one per :func:`frame_steps` step (a generator: a
    long episode is never held in memory). Each draws the log at that step as the agent would
    have observed it (:func:`pad_sim.envs.frames.observe` with the episode's env config
    ``cfg``), the last plan made at or before it (:func:`held_plan`), that plan's attention
    (held as it was, in the grid of the plan's step) and its cost panel beside the scene; the
    header from :func:`frame_lines`, the legend from :func:`frame_legend`. Every frame has the
    size of the last one (its events line is the longest)."""
    names = channel_names(cfg)
    cache = FrameCache()
    steps = frame_steps(log)
    legend = frame_legend(trace, log)
    shape = tuple(cfg.grid.shape)
    other_grid = any(c is not None and c.shape != shape for c in trace.cost_slices)
    note = "cost volume on another grid: not shown" if other_grid else ""
    panels: dict[int, np.ndarray | None] = {}

    def lines(step: int, i: int) -> list[str]:
        return frame_lines(agent=agent, mode=mode, family=family, seed=seed,
                           time_s=step * log.sim_dt_s,
                           speed_mps=float(log.states[step, 0, State.SPEED]),
                           plan_time_s=None if i < 0 else trace.steps[i] * log.sim_dt_s,
                           events=events_so_far(log, step), note=note)

    def panel(i: int) -> np.ndarray | None:
        if i not in panels:
            cs = trace.cost_slices[i] if i >= 0 else None
            panels[i] = (None if cs is None or cs.shape != shape else
                         cost_panel(cs.astype(np.float32), COST_SLICE_INDEX, cfg.grid, scale=2,
                                    plan=trace.trajectories[i], plan_times_s=PLAN_TIMES_S,
                                    slices=trace.cost_slices_total))
        return panels[i]

    # the widest frame: the last step's text (events only accumulate) beside the widest body
    last = steps[-1]
    i_last = bisect.bisect_right(trace.steps, last) - 1
    side_w = max((panel(i).shape[1] + 6 for i in range(len(trace)) if panel(i) is not None),
                 default=0)
    blank = np.zeros((cfg.grid.height * scale, cfg.grid.width * scale, 3), dtype=np.uint8)
    width = annotate(blank, lines(last, i_last), legend=legend).shape[1] + side_w
    for step in steps:
        obs, info = observe(log, step, cfg, cache)
        labels = info["labels"]
        i = bisect.bisect_right(trace.steps, step) - 1  # the last plan made so far
        plan = (held_plan(log, trace.steps[i], step, trace.trajectories[i]) if i >= 0
                else None)
        scene = render_rgb(obs, names, cfg.grid, plan=plan, actor_boxes=labels["actor_boxes"],
                           highlight_boxes=_hit_boxes(log, step, labels),
                           attention=trace.attention[i] if i >= 0 else None, scale=scale)
        yield annotate(scene, lines(step, i), legend=legend, side=panel(i), width=width)


def write_episode_video(log: EpisodeLog, cfg, trace: PlanTrace, path: str | Path, *,
                        agent: str, mode: str, family: str, seed: int) -> Path:
    """:func:`episode_frames` as a video at the simulation's rate (one frame per step: 10 fps
    for 0.1 s steps), so it plays in real time and its last frame is the episode's last step."""
    fps = max(1, round(1.0 / log.sim_dt_s))
    return write_video(episode_frames(log, cfg, trace, agent=agent, mode=mode, family=family,
                                      seed=seed), path, fps=fps)


# --- failure strips --------------------------------------------------------------------------
def strip_steps(log: EpisodeLog, seconds: float = STRIP_SECONDS) -> list[int]:
    """The plan steps in the last ``seconds`` of the episode, and its last step."""
    last = log.num_steps - 1
    first = last - int(round(seconds / log.sim_dt_s))
    steps = [int(s) for s in log.plan_steps if first <= s < last]
    return [*steps, last]


def failure_strip(log: EpisodeLog, cfg, *, title: str, scale: int = 2) -> np.ndarray:
    """The last seconds of an episode as one image: a panel per :func:`strip_steps` step (what
    the agent saw there, the last plan made so far (:func:`held_plan`), the vehicle it hit
    outlined in red), each with its time and events; ``title`` above and a legend below."""
    names = channel_names(cfg)
    cache = FrameCache()
    plan_steps = [int(s) for s in log.plan_steps]
    hit_ids = {int(i) for i in np.asarray(log.collided_with) if i >= 0}
    panels = []
    for step in strip_steps(log):
        obs, info = observe(log, step, cfg, cache)
        labels = info["labels"]
        ids = np.asarray(labels.get("actor_ids", []))
        boxes = np.asarray(labels["actor_boxes"])
        hit = boxes[np.isin(ids, list(hit_ids))] if len(ids) and hit_ids else None
        i = bisect.bisect_right(plan_steps, step) - 1
        plan = held_plan(log, plan_steps[i], step, log.plans[i]) if i >= 0 else None
        img = render_rgb(obs, names, cfg.grid, plan=plan,
                         actor_boxes=boxes, highlight_boxes=hit, scale=scale)
        ev = events_so_far(log, step)
        panels.append(annotate(img, [f"t = {step * log.sim_dt_s:.1f} s",
                                     ", ".join(e.rsplit(" ", 2)[0] for e in ev) or "-"],
                               legend=()))
    h = max(p.shape[0] for p in panels)
    gap = 4
    body = np.full((h, sum(p.shape[1] for p in panels) + gap * (len(panels) - 1), 3), 255,
                   dtype=np.uint8)
    x = 0
    for p in panels:
        body[:p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    legend = [*LEGEND, HIT_LEGEND] if hit_ids else list(LEGEND)
    return annotate(body, [title], legend=legend)


def save_png(img: np.ndarray, path: str | Path) -> Path:
    """``img`` (uint8 RGB) as a PNG at ``path`` (folders made as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(path)
    return path
