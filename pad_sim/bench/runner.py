"""The benchmark runner: agents x modes x scenarios x seeds -> one record per episode.

An episode job is ``(agent, mode, scenario, seed, config)``; the same scenarios and seeds run in
every mode, so the modes compare row by row. Modes:

- ``open``: every scored planning frame of the expert log of (scenario, seed): the agent plans on
  :func:`pad_sim.envs.frames.observe` of the log frame and the plan is scored against what the
  logged vehicles did (:data:`pad_sim.bench.metrics.OPEN_LOOP_METRICS`). One record per log.
- ``closed-nonreactive``: the agent drives; every other vehicle replays the same expert log.
- ``closed-reactive``: the agent drives among highway-env's reactive drivers.

Expert logs are recorded once per (scenario, seed) by the environment's recorder and cached
under ``OUT/logs/``. A log in which the expert itself collided is excluded from open and
closed-nonreactive (an ``excluded`` record says so; the report counts them). Every log also
gives the expert's route progress, the reference of the closed-loop progress ratio.

Episode functions are pure functions of their task (fresh agent and env, seeded), so records are
the same whichever backend runs them (:mod:`pad_sim.bench.backends`).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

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
from pad_sim.episode_log import EpisodeLog, LogError, load

LOGS_DIR = "logs"


# --- tasks (picklable, what a worker receives) ----------------------------------------------
@dataclass(frozen=True)
class LogTask:
    """Record the expert log of one (scenario, seed)."""

    scenario: str
    family: str
    seed: int
    env: dict[str, Any]
    path: str


@dataclass(frozen=True)
class EpisodeTask:
    """One benchmark episode (open: one log)."""

    agent: str
    mode: str
    scenario: str
    family: str
    seed: int
    env: dict[str, Any]
    suite: str
    log_path: str | None = None
    reference_progress_m: float = math.nan
    video_path: str | None = None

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
    """The environment's recorder (pad_sim.envs.record): the privileged expert drives one
    reactive episode."""
    from pad_sim.envs.record import record_episode

    return record_episode(family, seed, **overrides)


def env_config(family: str, overrides: dict[str, Any]):
    """The EnvConfig that :func:`pad_sim.envs.frames.observe` needs for open-loop frames."""
    from pad_sim.envs.config import make_config

    return make_config(family, **overrides)


# --- workers --------------------------------------------------------------------------------
def record_log_task(task: LogTask) -> dict[str, Any]:
    """Record (or reuse) the expert log of a (scenario, seed); returns its LogInfo fields."""
    path = Path(task.path)
    try:
        log = load(path)
    except LogError:
        log = record_expert_log(task.family, task.seed, dict(task.env))
        log.save(path)
    return {"path": str(path), **_log_facts(log)}


def _log_facts(log: EpisodeLog) -> dict[str, Any]:
    return {"collided": bool((np.nan_to_num(log.event("collision")) > 0).any()),
            "progress_m": M.progress_m(log, M.EpisodeExtras())}


def _single_thread() -> None:
    """One torch thread per episode, on every backend: the same numerics everywhere."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


class _AgentMeter:
    """Collects the agent's per-plan latency and stats() over an episode."""

    def __init__(self) -> None:
        self.latencies_s: list[float] = []
        self.stats: dict[str, list[float]] = {}

    def add(self, agent) -> None:
        self.latencies_s.append(float(agent.last_latency_s))
        for k, v in (agent.stats() or {}).items():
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
    from pad_sim.agents import make_agent

    t0 = time.perf_counter()
    agent = make_agent(task.agent)
    _single_thread()
    meter = _AgentMeter()
    if task.mode == "open":
        metrics, config = _open_loop(task, agent, meter)
    else:
        metrics, config = _closed_loop(task, agent, meter)
    stats, timing = meter.split()
    for name in M.TIMING_METRICS:
        metrics.pop(name, None)
    timing["wall_s"] = time.perf_counter() - t0
    return base_record(task, status="ok", metrics=metrics, stats=stats, timing=timing,
                       config=config)


def _open_loop(task: EpisodeTask, agent, meter: _AgentMeter):
    """Score the agent on every scored planning frame of the expert log."""
    log = load(task.log_path)
    cfg = env_config(task.family, dict(task.env))
    return open_loop_metrics(log, cfg, agent, after_plan=meter.add), _config(task, log)


def open_loop_metrics(log: EpisodeLog, cfg, agent, *, every: int = 1,
                      after_plan: Callable[[Any], None] | None = None) -> dict[str, float]:
    """Open-loop metrics of ``agent`` on every ``every``-th scored planning frame of an expert
    ``log`` (observed with the env config ``cfg``): :func:`metrics.open_loop_log_metrics`.
    ``after_plan(agent)`` runs after each plan (the runner's timing and compute meter)."""
    from pad_sim.envs.frames import FrameCache, observe

    geometry = M.MapIndex.build(log)
    cache = FrameCache()  # one per log
    frames = []
    for i, step in enumerate(M.open_loop_steps(log)[::every]):
        obs, info = observe(log, int(step), cfg, cache)
        if agent.privileged and "expert_plan" not in info:
            info = dict(info, expert_plan=info["labels"]["expert_future"])
        if i == 0:
            agent.reset(info)
        plan = agent.act(obs, info)
        if after_plan is not None:
            after_plan(agent)
        frames.append(M.open_loop_frame(log, int(step), plan, geometry))
    return M.open_loop_log_metrics(frames)


def _closed_loop(task: EpisodeTask, agent, meter: _AgentMeter):
    """The agent drives: obs -> agent.act -> env.step until the episode ends."""
    traffic = "reactive" if task.mode == "closed-reactive" else "nonreactive"
    env = make_env(task.family, traffic=traffic,
                   log=task.log_path if traffic == "nonreactive" else None,
                   privileged=agent.privileged,
                   render_mode="rgb_array" if task.video_path else None,
                   overrides=dict(task.env))
    video: list[np.ndarray] = []
    try:
        obs, info = env.reset(seed=task.seed)
        agent.reset(info)
        done = False
        while not done:
            if task.video_path:
                video.append(env.render())
            plan = agent.act(obs, info)
            meter.add(agent)
            if task.video_path:  # the next frame shows what this plan attended to and scored
                grid_cv = agent.last_cost_volume
                if grid_cv is not None and grid_cv.shape[-2:] != obs.shape[-2:]:
                    grid_cv = None  # e.g. privileged-cost plans on its own longer grid
                env.unwrapped.set_overlays(attention=agent.last_attention, cost_volume=grid_cv)
            obs, _reward, terminated, truncated, info = env.step(plan.astype(np.float32))
            done = terminated or truncated
        log = env.unwrapped.episode_log()
    finally:
        env.close()
    if task.video_path and video:
        from pad_sim.bench.report import write_video

        write_video(video, task.video_path)
    extras = M.EpisodeExtras(latencies_s=tuple(meter.latencies_s),
                             reference_progress_m=task.reference_progress_m)
    return M.closed_loop_episode_metrics(log, extras), _config(task, log)


def _config(task: EpisodeTask, log: EpisodeLog) -> dict[str, Any]:
    return {"suite": task.suite, "family": task.family, "env": dict(task.env),
            "sim_dt_s": log.meta.get("sim_dt_s"), "plan_every": log.meta.get("plan_every"),
            "steps": int(log.num_steps)}


def base_record(task: EpisodeTask, *, status: str, metrics: dict | None = None,
                stats: dict | None = None, timing: dict | None = None,
                config: dict | None = None, error: str | None = None) -> dict[str, Any]:
    """A record for ``task`` (schema in :mod:`pad_sim.bench.records`)."""
    from pad_sim.provenance import for_agent

    return {
        "provenance": for_agent(task.agent),
        "key": task.key, "agent": task.agent, "mode": task.mode, "scenario": task.scenario,
        "family": task.family, "seed": int(task.seed), "status": status, "error": error,
        "metrics": metrics or {}, "stats": stats or {}, "timing": timing or {},
        "config": config or {"suite": task.suite, "family": task.family, "env": dict(task.env)},
    }


# --- the run --------------------------------------------------------------------------------
def plan_jobs(agents: list[str], modes: list[str], suite: Suite) -> list[EpisodeTask]:
    """Every (agent, mode, scenario, seed) job, in canonical order."""
    return [
        EpisodeTask(agent=a, mode=m, scenario=s.name, family=s.family, seed=seed,
                    env=dict(s.env), suite=suite.name)
        for a in agents for m in modes for s in suite.scenarios for seed in suite.seeds(s)
    ]


def run_benchmark(
    *, agents: list[str], modes: list[str], suite: Suite, out: Path, backend: str = "inline",
    workers: int = 1, resume: bool = False, retry_failed: bool = False,
    episode_timeout_s: float | None = None, videos: int = 0, ray_address: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print, allow_mixed: bool = False,
) -> list[dict[str, Any]]:
    """Run every job not yet recorded in ``out/records.jsonl``; return all records.
    ``retry_failed`` (with ``resume``): rerun the failed ones too (:func:`set_aside_failed`).
    ``resume`` refuses records of another commit, package versions or weights (or without
    provenance) unless ``allow_mixed`` (:func:`pad_sim.provenance.resume_conflicts`)."""
    from tqdm import tqdm

    out = Path(out)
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

    # 1. expert logs of every (scenario, seed) still needed (all modes use them)
    needed = {(t.scenario, t.seed): t for t in todo}  # scenario names are unique in a suite
    infos: dict[tuple[str, int], LogInfo] = {}
    log_tasks: list[LogTask] = []
    for (scenario, seed), t in sorted(needed.items()):
        path = out / LOGS_DIR / f"{scenario}-{seed}.npz"
        try:
            infos[(scenario, seed)] = LogInfo(path=str(path), **_log_facts(load(path)))
        except LogError:
            log_tasks.append(LogTask(scenario, t.family, seed, dict(t.env), str(path)))
    if log_tasks:
        bar = tqdm(total=len(log_tasks), desc="expert logs", unit="log", disable=not progress)

        def on_log(i: int, result: dict | None, error: str | None) -> None:
            t = log_tasks[i]
            infos[(t.scenario, t.seed)] = (
                LogInfo(**result) if result else LogInfo(path=None, error=error))
            bar.update(1)

        run_tasks(record_log_task, log_tasks, backend=backend, workers=workers,
                  timeout_s=episode_timeout_s, on_result=on_log, ray_address=ray_address)
        bar.close()

    # 2. episodes
    video_keys = _video_keys(todo, videos)
    runnable: list[EpisodeTask] = []
    writer = RecordWriter(records_path)
    writer.keys |= done
    try:
        for t in todo:
            info = infos[(t.scenario, t.seed)]
            if t.mode != "closed-reactive" and info.error:
                writer.write(base_record(t, status="failed",
                                         error=f"expert log recording failed: {info.error}"))
            elif t.mode != "closed-reactive" and info.collided:
                writer.write(base_record(
                    t, status="excluded",
                    error="the expert collided in this log: excluded from open and "
                          "closed-nonreactive"))
            else:
                vid = (str(out / "videos" / (t.key.replace("|", "_") + ".mp4"))
                       if t.key in video_keys else None)
                runnable.append(replace(t, log_path=info.path, video_path=vid,
                                        reference_progress_m=info.progress_m))
        bar = tqdm(total=len(runnable), desc="episodes", unit="ep", disable=not progress)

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


def _check_same_provenance(records_path: Path, agents: list[str]) -> None:
    """Refuse to resume a run whose records another code state wrote (ValueError)."""
    from pad_sim.provenance import resume_conflicts

    conflicts = resume_conflicts(read_records(records_path, repair=True), agents)
    if conflicts:
        raise ValueError(
            f"{records_path} holds records of another code state than this run: "
            + "; ".join(conflicts) + ". Pass --allow-mixed to add this run's records anyway "
            "(the report will say the records are mixed), or choose another --out")


def _video_keys(tasks: list[EpisodeTask], k: int) -> set[str]:
    """The first k closed-loop jobs (reactive first), canonical order."""
    if k <= 0:
        return set()
    closed = [t for t in tasks if t.mode != "open"]
    closed.sort(key=lambda t: (t.mode != "closed-reactive", t.agent, t.scenario, t.seed))
    return {t.key for t in closed[:k]}
