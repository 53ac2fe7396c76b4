"""Record expert logs.

``python -m pad_sim.envs.record --scenario intersection --seeds 0:20 --out data/logs``

For each seed the ego is driven by its own expert (``privileged=True``: each planning step's
``info["expert_plan"]`` is the action, tracked like any plan) among reactive traffic, and the
episode is written with :meth:`EpisodeLog.save` as ``<out>/<scenario>_<seed:05d>.npz``.
Episodes in which the expert collided are left out of the dataset (not written); the count left
out and the expert's collision rate are printed and written to
``<out>/record_<scenario>.json``. Replaying a log with ``traffic="nonreactive"`` and the logged
plans as actions reproduces the logged ego states exactly.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.envs.config import SCENARIOS
from pad_sim.envs.pad_env import PadEnv
from pad_sim.episode_log import EpisodeLog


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


def record_episode(scenario: str, seed: int, **overrides: Any) -> EpisodeLog:
    """One expert episode (reactive traffic), as a log."""
    env = PadEnv(scenario=scenario, privileged=True, **overrides)
    _, info = env.reset(seed=seed)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(info["expert_plan"].astype(np.float32))
        done = terminated or truncated
    return env.episode_log()


def record(scenario: str, seeds: list[int], out: str | Path, **overrides: Any) -> dict[str, Any]:
    """Record ``seeds``; write non-colliding logs; return the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written, left_out = [], []
    off_road = lane_violation = complete = 0
    t0 = time.perf_counter()
    for seed in seeds:
        log = record_episode(scenario, seed, **overrides)
        off_road += bool(log.event("off_road").any())
        lane_violation += bool(log.event("lane_violation").any())
        complete += bool(log.meta["summary"]["route_complete"])
        if log.meta["summary"]["collision"]:
            left_out.append(seed)
            continue
        path = log.save(out / f"{scenario}_{seed:05d}.npz")
        written.append(str(path))
    summary = {
        "scenario": scenario, "seeds": len(seeds), "written": len(written),
        "left_out_expert_collided": len(left_out), "left_out_seeds": left_out,
        "expert_collision_rate": len(left_out) / len(seeds),
        "expert_off_road_episodes": off_road, "expert_lane_violation_episodes": lane_violation,
        "expert_route_complete_episodes": complete, "overrides": overrides,
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    (out / f"record_{scenario}.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m pad_sim.envs.record", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, help=f"one of {', '.join(SCENARIOS)}, or all")
    p.add_argument("--seeds", default="0:20", help="seed range a:b (b excluded) or a,b,c")
    p.add_argument("--out", default="data/logs", type=Path, help="output folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="EnvConfig override (JSON value), e.g. --set duration_s=5")
    args = p.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set needs KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value
    scenarios = SCENARIOS if args.scenario == "all" else (args.scenario,)
    for scenario in scenarios:
        s = record(scenario, parse_seeds(args.seeds), args.out, **overrides)
        print(f"{scenario}: {s['written']}/{s['seeds']} logs written to {args.out}, "
              f"{s['left_out_expert_collided']} left out (expert collided: seeds "
              f"{s['left_out_seeds']}), expert collision rate {s['expert_collision_rate']:.3f}; "
              f"episodes with off-road {s['expert_off_road_episodes']}, lane violation "
              f"{s['expert_lane_violation_episodes']}, route complete "
              f"{s['expert_route_complete_episodes']}")


if __name__ == "__main__":
    main()
