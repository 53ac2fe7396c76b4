"""Does a planner's cost respond to the car ahead? One closed-loop episode, plan by plan.

    python -m pad_sim.diagnostics.lead_response --agent dense@v8 --scenario highway --seed 502
    python -m pad_sim.diagnostics.lead_response --agent dense --seed 502 --out lead.jsonl

The agent drives one reactive episode of the dev suite's settings (``--duration`` s; dev seeds
only, ``pad_sim.splits``: a diagnosis is not run on test or final seeds). At every plan it
prints, and with ``--out`` writes as JSONL (with the agent's provenance):

- ``gap_m``: the distance to the nearest other car ahead in the ego's lane (centre x > 0,
  ``|y| < LANE_HALF_M`` in the ego frame; the labels' current boxes), and ``closing_mps``, how
  fast it shrank since the previous plan;
- ``chosen_x3_m``: how far the chosen candidate goes in 3 s, against ``cruise_x3_m`` (the ego's
  speed times 3 s: what holding the speed would give) and the share of the grid's forward
  extent it reaches (``beyond_grid``: the 3 s waypoint lies past ``x_max_m``, where a learned
  cost volume is read at its border);
- ``chosen_cost``, ``best_braking_cost``: the chosen candidate's cost and the cheapest among
  candidates that brake (3 s travel at least ``BRAKING_M`` short of the cruise), and their
  difference ``braking_premium`` (> 0: braking costs more than the chosen plan).

A cost that responds to the car ahead makes braking cheaper as the gap closes
(``braking_premium`` falls to 0 and the chosen candidate brakes); a flat premium while the gap
closes is a cost that does not see the car. Findings: docs/failure-taxonomy.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.agents import agent_provenance, agent_view, make_agent
from pad_sim.splits import split_of

__all__ = ["BRAKING_M", "LANE_HALF_M", "lead_gap", "main", "plan_row", "run"]

LANE_HALF_M = 2.0
"""A car is in the ego's lane if its centre is within this of the ego's x axis [m]."""
BRAKING_M = 5.0
"""A candidate brakes if it travels at least this much less than the cruise in 3 s [m]."""


def lead_gap(boxes: np.ndarray) -> float:
    """The centre distance [m] to the nearest car ahead in the ego's lane, from ego-frame boxes
    ``(A, 5)`` (x, y, heading, length, width); inf when there is none."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    ahead = (b[:, 0] > 0.0) & (np.abs(b[:, 1]) < LANE_HALF_M)
    return float(b[ahead, 0].min()) if ahead.any() else float("inf")


def plan_row(candidates: np.ndarray, costs: np.ndarray, speed_mps: float, x_max_m: float
             ) -> dict[str, float]:
    """The chosen candidate (the argmin of ``costs``) against holding the speed and against the
    cheapest braking candidate (module docstring)."""
    x3 = np.asarray(candidates)[:, -1, 0]
    costs = np.asarray(costs, dtype=np.float64)
    i = int(np.argmin(costs))
    cruise = 3.0 * float(speed_mps)
    braking = x3 <= cruise - BRAKING_M
    best_braking = float(costs[braking].min()) if braking.any() else float("nan")
    return {"chosen_x3_m": float(x3[i]), "cruise_x3_m": cruise,
            "beyond_grid": bool(x3[i] > x_max_m), "chosen_cost": float(costs[i]),
            "best_braking_cost": best_braking,
            "braking_premium": best_braking - float(costs[i])}


def run(agent_name: str, scenario: str, seed: int, duration_s: float) -> list[dict[str, Any]]:
    """One reactive episode: a row per plan (module docstring)."""
    torch.set_num_threads(1)
    agent = make_agent(agent_name)
    env = gym.make("PAD-v0", scenario=scenario, traffic="reactive", duration_s=duration_s)
    obs, info = env.reset(seed=seed)
    agent.reset(agent_view(info, agent))
    x_max = float(env.unwrapped.cfg.grid.x_max_m)
    rows, done = [], False
    while not done:
        plan = agent.act(obs, info)
        if plan.candidates is None or plan.candidate_costs is None:
            raise ValueError(f"{agent_name} plans without sampled candidates: nothing to compare")
        gap = lead_gap(info["labels"]["actor_boxes"])
        closing = float("nan")
        if rows and np.isfinite(gap) and np.isfinite(rows[-1]["gap_m"]):
            closing = (rows[-1]["gap_m"] - gap) / (float(info["time_s"]) - rows[-1]["time_s"])
        rows.append({"time_s": float(info["time_s"]), "speed_mps": float(info["ego_speed_mps"]),
                     "gap_m": gap, "closing_mps": closing,
                     **plan_row(plan.candidates, plan.candidate_costs, info["ego_speed_mps"],
                                x_max)})
        obs, _, term, trunc, info = env.step(plan.trajectory)
        done = term or trunc
    rows[-1]["events"] = {k: float(v) for k, v in info["events"].items()}
    env.close()
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.lead_response",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--agent", required=True, help="what make_agent takes (NAME, NAME@vK, spec)")
    ap.add_argument("--scenario", default="highway")
    ap.add_argument("--seed", type=int, required=True, help="a dev seed (500 - 999)")
    ap.add_argument("--duration", type=float, default=30.0, help="episode length [s] (dev's "
                    "highway: 30)")
    ap.add_argument("--out", help="write the rows as JSONL here")
    args = ap.parse_args(argv)
    if split_of(args.seed) != "dev":
        print(f"lead_response: seed {args.seed} is in the {split_of(args.seed)!r} split; "
              f"diagnose on dev seeds only (500 - 999)", file=sys.stderr)
        return 2
    try:
        rows = run(args.agent, args.scenario, args.seed, args.duration)
    except ValueError as e:
        print(f"lead_response: {e}", file=sys.stderr)
        return 2
    print(f"{args.agent}, {args.scenario} seed {args.seed}, reactive")
    print("   t [s]  v [m/s]  gap [m]  closing [m/s]  chosen 3 s [m]  cruise 3 s [m]  "
          "premium of braking")
    for r in rows:
        print(f"  {r['time_s']:6.1f} {r['speed_mps']:8.1f} {r['gap_m']:8.1f} "
              f"{r['closing_mps']:14.1f} {r['chosen_x3_m']:14.1f}"
              f"{'*' if r['beyond_grid'] else ' '} {r['cruise_x3_m']:14.1f} "
              f"{r['braking_premium']:18.2f}")
    print("  (* the 3 s waypoint lies beyond the grid's forward edge)")
    print(f"  events: {rows[-1]['events']}")
    if args.out:
        prov = agent_provenance(args.agent)
        Path(args.out).write_text("".join(json.dumps({**r, "agent": args.agent,
                                                      "scenario": args.scenario,
                                                      "seed": args.seed, "provenance": prov})
                                          + "\n" for r in rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
