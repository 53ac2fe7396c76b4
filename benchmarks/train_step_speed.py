"""Training step cost on this CPU: bf16 autocast against fp32, and the data side.

For one learned agent (default ``dense``) it builds the training task as ``python -m
pad_sim.train`` does, takes one batch of real frames from a log folder, and times, side by side
in one run (interleaved, one torch thread, medians over repeats):

- ``fp32``: forward + loss + backward + Adam step, as ``--bf16 off``;
- ``bf16``: the same under CPU bf16 autocast, as ``--bf16 on``;
- ``sample``: one ``FrameDataset`` sample (raster, labels, negatives and their violation flags),
  logs already loaded, what ``--workers 0`` adds per sample;
- ``cached``: the same sample read back from a ``--frame-cache``
  (:mod:`pad_sim.train.frame_cache`, in a temporary folder), as every run after the first reads
  it; each is checked equal to the sample made.

It prints whether the CPU has native bf16 (``pad_sim.train.loop.cpu_has_native_bf16``, what
``--bf16 auto`` follows), ``cached_over_made: <ratio>`` and, last, ``bf16_over_fp32: <ratio>``
(above 1: autocast is slower).

    python benchmarks/train_step_speed.py --logs LOGS [--agent dense] [--repeats 5]
        [--model KEY=VALUE ...] [--loss KEY=VALUE ...] [--channels-last auto|on|off]

``--model`` / ``--loss`` are ``python -m pad_sim.train``'s own overrides (a recipe's flags, e.g.
the scratch chain's occupancy header and sparsity target); ``--channels-last`` as its flag
(``auto``: the agent's ``fast_paths``).

It prints only and writes no file (the training task is built in memory).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pad_sim.train import tasks
from pad_sim.train.dataset import FrameDataset, collate, load_log, raster_spec, split_logs
from pad_sim.train.loop import TrainArgs, cpu_has_native_bf16


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", type=Path, required=True, help="a folder of expert logs")
    ap.add_argument("--agent", default="dense")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--negatives", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--model", action="append", default=[], metavar="KEY=VALUE",
                    help="a ModelConfig override, as python -m pad_sim.train --model")
    ap.add_argument("--loss", action="append", default=[], metavar="KEY=VALUE",
                    help="a LossConfig override, as python -m pad_sim.train --loss")
    ap.add_argument("--channels-last", choices=("auto", "on", "off"), default="auto",
                    help="channels-last memory format (auto: the agent's fast_paths)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    train_args = TrainArgs(agent=args.agent, logs=str(args.logs), out="/tmp/unused", steps=1,
                           batch_size=args.batch_size, workers=0, threads=1, progress=False,
                           model=tuple(args.model),
                           loss=(f"num_negatives={args.negatives}", *args.loss))
    logs, _ = split_logs(args.logs, train_args.val_every_nth_seed)
    logs = logs[:: max(1, len(logs) // 20)]
    task = tasks.build_task(train_args, raster_spec(logs))
    ds = FrameDataset(logs, num_negatives=args.negatives, seed=0, targets=task.targets,
                      loss_config=task.loss_config, with_negatives=task.needs_negatives)
    for p in logs:
        load_log(p)
    picks = np.random.default_rng(0).integers(0, len(ds), args.batch_size * (args.repeats + 1))
    batch = collate([ds[int(i)] for i in picks[: args.batch_size]])  # also warms the caches
    cl = {"on": True, "off": False}.get(args.channels_last, task.fast_paths[1])
    model = task.model.to(memory_format=torch.channels_last) if cl else task.model
    opt = torch.optim.Adam(model.parameters(), 1e-4)

    def step(bf16: bool) -> float:
        t = time.perf_counter()
        loss, _ = task.step(model, batch, autocast=bf16, channels_last=cl)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return time.perf_counter() - t

    step(False), step(True)  # warm-up
    times: dict[str, list[float]] = {"fp32": [], "bf16": [], "sample": [], "cached": []}
    scratch = tempfile.TemporaryDirectory()
    cached = FrameDataset(logs, num_negatives=args.negatives, seed=0, targets=task.targets,
                          loss_config=task.loss_config, with_negatives=task.needs_negatives,
                          cache=scratch.name)
    for r in range(args.repeats):
        for mode in (("fp32", "bf16") if r % 2 == 0 else ("bf16", "fp32")):
            times[mode].append(step(mode == "bf16"))
        for i in picks[args.batch_size * (r + 1): args.batch_size * (r + 2)]:
            t = time.perf_counter()
            made = ds[int(i)]
            times["sample"].append(time.perf_counter() - t)
            cached[int(i)]  # a miss: made and written
            t = time.perf_counter()
            read = cached[int(i)]
            times["cached"].append(time.perf_counter() - t)
            if any(not np.array_equal(made[k], read[k]) for k in made):
                raise SystemExit(f"sample {int(i)}: the cached sample differs from the made one")
    scratch.cleanup()
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"agent {args.agent}, batch {args.batch_size}, {args.negatives} negatives, "
          f"channels_last {cl}, native bf16: {cpu_has_native_bf16()}")
    print(f"fp32 step   {med['fp32']:.3f} s (median of {args.repeats})")
    print(f"bf16 step   {med['bf16']:.3f} s")
    print(f"one sample  {med['sample']:.3f} s (x{args.batch_size} per step with --workers 0)")
    print(f"cached      {med['cached']:.4f} s (the same sample from --frame-cache)")
    print(f"cached_over_made: {med['cached'] / med['sample']:.3f}")
    print(f"bf16_over_fp32: {med['bf16'] / med['fp32']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
