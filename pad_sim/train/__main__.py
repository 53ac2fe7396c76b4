"""``python -m pad_sim.train --agent sa-nmp --logs data/logs --out runs/sa-nmp ...``

See :class:`pad_sim.train.loop.TrainArgs` (or ``--help``) for every argument. Runs unchanged
under ``torchrun --nproc_per_node=2 -m pad_sim.train ...`` (DDP, gloo on CPU).
"""

from __future__ import annotations

import sys

from pad_sim.cli_args import parse
from pad_sim.train.checkpoint import CheckpointError
from pad_sim.train.loop import NonFiniteLossError, TrainArgs, train


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse(TrainArgs, argv, prog="python -m pad_sim.train")
        train(args)
    except (CheckpointError, NonFiniteLossError, ValueError) as e:
        print(f"pad_sim.train: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
