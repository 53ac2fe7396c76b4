"""The benchmark runner: agents x modes x scenarios x seeds -> one record per episode.

An episode job is ``(agent, mode, scenario, seed, config)``; the same scenarios and seeds run in
every mode, so the modes compare row by row. Modes:

- ``open``: every scored planning frame of the expert log of (scenario, seed): the agent plans on
  :func:`pad_sim.envs.frames.observe` of the log frame and the plan is scored against what the
  logged vehicles did (:data:`pad_sim.bench.metrics.OPEN_LOOP_METRICS`). One record per log.
  A masked agent's record also has its mask's coverage over the log's frames
  (:func:`pad_sim.mask_coverage.mask_coverage`: ``mask_corridor``, ``mask_corridor_far``,
  ``mask_actors_now``, ``mask_actors_future``, ``mask_sparsity``).
- ``closed-nonreactive``: the agent drives; every other vehicle replays the same expert log.
- ``closed-reactive``: the agent drives among highway-env's reactive drivers.

Expert logs are recorded once per (scenario config, seed) by the environment's recorder into
a cache shared between runs (:func:`cache_dir`: ``--cache-dir``, else ``$PAD_CACHE``, else
``$XDG_CACHE_HOME/pad-sim`` or ``~/.cache/pad-sim``; file names carry a hash of the resolved
config, the seed, the log schema and the simulation code, so a change to any of them records
afresh), and each run keeps a copy under ``OUT/logs/`` (a log already there is used as is:
resumed runs, hand-made logs). A log in which the expert itself collided is excluded from open
and closed-nonreactive (an ``excluded`` record says so; the report counts them). Every log also
gives the expert's route progress, the reference of the closed-loop progress ratio (all closed
modes, reactive included: without it the ratio would fall back to route completion and the
score would change meaning), and the paths the traffic divergence metrics compare with.

Media (:mod:`pad_sim.bench.media`): every closed-loop episode saves its log to
``OUT/episodes/<stem>.npz`` and its plans (:class:`pad_sim.bench.media.PlanTrace`: each plan's
step, trajectory, attention and cost slice) beside it as ``<stem>.plans.npz``, what the board's
step-through viewer reads (``<stem>`` = :func:`media_stem` of the record key). Every closed-loop
episode that collided or left the road gets a video (drawn from its log at every simulation
step, so it ends on the event's step) and a strip of its last seconds under ``OUT/gallery/``;
``videos`` K adds videos of the first K (scenario, seed) pairs of every agent and closed mode
(the same pairs for every agent, seeds first so K = 3 covers three families).

Episode functions are pure functions of their task (fresh agent and env, seeded), so records are
the same whichever backend runs them (:mod:`pad_sim.bench.backends`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.agents import (
    Agent,
    Plan,
    PlannerSpec,
    agent_label,
    agent_provenance,
    agent_view,
    make_agent,
    resolve_planner,
    spec_from_mapping,
)
from pad_sim.bench import metrics as M
from pad_sim.bench.backends import run_tasks
from pad_sim.bench.records import (
    RECORDS_FILE,
    RecordWriter,
    read_records,
    record_key,
    set_aside_failed,
)
from pad_sim.bench.suite import Suite
from pad_sim.config import cache_dir
from pad_sim.envs.recorder import record_episode
from pad_sim.episode_log import EpisodeLog, LogError, load
from pad_sim.mask_coverage import coverage_regions, mask_coverage
from pad_sim.provenance import resume_conflicts

LOGS_DIR = "logs"
VIDEOS_DIR = "videos"
GALLERY_DIR = "gallery"
EPISODES_DIR = "episodes"
LOG_MODES = frozenset({"open", "closed-nonreactive", "closed-reactive"})
"""Modes that need the expert log of their (scenario, seed): open and closed-nonreactive
replay it; closed-reactive takes the expert's progress (progress ratio) and the paths of the
traffic divergence metrics from it."""


def _code_fingerprint() -> str:
    """Hash of the simulation code an expert log depends on (pad_sim's top-level modules and
    pad_sim/envs)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted([*root.glob("*.py"), *(root / "envs").glob("*.py")]):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def log_cache_name(family: str, seed: int, env: dict[str, Any], *, code: str) -> str:
    """``<family>-<seed>-<hash>.npz``: the hash covers the resolved EnvConfig (preset + the
    suite's overrides), the seed, the log schema version and ``code`` (the code fingerprint)."""
    from pad_sim.episode_log import SCHEMA_VERSION

    key = json.dumps({"config": env_config(family, dict(env)).to_dict(), "seed": int(seed),
                      "schema": SCHEMA_VERSION, "code": code}, sort_keys=True, default=str)
    return f"{family}-{int(seed)}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"


def media_stem(key: str) -> str:
    """File stem of an episode's video, strip and log: the record key with ``|`` -> ``_``."""
    return key.replace("|", "_")


# --- tasks (picklable, what a worker receives) ----------------------------------------------
@dataclass(frozen=True)
class LogTask:
    """Record the expert log of one (scenario, seed)."""

    scenario: str
    family: str
    seed: int
    env: dict[str, Any]
    path: str
    cache_path: str | None = None
    """Where the log goes in the shared cache (then copied to ``path``); None: ``path`` only."""


@dataclass(frozen=True)
class EpisodeTask:
    """One benchmark episode (open: one log)."""

    agent: str
    """The agent's name in records (:func:`pad_sim.agents.agent_label`)."""
    mode: str
    scenario: str
    family: str
    seed: int
    env: dict[str, Any]
    suite: str
    planner: dict[str, Any] | None = None
    """The learned planner's spec (:meth:`pad_sim.agents.PlannerSpec.to_dict`; None: a
    reference or privileged agent): what a worker builds, on any machine."""
    log_path: str | None = None
    reference_progress_m: float = math.nan
    video_path: str | None = None
    """Where the episode's video goes (closed loop; None: no video)."""
    video_failures_only: bool = False
    """Write the video only if the episode collided or left the road (frames are drawn from
    the log afterwards, so an episode without a failure costs nothing)."""
    media_dir: str | None = None
    """The run's folder: a closed-loop episode writes its log and plans to ``episodes/``
    there, and one that collided or left the road its strip to ``gallery/`` (None: neither)."""

    @property
    def key(self) -> str:
        return record_key(self.agent, self.mode, self.scenario, self.seed)


@dataclass(frozen=True)
class LogInfo:
    """What the runner needs to know about a recorded expert log."""

    path: str | None
    collided: bool = False
    progress_m: float = math.nan
    error: str | None = None


# --- environment adapters (the only places that touch PAD-v0 / the recorder) ---------------
def make_env(family: str, *, traffic: str, log: str | EpisodeLog | None, privileged: bool,
             render_mode: str | None, overrides: dict[str, Any]):
    """gym.make("PAD-v0", ...) as in the PAD-v0 contract."""
    import gymnasium

    import pad_sim  # noqa: F401  (registers PAD-v0 in this process)

    kwargs: dict[str, Any] = dict(overrides)
    if log is not None:
        # the road and traffic settings come from the replayed log (recorded with the same
        # overrides); PAD-v0 refuses them as overrides in non-reactive mode
        from pad_sim.envs.pad_env import ROAD_BUILDING_KEYS

        kwargs = {k: v for k, v in kwargs.items() if k not in ROAD_BUILDING_KEYS}
        kwargs["log"] = log
    return gymnasium.make("PAD-v0", scenario=family, traffic=traffic, privileged=privileged,
                          render_mode=render_mode, **kwargs)


def record_expert_log(family: str, seed: int, overrides: dict[str, Any]) -> EpisodeLog:
    """The environment's recorder (:func:`pad_sim.envs.recorder.record_episode`): the
    privileged expert drives one reactive episode."""

    return record_episode(family, seed, **overrides)


def env_config(family: str, overrides: dict[str, Any]):
    """The EnvConfig that :func:`pad_sim.envs.frames.observe` needs for open-loop frames."""
    from pad_sim.envs.config import make_config

    return make_config(family, **overrides)


# --- workers --------------------------------------------------------------------------------
def record_log_task(task: LogTask) -> dict[str, Any]:
    """Record (or reuse) the expert log of a (scenario, seed) into the cache and the run's
    ``logs/``; returns its LogInfo fields."""
    path = Path(task.path)
    cached = Path(task.cache_path) if task.cache_path else None
    try:
        log = load(cached if cached is not None else path)
    except LogError:
        log = record_expert_log(task.family, task.seed, dict(task.env))
        if cached is not None:  # unique temp name: concurrent runs may share the cache
            tmp = log.save(cached.with_name(f".{cached.stem}.{os.getpid()}.npz"))
            os.replace(tmp, cached)
    if cached is not None:
        _copy_log(cached, path)
    else:
        log.save(path)
    return {"path": str(path), **_log_facts(log)}


def _copy_log(src: Path, dst: Path) -> None:
    """Put the cached log ``src`` at ``dst`` (hard link where possible, else a copy)."""
    import shutil

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _log_facts(log: EpisodeLog) -> dict[str, Any]:
    return {"collided": bool((np.nan_to_num(log.event("collision")) > 0).any()),
            "progress_m": M.progress_m(log, M.EpisodeExtras())}


def _single_thread() -> None:
    """One torch thread per episode, on every backend: the same numerics everywhere."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


class _AgentMeter:
    """Collects each plan's latency and stats (:class:`~pad_sim.agents.Plan`) over an episode."""

    def __init__(self) -> None:
        self.latencies_s: list[float] = []
        self.stats: dict[str, list[float]] = {}

    def add(self, plan: Plan) -> None:
        self.latencies_s.append(float(plan.latency_s))
        for k, v in plan.stats.items():
            if isinstance(v, int | float | np.floating | np.integer):
                self.stats.setdefault(k, []).append(float(v))

    def split(self) -> tuple[dict[str, float], dict[str, float]]:
        """(reproducible stats, timings) as episode means."""
        means = {k: float(np.mean(v)) for k, v in sorted(self.stats.items())}
        timing = {k: v for k, v in means.items() if k.endswith("_ms") or "latency" in k}
        stats = {k: v for k, v in means.items() if k not in timing}
        lat = np.asarray(self.latencies_s)
        timing["planning_latency_ms"] = float(lat.mean() * 1e3) if len(lat) else math.nan
        timing["planning_latency_ms_max"] = float(lat.max() * 1e3) if len(lat) else math.nan
        timing["plans"] = float(len(lat))
        return stats, timing


def episode_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one episode job and return its record (exceptions propagate: the backend turns
    them into failure records)."""
    t0 = time.perf_counter()
    agent = task_agent(task)
    _single_thread()
    meter = _AgentMeter()
    if task.mode == "open":
        (metrics, config), events = _open_loop(task, agent, meter), None
    else:
        metrics, config, events = _closed_loop(task, agent, meter)
    stats, timing = meter.split()
    for name in M.TIMING_METRICS:
        metrics.pop(name, None)
    timing["wall_s"] = time.perf_counter() - t0
    record = base_record(task, status="ok", metrics=metrics, stats=stats, timing=timing,
                         config=config)
    if events is not None:
        record["timeline"] = events  # speed and event intervals: the board's timeline
    return record


def _open_loop(task: EpisodeTask, agent, meter: _AgentMeter):
    """Score the agent on every scored planning frame of the expert log."""
    log = load(task.log_path)
    cfg = env_config(task.family, dict(task.env))
    return open_loop_metrics(log, cfg, agent, after_plan=meter.add), _config(task, log)


def open_loop_metrics(log: EpisodeLog, cfg, agent, *, every: int = 1,
                      after_plan: Callable[[Any], None] | None = None) -> dict[str, float]:
    """Open-loop metrics of ``agent`` on every ``every``-th scored planning frame of an expert
    ``log`` (observed with the env config ``cfg``): :func:`metrics.open_loop_log_metrics`.
    ``after_plan(plan)`` runs after each :class:`~pad_sim.agents.Plan` (the runner's timing and
    compute meter)."""
    from pad_sim.envs.frames import FrameCache, observe

    geometry = M.MapIndex.build(log)
    cache = FrameCache()  # one per log
    frames, masks, regions = [], [], []
    for i, step in enumerate(M.open_loop_steps(log)[::every]):
        obs, info = observe(log, int(step), cfg, cache)
        if agent.privileged and "expert_plan" not in info:
            info = dict(info, expert_plan=info["labels"]["expert_future"])
        if i == 0:
            agent.reset(agent_view(info, agent))
        plan = agent.act(obs, info)
        if after_plan is not None:
            after_plan(plan)
        frames.append(M.open_loop_frame(log, int(step), plan.trajectory, geometry))
        if plan.attention is not None:  # what the mask kept of the expert's path and the cars
            masks.append(plan.attention)
            regions.append(coverage_regions(info["labels"], info["grid"],
                                            tuple(np.shape(plan.attention))))
    out = M.open_loop_log_metrics(frames)
    if masks:
        out.update(mask_coverage(masks, regions))
    return out


def _closed_loop(task: EpisodeTask, agent, meter: _AgentMeter):
    """The agent drives: obs -> agent.act -> env.step until the episode ends."""
    from pad_sim.bench.media import PlanTrace, timeline

    traffic = "reactive" if task.mode == "closed-reactive" else "nonreactive"
    env = make_env(task.family, traffic=traffic,
                   log=task.log_path if traffic == "nonreactive" else None,
                   privileged=agent.privileged, render_mode=None, overrides=dict(task.env))
    trace = PlanTrace()  # what each plan was: the video's and the viewer's input
    try:
        obs, info = env.reset(seed=task.seed)
        agent.reset(agent_view(info, agent))
        done = False
        while not done:
            plan = agent.act(obs, info)
            meter.add(plan)
            trace.add(int(info["sim_step"]), plan)
            obs, _reward, terminated, truncated, info = env.step(
                plan.trajectory.astype(np.float32))
            done = terminated or truncated
        log = env.unwrapped.episode_log()
        cfg = env.unwrapped.cfg
    finally:
        env.close()
    reference = None
    if task.log_path:
        try:
            reference = load(task.log_path)
        except LogError:
            reference = None
    extras = M.EpisodeExtras(latencies_s=tuple(meter.latencies_s),
                             reference_progress_m=task.reference_progress_m,
                             reference_log=reference)
    metrics = M.closed_loop_episode_metrics(log, extras)
    _episode_media(task, log, cfg, metrics, trace)
    return metrics, _config(task, log), timeline(log)


def _episode_media(task: EpisodeTask, log: EpisodeLog, cfg, metrics: dict[str, float],
                   trace) -> None:
    """Write the episode's log and plans (``episodes/``), its video if asked or if it collided
    or left the road, and then its strip (:mod:`pad_sim.bench.media`). A video ffmpeg cannot
    write is a warning, not a failed episode."""
    from pad_sim.bench import media

    bad = media.failed(metrics)
    out, stem = (Path(task.media_dir), media_stem(task.key)) if task.media_dir else (None, "")
    if out is not None:
        log.save(out / EPISODES_DIR / f"{stem}.npz")
        trace.save(out / EPISODES_DIR / f"{stem}{media.PLANS_SUFFIX}")
    if task.video_path and (bad or not task.video_failures_only):
        try:
            media.write_episode_video(log, cfg, trace, task.video_path, agent=task.agent,
                                      mode=task.mode, family=task.family, seed=task.seed)
        except RuntimeError as e:
            warnings.warn(f"{task.key}: no video ({e})", stacklevel=2)
    if bad and out is not None:
        ev = ", ".join(media.events_so_far(log, log.num_steps - 1)) or "none"
        title = f"{task.agent} | {task.mode} | {task.family} seed {task.seed}: {ev}"
        strip = media.failure_strip(log, cfg, title=title)
        media.save_png(strip, out / GALLERY_DIR / f"{stem}.png")


def _config(task: EpisodeTask, log: EpisodeLog) -> dict[str, Any]:
    return {"suite": task.suite, "family": task.family, "env": dict(task.env),
            "sim_dt_s": log.meta.get("sim_dt_s"), "plan_every": log.meta.get("plan_every"),
            "steps": int(log.num_steps)}


def base_record(task: EpisodeTask, *, status: str, metrics: dict | None = None,
                stats: dict | None = None, timing: dict | None = None,
                config: dict | None = None, error: str | None = None) -> dict[str, Any]:
    """A record for ``task`` (schema in :mod:`pad_sim.bench.records`)."""
    return {
        "provenance": agent_provenance(_agent_of(task)),
        "key": task.key, "agent": task.agent, "planner": task.planner, "mode": task.mode,
        "scenario": task.scenario,
        "family": task.family, "seed": int(task.seed), "status": status, "error": error,
        "metrics": metrics or {}, "stats": stats or {}, "timing": timing or {},
        "config": config or {"suite": task.suite, "family": task.family, "env": dict(task.env)},
    }


# --- the run --------------------------------------------------------------------------------
def plan_jobs(agents: list[str | PlannerSpec], modes: list[str], suite: Suite
              ) -> list[EpisodeTask]:
    """Every (agent, mode, scenario, seed) job, in canonical order; an agent is a name, a
    named planner spec, a spec file or a :class:`~pad_sim.agents.PlannerSpec`
    (:func:`pad_sim.agents.make_agent`)."""
    named = [_planner_of(a) for a in agents]
    return [
        EpisodeTask(agent=label, mode=m, scenario=s.name, family=s.family, seed=seed,
                    env=dict(s.env), suite=suite.name, planner=planner)
        for label, planner in named for m in modes for s in suite.scenarios
        for seed in suite.seeds(s)
    ]


def _planner_of(agent: str | PlannerSpec) -> tuple[str, dict[str, Any] | None]:
    """(record name, spec dict or None) of an agent as the user named it."""
    _, spec = resolve_planner(agent)
    return agent_label(agent), None if spec is None else spec.to_dict()


def _agent_of(task: EpisodeTask) -> str | PlannerSpec:
    """What :func:`pad_sim.agents.make_agent` builds the task's agent from."""
    return spec_from_mapping(task.planner) if task.planner is not None else task.agent


def task_agent(task: EpisodeTask) -> Agent:
    """The agent of an episode job, built in the worker."""
    return make_agent(_agent_of(task))


def run_benchmark(
    *, agents: list[str | PlannerSpec], modes: list[str], suite: Suite, out: Path,
    backend: str = "inline",
    workers: int = 1, resume: bool = False, retry_failed: bool = False,
    episode_timeout_s: float | None = None, videos: int | str = 0,
    ray_address: str | None = None, progress: bool = True,
    log: Callable[[str], None] = print, allow_mixed: bool = False,
    cache: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Run every job not yet recorded in ``out/records.jsonl``; return all records.
    ``retry_failed`` (with ``resume``): rerun the failed ones too (:func:`set_aside_failed`).
    ``resume`` refuses records of another commit, package versions or weights (or without
    provenance) unless ``allow_mixed`` (:func:`pad_sim.provenance.resume_conflicts`).
    ``videos``: K more videos per agent and closed mode besides the failures' (an int, its
    digits, or ``"failures"`` = 0: :func:`parse_videos`; see the module docstring);
    ``cache``: the expert-log cache folder (default :func:`cache_dir`)."""
    out = Path(out)
    video_k = parse_videos(videos)
    records_path = out / RECORDS_FILE
    if retry_failed and not resume:
        raise ValueError("--retry-failed needs --resume")
    if resume and not allow_mixed:
        _check_same_provenance(records_path, agents)
    retried = set_aside_failed(records_path) if retry_failed else []
    existing = read_records(records_path, repair=True) if resume else []
    if not resume and records_path.exists() and records_path.stat().st_size > 0:
        raise ValueError(f"{records_path} already has records: pass --resume to continue that "
                         "run, or choose another --out")
    done = {r["key"] for r in existing}
    jobs = plan_jobs(agents, modes, suite)
    todo = [t for t in jobs if t.key not in done]
    if resume:
        log(f"resume: {len(done)} records found, {len(todo)} of {len(jobs)} jobs to run"
            + (f" ({len(retried)} failed records set aside to rerun)" if retry_failed else ""))

    # 1. expert logs of every (scenario, seed) still needed by a mode (LOG_MODES), from the
    # run's logs/, else the shared cache, else recorded into the cache
    needed = {(t.scenario, t.seed): t for t in todo if t.mode in LOG_MODES}
    infos: dict[tuple[str, int], LogInfo] = {}
    log_tasks: list[LogTask] = []
    cache_logs = cache_dir(cache) / "expert-logs"
    code = _code_fingerprint() if needed else ""
    reused = 0
    for (scenario, seed), t in sorted(needed.items()):
        path = out / LOGS_DIR / f"{scenario}-{seed}.npz"
        try:
            infos[(scenario, seed)] = LogInfo(path=str(path), **_log_facts(load(path)))
            continue
        except LogError:
            pass
        cached = cache_logs / log_cache_name(t.family, seed, t.env, code=code)
        task = LogTask(scenario, t.family, seed, dict(t.env), str(path), str(cached))
        if cached.exists():
            try:
                infos[(scenario, seed)] = LogInfo(**record_log_task(task))
                reused += 1
                continue
            except LogError:
                pass  # a damaged cache entry: record it again
        log_tasks.append(task)
    if needed and progress:
        log(f"expert logs: {len(needed)} needed (open loop and non-reactive traffic replay "
            "them; every closed mode takes the expert's progress from them): "
            f"{len(needed) - len(log_tasks) - reused} in {out / LOGS_DIR}, {reused} from the "
            f"cache {cache_logs}, {len(log_tasks)} to record (once: then cached)")
    if log_tasks:
        bar = _progress(len(log_tasks), "recording expert logs (the expert drives each "
                        "scenario and seed once)", "log", progress)

        def on_log(i: int, result: dict | None, error: str | None) -> None:
            t = log_tasks[i]
            infos[(t.scenario, t.seed)] = (
                LogInfo(**result) if result else LogInfo(path=None, error=error))
            bar.update(1)

        run_tasks(record_log_task, log_tasks, backend=backend, workers=workers,
                  timeout_s=episode_timeout_s, on_result=on_log, ray_address=ray_address)
        bar.close()

    # 2. episodes
    video_keys = _video_keys(todo, video_k)
    runnable: list[EpisodeTask] = []
    writer = RecordWriter(records_path)
    writer.keys |= done
    try:
        for t in todo:
            info = infos.get((t.scenario, t.seed), LogInfo(path=None))
            if t.mode != "closed-reactive" and info.error:
                writer.write(base_record(t, status="failed",
                                         error=f"expert log recording failed: {info.error}"))
            elif t.mode != "closed-reactive" and info.collided:
                writer.write(base_record(
                    t, status="excluded",
                    error="the expert collided in this log: excluded from open and "
                          "closed-nonreactive"))
            else:
                vid = (str(out / VIDEOS_DIR / (media_stem(t.key) + ".mp4"))
                       if t.mode != "open" else None)  # failures always, the K others too
                runnable.append(replace(t, log_path=info.path, video_path=vid,
                                        video_failures_only=t.key not in video_keys,
                                        reference_progress_m=info.progress_m,
                                        media_dir=str(out)))
        bar = _progress(len(runnable), "episodes", "ep", progress)

        def on_episode(i: int, result: dict | None, error: str | None) -> None:
            t = runnable[i]
            writer.write(result if result is not None else base_record(t, status="failed",
                                                                       error=error))
            bar.update(1)

        run_tasks(episode_task, runnable, backend=backend, workers=workers,
                  timeout_s=episode_timeout_s, on_result=on_episode, ray_address=ray_address)
        bar.close()
    finally:
        writer.close()
    return read_records(records_path)


def _check_same_provenance(records_path: Path, agents: list[str | PlannerSpec]) -> None:
    """Refuse to resume a run whose records another code state wrote (ValueError)."""
    mine = {agent_label(a): agent_provenance(a) for a in agents}
    conflicts = resume_conflicts(read_records(records_path, repair=True), mine)
    if conflicts:
        raise ValueError(
            f"{records_path} holds records of another code state than this run: "
            + "; ".join(conflicts) + ". Pass --allow-mixed to add this run's records anyway "
            "(the report will say the records are mixed), or choose another --out")


def parse_videos(videos: int | str) -> int:
    """``--videos`` -> K, the videos per agent and closed mode on top of the failures' (every
    closed-loop episode that collided or left the road has a video whatever K is): ``3`` or
    ``"3"`` -> 3; ``0`` and ``"failures"`` -> 0 (failures only). Anything else is a
    ValueError that says what is accepted."""
    if isinstance(videos, str) and videos.strip().lower() == "failures":
        return 0
    try:
        k = int(videos)
    except (TypeError, ValueError):
        raise ValueError(f"--videos must be a number of episodes (K more videos besides the "
                         f"failures') or 'failures' (the failures only), got {videos!r}"
                         ) from None
    if k < 0:
        raise ValueError(f"--videos must be >= 0, got {k}")
    return k


def _video_keys(tasks: list[EpisodeTask], k: int) -> set[str]:
    """For every (agent, closed mode): its first ``k`` (scenario, seed) pairs, seeds first
    (seed 0 of every scenario, then seed 1, ...), so every agent gets the same pairs."""
    if k <= 0:
        return set()
    groups: dict[tuple[str, str], list[EpisodeTask]] = {}
    for t in tasks:
        if t.mode != "open":
            groups.setdefault((t.agent, t.mode), []).append(t)
    order = {s: i for i, s in enumerate(dict.fromkeys(t.scenario for t in tasks))}
    keys: set[str] = set()
    for group in groups.values():
        group.sort(key=lambda t: (t.seed, order[t.scenario]))
        keys |= {t.key for t in group[:k]}
    return keys


class _Lines:
    """Progress without a terminal: a line at every 10% and at the end (no bar redraws)."""

    def __init__(self, total: int, desc: str, unit: str) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, 0
        self.t0 = time.perf_counter()
        self._next = 0.1

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.n >= self.total or self.n / max(self.total, 1) >= self._next:
            self._next = self.n / max(self.total, 1) + 0.1
            print(f"{self.desc}: {self.n}/{self.total} {self.unit} "
                  f"({time.perf_counter() - self.t0:.0f} s)", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


class _Silent:
    def update(self, k: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, unit: str, enabled: bool):
    """A tqdm bar on a terminal, plain lines otherwise (a bar redrawn into a file or pipe
    repeats its last line), nothing if not ``enabled``."""
    if not enabled:
        return _Silent()
    if sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit)
    return _Lines(total, desc, unit)
