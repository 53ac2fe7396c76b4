"""The dense models at an agent's compute: issue 30's equal-compute controls.

    python -m pad_sim.diagnostics.matched_compute --records RUN/records.jsonl --agent sa-nmp
    python -m pad_sim.diagnostics.matched_compute --target-gflops 0.25 --agent dense

The target is an agent's mean total GFLOPs per own-cost plan: ``total_gflops`` of its benchmark
records (backbone, mask-aware, plus its mask net; the mean over its ``ok`` records' per-episode
means, every mode in the file) plus its planning header's FLOPs, the one header an own-cost
plan runs (docs/attention-study.md: "backbone, heads and SA-NMP's mask net"). ``--target-gflops``
gives the first part directly. The candidates (:func:`pad_sim.agents.flops.dense_candidates`)
are dense cross-scale models built from the agent's card: reduced width (``width`` and
``branch_width`` together, every width from 4) and reduced depth. It prints each candidate, the
nearest of each kind and whether it is within the study's +-5% of the target, and writes the
same as JSON with ``--out``. Nothing is trained here.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from pad_sim.agents import make_agent
from pad_sim.agents.flops import dense_candidates, nearest_dense, planning_header_flops
from pad_sim.bench.records import read_records

TOLERANCE = 0.05
"""The attention study's matching tolerance (docs/attention-study.md): within +-5% of the target."""


def records_gflops(path: str | Path, agent: str) -> tuple[float, int]:
    """Mean ``stats.total_gflops`` of ``agent``'s ok records in ``path`` and how many there are
    (``ValueError`` when it has none)."""
    values = [float(r["stats"]["total_gflops"]) for r in read_records(path)
              if r.get("agent") == agent and r.get("status") == "ok"
              and "total_gflops" in (r.get("stats") or {})]
    if not values:
        raise ValueError(f"{path}: no ok records of agent {agent!r} with stats.total_gflops")
    return statistics.fmean(values), len(values)


def match(agent: str, plan_gflops: float) -> dict:
    """The candidates built from ``agent``'s card, the target (``plan_gflops`` plus the agent's
    planning header) and the nearest reduced-width and reduced-depth dense models."""
    model = make_agent(agent).model
    target = plan_gflops + planning_header_flops(model) / 1e9
    candidates = dense_candidates(model.config)
    result = {"agent": agent, "plan_gflops": plan_gflops, "target_gflops": target,
              "tolerance": TOLERANCE, "candidates": [vars(c) for c in candidates]}
    for kind in ("width", "depth"):
        best = nearest_dense(candidates, target, kind)
        gap = best.gflops / target - 1.0
        result[f"nearest_{kind}"] = {**vars(best), "gap": gap,
                                     "within_tolerance": abs(gap) <= TOLERANCE,
                                     "model_flags": best.model_flags}
    return result


def table(result: dict) -> str:
    lines = [f"target: {result['target_gflops']:.4f} GFLOPs per plan ({result['agent']}: "
             f"{result['plan_gflops']:.4f} backbone + mask net, plus its planning header)",
             "", "| kind | width | branch width | depth | GFLOPs | vs target |",
             "|---|---:|---:|---:|---:|---:|"]
    for c in result["candidates"]:
        lines.append(f"| {c['kind']} | {c['width']} | {c['branch_width']} | {c['depth']} | "
                     f"{c['gflops']:.4f} | {c['gflops'] / result['target_gflops'] - 1:+.1%} |")
    lines.append("")
    for kind in ("width", "depth"):
        b = result[f"nearest_{kind}"]
        ok = "within" if b["within_tolerance"] else "OUTSIDE"
        lines.append(f"nearest reduced-{kind} dense: {' '.join(b['model_flags'])} "
                     f"({b['gflops']:.4f} GFLOPs, {b['gap']:+.1%}: {ok} +-{TOLERANCE:.0%})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.matched_compute",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agent", required=True, help="the agent whose compute is matched (its "
                    "card builds the candidates): a name or NAME@vK")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--records", help="a benchmark run's records.jsonl (or .gz)")
    src.add_argument("--target-gflops", type=float, help="backbone + mask-net GFLOPs per plan")
    ap.add_argument("--records-agent", default=None,
                    help="the agent label in the records (default: --agent)")
    ap.add_argument("--out", default=None, help="also write the result as JSON here")
    args = ap.parse_args(argv)
    try:
        if args.records:
            plan, n = records_gflops(args.records, args.records_agent or args.agent)
        else:
            if not args.target_gflops > 0:
                raise ValueError(f"--target-gflops must be > 0, got {args.target_gflops}")
            plan, n = args.target_gflops, 0
        result = match(args.agent, plan)
    except ValueError as e:
        ap.error(str(e))
    result["records"] = {"path": args.records, "count": n}
    print(table(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
