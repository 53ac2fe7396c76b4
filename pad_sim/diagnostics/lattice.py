"""Does the learned cost carry a fixed pixel lattice? Its phase pattern, per agent.

    python -m pad_sim.diagnostics.lattice --agent dense --agent sa-nmp [--card CARD.toml] \\
        [--logs DIR] [--every 8] [--slice -1] [--out rows.jsonl] [--table table.md]

For each agent (anything :func:`pad_sim.agents.make_agent` takes: a name, ``NAME@vK``, a planner
spec; and each ``--card``, an agent card outside ``agents/``, e.g. an export of a training run
with ``--out-dir``), its planner runs on the golden frame
(:mod:`pad_sim.diagnostics.golden_frame`) and, with ``--logs``, on every ``--every``-th scored
planning frame of each expert log there (judge on **dev** logs; ``pad_sim.splits``). On each
frame the learned cost volume's ``--slice`` (default the last, 3 s) is measured by
:func:`pad_sim.cost_diagnostics.lattice_ratio`: the standard deviation of the slice's 4 x 4
phase pattern over the slice's own. The table gives the golden
frame's ratio, and the median and 90th percentile over the log frames, per family and over all.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

from pad_sim.agents import agent_provenance, make_agent
from pad_sim.cost_diagnostics import lattice_ratio
from pad_sim.diagnostics import golden_frame
from pad_sim.diagnostics.common import (
    add_threads_argument,
    emit_table,
    log_frames,
    set_threads,
    write_jsonl,
)
from pad_sim.episode_log import load


def learned_slice(agent, obs: np.ndarray, info: dict, index: int = -1) -> np.ndarray:
    """The ``index`` time slice ``(H, W)`` of the cost volume ``agent``'s network predicts on a
    frame: the learned cost (:attr:`~pad_sim.agents.base.Plan.learned_cost_volume`), or the plan's
    cost volume for a planner that scores the learned cost alone. ``ValueError`` for an agent
    without a cost volume."""
    agent.reset(info)
    plan = agent.plan(obs, info)
    volume = plan.learned_cost_volume if plan.learned_cost_volume is not None \
        else plan.cost_volume
    if volume is None:
        raise ValueError(f"lattice: agent {getattr(agent, 'name', agent)!r} has no cost volume")
    return np.asarray(volume, dtype=np.float64)[index]


def _quantiles(values: list[float]) -> str:
    if not values:
        return "- | -"
    return f"{np.median(values):.3f} | {np.quantile(values, 0.9):.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.lattice",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--agent", action="append", default=[],
                    help="an agent, NAME@vK or planner spec (repeatable)")
    ap.add_argument("--card", action="append", default=[],
                    help="an agent card .toml outside agents/ (repeatable)")
    ap.add_argument("--logs", default=None, help="folder of expert logs (*.npz, recursive)")
    ap.add_argument("--every", type=int, default=8, help="every N-th scored planning frame")
    ap.add_argument("--slice", type=int, default=-1, help="time slice of the cost (-1: 3 s)")
    ap.add_argument("--out", default=None, help="write one JSON record per frame here")
    ap.add_argument("--table", default=None, help="write the table here too")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    if not args.agent and not args.card:
        ap.error("name at least one --agent or --card")
    agents = [(name, name, None) for name in args.agent]
    for card in args.card:
        try:
            network = str(tomllib.loads(Path(card).read_text())["agent"])
        except (OSError, KeyError, tomllib.TOMLDecodeError) as e:
            print(f"lattice: --card {card}: not an agent card ({e})", file=sys.stderr)
            return 2
        agents.append((card, network, card))
    paths = sorted(Path(args.logs).rglob("*.npz")) if args.logs else []
    if args.logs and not paths:
        print(f"lattice: no *.npz logs under {args.logs}", file=sys.stderr)
        return 2
    frames = [(str(golden_frame.LOG), "golden", golden_frame.STEP, *golden_frame.frame())]
    for path in paths:
        log = load(path)
        family = str(log.meta.get("scenario"))
        frames += [(str(path), family, step, obs, info)
                   for step, obs, info in log_frames(log, max(1, args.every), empty=False)]
    records = [{"kind": "header", "logs": args.logs, "every": args.every, "slice": args.slice,
                "agents": {label: agent_provenance(name, card) for label, name, card in agents}}]
    families = sorted({f for _, f, *_ in frames if f != "golden"})
    lines = [f"Lattice ratio of the learned cost's slice {args.slice} (phase-pattern std over "
             f"the slice's std; 0: no lattice): the golden frame, then median | 90th percentile "
             f"over {len(frames) - 1} log frames", "",
             "| agent | golden | " + " | ".join(f"{f} median | {f} p90" for f in
                                              [*families, "all"]) + " |",
             "|---|---|" + "---|---|" * (len(families) + 1)]
    for label, name, card in agents:
        agent = make_agent(name, **({"card": card} if card else {}))
        ratios: dict[str, list[float]] = {}
        for path, family, step, obs, info in frames:
            ratio = lattice_ratio(learned_slice(agent, obs, info, args.slice))
            ratios.setdefault(family, []).append(ratio)
            records.append({"agent": label, "log": path, "family": family, "step": int(step),
                            "lattice_ratio": ratio})
        logged = [r for f, v in ratios.items() if f != "golden" for r in v]
        cells = [_quantiles(ratios.get(f, [])) for f in families] + [_quantiles(logged)]
        lines.append(f"| {label} | {ratios['golden'][0]:.3f} | " + " | ".join(cells) + " |")
    emit_table("\n".join(lines), args.table)
    if args.out:
        write_jsonl(args.out, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
