"""Sweep the forecast-cost weight of learned agents in one benchmark run (judge on dev).

    python benchmarks/forecast_sweep.py --weights 1,3,10 --agents sa-nmp,dense -- \\
        --agent constant-velocity --suite dev --mode closed-reactive --out /tmp/fc/dev_reactive

Registers ``NAME+forecastW`` (:class:`pad_sim.agents.forecast_cost.ForecastCost` with
``weight = W``, the other fields at their defaults) for every agent and weight, adds them and
the agents themselves to the arguments after ``--``, and runs ``python -m pad_sim.bench`` with
them in this process: the extra names exist only here, so only ``--backend inline`` (the
default) can run them. The records of the variants name the agents' own cards.
"""

from __future__ import annotations

import argparse
import sys

from pad_sim.agents.base import register_agent
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.bench.cli import main as bench_main


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="1,3,10", help="comma-separated weights")
    ap.add_argument("--agents", default="sa-nmp,dense", help="comma-separated learned agents")
    args = ap.parse_args(own)
    if "--backend" in rest and rest[rest.index("--backend") + 1:][:1] != ["inline"]:
        ap.error("the NAME+forecastW agents exist only in this process: use --backend inline")
    names = []
    for name in args.agents.split(","):
        names.append(name)
        for w in args.weights.split(","):
            variant = f"{name}+forecast{w}"
            register_agent(variant, "pad_sim.agents.learned:make_learned", name=name,
                           forecast_cost=ForecastCost(weight=float(w)))
            names.append(variant)
    return bench_main([*rest, *(x for n in names for x in ("--agent", n))])


if __name__ == "__main__":
    raise SystemExit(main())
