"""Does every plan the oracle accepts as not wrong-way also pass the events' wrong-way rule?

    python -m pad_sim.diagnostics.oracle_wrong_way --family intersection --seeds 600:640 \\
        [--traffic reactive | --traffic nonreactive --logs DIR] [--set duration_s=10] [--out F]

The oracle (`privileged-cost`) scores wrong way on per-heading lane rasters with margins meant
to sit inside the events' rule (`OracleConfig.lane_halfwidth_m`), so that every plan it accepts
also passes `EventChecker.wrong_way`. This drives it as the benchmark does (the real sampler and
argmin) and, at every plan, checks the chosen candidate's poses at 10 Hz (the dense candidates)
with the events' own `wrong_way`. It counts the plans it accepted (wrong-way term 0) that the
events would flag, the plans it chose although they were wrong-way (term > 0: no other
candidate was better), and whether the episode's wrong-way event fired. Judge on dev seeds
(`pad_sim.splits`). Prints one JSON line per episode and, last, the total; ``--out FILE`` also
writes the episodes' lines there (nothing is written without it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium
import numpy as np

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.agents.oracle import PrivilegedCostAgent
from pad_sim.conventions import STATE_DIM, State
from pad_sim.envs.recorder import parse_set
from pad_sim.geometry import ego_to_world
from pad_sim.sampler import ego_motion


def check_episode(family: str, seed: int, traffic: str, log: str | None,
                  overrides: dict) -> dict:
    """The counts of one episode of ``family`` and ``seed`` (module docstring) in ``traffic``
    (``"nonreactive"`` replays the expert log ``log``), with EnvConfig ``overrides``."""
    kwargs = dict(overrides, **({"log": log} if log else {}))
    env = gymnasium.make("PAD-v0", scenario=family, traffic=traffic, privileged=True, **kwargs)
    obs, info = env.reset(seed=seed)
    checker = env.unwrapped._checker
    agent = PrivilegedCostAgent()
    agent.reset(info)
    plans = missed = chosen_wrong = fired = 0
    first_missed = None
    done = False
    while not done:
        plan = agent.act(obs, info)
        best = int(np.argmin(plan.candidate_costs))
        scene = info["scene"]
        speed, curvature = ego_motion(info)
        dense = agent.dense_sampler.sample_detailed(
            speed, curvature, length_m=float(scene.ego[State.LENGTH])).poses[best]
        world = ego_to_world(dense[:, :2], scene.ego_xy, scene.ego_heading)
        row = np.zeros(STATE_DIM)
        flagged = False
        for (x, y), h in zip(world, dense[:, 2] + scene.ego_heading, strict=True):
            row[State.X], row[State.Y], row[State.HEADING] = x, y, h
            if checker.wrong_way(row):
                flagged = True
                break
        accepted = plan.cost_terms["wrong_way"][best] == 0
        missed += int(flagged and accepted)
        chosen_wrong += int(not accepted)
        if flagged and accepted and first_missed is None:
            first_missed = plans
        plans += 1
        obs, _, terminated, truncated, info = env.step(plan.trajectory.astype(np.float32))
        done = terminated or truncated
        fired = max(fired, int(info["events"]["wrong_way"]))
    env.close()
    return {"family": family, "seed": seed, "traffic": traffic, "plans": plans,
            "accepted_but_flagged": missed, "first_accepted_but_flagged": first_missed,
            "chosen_wrong_way": chosen_wrong, "wrong_way_event": fired}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", default="intersection")
    ap.add_argument("--seeds", default="600:610", help="A:B (B excluded)")
    ap.add_argument("--traffic", choices=("reactive", "nonreactive"), default="reactive")
    ap.add_argument("--logs", type=Path, help="nonreactive: folder of <family>-<seed>.npz logs")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="EnvConfig override (a JSON value), e.g. duration_s=10")
    ap.add_argument("--out", type=Path, help="JSONL file of the episodes")
    args = ap.parse_args(argv)
    if args.traffic == "nonreactive" and args.logs is None:
        ap.error("--traffic nonreactive needs --logs (the expert logs it replays)")
    a, b = (int(x) for x in args.seeds.split(":"))
    overrides = parse_set(args.set)
    rows = []
    for seed in range(a, b):
        log = str(args.logs / f"{args.family}-{seed}.npz") if args.logs else None
        rows.append(check_episode(args.family, seed, args.traffic, log, overrides))
        print(json.dumps(rows[-1]), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    total = {k: sum(r[k] for r in rows) for k in
             ("plans", "accepted_but_flagged", "chosen_wrong_way", "wrong_way_event")}
    print(f"episodes {len(rows)}: " + ", ".join(f"{k} {v}" for k, v in total.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
