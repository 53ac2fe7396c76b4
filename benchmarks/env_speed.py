"""PAD-v0 step cost against a bare highway-env step with the same traffic, side by side.

    python benchmarks/env_speed.py            # defaults: highway preset, 30 IDM vehicles
    python benchmarks/env_speed.py --quick    # fewer rounds and steps
    python benchmarks/env_speed.py --profile --vehicles 50 [--privileged]   # a step's parts

Both envs run the same road (highway-env ``HighwayEnv``, same lanes, vehicle count and density),
the same IDM/MOBIL traffic, 10 Hz simulation and 2 Hz decisions, so one step is 5 simulation
steps in both. The bare env steps highway-env's own ``IDLE`` action with its default kinematics
observation; PAD steps a constant-speed plan (reactive traffic, not privileged) and returns its
LiDAR + map raster, labels and events. Episodes of the two alternate, and each env's per-step
wall time is summarised by its median. A third row times the same traffic alone
(``road.act(); road.step()``, no observation, no ego) as a stricter reference
(``pad_step_over_traffic_only``). The last line is ``pad_step_over_highway_step: <ratio>``. It
prints only and writes no file.

``--profile`` instead times the parts of a PAD step (:func:`profile_step`): highway-env's own
traffic (``road.act``: IDM / MOBIL decisions; ``road.step``: kinematics and highway-env's
collision checks) against PAD's work (the ego's tracking controller, the running log and
events, LiDAR ray casting, the LiDAR and ego-history rasters, the map crop, the labels and,
with ``--privileged``, the expert rollout's copy of the road; the rollout's own traffic
simulation, the expert's IDM included, is highway-env's and counted apart), by timers on the
real code path; episodes with and without the timers alternate, and the plain step's median
stands beside the parts' sum.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np

import pad_sim  # noqa: F401  (registers PAD-v0)
import pad_sim.envs.frames as frames
import pad_sim.envs.pad_env as pad_env
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.envs import scenarios
from pad_sim.raster import MapRaster


def bare_env(cfg) -> gym.Env:
    """highway-env's own ``highway-v0`` with PAD's road, traffic and rates of ``cfg``."""
    return gym.make("highway-v0", config={
        "lanes_count": cfg.lanes_count, "vehicles_count": cfg.vehicles_count,
        "vehicles_density": cfg.density, "simulation_frequency": cfg.sim_hz,
        "policy_frequency": cfg.plan_hz, "duration": cfg.duration_s,
        "other_vehicles_type": "highway_env.vehicle.behavior.IDMVehicle",
    })


def time_steps(env, action, seed: int, steps: int) -> list[float]:
    """Wall seconds of each of ``steps`` steps of ``env`` with ``action`` (reset on an end)."""
    env.reset(seed=seed)
    out = []
    for _ in range(steps):
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        out.append(time.perf_counter() - t)
        if term or trunc:
            env.reset(seed=seed + 1000)
    return out


def time_traffic_only(cfg, seed: int, steps: int) -> list[float]:
    """The same traffic simulated alone (road.act + road.step), for reference."""
    sc = scenarios.build(cfg, np.random.default_rng(seed))
    out = []
    for _ in range(steps):
        t = time.perf_counter()
        for _ in range(cfg.plan_every):
            sc.road.act()
            sc.road.step(cfg.sim_dt_s)
        out.append(time.perf_counter() - t)
    return out


STEP_PARTS = {
    "road.act (IDM / MOBIL)": "highway-env", "road.step (kinematics, collisions)": "highway-env",
    "ego controller": "PAD", "log + events": "PAD", "LiDAR ray casting": "PAD",
    "LiDAR returns per box": "PAD", "LiDAR raster": "PAD", "ego-history raster": "PAD",
    "map crop": "PAD", "labels": "PAD", "expert rollout (copy, setup)": "PAD",
    "expert rollout: road.act": "highway-env", "expert rollout: road.step": "highway-env",
    "rest": "PAD",
}
"""The parts of a PAD step :func:`profile_step` times, and whose code each is."""


class _Timers:
    """Exclusive wall time [s] per part: a stack of open parts, each part's time less the time
    of the parts opened inside it; a part opened inside the expert rollout is named
    ``expert rollout: <part>``."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self._stack: list[list[Any]] = []

    def wrap(self, name: str, fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            label = name
            if name != "expert rollout (copy, setup)" and any(
                    e[0].startswith("expert rollout") for e in self._stack):
                label = "expert rollout: " + name.split(" (")[0]
            self._stack.append([label, time.perf_counter(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                label, t0, inner = self._stack.pop()
                dt = time.perf_counter() - t0
                self.total[label] += dt - inner
                if self._stack:
                    self._stack[-1][2] += dt
        return timed


@contextmanager
def _attached(timers: _Timers) -> Iterator[None]:
    """Timers on the functions and methods a PAD step calls (module attributes swapped while
    the context is open). The traffic's are on the roads PAD builds (``PadRoad``: highway-env's
    ``Road`` with its exact shortcuts, :mod:`pad_sim.envs.road`), whose ``act`` and ``step``
    are the ones that run."""
    from pad_sim.envs.road import PadRoad

    targets = [
        (PadRoad, "act", "road.act (IDM / MOBIL)"),
        (PadRoad, "step", "road.step (kinematics, collisions)"),
        (pad_env, "control", "ego controller"),
        (pad_env.PadEnv, "_record", "log + events"),
        (frames.lidar, "sweep", "LiDAR ray casting"),
        (frames.lidar, "returns_per_box", "LiDAR returns per box"),
        (frames.lidar, "bev_occupancy", "LiDAR raster"),
        (frames, "ego_history", "ego-history raster"),
        (MapRaster, "crop", "map crop"),
        (frames, "frame_labels", "labels"),
        (pad_env.PadEnv, "_expert_rollout", "expert rollout (copy, setup)"),
    ]
    missing = object()  # an inherited method: the wrapper is set on the class, then removed
    saved = [(owner, attr, owner.__dict__.get(attr, missing)) for owner, attr, _ in targets]
    for owner, attr, name in targets:
        setattr(owner, attr, timers.wrap(name, getattr(owner, attr)))
    try:
        yield
    finally:
        for owner, attr, old in saved:
            if old is missing:
                delattr(owner, attr)
            else:
                setattr(owner, attr, old)


def profile_step(vehicles: int, steps: int, rounds: int, privileged: bool = False
                 ) -> tuple[dict[str, float], float, float]:
    """``(median ms per part, plain step median ms, timed step median ms)`` of PAD-v0 highway
    steps with ``vehicles`` IDM vehicles and a constant-speed plan: ``rounds`` episodes of
    ``steps`` steps each timed plain and with timers (alternating, same seeds)."""
    env = gym.make("PAD-v0", scenario="highway", vehicles_count=vehicles, privileged=privileged,
                   drivers={"idm": 1.0, "aggressive": 0.0, "defensive": 0.0})
    cfg = env.unwrapped.cfg
    plan = np.zeros((PLAN_STEPS, 3), np.float32)
    plan[:, 0] = cfg.ego_speed_mps * PLAN_TIMES_S
    time_steps(env, plan, 0, 2)  # warm-up
    parts: dict[str, list[float]] = defaultdict(list)
    plain: list[float] = []
    timed: list[float] = []
    for r in range(rounds):
        plain += time_steps(env, plan, r, steps)
        env.reset(seed=r)
        for _ in range(steps):
            timers = _Timers()
            with _attached(timers):
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(plan)
                dt = time.perf_counter() - t0
            timed.append(dt)
            for name in STEP_PARTS:
                if name != "rest":
                    parts[name].append(timers.total.get(name, 0.0))
            parts["rest"].append(dt - sum(timers.total.values()))
            if term or trunc:
                env.reset(seed=r + 1000)
    env.close()
    return ({k: 1e3 * statistics.median(v) for k, v in parts.items()},
            1e3 * statistics.median(plain), 1e3 * statistics.median(timed))


def print_profile(vehicles: int, steps: int, rounds: int, privileged: bool) -> None:
    """Print :func:`profile_step`'s table (markdown) with the load average."""
    load = os.getloadavg()[0]
    parts, plain, timed = profile_step(vehicles, steps, rounds, privileged)
    n = rounds * steps
    kind = "privileged" if privileged else "not privileged"
    print(f"PAD-v0 highway, {vehicles} IDM vehicles, {kind}, median of {n} steps (5 simulation "
          f"steps each); load average {load:.2f} / {os.getloadavg()[0]:.2f}\n")
    print("| part | whose | ms per step | share |\n|---|---|---:|---:|")
    total = sum(parts.values())
    for name, whose in STEP_PARTS.items():
        if parts.get(name, 0.0) >= 0.005:
            print(f"| {name} | {whose} | {parts[name]:.2f} | {parts[name] / total:.0%} |")
    for whose in ("highway-env", "PAD"):
        sub = sum(v for k, v in parts.items() if STEP_PARTS[k] == whose)
        print(f"| **{whose}'s** | | **{sub:.2f}** | {sub / total:.0%} |")
    print(f"| parts' sum (timed step {timed:.2f}) | | {total:.2f} | |")
    print(f"| **whole step, plain** | | **{plain:.2f}** | gap {plain - total:+.2f} |")


def main(argv: list[str] | None = None) -> float:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="2 rounds of 12 steps")
    p.add_argument("--vehicles", type=int, default=None, help="other vehicles (default: preset)")
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--steps", type=int, default=None, help="steps per env per round")
    p.add_argument("--profile", action="store_true",
                   help="time the parts of a PAD step instead (print_profile)")
    p.add_argument("--privileged", action="store_true",
                   help="with --profile: the privileged env (the expert's rollout every step)")
    args = p.parse_args(argv)
    rounds = args.rounds or (2 if args.quick else 5)
    steps = args.steps or (12 if args.quick else 30)
    if args.profile:
        print_profile(args.vehicles or 50, steps, rounds, args.privileged)
        return float("nan")
    overrides = {"drivers": {"idm": 1.0, "aggressive": 0.0, "defensive": 0.0}}
    if args.vehicles is not None:
        overrides["vehicles_count"] = args.vehicles
    pad = gym.make("PAD-v0", scenario="highway", **overrides)
    cfg = pad.unwrapped.cfg
    bare = bare_env(cfg)
    plan = np.zeros((PLAN_STEPS, 3), np.float32)
    plan[:, 0] = cfg.ego_speed_mps * PLAN_TIMES_S
    idle = 1  # DiscreteMetaAction IDLE
    time_steps(pad, plan, 0, 2)  # warm-up (map raster, caches)
    time_steps(bare, idle, 0, 2)
    t_pad, t_bare, t_traffic = [], [], []
    for r in range(rounds):
        t_bare += time_steps(bare, idle, r, steps)
        t_pad += time_steps(pad, plan, r, steps)
        t_traffic += time_traffic_only(cfg, r, steps)
    m_pad, m_bare = statistics.median(t_pad), statistics.median(t_bare)
    h, w = cfg.grid.shape
    print(f"highway: {cfg.lanes_count} lanes, {cfg.vehicles_count} IDM vehicles, "
          f"{cfg.sim_hz} Hz sim / {cfg.plan_hz} Hz plan; PAD obs {pad.observation_space.shape} "
          f"({h}x{w} px at {cfg.grid.resolution_m} m), {cfg.lidar.rays} LiDAR rays")
    print(f"{'env':<12}{'median step [ms]':>18}{'p90 [ms]':>10}{'steps':>7}")
    for name, ts in (("highway-env", t_bare), ("PAD-v0", t_pad), ("traffic", t_traffic)):
        print(f"{name:<12}{1e3 * statistics.median(ts):>18.1f}"
              f"{1e3 * float(np.percentile(ts, 90)):>10.1f}{len(ts):>7}")
    ratio = m_pad / m_bare
    # For reference: PAD against the traffic simulation alone (no highway-env observation, no
    # highway-env ego); the PAD-only work per step is the difference.
    print(f"pad_step_over_traffic_only: {m_pad / statistics.median(t_traffic):.3f}")
    print(f"pad_step_over_highway_step: {ratio:.3f}")
    return ratio


if __name__ == "__main__":
    main()
