"""Collision rate and progress of the PAD expert vs highway-env's IDM/MOBIL ego.

Builds highway-env's own environments (``highway-v0``, ``merge-v0``, ``roundabout-v0``,
``intersection-v0``) and, right after ``reset``, replaces the ego by a driver built with
``create_from`` (keeping its route), so the ego is driven by that class and the env's actions are
ignored (the env is stepped with ``action=None``). Both drivers see the same seeds, so the traffic
starts identically; only the ego's driving differs.

Per family and driver it prints: collision rate, the share of episodes that reach the
destination (intersection/roundabout: the exit road; merge: past the merge; highway: no
destination, so the share that survive to the end), mean speed and mean route progress [m].
It prints only and writes no file.

    python -m pad_sim.diagnostics.expert_safety --quick          # 6 seeds, short highway
    python -m pad_sim.diagnostics.expert_safety --seeds 0:50     # the full measurement
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import dataclass

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from pad_sim.envs.expert_driver import YieldingIDMVehicle

FAMILIES = ("highway", "merge", "roundabout", "intersection")
DRIVERS = {"idm": IDMVehicle, "yielding": YieldingIDMVehicle}

# Episode lengths [s]: roundabout/intersection long enough to reach the destination while yielding
# (highway-env's defaults are 11 and 13 s); highway shortened from 40 s for run time. The same for
# both drivers.
_ENV_CONFIG = {
    "highway": ("highway-v0", {"duration": 20}),
    "merge": ("merge-v0", {}),
    "roundabout": ("roundabout-v0", {"duration": 25}),
    "intersection": ("intersection-v0", {"duration": 25, "destination": None}),
}
_MERGE_END_X_M = 370.0  # merge-v0 terminates when the ego passes x = 370 m
_MERGE_MAX_S = 30.0


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one episode."""

    collided: bool
    arrived: bool
    mean_speed_mps: float
    progress_m: float
    duration_s: float
    crash_note: str
    others_crashed: bool
    """Some other vehicles collided with each other (not with the ego): the road may be blocked."""


def _replace_ego(env: gym.Env, driver: type[IDMVehicle]) -> IDMVehicle:
    """Swap the env's ego for ``driver.create_from(ego)``, same road slot, same route."""
    base = env.unwrapped
    old = base.vehicle
    new = driver.create_from(old)
    if getattr(old, "route", None):
        new.route = [tuple(r) for r in old.route]
    idx = next(i for i, v in enumerate(base.road.vehicles) if v is old)
    base.road.vehicles[idx] = new
    base.vehicle = new  # controlled_vehicles = [new]
    if type(base.vehicle) is not driver:
        raise RuntimeError("ego replacement failed")
    return new


def _touching(a, b) -> bool:
    return bool(np.linalg.norm(a.position - b.position) < (a.diagonal + b.diagonal) / 2 + 0.5)


def _arrived(family: str, base, ego) -> bool:
    if family == "intersection":
        return bool(base.has_arrived(ego))
    if family == "roundabout":
        return ego.lane_index[:2] in {("nx", "nxs"), ("nxs", "nxr")}
    if family == "merge":
        return bool(ego.position[0] > _MERGE_END_X_M)
    return False


def run_episode(family: str, seed: int, driver: type[IDMVehicle], sim_hz: int = 10,
                duration_s: float | None = None, highway_vehicles: int | None = None
                ) -> EpisodeResult:
    """Roll one episode of ``family`` with ``seed``; the ego is driven by ``driver``.

    ``duration_s`` overrides the episode length (not for merge, which ends past the merge);
    ``highway_vehicles`` overrides highway-v0's ``vehicles_count``.
    """
    env_id, overrides = _ENV_CONFIG[family]
    cfg = dict(overrides, simulation_frequency=sim_hz, policy_frequency=1)
    if duration_s is not None and family != "merge":
        cfg["duration"] = duration_s
    if family == "highway" and highway_vehicles is not None:
        cfg["vehicles_count"] = highway_vehicles
    env = gym.make(env_id, config=cfg)
    env.reset(seed=seed)
    base = env.unwrapped
    ego = _replace_ego(env, driver)
    speeds, progress, arrived, done = [ego.speed], 0.0, False, False
    while not done:
        prev = ego.position.copy()
        _, _, terminated, truncated, _ = env.step(None)  # an IDM ego ignores actions
        if base.vehicle is not ego:
            raise RuntimeError("the env swapped the ego")
        speeds.append(ego.speed)
        progress += float(np.linalg.norm(ego.position - prev))
        arrived = arrived or _arrived(family, base, ego)
        done = terminated or truncated or ego.crashed or arrived
        if family == "merge" and base.time >= _MERGE_MAX_S:
            done = True
    others_crashed = any(v.crashed for v in base.road.vehicles if v is not ego
                         and not (ego.crashed and _touching(v, ego)))
    note = ""
    if ego.crashed:
        others = [v for v in base.road.vehicles if v is not ego and v.crashed]
        if others:
            o = min(others, key=lambda v: np.linalg.norm(v.position - ego.position))
            note = (f"ego {ego.lane_index} v={ego.speed:.1f} | other {o.lane_index} "
                    f"v={o.speed:.1f} at {np.round(ego.position, 1)}")
    env.close()
    if family == "highway":  # no destination: "arrived" = drove the whole episode unharmed
        arrived = not ego.crashed
    return EpisodeResult(
        collided=bool(ego.crashed),
        arrived=bool(arrived),
        mean_speed_mps=float(np.mean(speeds)) if speeds else 0.0,
        progress_m=progress,
        duration_s=float(base.time),
        crash_note=note,
        others_crashed=others_crashed,
    )


def _parse_seeds(text: str) -> range:
    lo, hi = (int(x) for x in text.split(":"))
    if hi <= lo:
        raise ValueError(f"--seeds must be LO:HI with HI > LO, got {text!r}")
    return range(lo, hi)


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0:50", help="seed range LO:HI per family")
    parser.add_argument("--families", default=",".join(FAMILIES))
    parser.add_argument("--drivers", default="idm,yielding")
    parser.add_argument("--sim-hz", type=int, default=10, help="simulation frequency [Hz]")
    parser.add_argument("--quick", action="store_true", help="6 seeds, short highway episodes")
    parser.add_argument("--verbose", action="store_true", help="print each collision")
    args = parser.parse_args(argv)
    families = [f for f in args.families.split(",") if f]
    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"unknown family {f!r}; known: {FAMILIES}")
    drivers = [d for d in args.drivers.split(",") if d]
    for d in drivers:
        if d not in DRIVERS:
            raise ValueError(f"unknown driver {d!r}; known: {tuple(DRIVERS)}")
    seeds = range(0, 6) if args.quick else _parse_seeds(args.seeds)

    print(f"seeds {seeds.start}:{seeds.stop}, sim {args.sim_hz} Hz")
    header = (f"{'family':<13}{'driver':<10}{'collide':>9}{'arrive':>9}{'speed m/s':>11}"
              f"{'progress m':>12}{'s/episode':>11}")
    print(header)
    for family in families:
        for d in drivers:
            t0 = time.perf_counter()
            short = args.quick and family == "highway"  # highway-v0 is the slowest to step
            results = [run_episode(family, s, DRIVERS[d], args.sim_hz,
                                   duration_s=10.0 if short else None,
                                   highway_vehicles=20 if short else None)
                       for s in seeds]
            dt = (time.perf_counter() - t0) / len(results)
            n = len(results)
            col = sum(r.collided for r in results)
            arr = sum(r.arrived for r in results)
            print(f"{family:<13}{d:<10}{col:>4}/{n:<4}{arr:>4}/{n:<4}"
                  f"{np.mean([r.mean_speed_mps for r in results]):>11.2f}"
                  f"{np.mean([r.progress_m for r in results]):>12.1f}{dt:>11.2f}", flush=True)
            if args.verbose:
                for s, r in zip(seeds, results, strict=True):
                    if r.collided:
                        print(f"    seed {s}: {r.crash_note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
