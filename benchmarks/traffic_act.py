"""PAD's roads (one lane projection per ``act``, :mod:`pad_sim.envs.road`) against highway-env's
plain roads, side by side in one run: the traffic's ``road.act`` alone and a whole PAD-v0 step.

    python benchmarks/traffic_act.py                  # 50 cars on the highway, 5 rounds
    python benchmarks/traffic_act.py --vehicles 20 --scenario intersection --quick

Each round runs the same episode (same seed and constant-speed plan) once on each kind of road,
in alternating order; the two give the same traffic bit for bit (tests/envs/test_road.py), so the
ratios compare the same work. Per kind: the median wall time of ``road.act`` (timed inside the
steps) and of a PAD step (5 simulation steps, observation included). The last lines are
``act_pad_over_plain: <ratio>`` and ``step_pad_over_plain: <ratio>``. It prints only.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road

import pad_sim  # noqa: F401
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.envs import scenarios
from pad_sim.envs.road import PadRegulatedRoad, PadRoad


def episode(scenario: str, vehicles: int, seed: int, steps: int, plain: bool
            ) -> tuple[list[float], list[float]]:
    """``(act times, step times)`` [s] of one episode on PAD's roads or plain ones."""
    scenarios.PadRoad, scenarios.PadRegulatedRoad = ((Road, RegulatedRoad) if plain
                                                     else (PadRoad, PadRegulatedRoad))
    try:
        env = gym.make("PAD-v0", scenario=scenario, traffic="reactive", vehicles_count=vehicles)
        obs, info = env.reset(seed=seed)
    finally:
        scenarios.PadRoad, scenarios.PadRegulatedRoad = PadRoad, PadRegulatedRoad
    road = env.unwrapped._scenario.road
    acts: list[float] = []
    inner = road.act

    def timed_act() -> None:
        t = time.perf_counter()
        inner()
        acts.append(time.perf_counter() - t)

    road.act = timed_act
    step_times = []
    for _ in range(steps):
        plan = np.zeros((PLAN_STEPS, 3), np.float32)
        plan[:, 0] = max(info["ego_speed_mps"], 3.0) * PLAN_TIMES_S
        t = time.perf_counter()
        obs, _, term, trunc, info = env.step(plan)
        step_times.append(time.perf_counter() - t)
        if term or trunc:
            break
    env.close()
    return acts, step_times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="highway")
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10, help="PAD steps per episode")
    ap.add_argument("--quick", action="store_true", help="3 rounds of 6 steps")
    args = ap.parse_args()
    rounds, steps = (3, 6) if args.quick else (args.rounds, args.steps)
    times = {"pad": ([], []), "plain": ([], [])}
    for r in range(rounds):
        order = ("pad", "plain") if r % 2 == 0 else ("plain", "pad")
        for kind in order:
            a, s = episode(args.scenario, args.vehicles, 100 + r, steps, kind == "plain")
            times[kind][0].extend(a)
            times[kind][1].extend(s)
    med = {k: (float(np.median(a)) * 1e3, float(np.median(s)) * 1e3)
           for k, (a, s) in times.items()}
    print(f"{args.scenario}, {args.vehicles} vehicles, {rounds} rounds x {steps} steps "
          f"(medians, ms)")
    for kind in ("plain", "pad"):
        print(f"  {kind:5s} road.act {med[kind][0]:7.2f}   PAD step {med[kind][1]:7.2f}")
    print(f"act_pad_over_plain: {med['pad'][0] / med['plain'][0]:.3f}")
    print(f"step_pad_over_plain: {med['pad'][1] / med['plain'][1]:.3f}")


if __name__ == "__main__":
    main()
