"""PAD-v0 step cost against a bare highway-env step with the same traffic, side by side.

    python benchmarks/env_speed.py            # defaults: highway preset, 30 IDM vehicles
    python benchmarks/env_speed.py --quick    # fewer rounds and steps

Both envs run the same road (highway-env ``HighwayEnv``, same lanes, vehicle count and density),
the same IDM/MOBIL traffic, 10 Hz simulation and 2 Hz decisions, so one step is 5 simulation
steps in both. The bare env steps highway-env's own ``IDLE`` action with its default kinematics
observation; PAD steps a constant-speed plan (reactive traffic, not privileged) and returns its
LiDAR + map raster, labels and events. Episodes of the two alternate, and each env's per-step
wall time is summarised by its median. A third row times the same traffic alone
(``road.act(); road.step()``, no observation, no ego) as a stricter reference
(``pad_step_over_traffic_only``). The last line is ``pad_step_over_highway_step: <ratio>``. It
prints only and writes no file.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.envs import scenarios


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


def main(argv: list[str] | None = None) -> float:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="2 rounds of 12 steps")
    p.add_argument("--vehicles", type=int, default=None, help="other vehicles (default: preset)")
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--steps", type=int, default=None, help="steps per env per round")
    args = p.parse_args(argv)
    rounds = args.rounds or (2 if args.quick else 5)
    steps = args.steps or (12 if args.quick else 30)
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
