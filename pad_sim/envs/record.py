"""Record expert logs: parallel, resumable, with per-seed traffic variation and perturbed starts.

``python -m pad_sim.envs.record --scenario intersection --seeds 0:20 --out data/logs``

The command line of :func:`pad_sim.envs.recorder.record` (the library).

For each seed the ego is driven by its own expert (``privileged=True``: each planning step's
``info["expert_plan"]`` is the action, tracked like any plan) among reactive traffic, and the
episode is written with :meth:`EpisodeLog.save` as ``<out>/<scenario>_<seed:05d>.npz``.
Episodes in which the expert collided are left out of the dataset (not written; a small
``<scenario>_<seed:05d>.left_out.json`` marks them so a resumed run does not redo them); the
count left out and the expert's collision rate are printed and written to
``<out>/record_<scenario>.json``. Replaying a log with ``traffic="nonreactive"`` and the logged
plans as actions reproduces the logged ego states exactly.

- ``--workers N``: N spawned worker processes (:func:`pad_sim.parallel.run_tasks`); the
  files do not depend on N (each episode is a pure function of scenario, seed and settings).
- Resume: a seed whose log (or left-out marker) already exists and loads is skipped; a corrupt
  or truncated one is recorded again. Files are written under a temporary name and renamed, so
  a killed recorder loses at most the episodes in flight; re-run the same command to finish.
  The summary counts every seed of the command, skipped ones included. A folder whose existing
  logs were recorded with other settings is refused (use another ``--out``). One recorder per
  folder and scenario at a time.
- ``--set KEY=VALUE``: an EnvConfig override for every seed (JSON value; ``a.b=v`` sets the
  nested ``b`` of table ``a``, e.g. ``drivers.aggressive=0.5``).
- ``--vary KEY=LO:HI`` (uniform; integers if both bounds are) or ``--vary KEY=A,B,C`` (one of):
  a per-seed override drawn from the seed (its own stream per key), e.g. traffic density and
  driver mix: ``--vary density=0.7:1.6 --vary drivers.aggressive=0:0.6``.
- ``--perturb-share F``: the share of seeds (chosen from the seed) whose ego starts perturbed
  (EnvConfig ``ego_perturbation``: off the lane centre, turned, at the wrong speed;
  :data:`pad_sim.envs.recorder.PERTURBATION` unless ``--set ego_perturbation.KEY=...`` changes
  it); the other seeds are recorded exactly as without the option. The applied offsets are in
  the log's ``meta["perturbation"]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pad_sim.envs.config import SCENARIOS
from pad_sim.envs.recorder import Plan, Vary, parse_seeds, parse_set, record


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m pad_sim.envs.record", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, help=f"one of {', '.join(SCENARIOS)}, or all")
    p.add_argument("--seeds", default="0:20", help="seed range a:b (b excluded) or a,b,c")
    p.add_argument("--out", default="data/logs", type=Path, help="output folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="EnvConfig override (JSON value), e.g. --set duration_s=5")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=LO:HI|A,B,C",
                   help="per-seed EnvConfig override drawn from the seed, e.g. density=0.7:1.6")
    p.add_argument("--perturb-share", type=float, default=0.0, metavar="F",
                   help="share of seeds whose ego starts perturbed (0 = none)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    scenarios = SCENARIOS if args.scenario == "all" else (args.scenario,)
    try:
        overrides = parse_set(args.set)
        vary = [Vary.parse(v) for v in args.vary]
        seeds = parse_seeds(args.seeds)
        for scenario in scenarios:  # every setting checked before the first episode
            Plan(scenario, overrides, tuple(vary), args.perturb_share)
    except ValueError as e:
        p.error(str(e))
    failures = []
    for scenario in scenarios:
        try:
            s = record(scenario, seeds, args.out, workers=args.workers, vary=vary,
                       perturb_share=args.perturb_share, progress=not args.no_progress,
                       **overrides)
        except ValueError as e:
            p.error(str(e))
        except RuntimeError as e:  # some seeds failed; the others are written
            failures.append(str(e))
            s = json.loads((args.out / f"record_{scenario}.json").read_text())
        print(f"{scenario}: {s['written']}/{s['seeds']} logs written to {args.out}, "
              f"{s['left_out_expert_collided']} left out (expert collided: seeds "
              f"{s['left_out_seeds']}), expert collision rate {s['expert_collision_rate']:.3f}; "
              f"episodes with off-road {s['expert_off_road_episodes']}, lane violation "
              f"{s['expert_lane_violation_episodes']}, route complete "
              f"{s['expert_route_complete_episodes']}; {s['frames']} frames; "
              f"{s['recorded_now']} recorded now, {s['skipped_existing']} skipped (existing)")
    if failures:
        print("\n".join(failures), file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
