"""Where a learned plan's time goes: each part of ``Agent.plan``, per agent and planner spec.

    python benchmarks/plan_profile.py                       # the seven default agents
    python benchmarks/plan_profile.py --agent sa-nmp --repeats 5 --frames 2
    python benchmarks/plan_profile.py --baseline d7ec2fb     # before / after in one run

For each agent (default: ``dense``, ``sa-nmp``, ``nmp``, ``road-mask``, ``proximity-mask`` on their
own cost and the planner specs ``dense-driving``, ``sa-nmp-driving``) it plans on the golden frame
(:mod:`pad_sim.diagnostics.golden_frame`) and on ``--frames`` planning frames of a smoke-suite
episode, one torch thread. Every round plans once with every agent on every frame, twice: once
plain (the whole plan, ``Agent.plan`` with nothing attached) and once with timers attached to
the real code path, without a copy of it: forward hooks on the model's modules (stem, mask net,
gated blocks, down conv, each header; the NMP backbone as one part), and wrappers around the
functions and methods ``LearnedAgent.plan`` calls by name (the block-sparse runner, the static
mask, ``decode_detections``, ``slice_spread``, ``ForecastCost.apply`` and its
``render_occupancy``, ``MapCost.apply`` and its ``off_road_map``, the sampler's ``sample`` and
``select``). Nested parts are timed exclusive of their children (the forecast term is
``ForecastCost.apply`` less its box rendering). ``rest`` is the timed plan less its parts (the
observation's conversion, tensors to numpy, the ``Plan`` and its stats), and ``gap`` the plain
plan's median less the sum of the parts' medians (the timers' own cost and the medians' not
adding up). Both timed and plain plans are checked to choose the same trajectory.

It prints a markdown table per frame set (median of ``--repeats`` rounds, ms) and writes the
raw timings to ``--out`` (default ``results/plan_profile.json``, git-ignored): nothing else.

``--baseline REV`` adds the same agents on the code of git revision ``REV`` of this checkout
(``git archive`` into a temporary folder, removed at the end, imported side by side as the
package ``pad_sim_base``), planned in the same rounds on the same frames (and checked to plan the
same trajectories, cost volumes and candidate costs): a "before" table, an "after" table (the
working tree) and a summary of the whole plans and their ratios (after to before; sa-nmp's to
dense's; each driving spec's to its own cost's), each ratio the median of the per-round
ratios.
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.agents import make_agent
from pad_sim.bench.suite import load_suite
from pad_sim.config import REPO_ROOT
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.diagnostics.golden_frame import frame

AGENTS = ("dense", "sa-nmp", "nmp", "road-mask", "proximity-mask", "dense-driving",
          "sa-nmp-driving")
PARTS = ("stem", "mask net", "gated blocks", "down conv", "nmp backbone", "detection header",
         "planning header", "occupancy header", "decode detections", "cost spread",
         "forecast boxes", "forecast term", "map term (off-road map)", "map term (add)",
         "sampling", "scoring", "rest")
"""The parts of a plan, in the order ``LearnedAgent.plan`` runs them."""


class Timers:
    """Exclusive wall time [s] per part of one plan: a stack of open parts, each part's time
    less the time of the parts opened inside it."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self._stack: list[list[Any]] = []  # [name, start, children's time]

    def start(self, name: str) -> None:
        self._stack.append([name, time.perf_counter(), 0.0])

    def stop(self) -> None:
        name, t0, inner = self._stack.pop()
        dt = time.perf_counter() - t0
        self.total[name] += dt - inner
        if self._stack:
            self._stack[-1][2] += dt

    def wrap(self, name: str, fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            self.start(name)
            try:
                return fn(*args, **kwargs)
            finally:
                self.stop()
        return timed


@contextmanager
def attached(agent: Any, timers: Timers) -> Iterator[None]:
    """Timers on ``agent``'s real plan path while the context is open (hooks and wrappers are
    removed on exit, so plain plans run exactly the shipped code)."""
    model = agent.model
    handles = []

    def hook(module: torch.nn.Module, name: str) -> None:
        handles.append(module.register_forward_pre_hook(lambda *_: timers.start(name)))
        handles.append(module.register_forward_hook(lambda *_: timers.stop()))

    if model.config.backbone == "nmp":
        hook(model.backbone, "nmp backbone")
    else:
        bb = model.backbone
        hook(bb.stem, "stem")
        for blk in bb.blocks:  # the dense path (no mask, or a runner that ran dense)
            hook(blk, "gated blocks")
        hook(bb.down, "down conv")
    for mod, name in ((model.attention, "mask net"), (model.vehicle_net, "mask net"),
                      (model.detection, "detection header"), (model.planning, "planning header"),
                      (model.occupancy, "occupancy header")):
        if mod is not None:
            hook(mod, name)
    saved: list[tuple[Any, str, Any]] = []
    # the agent's own package's modules (pad_sim, or a --baseline's pad_sim_base)
    package = type(agent).__module__.split(".")[0]
    learned_mod = sys.modules[f"{package}.agents.learned"]
    forecast_mod = sys.modules[f"{package}.agents.forecast_cost"]
    map_mod = sys.modules[f"{package}.agents.map_cost"]

    def patch(owner: Any, attr: str, name: str) -> None:
        saved.append((owner, attr, owner.__dict__.get(attr, _MISSING)))
        setattr(owner, attr, timers.wrap(name, getattr(owner, attr)))

    if agent.blocks_runner is not None:
        patch(agent, "blocks_runner", "gated blocks")
    if model.config.mask in ("road", "proximity", "vehicle"):
        patch(model, "static_mask", "mask net")
    patch(learned_mod, "decode_detections", "decode detections")
    patch(learned_mod, "slice_spread", "cost spread")
    patch(forecast_mod.ForecastCost, "apply", "forecast term")
    patch(forecast_mod, "render_occupancy", "forecast boxes")
    patch(map_mod.MapCost, "apply", "map term (add)")
    patch(map_mod, "off_road_map", "map term (off-road map)")
    patch(agent.sampler, "sample", "sampling")
    patch(learned_mod, "select", "scoring")
    try:
        yield
    finally:
        for h in handles:
            h.remove()
        for owner, attr, old in reversed(saved):
            if old is _MISSING:
                delattr(owner, attr)
            else:
                setattr(owner, attr, old)


_MISSING = object()


BASE_PACKAGE = "pad_sim_base"
"""The name a ``--baseline`` revision's ``pad_sim`` is imported under."""


def baseline_package(rev: str, root: Path) -> Any:
    """The ``pad_sim`` package of git revision ``rev`` of this checkout, extracted into
    ``root`` (with the data it reads: agents/, envs/, the golden data, pyproject.toml) and
    imported as :data:`BASE_PACKAGE` (its own imports renamed to match)."""
    tar = subprocess.run(["git", "-C", str(REPO_ROOT), "archive", rev, "pad_sim", "agents", "envs",
                          "pyproject.toml"], capture_output=True, check=False)
    if tar.returncode:
        raise SystemExit(f"plan_profile: git archive {rev}: {tar.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(tar.stdout)) as t:
        t.extractall(root, filter="data")
    pkg = root / BASE_PACKAGE
    (root / "pad_sim").rename(pkg)
    word = re.compile(r"\bpad_sim\b")
    for py in pkg.rglob("*.py"):
        py.write_text(word.sub(BASE_PACKAGE, py.read_text()))
    spec = importlib.util.spec_from_file_location(BASE_PACKAGE, pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[BASE_PACKAGE] = module
    spec.loader.exec_module(module)
    return importlib.import_module(f"{BASE_PACKAGE}.agents")


def smoke_frames(count: int, seed: int = 0) -> list[tuple[np.ndarray, dict[str, Any]]]:
    """``count`` planning frames (after reset, then one per plan) of the smoke suite's first
    scenario, the ego driving a constant-speed plan (reactive traffic)."""
    scenario = load_suite("smoke").scenarios[0]
    env = gym.make("PAD-v0", scenario=scenario.family, **dict(scenario.env))
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    while len(out) < count:
        plan = np.zeros((PLAN_STEPS, 3), np.float32)
        plan[:, 0] = float(info["ego_speed_mps"]) * PLAN_TIMES_S
        obs, _, term, trunc, info = env.step(plan)
        out.append((obs, info))
        if term or trunc:
            obs, info = env.reset(seed=seed + len(out))
    env.close()
    return out[:count]


def profile(agents: dict[str, Any], frames: list[tuple[np.ndarray, dict[str, Any]]],
            repeats: int) -> dict[str, dict[str, list[float]]]:
    """``{agent: {part or "plan" (plain) or "timed plan": [ms per round]}}``, each round's time
    summed over ``frames`` and divided by their number (a per-frame mean)."""
    out: dict[str, dict[str, list[float]]] = {a: defaultdict(list) for a in agents}
    for _ in range(repeats):
        for name, agent in agents.items():
            plain, timed = 0.0, 0.0
            timers = Timers()
            for obs, info in frames:
                t0 = time.perf_counter()
                a = agent.plan(obs, info)
                plain += time.perf_counter() - t0
                with attached(agent, timers):
                    t0 = time.perf_counter()
                    b = agent.plan(obs, info)
                    timed += time.perf_counter() - t0
                if not np.array_equal(a.trajectory, b.trajectory):
                    raise AssertionError(f"{name}: the timed plan differs from the plain one")
            n = len(frames)
            parts = {p: timers.total.get(p, 0.0) for p in PARTS if p != "rest"}
            parts["rest"] = timed - sum(parts.values())
            for p, v in parts.items():
                out[name][p].append(1e3 * v / n)
            out[name]["plan"].append(1e3 * plain / n)
            out[name]["timed plan"].append(1e3 * timed / n)
    return out


def table(result: dict[str, dict[str, list[float]]]) -> str:
    """A markdown table: a row per part, a column per agent (medians, ms), then the plain plan,
    the parts' sum, the gap and each plan's ratio to the first agent's."""
    names = list(result)
    med = {a: {p: statistics.median(v) for p, v in r.items()} for a, r in result.items()}
    lines = ["| part [ms] | " + " | ".join(f"`{a}`" for a in names) + " |",
             "|---|" + "---:|" * len(names)]
    for p in PARTS:
        if all(med[a].get(p, 0.0) < 0.005 for a in names):
            continue
        lines.append(f"| {p} | " + " | ".join(f"{med[a].get(p, 0.0):.2f}" for a in names) + " |")
    total = {a: sum(med[a].get(p, 0.0) for p in PARTS) for a in names}
    lines.append("| **parts' sum** | " + " | ".join(f"{total[a]:.2f}" for a in names) + " |")
    lines.append("| **whole plan** | " + " | ".join(f"**{med[a]['plan']:.2f}**" for a in names)
                 + " |")
    lines.append("| gap (plan - sum) | " + " | ".join(
        f"{med[a]['plan'] - total[a]:+.2f}" for a in names) + " |")
    first = med[names[0]]["plan"]
    lines.append(f"| plan / `{names[0]}`'s | " + " | ".join(
        f"{med[a]['plan'] / first:.2f}" for a in names) + " |")
    return "\n".join(lines)


def summary(result: dict[str, dict[str, list[float]]], names: list[str], rev: str) -> str:
    """Whole plans before (``rev``) and after, side by side, with the must-show ratios. Times
    are medians over the rounds; ratios are medians of the per-round ratios (both plans of a
    ratio ran in the same round, so the machine's load drifts out of them)."""
    med = {a: statistics.median(r["plan"]) for a, r in result.items()}

    def ratio(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(result[a]["plan"], result[b]["plan"],
                                                       strict=True))

    lines = [f"| agent | before ({rev}) [ms] | after [ms] | after / before | before: ratio "
             "| after: ratio |", "|---|---:|---:|---:|---|---|"]
    for a in names:
        ref = ("dense" if a == "sa-nmp" else a.removesuffix("-driving")
               if a.endswith("-driving") else None)
        cells = []
        for key in (f"{rev}:{a}", a):
            if ref is not None and ref in names and ref != a:
                base = f"{rev}:{ref}" if key.startswith(f"{rev}:") else ref
                cells.append(f"{ratio(key, base):.2f} of `{ref}`")
            else:
                cells.append("")
        lines.append(f"| `{a}` | {med[f'{rev}:{a}']:.2f} | {med[a]:.2f} | "
                     f"{ratio(a, f'{rev}:{a}'):.2f} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", action="append", default=None,
                   help=f"an agent or planner spec (repeat; default: {', '.join(AGENTS)})")
    p.add_argument("--repeats", type=int, default=7, help="rounds (medians over them; >= 1)")
    p.add_argument("--frames", type=int, default=3,
                   help="smoke-episode frames besides the golden one (0: the golden frame only)")
    p.add_argument("--out", type=Path, default=Path("results") / "plan_profile.json",
                   help="where the raw timings go (JSON)")
    p.add_argument("--baseline", metavar="REV", default=None,
                   help="also plan with the same agents on git revision REV's code")
    args = p.parse_args(argv)
    if args.repeats < 1 or args.frames < 0:
        p.error("--repeats must be >= 1 and --frames >= 0")
    torch.set_num_threads(1)
    names = list(args.agent or AGENTS)
    agents = {a: make_agent(a) for a in names}
    sets = {"golden frame": [frame()]}
    if args.frames:
        sets[f"{args.frames} smoke-episode frames (mean per frame)"] = smoke_frames(args.frames)
    tmp = None
    if args.baseline:  # after the frames: they are the working tree's env's
        tmp = Path(tempfile.mkdtemp(prefix="pad-plan-profile-"))
        base = baseline_package(args.baseline, tmp)
        agents.update({f"{args.baseline}:{a}": base.make_agent(a) for a in names})
    for agent in agents.values():  # warm up: allocations, the raster contract check
        for frames in sets.values():
            agent.reset(frames[0][1])
            for obs, info in frames:
                agent.plan(obs, info)
    if args.baseline:  # the optimisations must not change a plan: check it on every frame
        for a in names:
            for frames in sets.values():
                for obs, info in frames:
                    new, old = agents[a].plan(obs, info), agents[f"{args.baseline}:{a}"].plan(
                        obs, info)
                    for field in ("trajectory", "cost_volume", "candidate_costs"):
                        if not np.array_equal(getattr(new, field), getattr(old, field)):
                            raise AssertionError(f"{a}: {field} differs from {args.baseline}'s")
        print(f"checked: every agent's trajectory, cost volume and candidate costs equal "
              f"{args.baseline}'s on every frame")
    load = os.getloadavg()
    raw = {}
    try:
        for label, frames in sets.items():
            result = profile(agents, frames, args.repeats)
            raw[label] = {a: dict(r) for a, r in result.items()}
            head = f"\n### {label}: median of {args.repeats} rounds, 1 torch thread"
            if not args.baseline:
                print(head + "\n")
                print(table(result))
                continue
            for tag, keys in ((f"before ({args.baseline})", [f"{args.baseline}:{a}"
                                                            for a in names]),
                              ("after (working tree)", names)):
                print(f"{head}, {tag}\n")
                print(table({k.split(":")[-1]: result[k] for k in keys}))
            print(f"{head}, whole plans\n")
            print(summary(result, names, args.baseline))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    after = os.getloadavg()
    print(f"\nload average (1 min) before / after: {load[0]:.2f} / {after[0]:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"repeats": args.repeats, "load_before": load,
                                    "load_after": after, "timings_ms": raw}, indent=1))
    print(f"raw timings: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
