"""Sweep the forecast cost of learned agents in one benchmark run (judge on dev).

    python -m pad_sim.diagnostics.forecast_sweep --weights 1,3,10 --growths 0,1 \\
        --agents sa-nmp,dense -- --agent constant-velocity --suite dev --mode closed-reactive \\
        --out results/forecast-sweep

For every agent, weight W and margin growth G it writes the planner spec ``NAME-forecastW``
(growth 0) or ``NAME-forecastWgG``: the agent's shipped weights with
:class:`pad_sim.agents.forecast_cost.ForecastCost` at ``weight = W`` and ``growth_mps = G`` (the
other fields at their defaults; the map term off), as ``<out>/planners/<spec>.toml``, where
``<out>`` is the benchmark's ``--out`` after ``--`` (required). It then runs
``python -m pad_sim.bench`` with the arguments after ``--``, the agents themselves and every
spec file: the run writes only into ``<out>``, and its records key on the spec names and carry
each spec in full.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pad_sim.agents import PlannerSpec
from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.bench.cli import main as bench_main
from pad_sim.train.export import to_toml


def variant_specs(agents: list[str], weights: list[float], growths: list[float]
                  ) -> list[PlannerSpec]:
    """The specs of every agent, in the order of ``weights`` x ``growths``."""
    return [PlannerSpec(name=f"{name}-forecast{w:g}" + (f"g{g:g}" if g else ""), network=name,
                        description=f"{name}'s weights; its forecast boxes in the cost at weight "
                                    f"{w:g}, growing by {g:g} m/s",
                        forecast=ForecastCost(weight=w, growth_mps=g))
            for name in agents for w in weights for g in growths]


def write_specs(specs: list[PlannerSpec], folder: Path) -> list[Path]:
    """Write each spec to ``folder/<name>.toml`` (the folder made); returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for spec in specs:
        path = folder / f"{spec.name}.toml"
        path.write_text(to_toml(spec.to_dict()))
        paths.append(path)
    return paths


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}"
                                         ) from None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 usage="%(prog)s [options] -- BENCHMARK ARGUMENTS (with --out)")
    ap.add_argument("--weights", default="1,3,10", type=_floats, help="comma-separated weights")
    ap.add_argument("--growths", default="0", type=_floats,
                    help="comma-separated margin growths [m per s of horizon]")
    ap.add_argument("--agents", default="sa-nmp,dense", help="comma-separated learned agents")
    args = ap.parse_args(own)
    bench = argparse.ArgumentParser(add_help=False)
    bench.add_argument("--out", default="")
    out = bench.parse_known_args(rest)[0].out
    if not out:
        ap.error("give the benchmark an --out after -- (the run and its spec files go there)")
    agents = [a for a in args.agents.split(",") if a]
    specs = variant_specs(agents, args.weights, args.growths)
    paths = write_specs(specs, Path(out) / "planners")
    names = [*agents, *(str(p) for p in paths)]
    return bench_main([*rest, *(x for n in names for x in ("--agent", n))])


if __name__ == "__main__":
    raise SystemExit(main())
