"""What the diagnostics that run agents on expert logs share: the ``--threads`` option, the
planning frames of a log, and JSONL records."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from pad_sim.bench import metrics as M
from pad_sim.bench.runner import env_config
from pad_sim.envs.frames import FrameCache, observe
from pad_sim.episode_log import EpisodeLog
from pad_sim.train.dataset import without_actors


def add_threads_argument(ap: argparse.ArgumentParser) -> None:
    """``--threads`` (default 1): the torch threads of a diagnostic that runs networks."""
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1, as the benchmark's workers: several threads wait on "
                         "each other for a busy core)")


def set_threads(args: argparse.Namespace) -> None:
    """Apply ``--threads`` (at least 1) to torch."""
    torch.set_num_threads(max(1, args.threads))


def log_frames(log: EpisodeLog, every: int, *, empty: bool = True) -> list[tuple]:
    """``(step, obs, info, obs0, info0)`` of every ``every``-th scored planning frame of ``log``
    (:func:`pad_sim.bench.metrics.open_loop_steps`), observed as it is and with every other
    vehicle deleted (:func:`pad_sim.train.dataset.without_actors`); ``empty=False``:
    ``(step, obs, info)`` only."""
    cfg = env_config(str(log.meta.get("scenario")), {})
    steps = M.open_loop_steps(log)[::every]
    cache = FrameCache()
    if not empty:
        return [(int(step), *observe(log, int(step), cfg, cache)) for step in steps]
    blank, cache0 = without_actors(log), FrameCache()
    return [(int(step), *observe(log, int(step), cfg, cache),
             *observe(blank, int(step), cfg, cache0)) for step in steps]


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The records of a JSONL file (blank lines skipped)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def write_jsonl(path: str | Path, rows: Iterable[dict[str, Any]]) -> Path:
    """Write ``rows`` to ``path`` as JSONL (its folder created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def emit_table(text: str, out: str | Path | None = None) -> None:
    """Print a diagnostic's table and, when ``out`` is given, write it there too."""
    print(text)
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
