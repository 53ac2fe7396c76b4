"""Open-loop L2 at 3 s of training checkpoints (or shipped agents) on a folder of expert logs.

Scores each planner exactly as ``python -m pad_sim.bench --mode open`` does (observe a logged
planning frame, plan, compare with what the expert did in the next 3 s), on every ``--every``-th
scored frame of each log, and pairs it with ``constant-velocity`` on the same frames: mean
difference and a paired bootstrap 95% CI over logs
(:func:`pad_sim.bench.report.paired_differences`), overall and per scenario family. This is
how a checkpoint is judged before it is exported and benchmarked; the logs are a bench run's
``logs/`` folder (its expert logs, re-recorded deterministically by ``--resume``) or any folder
that ``python -m pad_sim.envs.record`` wrote. Judge checkpoints on **dev** logs only
(``pad_sim.splits``: a ``--suite dev`` run's ``logs/``); the main and test suites are for
reported numbers.

    python -m pad_sim.envs.record --scenario all --seeds 500:510 --out results/dev-logs
    python -m pad_sim.diagnostics.open_loop_checkpoints --logs results/dev-logs \\
        --agent dense --checkpoint dense-12k=runs/agents/dense-12k/last.pt --every 2
    python -m pad_sim.diagnostics.open_loop_checkpoints --logs LOGS --agent sa-nmp --limit 4

``--agent NAME`` is a registered agent (shipped card); ``--checkpoint LABEL=PATH`` a training
checkpoint of any learned agent. ``--out FILE`` also writes the per-log records as JSONL
(nothing is written without it).
The last line printed is ``worst_paired_l2_3s_diff_m: <x>`` (the largest mean difference to
constant-velocity over the planners; negative: every planner beats it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pad_sim.agents import make_agent
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sanmp import SANMP
from pad_sim.bench.report import REFERENCE_AGENT, paired_differences
from pad_sim.bench.runner import open_loop_metrics
from pad_sim.config import from_mapping
from pad_sim.diagnostics.common import write_jsonl
from pad_sim.episode_log import load
from pad_sim.train.checkpoint import load_checkpoint, restore_model
from pad_sim.train.dataset import env_config_of

FAMILY_ORDER = ("highway", "merge", "roundabout", "intersection")


def checkpoint_agent(path: str):
    """A learned agent around a training checkpoint (its agent name and model config)."""
    ckpt = load_checkpoint(path)
    model = SANMP(config=from_mapping(ModelConfig, ckpt["model_config"], f"{path} model_config"))
    restore_model(model, ckpt["model"], path)
    return make_agent(ckpt["agent"], model=model)


def score_log(agent, path: Path, every: int) -> dict:
    """Open-loop record (as the bench writes it) of ``agent`` on every ``every``-th frame."""
    log = load(path)
    return {"mode": "open", "scenario": str(log.meta["scenario"]), "seed": int(log.meta["seed"]),
            "status": "ok", "metrics": open_loop_metrics(log, env_config_of(log), agent,
                                                         every=every)}


def mean_l2(records: list[dict]) -> float:
    """Frame-weighted mean L2 at 3 s of open-loop records (as the bench rows weight them)."""
    l2 = np.array([r["metrics"]["l2_3s"] for r in records])
    w = np.array([r["metrics"]["frames"] for r in records])
    return float((l2 * w).sum() / w.sum())


def main(argv: list[str] | None = None) -> float:
    """Score the planners, print the table; returns the worst paired difference [m]."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", required=True, help="folder of expert logs (*.npz)")
    ap.add_argument("--agent", action="append", default=[], help="registered agent (repeat)")
    ap.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH",
                    help="training checkpoint to score under LABEL (repeat)")
    ap.add_argument("--every", type=int, default=1, help="score every N-th scored frame")
    ap.add_argument("--limit", type=int, default=0, help="first N logs only (0: all)")
    ap.add_argument("--out", type=Path, default=None,
                    help="also write the per-log records here (JSONL)")
    args = ap.parse_args(argv)
    if args.every < 1 or args.limit < 0:
        ap.error("--every must be >= 1 and --limit >= 0")
    logs = sorted(Path(args.logs).glob("*.npz"))[: args.limit or None]
    if not logs:
        ap.error(f"--logs {args.logs}: no *.npz expert logs there")
    planners: dict[str, str] = {name: name for name in args.agent}
    for spec in args.checkpoint:
        label, sep, path = spec.partition("=")
        if not sep or not label or not path:
            ap.error(f"--checkpoint wants LABEL=PATH, got {spec!r}")
        planners[label] = path
    if not planners:
        ap.error("name at least one --agent or --checkpoint")

    records = []
    for label in [REFERENCE_AGENT, *planners]:
        source = planners.get(label, label)
        agent = make_agent(source) if source == label else checkpoint_agent(source)
        for path in logs:
            records.append({"agent": label, **score_log(agent, path, args.every)})
        print(f"scored {label} on {len(logs)} logs", file=sys.stderr)
    if args.out is not None:
        write_jsonl(args.out, records)

    families = [f for f in FAMILY_ORDER if any(r["scenario"] == f for r in records)]
    print(f"| planner | L2 at 3 s [m] | all: minus `{REFERENCE_AGENT}` [95% CI] | "
          + " | ".join(f"{f}: minus" for f in families) + " |")
    print("|---|---|---|" + "---|" * len(families))
    paired = {}  # scope (None: all logs, else a family) -> agent -> paired open-loop row
    for scope in [None, *families]:
        subset = [r for r in records if scope is None or r["scenario"] == scope]
        paired[scope] = {d["agent"]: d for d in paired_differences(subset) if d["mode"] == "open"}
    for label in planners:
        cells = [f"{d['diff']:+.2f} [{d['diff_ci_low']:+.2f}, {d['diff_ci_high']:+.2f}]"
                 for d in (paired[scope][label] for scope in [None, *families])]
        mine = [r for r in records if r["agent"] == label]
        print(f"| `{label}` | {mean_l2(mine):.2f} | " + " | ".join(cells) + " |")
    ref = [r for r in records if r["agent"] == REFERENCE_AGENT]
    print(f"`{REFERENCE_AGENT}` L2 at 3 s: {mean_l2(ref):.2f} m "
          f"({int(sum(r['metrics']['frames'] for r in ref))} frames of {len(logs)} logs, "
          f"every {args.every})")
    worst = max(paired[None][label]["diff"] for label in planners)
    print(f"worst_paired_l2_3s_diff_m: {worst:.3f}")
    return float(worst)


if __name__ == "__main__":
    main()
