"""Sweep the forecast cost of learned agents in one benchmark run (judge on dev).

    python benchmarks/forecast_sweep.py --weights 1,3,10 --growths 0,1 --agents sa-nmp,dense -- \\
        --agent constant-velocity --suite dev --mode closed-reactive --out /tmp/fc/dev_reactive

Adds, for every agent, weight and margin growth, the variant ``NAME+forecastW`` (growth 0) or
``NAME+forecastWgG`` (:class:`pad_sim.agents.forecast_cost.ForecastCost` with ``weight = W``
and ``growth_mps = G``, the other fields at their defaults; the names are parsed by
:func:`pad_sim.agents.versions.planner_variant`, so any backend builds them), and the agents
themselves, to the arguments after ``--``, and runs ``python -m pad_sim.bench`` with them. The
records of the variants name the agents' own cards.
"""

from __future__ import annotations

import argparse
import sys

from pad_sim.bench.cli import main as bench_main


def variant_names(agents: list[str], weights: list[str], growths: list[str]) -> list[str]:
    """Each agent, then its variants in the order of ``weights`` x ``growths``."""
    names = []
    for name in agents:
        names.append(name)
        for w in weights:
            for g in growths:
                names.append(f"{name}+forecast{w}" + ("" if float(g) == 0 else f"g{g}"))
    return names


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="1,3,10", help="comma-separated weights")
    ap.add_argument("--growths", default="0",
                    help="comma-separated margin growths [m per s of horizon]")
    ap.add_argument("--agents", default="sa-nmp,dense", help="comma-separated learned agents")
    args = ap.parse_args(own)
    names = variant_names(args.agents.split(","), args.weights.split(","),
                          args.growths.split(","))
    return bench_main([*rest, *(x for n in names for x in ("--agent", n))])


if __name__ == "__main__":
    raise SystemExit(main())
