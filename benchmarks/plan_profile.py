"""Where a learned plan's time goes: each part of ``Agent.plan``, per agent and planner spec.

    python benchmarks/plan_profile.py                       # the seven default agents
    python benchmarks/plan_profile.py --agent sa-nmp --repeats 5 --frames 2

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
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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
import pad_sim.agents.forecast_cost as forecast_cost
import pad_sim.agents.learned as learned
import pad_sim.agents.map_cost as map_cost
from pad_sim.agents import make_agent
from pad_sim.bench.suite import load_suite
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

    def patch(owner: Any, attr: str, name: str) -> None:
        saved.append((owner, attr, owner.__dict__.get(attr, _MISSING)))
        setattr(owner, attr, timers.wrap(name, getattr(owner, attr)))

    if agent.blocks_runner is not None:
        patch(agent, "blocks_runner", "gated blocks")
    if model.config.mask in ("road", "proximity", "vehicle"):
        patch(model, "static_mask", "mask net")
    patch(learned, "decode_detections", "decode detections")
    patch(learned, "slice_spread", "cost spread")
    patch(forecast_cost.ForecastCost, "apply", "forecast term")
    patch(forecast_cost, "render_occupancy", "forecast boxes")
    patch(map_cost.MapCost, "apply", "map term (add)")
    patch(map_cost, "off_road_map", "map term (off-road map)")
    patch(agent.sampler, "sample", "sampling")
    patch(learned, "select", "scoring")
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
    args = p.parse_args(argv)
    if args.repeats < 1 or args.frames < 0:
        p.error("--repeats must be >= 1 and --frames >= 0")
    torch.set_num_threads(1)
    agents = {a: make_agent(a) for a in (args.agent or AGENTS)}
    sets = {"golden frame": [frame()]}
    if args.frames:
        sets[f"{args.frames} smoke-episode frames (mean per frame)"] = smoke_frames(args.frames)
    for agent in agents.values():  # warm up: allocations, the raster contract check
        for frames in sets.values():
            agent.reset(frames[0][1])
            for obs, info in frames:
                agent.plan(obs, info)
    load = os.getloadavg()
    raw = {}
    for label, frames in sets.items():
        result = profile(agents, frames, args.repeats)
        raw[label] = {a: dict(r) for a, r in result.items()}
        print(f"\n### {label}: median of {args.repeats} rounds, 1 torch thread\n")
        print(table(result))
    after = os.getloadavg()
    print(f"\nload average (1 min) before / after: {load[0]:.2f} / {after[0]:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"repeats": args.repeats, "load_before": load,
                                    "load_after": after, "timings_ms": raw}, indent=1))
    print(f"raw timings: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
