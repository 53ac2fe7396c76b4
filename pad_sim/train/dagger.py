"""DAgger data (Ross et al. 2011): a learned planner drives, the privileged expert labels.

``python -m pad_sim.train.dagger --agent dense --scenario all --seeds 5000:5010 --traffic reactive
--traffic nonreactive --round 1 --out data/dagger/r1``

For each (scenario, traffic mode, seed) the planner ``--agent`` (anything
:func:`pad_sim.agents.make_agent` takes: a name, ``NAME@vK``, a planner spec or spec file; with
``--checkpoint`` a training checkpoint's weights) drives the ego in closed loop in a privileged
PAD-v0 env, and every planning frame it visits is labelled with the expert's plan from that
state (``(T, 3)``, ego frame at PLAN_TIMES_S):

- ``reactive``: ``info["expert_plan"]``, the expert (IDM / MOBIL with yielding) rolled out for
  3 s in the ego's place on a copy of the road, the other drivers reacting.
- ``nonreactive``: the other vehicles replay the expert log of the seed (recorded first, in
  memory, with :func:`pad_sim.envs.recorder.record_episode`). There ``info["expert_plan"]`` is
  the *logged ego's* future, which is no label for a planner that left the log, so the label is
  :func:`replay_expert_plan`: the same expert rollout from the ego's state with the other
  vehicles following their logged paths (what they will do in this env).

Only seeds of the TRAIN split (:mod:`pad_sim.splits`) are accepted. Episodes in which the planner
collided or left the road are kept (their last frames are the states DAgger exists for); a frame
is labelled when the planner planned there and no collision or off-road event happened before it
(``keep``). Files, per episode, under ``<out>/<traffic>/``:

- ``<scenario>_<seed:05d>.npz``: the :class:`~pad_sim.episode_log.EpisodeLog` (the planner's
  plans in ``plans``), with ``meta["dagger"]`` (:func:`dagger_meta`: agent label, weights,
  provenance, round, traffic, label kind);
- ``<scenario>_<seed:05d>.dagger.npz`` (:data:`SIDECAR_SUFFIX`), the labels: ``steps`` ``(F,)``
  int64 (the planning steps), ``expert_plan`` ``(F, T, 3)`` float64 (the label), ``keep``
  ``(F,)`` bool, ``info_expert_plan`` ``(F, T, 3)`` (the env's ``info["expert_plan"]``: the label
  itself in reactive traffic, the logged ego's future in non-reactive) and ``meta`` (JSON bytes,
  the log's ``meta["dagger"]``).

The sidecar is written first, then the log (each under a temporary name, then renamed): a seed
whose log and sidecar exist, load and were made by the same agent, weights, round and settings is
complete and skipped, so a killed run loses at most the episodes in flight; a folder holding
another agent's, round's or config's episodes is refused. ``<out>/dagger_<scenario>_<traffic>.json``
summarises each (scenario, traffic mode) of the command: episodes, frames, collisions, off-road
exits, route completions, wall time. :mod:`pad_sim.train.dataset` reads these logs with the
sidecar's label (docs/data.md, DAgger).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.agents import (
    agent_label,
    agent_provenance,
    agent_view,
    agent_weights,
    make_agent,
    resolve_planner,
)
from pad_sim.conventions import PLAN_STEPS
from pad_sim.envs.config import SCENARIOS, TRAFFIC_MODES, make_config
from pad_sim.envs.events import EV
from pad_sim.envs.pad_env import ROAD_BUILDING_KEYS, PadEnv
from pad_sim.envs.recorder import parse_seeds, parse_set, record_episode
from pad_sim.episode_log import EpisodeLog, LogError, load
from pad_sim.parallel import run_tasks
from pad_sim.splits import TRAIN, split_of
from pad_sim.train.dataset import SIDECAR_SUFFIX, read_sidecar, sidecar_path

LABEL_KINDS = {"reactive": "expert_rollout", "nonreactive": "expert_rollout_replayed_traffic"}
"""``meta["dagger"]["label"]`` per traffic mode (the module docstring says what each is)."""
IDENTITY_KEYS = ("agent", "weights", "round", "traffic", "label")
"""The ``meta["dagger"]`` keys that an existing episode must share with the command to count as
done (provenance, the code state, is recorded but not compared)."""


# --- labels -----------------------------------------------------------------------------------
def replay_expert_plan(env: PadEnv) -> np.ndarray:
    """The label of a non-reactive state: the expert's 3 s plan from the ego's current state
    with the other vehicles on their logged paths (:meth:`PadEnv.replayed_expert_rollout`).
    Like the reactive rollout it keeps the expert's decision state (``ego.expert_memory``) of
    the next planning instant, so the labels of an episode are one expert's consecutive
    decisions."""
    return env.unwrapped.replayed_expert_rollout()


# --- the agent --------------------------------------------------------------------------------
@dataclass(frozen=True)
class AgentRef:
    """What drives: ``agent`` (a make_agent name or spec file) and optionally the training
    ``checkpoint`` whose weights it runs (its ``agent`` must be the spec's network)."""

    agent: str
    checkpoint: str | None = None

    def label(self) -> str:
        base = agent_label(self.agent)
        return base if self.checkpoint is None else f"{base}+{Path(self.checkpoint).as_posix()}"

    def weights(self) -> dict[str, Any]:
        """``{"weights_sha256", "weights_version"}`` (of the card, or of the checkpoint file with
        ``checkpoint`` and its ``step``)."""
        if self.checkpoint is None:
            return dict(agent_weights(self.agent))
        h = hashlib.sha256(Path(self.checkpoint).read_bytes()).hexdigest()
        return {"weights_sha256": h, "weights_version": None,
                "checkpoint": Path(self.checkpoint).as_posix()}

    def build(self) -> Any:
        if self.checkpoint is None:
            return make_agent(self.agent)
        from pad_sim.agents.model_config import ModelConfig
        from pad_sim.agents.sanmp import SANMP
        from pad_sim.config import from_mapping
        from pad_sim.train.checkpoint import load_checkpoint, restore_model

        network, spec = resolve_planner(self.agent)
        if spec is None:
            raise ValueError(f"--checkpoint needs a learned --agent, not {self.agent!r}")
        ckpt = load_checkpoint(self.checkpoint, agent=network)
        config = from_mapping(ModelConfig, ckpt["model_config"], f"{self.checkpoint} model_config")
        model = SANMP(config=config)
        restore_model(model, ckpt["model"], self.checkpoint)
        return make_agent(spec, model=model.eval(), config=config)


_AGENTS: dict[AgentRef, Any] = {}
"""Agents built in this process (a worker builds its agent once, not once per episode)."""


def _agent(ref: AgentRef) -> Any:
    if ref not in _AGENTS:
        _AGENTS[ref] = ref.build()
    return _AGENTS[ref]


# --- one episode ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeTask:
    """One DAgger episode (picklable: what a worker process receives)."""

    scenario: str
    seed: int
    traffic: str
    overrides: dict[str, Any]
    out: str
    ref: AgentRef
    meta: dict[str, Any]
    """``meta["dagger"]`` of the episode (:func:`dagger_meta`)."""

    @property
    def stem(self) -> Path:
        return Path(self.out) / self.traffic / f"{self.scenario}_{self.seed:05d}"


def log_path(task: EpisodeTask) -> Path:
    return task.stem.with_name(task.stem.name + ".npz")


def dagger_meta(ref: AgentRef, round_: int, traffic: str) -> dict[str, Any]:
    """``meta["dagger"]`` of a DAgger log: who drove (label, weights, provenance), round,
    traffic mode and label kind."""
    return {"agent": ref.label(), "weights": ref.weights(), "round": int(round_),
            "traffic": traffic, "label": LABEL_KINDS[traffic],
            "provenance": agent_provenance(ref.agent) if ref.checkpoint is None
            else {**agent_provenance(ref.agent), **ref.weights()},
            "sidecar": SIDECAR_SUFFIX}


def drive(task: EpisodeTask) -> tuple[EpisodeLog, dict[str, np.ndarray]]:
    """Run the episode: the planner acts at every planning step, the label is taken before it
    acts. Returns the log (with ``meta["dagger"]``) and the sidecar's arrays."""
    agent = _agent(task.ref)
    kw = {k: v for k, v in task.overrides.items()}
    if task.traffic == "nonreactive":
        source = record_episode(task.scenario, task.seed, **kw)
        kw = {k: v for k, v in kw.items() if k not in ROAD_BUILDING_KEYS}
        env = PadEnv(scenario=task.scenario, traffic="nonreactive", log=source, privileged=True,
                     **kw)
    else:
        source = None
        env = PadEnv(scenario=task.scenario, privileged=True, **kw)
    obs, info = env.reset(seed=task.seed)
    agent.reset(agent_view(info, agent))  # the env is privileged for the labels; the agent not
    steps, labels, given, keep = [], [], [], []
    done, ok = False, True
    while not done:
        label = info["expert_plan"] if source is None else replay_expert_plan(env)
        step = int(info["sim_step"])
        row = env._log.events[step]
        ok = ok and not (row[EV["collision"]] or row[EV["off_road"]])
        steps.append(step)
        labels.append(np.asarray(label, np.float64))
        given.append(np.asarray(info["expert_plan"], np.float64))
        keep.append(ok)
        plan = agent.act(obs, info)  # Agent.act plans on agent_view(info)
        obs, _, terminated, truncated, info = env.step(plan.trajectory.astype(np.float32))
        done = terminated or truncated
    log = env.episode_log()
    meta = dict(task.meta)
    if source is not None:
        s = source.meta["summary"]
        meta["source"] = {"expert_collision": bool(s["collision"]),
                          "expert_off_road": bool(s["off_road"]), "steps": int(s["steps"])}
    log.meta["dagger"] = meta
    side = {"steps": np.array(steps, np.int64),
            "expert_plan": np.array(labels, np.float64).reshape(-1, PLAN_STEPS, 3),
            "keep": np.array(keep, bool),
            "info_expert_plan": np.array(given, np.float64).reshape(-1, PLAN_STEPS, 3)}
    return log, side


def outcome(log: EpisodeLog, side: Mapping[str, np.ndarray]) -> dict[str, Any]:
    s = log.meta["summary"]
    return {"collision": bool(s["collision"]), "off_road": bool(s["off_road"]),
            "collision_at_fault": bool(np.nan_to_num(log.event("collision_at_fault")).any()),
            "route_complete": bool(s["route_complete"]), "steps": int(s["steps"]),
            "frames": int(np.asarray(side["keep"]).sum()),
            "planning_steps": int(len(side["steps"]))}


def _save_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")  # not *.npz: never globbed
    with tmp.open("wb") as f:
        np.savez_compressed(f, **arrays)
    os.replace(tmp, path)


def _identity(meta: Mapping[str, Any]) -> dict[str, Any]:
    return {k: meta.get(k) for k in IDENTITY_KEYS}


def _expected_config(task: EpisodeTask) -> dict[str, Any]:
    cfg = make_config(task.scenario, privileged=True, traffic=task.traffic, **task.overrides)
    return json.loads(json.dumps(cfg.to_dict()))


def _clash(log_meta: Mapping[str, Any], task: EpisodeTask) -> str | None:
    """Why an existing log is not this task's episode (None if it is)."""
    have, want = _identity(log_meta.get("dagger") or {}), _identity(task.meta)
    for k in IDENTITY_KEYS:
        if have[k] != want[k]:
            return f"dagger {k}: {have[k]!r} in the file, {want[k]!r} in this command"
    logged = log_meta.get("config") or {}
    for k, v in _expected_config(task).items():
        if k in ROAD_BUILDING_KEYS and task.traffic == "nonreactive":
            continue  # the replayed log's; checked through the seed and the overrides below
        if logged.get(k) != v:
            return f"{k}: {logged.get(k)!r} in the file, {v!r} in this command"
    return None


def existing(task: EpisodeTask) -> dict[str, Any] | None:
    """The outcome of ``task``'s episode if its log and sidecar exist, load and match the task;
    None if either is missing or corrupt (recorded again). A complete episode of other settings
    raises ``ValueError``."""
    path = log_path(task)
    if not path.exists():
        return None
    try:
        log = load(path)
        side = read_sidecar(sidecar_path(path))
    except LogError:
        return None
    why = _clash(log.meta, task)
    if why is not None:
        raise ValueError(f"{path} was recorded with other settings ({why}); write this round "
                         "into another --out folder")
    return outcome(log, side)


def run_episode(task: EpisodeTask) -> dict[str, Any]:
    """Record one episode unless it is complete; return its outcome with ``status``."""
    t0 = time.perf_counter()
    have = existing(task)
    if have is not None:
        return dict(have, status="skipped", wall_s=0.0)
    log, side = drive(task)
    path = log_path(task)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps(log.meta["dagger"], sort_keys=True).encode()
    _save_npz(sidecar_path(path), dict(side, meta=np.frombuffer(meta, np.uint8)))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    log.save(tmp)
    os.replace(tmp, path)
    return dict(outcome(log, side), status="recorded", wall_s=round(time.perf_counter() - t0, 3))


# --- the command ------------------------------------------------------------------------------
def check_train_seeds(seeds: Sequence[int]) -> None:
    """``ValueError`` naming the seeds outside the TRAIN split and their split."""
    bad = []
    for s in seeds:
        try:
            name = split_of(int(s))
        except ValueError:
            name = "no split"
        if name != "train":
            bad.append(f"{s} ({name})")
    if bad:
        raise ValueError(f"DAgger records on TRAIN seeds only ({TRAIN.start} and up, "
                         f"pad_sim/splits.py); not {', '.join(bad[:8])}"
                         + (f" and {len(bad) - 8} more" if len(bad) > 8 else ""))


def plan_tasks(ref: AgentRef, scenarios: Sequence[str], traffic: Sequence[str],
               seeds: Sequence[int], out: str | Path, round_: int,
               overrides: Mapping[str, Any]) -> list[EpisodeTask]:
    """Every episode of a command, validated (seeds, scenarios, modes, overrides), in order
    seed, scenario, traffic (an interrupted run has covered every family and mode alike)."""
    check_train_seeds(seeds)
    for s in scenarios:
        if s not in SCENARIOS:
            raise ValueError(f"unknown scenario {s!r}; scenarios are {SCENARIOS}")
    for t in traffic:
        if t not in TRAFFIC_MODES:
            raise ValueError(f"--traffic must be one of {TRAFFIC_MODES}, got {t!r}")
    if not isinstance(round_, int) or round_ < 0:
        raise ValueError(f"--round must be an integer >= 0, got {round_!r}")
    bad = sorted(k for k in overrides if k in ("traffic", "privileged", "scenario"))
    if bad:
        raise ValueError(f"--set {bad}: set by the command itself (--traffic; always privileged)")
    for s in scenarios:
        make_config(s, privileged=True, **overrides)  # names a bad key or value
    metas = {t: dagger_meta(ref, round_, t) for t in traffic}
    return [EpisodeTask(s, int(seed), t, dict(overrides), str(out), ref, metas[t])
            for seed in seeds for s in scenarios for t in traffic]


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def summary(tasks: Sequence[EpisodeTask], results: Mapping[int, dict[str, Any]],
            failed: Mapping[int, str], wall_s: float, workers: int) -> dict[str, Any]:
    """Counts over ``tasks`` (one scenario and traffic mode), recorded now or skipped."""
    rs = [results[i] for i in range(len(tasks)) if i in results]
    t = tasks[0]
    return {
        "scenario": t.scenario, "traffic": t.traffic, "agent": t.meta["agent"],
        "weights": t.meta["weights"], "round": t.meta["round"], "label": t.meta["label"],
        "seeds": len(tasks), "episodes": len(rs),
        "frames": sum(r["frames"] for r in rs),
        "planning_steps": sum(r["planning_steps"] for r in rs),
        "collisions": sum(r["collision"] for r in rs),
        "collisions_at_fault": sum(r["collision_at_fault"] for r in rs),
        "off_road_exits": sum(r["off_road"] for r in rs),
        "route_complete": sum(r["route_complete"] for r in rs),
        "collision_seeds": [tasks[i].seed for i in sorted(results) if results[i]["collision"]],
        "off_road_seeds": [tasks[i].seed for i in sorted(results) if results[i]["off_road"]],
        "recorded_now": sum(r["status"] == "recorded" for r in rs),
        "skipped_existing": sum(r["status"] == "skipped" for r in rs),
        "episode_wall_s": round(sum(r["wall_s"] for r in rs), 2),
        "failed_seeds": {str(tasks[i].seed): e for i, e in sorted(failed.items())},
        "seed_range": [min(x.seed for x in tasks), max(x.seed for x in tasks) + 1],
        "overrides": dict(t.overrides), "workers": workers, "wall_s": round(wall_s, 2),
    }


def summary_path(out: str | Path, scenario: str, traffic: str) -> Path:
    return Path(out) / f"dagger_{scenario}_{traffic}.json"


def record(ref: AgentRef, scenarios: Sequence[str], traffic: Sequence[str], seeds: Sequence[int],
           out: str | Path, *, round_: int = 1, workers: int = 1, progress: bool = False,
           overrides: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Record every (traffic, scenario, seed) episode (resuming), write one summary per
    (scenario, traffic) and return them. ``RuntimeError`` after the others are done if an
    episode failed."""
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    tasks = plan_tasks(ref, scenarios, traffic, seeds, out, round_, dict(overrides or {}))
    out = Path(out)
    stems = {(t.traffic, t.stem.name) for t in tasks}
    for t in sorted(set(traffic)):
        folder = out / t
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob(".*.part"):  # what a killed run of these episodes left, e.g.
            if (t, stale.name[1:].split(".")[0]) in stems:  # .merge_05000.dagger.npz.<pid>.part
                stale.unlink(missing_ok=True)
    for task in tasks:  # refuse a folder of another round or agent before driving anything
        path = log_path(task)
        if path.exists():
            try:
                meta = load(path).meta
            except LogError:
                continue
            why = _clash(meta, task)
            if why is not None:
                raise ValueError(f"{path} was recorded with other settings ({why}); write this "
                                 "round into another --out folder")
    results: dict[int, dict[str, Any]] = {}
    failed: dict[int, str] = {}
    t0 = time.perf_counter()
    if progress:
        print(f"dagger: {len(tasks)} episodes ({ref.label()}, round {round_}), {workers} "
              f"worker(s), into {out}", file=sys.stderr, flush=True)

    def on_result(i: int, result: dict[str, Any] | None, error: str | None) -> None:
        t = tasks[i]
        if result is None:
            failed[i] = str(error)
        else:
            results[i] = result
        if progress:
            what = (f"failed: {error}" if result is None else
                    f"{result['status']}, {result['frames']} frames"
                    + (", collision" if result["collision"] else "")
                    + (", off road" if result["off_road"] else "")
                    + f", {result['wall_s']:.0f} s")
            print(f"dagger: {len(results) + len(failed)}/{len(tasks)} {t.traffic} {t.scenario} "
                  f"{t.seed}: {what} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr,
                  flush=True)

    try:
        run_tasks(run_episode, tasks, backend="process" if workers > 1 else "inline",
                  workers=workers, on_result=on_result, task_name="DAgger episode")
    finally:
        wall = time.perf_counter() - t0
        summaries = []
        groups: dict[tuple[str, str], list[int]] = {}
        for i, t in enumerate(tasks):
            groups.setdefault((t.scenario, t.traffic), []).append(i)
        for (scenario, t), idx in groups.items():
            if not any(i in results or i in failed for i in idx):
                continue  # nothing of this group ran (an interrupted run): no summary
            s = summary([tasks[i] for i in idx],
                        {k: results[i] for k, i in enumerate(idx) if i in results},
                        {k: failed[i] for k, i in enumerate(idx) if i in failed}, wall, workers)
            _write_json(summary_path(out, scenario, t), s)
            summaries.append(s)
    if failed:
        raise RuntimeError(f"{len(failed)} DAgger episode(s) failed (re-run to retry them): "
                           + "; ".join(f"{tasks[i].traffic} {tasks[i].scenario} seed "
                                       f"{tasks[i].seed}: {e}" for i, e in sorted(failed.items())))
    return summaries


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m pad_sim.train.dagger", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", required=True,
                   help="the planner that drives: a name, NAME@vK, a planner spec or spec file")
    p.add_argument("--checkpoint", default=None,
                   help="a training checkpoint (runs/NAME/last.pt) whose weights --agent runs")
    p.add_argument("--scenario", action="append", default=[],
                   help=f"one of {', '.join(SCENARIOS)}, or all (repeatable; default all)")
    p.add_argument("--seeds", required=True, help="TRAIN seeds: a:b (b excluded) or a,b,c")
    p.add_argument("--traffic", action="append", default=[], choices=TRAFFIC_MODES,
                   help="reactive and/or nonreactive (repeatable; default both)")
    p.add_argument("--round", type=int, default=1, help="the DAgger round (recorded in meta)")
    p.add_argument("--out", required=True, type=Path, help="output folder of this round")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="EnvConfig override (JSON value), e.g. --set duration_s=20")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.add_argument("--summary", type=Path, default=None,
                   help="also write every scenario's and mode's summary into this JSON file, "
                        "last and only when every episode is done (a recipe stage's output)")
    args = p.parse_args(argv)
    names = args.scenario or ["all"]
    scenarios = list(SCENARIOS) if "all" in names else names
    try:
        overrides = parse_set(args.set)
        seeds = parse_seeds(args.seeds)
        ref = AgentRef(args.agent, args.checkpoint)
        label = ref.label()
        if args.checkpoint is not None and not Path(args.checkpoint).is_file():
            raise ValueError(f"--checkpoint {args.checkpoint}: no such file")
        traffic = list(dict.fromkeys(args.traffic or TRAFFIC_MODES))
        plan_tasks(ref, scenarios, traffic, seeds, args.out, args.round, overrides)
    except ValueError as e:
        p.error(str(e))
    failures = None
    try:
        summaries = record(ref, scenarios, traffic, seeds, args.out, round_=args.round,
                           workers=args.workers, progress=not args.no_progress,
                           overrides=overrides)
    except ValueError as e:
        p.error(str(e))
    except RuntimeError as e:  # some episodes failed; the others are written
        failures = str(e)
        summaries = [json.loads(summary_path(args.out, s, t).read_text()) for t in traffic
                     for s in scenarios if summary_path(args.out, s, t).exists()]
    for s in summaries:
        print(f"{s['traffic']} {s['scenario']}: {s['episodes']}/{s['seeds']} episodes of "
              f"{label} (round {s['round']}), {s['frames']} labelled frames; collisions "
              f"{s['collisions']} (at fault {s['collisions_at_fault']}), off road "
              f"{s['off_road_exits']}, route complete {s['route_complete']}; "
              f"{s['recorded_now']} recorded now, {s['skipped_existing']} skipped; "
              f"{s['wall_s']:.0f} s")
    if failures:
        print(failures, file=sys.stderr)
        sys.exit(1)
    if args.summary is not None:
        _write_json(args.summary, {"agent": label, "round": args.round, "summaries": summaries})


if __name__ == "__main__":
    main()
