"""Plan latency of agents side by side on the golden frame (tests/data/golden), one torch thread.

Each round plans once with every agent in turn, so the machine's noise falls on all of them
alike; prints each agent's median over the rounds and its ratio to the first agent's::

    python benchmarks/plan_time.py --agent sa-nmp@v4 --agent sa-nmp@v7 \
        --agent sa-nmp+forecast10o10@v7

Measured with that command (2-core CPU, 15 rounds): a v7 agent on its own cost plans in v4's
time (sa-nmp 12.5 against 12.4 ms, ratio 1.00), as the planner skips the occupancy header it
does not use; before the skip it took 15.5 ms. With the probabilities in its cost it takes 17.9
ms (1.44): the header and the added term.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.agents.golden


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agent", action="append", required=True, help="Agent spec (repeat).")
    parser.add_argument("--rounds", type=int, default=15, help="Plans per agent.")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    torch.set_num_threads(1)
    from pad_sim.agents import make_agent
    from tests.agents.golden import frame

    obs, info = frame()
    agents = {spec: make_agent(spec) for spec in args.agent}
    for agent in agents.values():  # warm up: first-call allocations, the raster contract check
        agent.reset(info)
        agent.plan(obs, info)
    times: dict[str, list[float]] = {spec: [] for spec in agents}
    for _ in range(args.rounds):
        for spec, agent in agents.items():
            t0 = time.perf_counter()
            agent.plan(obs, info)
            times[spec].append(time.perf_counter() - t0)
    first = statistics.median(times[args.agent[0]])
    print("| agent | plan [ms], median | ratio to the first |\n|---|---|---|")
    for spec, t in times.items():
        med = statistics.median(t)
        print(f"| `{spec}` | {1e3 * med:.1f} | {med / first:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
