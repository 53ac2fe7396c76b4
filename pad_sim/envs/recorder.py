"""Record expert logs: parallel, resumable, with per-seed traffic variation and perturbed starts.

The library behind ``python -m pad_sim.envs.record`` (:mod:`pad_sim.envs.record`, the command
line, whose docstring spells out every option): :func:`record` records seeds of a scenario
into a folder, :func:`record_episode` drives one expert episode.

:func:`record` writes ``<out>/<scenario>_<seed:05d>.npz`` per seed (:meth:`EpisodeLog.save`;
the expert drives with ``privileged=True`` among reactive traffic), a
``<scenario>_<seed:05d>.left_out.json`` marker instead where the expert collided, and the
summary ``<out>/record_<scenario>.json``. Each episode is a pure function of scenario, seed
and settings (:class:`SeedTask`), so the files do not depend on ``workers``
(:func:`pad_sim.parallel.run_tasks`). A seed whose log or marker exists, loads and matches the
settings is skipped; files are written under a temporary name and renamed. Per-seed settings:
fixed overrides (:func:`parse_set`), draws from the seed (:class:`Vary`) and perturbed starts
(:func:`perturbed`, :data:`PERTURBATION`), joined by :class:`Plan`.
"""

from __future__ import annotations

import json
import os
import sys
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pad_sim.config import merge
from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS
from pad_sim.envs.config import SCENARIOS, config_from_dict, make_config
from pad_sim.envs.pad_env import PadEnv
from pad_sim.episode_log import EpisodeLog, LogError, load
from pad_sim.parallel import run_tasks

PERTURBATION: dict[str, float] = {"lateral_m": 1.2, "heading_rad": 0.15,
                                  "speed_scale_min": 0.5, "speed_scale_max": 1.3}
"""EnvConfig ``ego_perturbation`` of the seeds that ``--perturb-share`` picks (up to 1.2 m off the
lane centre, up to 0.15 rad off the lane's heading, 0.5-1.3 times the start speed)."""
VARY_STREAM = 0x7A41
"""Second entropy word of a ``--vary`` draw: ``default_rng([seed, VARY_STREAM, crc32(family),
crc32(key)])`` (a stream per family and key)."""
SHARE_STREAM = 0x5A4E
"""Second entropy word of the ``--perturb-share`` pick: ``default_rng([seed, SHARE_STREAM,
crc32(family)])``."""


def parse_seeds(text: str) -> list[int]:
    """``"0:20"`` -> 0..19, ``"3"`` -> [3], ``"1,5,7"`` -> [1, 5, 7]."""
    try:
        if ":" in text:
            a, b = text.split(":")
            seeds = list(range(int(a), int(b)))
        else:
            seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--seeds must look like 0:20 or 1,5,7, got {text!r}") from None
    if not seeds:
        raise ValueError(f"--seeds {text!r} selects no seed")
    return seeds


def _json_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _nested(key: str, value: Any) -> dict[str, Any]:
    """``"a.b", v`` -> ``{"a": {"b": v}}``."""
    parts = key.split(".")
    if not all(parts):
        raise ValueError(f"bad config key {key!r}")
    out: dict[str, Any] = {parts[-1]: value}
    for p in reversed(parts[:-1]):
        out = {p: out}
    return out


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``["duration_s=20", "drivers.idm=0.5"]`` -> ``{"duration_s": 20, "drivers": {"idm": 0.5}}``
    (JSON values; a value that is not JSON is a string)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
        out = merge(out, _nested(key, _json_value(value)))
    return out


@dataclass(frozen=True)
class Vary:
    """A per-seed override: ``key`` (dotted) drawn uniformly in ``[low, high]`` (integers, both
    ends included, if ``integer``) or picked from ``choices``."""

    key: str
    low: float | None = None
    high: float | None = None
    integer: bool = False
    choices: tuple[Any, ...] = ()

    @classmethod
    def parse(cls, text: str) -> Vary:
        """``"density=0.7:1.6"``, ``"vehicles_count=10:40"`` or ``"lanes_count=3,4,5"``."""
        key, sep, spec = text.partition("=")
        bad = f"--vary must look like KEY=LO:HI or KEY=A,B,C, got {text!r}"
        if not sep or not key or not spec:
            raise ValueError(bad)
        if ":" in spec:
            lo, _, hi = spec.partition(":")
            try:
                low, high = json.loads(lo), json.loads(hi)
            except json.JSONDecodeError:
                raise ValueError(f"{bad}: bounds must be numbers") from None
            numbers = all(isinstance(v, int | float) and not isinstance(v, bool)
                          for v in (low, high))
            if not numbers or not low <= high:
                raise ValueError(f"{bad}: bounds must be numbers with LO <= HI")
            return cls(key, low, high, isinstance(low, int) and isinstance(high, int))
        choices = tuple(_json_value(c) for c in spec.split(","))
        if any(c == "" for c in choices):
            raise ValueError(f"{bad}: an empty choice")
        return cls(key, choices=choices)

    def draw(self, seed: int, scenario: str) -> Any:
        rng = np.random.default_rng([int(seed), VARY_STREAM, zlib.crc32(scenario.encode()),
                                     zlib.crc32(self.key.encode())])
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))]
        if self.integer:
            return int(rng.integers(self.low, self.high + 1))
        return float(rng.uniform(self.low, self.high))

    def extremes(self) -> tuple[Any, ...]:
        """Values that every draw lies between (or among): validated before recording."""
        return self.choices or (self.low, self.high)


def perturbed(seed: int, share: float, scenario: str) -> bool:
    """Whether ``--perturb-share share`` perturbs ``seed`` of ``scenario`` (a draw of its own)."""
    if share <= 0:
        return False
    rng = np.random.default_rng([int(seed), SHARE_STREAM, zlib.crc32(scenario.encode())])
    return bool(rng.random() < share)


@dataclass(frozen=True)
class Plan:
    """What a recording command asks for, seed by seed (see the module docstring)."""

    scenario: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """EnvConfig overrides of every seed (``--set``)."""
    vary: tuple[Vary, ...] = ()
    perturb_share: float = 0.0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; scenarios are {SCENARIOS}")
        if not (isinstance(self.perturb_share, int | float) and 0 <= self.perturb_share <= 1):
            raise ValueError(f"--perturb-share must be in [0, 1], got {self.perturb_share!r}")
        keys = [v.key for v in self.vary]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"--vary names {dup} more than once")
        for v in self.vary:  # every draw lies within these: a bad range fails now, by name
            for value in v.extremes():
                try:
                    self._config(merge(dict(self.overrides), _nested(v.key, value)), True)
                except ValueError as e:
                    raise ValueError(f"--vary {v.key}: {value!r} is not a valid value: {e}") \
                        from None
        self._config(dict(self.overrides), False)
        self._config(dict(self.overrides), True)

    def _config(self, overrides: dict[str, Any], perturb: bool) -> dict[str, Any]:
        if perturb and self.perturb_share > 0:
            given = overrides.get("ego_perturbation") or {}
            if not isinstance(given, Mapping):
                raise ValueError(f"EnvConfig.ego_perturbation must be a table, got {given!r}")
            overrides = dict(overrides, ego_perturbation=merge(PERTURBATION, dict(given)))
        elif self.perturb_share > 0:
            overrides = {k: v for k, v in overrides.items() if k != "ego_perturbation"}
        make_config(self.scenario, privileged=True, **overrides)  # names a bad key or value
        return overrides

    def seed_overrides(self, seed: int) -> dict[str, Any]:
        """The EnvConfig overrides of ``seed``."""
        out: dict[str, Any] = dict(self.overrides)
        for v in self.vary:
            out = merge(out, _nested(v.key, v.draw(seed, self.scenario)))
        return self._config(out, perturbed(seed, self.perturb_share, self.scenario))


def record_episode(scenario: str, seed: int, **overrides: Any) -> EpisodeLog:
    """One expert episode (reactive traffic), as a log."""
    env = PadEnv(scenario=scenario, privileged=True, **overrides)
    _, info = env.reset(seed=seed)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(info["expert_plan"].astype(np.float32))
        done = terminated or truncated
    return env.episode_log()


def frame_count(log: EpisodeLog) -> int:
    """Training frames of ``log``: its planning steps whose 3 s expert future is logged (as
    :func:`pad_sim.train.dataset.frame_steps` counts them)."""
    every = int(log.meta.get("plan_every", 5))
    h = int(round(PLAN_STEPS * PLAN_DT_S / log.sim_dt_s))
    steps = np.arange(0, log.num_steps - h, every)
    return int((log.valid[steps, 0] & log.valid[steps + h, 0]).sum())


def log_path(out: str | Path, scenario: str, seed: int) -> Path:
    return Path(out) / f"{scenario}_{seed:05d}.npz"


def marker_path(out: str | Path, scenario: str, seed: int) -> Path:
    return Path(out) / f"{scenario}_{seed:05d}.left_out.json"


@dataclass(frozen=True)
class SeedTask:
    """One seed to record (picklable: what a worker process receives)."""

    scenario: str
    seed: int
    overrides: dict[str, Any]
    out: str


def expected_config(task: SeedTask) -> dict[str, Any]:
    """The EnvConfig (as logged in ``meta["config"]``) that ``task`` records with."""
    cfg = make_config(task.scenario, privileged=True, **task.overrides)
    return json.loads(json.dumps(cfg.to_dict()))


def _config_clash(logged: Mapping[str, Any], expected: Mapping[str, Any]) -> str | None:
    """``None`` if a logged config is the expected one, else the first differing key."""
    try:
        have = json.loads(json.dumps(config_from_dict(logged).to_dict()))
    except ValueError as e:
        return f"unreadable config ({e})"
    for key in expected:
        if have.get(key) != expected[key]:
            return f"{key}: {have.get(key)!r} in the file, {expected[key]!r} in this command"
    return None


def _outcome(log: EpisodeLog) -> dict[str, Any]:
    summary = log.meta["summary"]
    return {"collision": bool(summary["collision"]), "off_road": bool(summary["off_road"]),
            "lane_violation": bool(np.nan_to_num(log.event("lane_violation")).any()),
            "route_complete": bool(summary["route_complete"]), "steps": int(summary["steps"]),
            "frames": frame_count(log), "perturbed": "perturbation" in log.meta}


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _existing(task: SeedTask) -> dict[str, Any] | None:
    """The outcome of ``task``'s log or left-out marker if one exists, loads and matches the
    task's settings; ``None`` if there is none or it is corrupt (it is recorded again)."""
    path, marker = (log_path(task.out, task.scenario, task.seed),
                    marker_path(task.out, task.scenario, task.seed))
    expected = expected_config(task)
    if path.exists():
        try:
            log = load(path)
        except LogError:
            return None
        if _config_clash(log.meta.get("config") or {}, expected) is None:
            return dict(_outcome(log), written=True)
    if marker.exists():
        try:
            data = json.loads(marker.read_text())
            if _config_clash(data["config"], expected) is None:
                return dict(data["outcome"], written=False)
        except (ValueError, KeyError, TypeError):
            return None
    return None


def record_seed(task: SeedTask) -> dict[str, Any]:
    """Record one seed unless its file already exists and loads; return its outcome (what the
    summary counts) with ``status`` ``recorded`` or ``skipped``."""
    t0 = time.perf_counter()
    have = _existing(task)
    if have is not None:
        return dict(have, seed=task.seed, status="skipped", wall_s=0.0)
    log = record_episode(task.scenario, task.seed, **task.overrides)
    outcome = _outcome(log)
    path, marker = (log_path(task.out, task.scenario, task.seed),
                    marker_path(task.out, task.scenario, task.seed))
    if outcome["collision"]:
        _write_json(marker, {"seed": task.seed, "scenario": task.scenario,
                             "config": log.meta["config"], "outcome": outcome,
                             "perturbation": log.meta.get("perturbation"),
                             "why": "the expert collided: left out of the dataset"})
        path.unlink(missing_ok=True)
    else:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.part")  # not *.npz: never globbed
        log.save(tmp)
        os.replace(tmp, path)
        marker.unlink(missing_ok=True)
    return dict(outcome, written=not outcome["collision"], seed=task.seed, status="recorded",
                wall_s=round(time.perf_counter() - t0, 3))


def _clashing_file(tasks: Sequence[SeedTask]) -> str | None:
    """The first existing log or marker recorded with other settings than its task (meta only:
    cheap), as a message; ``None`` if there is none."""
    for t in tasks:
        for path in (log_path(t.out, t.scenario, t.seed), marker_path(t.out, t.scenario, t.seed)):
            if not path.exists():
                continue
            try:
                if path.suffix == ".npz":
                    with np.load(path, allow_pickle=False) as z:
                        config = json.loads(z["meta"].tobytes().decode()).get("config")
                else:
                    config = json.loads(path.read_text())["config"]
            except Exception:  # noqa: BLE001 - corrupt: the worker records it again
                continue
            clash = _config_clash(config or {}, expected_config(t))
            if clash is not None:
                return f"{path} was recorded with other settings ({clash})"
    return None


class _Progress:
    """A tqdm bar on a terminal, else a plain line every ~5% of the seeds (and at the end)."""

    def __init__(self, total: int, desc: str, enabled: bool) -> None:
        self.total, self.desc, self.enabled = total, desc, enabled
        self.counts = {"recorded": 0, "skipped (already there)": 0,
                       "left out (expert collided)": 0, "failed": 0}
        self.done = 0
        self.t0 = time.perf_counter()
        self.bar = None
        self._every = max(1, total // 20)
        if enabled and sys.stderr.isatty():
            self.bar = tqdm(total=total, desc=desc, unit="seed")

    def update(self, result: dict[str, Any] | None) -> None:
        self.done += 1
        if result is None:
            self.counts["failed"] += 1
        else:
            self.counts["recorded" if result["status"] == "recorded"
                        else "skipped (already there)"] += 1
            self.counts["left out (expert collided)"] += not result["written"]
        if not self.enabled:
            return
        text = ", ".join(f"{v} {k}" for k, v in self.counts.items())
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(1)
        elif self.done % self._every == 0 or self.done == self.total:
            elapsed = time.perf_counter() - self.t0
            print(f"{self.desc}: {self.done}/{self.total} seeds ({text}), {elapsed:.0f} s",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def record(scenario: str, seeds: list[int], out: str | Path, *, workers: int = 1,
           vary: Sequence[Vary | str] = (), perturb_share: float = 0.0, progress: bool = False,
           **overrides: Any) -> dict[str, Any]:
    """Record ``seeds`` (resuming: existing logs are kept); write non-colliding logs and the
    summary ``<out>/record_<scenario>.json``; return the summary. Raises ``RuntimeError`` after
    the other seeds are done if some seed failed."""
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    plan = Plan(scenario, overrides, tuple(Vary.parse(v) if isinstance(v, str) else v
                                           for v in vary), perturb_share)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [SeedTask(scenario, int(s), plan.seed_overrides(int(s)), str(out)) for s in seeds]
    clash = _clashing_file(tasks)
    if clash is not None:
        raise ValueError(f"{clash}; record into another --out folder (or delete the old logs)")
    stems = {f"{scenario}_{t.seed:05d}" for t in tasks}
    for stale in out.glob(f".{scenario}_*.part*"):  # what a killed run left, e.g.
        if stale.name[1:].split(".")[0] in stems:  # .highway_01041.npz.<pid>.part(.tmp)
            stale.unlink(missing_ok=True)
    results: dict[int, dict[str, Any]] = {}
    failed: dict[int, str] = {}
    bar = _Progress(len(tasks), scenario, progress)
    if progress:
        print(f"{scenario}: {len(tasks)} seeds, {workers} worker(s), into {out}",
              file=sys.stderr, flush=True)

    def on_result(i: int, result: dict[str, Any] | None, error: str | None) -> None:
        if result is None:
            failed[tasks[i].seed] = str(error)
        else:
            results[tasks[i].seed] = result
        bar.update(result)

    t0 = time.perf_counter()
    try:
        run_tasks(record_seed, tasks, backend="process" if workers > 1 else "inline",
                  workers=workers, on_result=on_result)
    finally:
        bar.close()
    summary = _summary(plan, tasks, results, failed, workers, time.perf_counter() - t0)
    _write_json(out / f"record_{scenario}.json", summary)
    if failed:
        raise RuntimeError(f"{scenario}: {len(failed)} seed(s) failed (re-run to retry them): "
                           + "; ".join(f"seed {s}: {e}" for s, e in sorted(failed.items())))
    return summary


def _summary(plan: Plan, tasks: Sequence[SeedTask], results: Mapping[int, dict[str, Any]],
             failed: Mapping[int, str], workers: int, wall_s: float) -> dict[str, Any]:
    """Counts over every seed of the command (recorded now or skipped)."""
    rs = [results[t.seed] for t in tasks if t.seed in results]
    done = max(len(rs), 1)
    left_out = [r["seed"] for r in rs if not r["written"]]
    written = [r for r in rs if r["written"]]
    return {
        "scenario": plan.scenario, "seeds": len(tasks), "written": len(written),
        "left_out_expert_collided": len(left_out), "left_out_seeds": left_out,
        "expert_collision_rate": len(left_out) / done,
        "expert_off_road_episodes": sum(r["off_road"] for r in rs),
        "expert_lane_violation_episodes": sum(r["lane_violation"] for r in rs),
        "expert_route_complete_episodes": sum(r["route_complete"] for r in rs),
        "perturbed_episodes": sum(r["perturbed"] for r in rs),
        "frames": sum(r["frames"] for r in written),
        "dataset_frames": sum(r["frames"] for r in written if not r["off_road"]),
        "recorded_now": sum(r["status"] == "recorded" for r in rs),
        "skipped_existing": sum(r["status"] == "skipped" for r in rs),
        "failed_seeds": {str(s): e for s, e in sorted(failed.items())},
        "seed_range": [min(t.seed for t in tasks), max(t.seed for t in tasks) + 1],
        "overrides": dict(plan.overrides),
        "vary": [v.key + "=" + (",".join(json.dumps(c) for c in v.choices) if v.choices
                                else f"{v.low}:{v.high}") for v in plan.vary],
        "perturb_share": plan.perturb_share,
        "perturbation": merge(PERTURBATION, dict(plan.overrides.get("ego_perturbation") or {}))
        if plan.perturb_share > 0 else plan.overrides.get("ego_perturbation"),
        "workers": workers, "wall_s": round(wall_s, 2),
    }
