"""Plan latency of agents side by side on the golden frame, one torch thread.

    python benchmarks/plan_time.py --agent sa-nmp --agent sa-nmp-driving [--rounds 15]

The frame is :func:`pad_sim.diagnostics.golden_frame.frame` (a checkout's tests/data/golden).
Each round plans once with every agent in turn, so the machine's noise falls on all of them
alike; prints each agent's median over the rounds and its ratio to the first agent's. It prints
only and writes no file.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from pad_sim.agents import make_agent
from pad_sim.diagnostics.golden_frame import frame


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agent", action="append", required=True,
                        help="an agent, a named planner spec or a spec .toml file (repeat)")
    parser.add_argument("--rounds", type=int, default=15, help="Plans per agent.")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    torch.set_num_threads(1)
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
