"""What does an agent's mask keep? Its coverage of the expert's path corridor and of the cars.

    python -m pad_sim.diagnostics.mask_coverage --logs DIR --agent sa-nmp [--card CARD] \\
        [--every 4] [--out frames.jsonl]

For every ``--every``-th scored planning frame of each expert log under ``--logs`` (the
benchmark's open-loop frames, :func:`pad_sim.diagnostics.common.log_frames`; judge on **dev**
or **test** logs, never tune on test: ``pad_sim.splits``), the agent's network runs in eval mode
on the frame's raster and its mask (the learned mask, or a static one) is measured against the
frame's labels with :func:`pad_sim.mask_coverage.coverage_regions` and
:func:`pad_sim.mask_coverage.mask_coverage`, the measures every training run logs at validation:

- ``mask_corridor``: the share of the cells within 1.5 m of the expert's 3 s path that the mask
  keeps active; ``mask_corridor_far``: the same for those beyond 10 m from the ego;
- ``mask_actors_now`` / ``mask_actors_future``: the share of the cells inside the other
  vehicles' current boxes / their boxes at any of the 3 s future steps;
- ``mask_sparsity``: the share of all cells inactive.

Prints the values pooled over the cells of every frame, per family and over all; ``--out``
writes one JSON record per frame (``log``, ``family``, ``step``, its coverage; first a header
record with the provenance).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from pad_sim.agents import agent_provenance, make_agent
from pad_sim.diagnostics.common import add_threads_argument, log_frames, set_threads
from pad_sim.episode_log import load
from pad_sim.mask_coverage import MASK_COVERAGE_KEYS, coverage_regions, mask_coverage
from pad_sim.sampler import ego_motion


def frame_masks(agent, log, every: int) -> list[tuple[int, np.ndarray, object]]:
    """``(step, mask (h, w) bool, CoverageRegions)`` of every ``every``-th scored planning
    frame of ``log``, the mask that ``agent``'s network uses on the frame's raster."""
    model, cfg = agent.model, agent.config
    out = []
    for step, obs, info in log_frames(log, every, empty=False):
        x = torch.from_numpy(np.asarray(obs, np.float32))[None]
        ego = torch.tensor([ego_motion(info)], dtype=torch.float32)
        with torch.no_grad():
            mask = model(x, ego_state=ego)["mask"]
        if mask is None:
            raise ValueError(f"{agent.name if hasattr(agent, 'name') else agent}: no mask")
        out.append((int(step), mask[0, 0].numpy() > 0.5,
                    coverage_regions(info["labels"], cfg.grid, tuple(cfg.half_shape))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.mask_coverage",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--logs", required=True, help="folder of expert logs (*.npz, recursive)")
    ap.add_argument("--agent", default="sa-nmp", help="an agent with a mask (default sa-nmp)")
    ap.add_argument("--card", default=None, help="an agent card outside agents/ (optional)")
    ap.add_argument("--every", type=int, default=4, help="every N-th scored planning frame")
    ap.add_argument("--out", default=None, help="write one JSON record per frame here")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    paths = sorted(Path(args.logs).rglob("*.npz"))
    if not paths:
        print(f"mask_coverage: no *.npz logs under {args.logs}", file=sys.stderr)
        return 2
    agent = make_agent(args.agent, **({"card": args.card} if args.card else {}))
    cfg = getattr(agent, "config", None)
    if getattr(agent, "model", None) is None or cfg is None or cfg.mask == "none" \
            or cfg.backbone == "nmp":
        print(f"mask_coverage: {args.agent} has no mask", file=sys.stderr)
        return 2
    agent.model.eval()
    records, by_family = [], {}
    for path in paths:
        log = load(path)
        family = str(log.meta.get("scenario"))
        for step, mask, regions in frame_masks(agent, log, max(1, args.every)):
            by_family.setdefault(family, []).append((mask, regions))
            records.append({"log": str(path), "family": family, "step": step,
                            **mask_coverage([mask], [regions])})
    if not records:
        print("mask_coverage: the logs have no scored planning frame", file=sys.stderr)
        return 2
    groups = {**by_family, "all": [x for v in by_family.values() for x in v]}
    print(f"{args.agent}: mask coverage pooled over the cells of {len(records)} frames")
    print("| family | frames | " + " | ".join(MASK_COVERAGE_KEYS) + " |")
    print("|---|---|" + "---|" * len(MASK_COVERAGE_KEYS))
    for name, rows in groups.items():
        cov = mask_coverage([m for m, _ in rows], [r for _, r in rows])
        cells = [f"{cov[k]:.3f}" if k in cov else "-" for k in MASK_COVERAGE_KEYS]
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        head = {"kind": "header", "agent": args.agent, "logs": str(args.logs),
                "every": args.every, "provenance": agent_provenance(args.agent, args.card)}
        out.write_text("".join(json.dumps(r, default=str) + "\n" for r in [head, *records]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
