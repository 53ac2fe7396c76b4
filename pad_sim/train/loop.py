"""The training loop: arguments (the CLI), seeding, DDP, checkpoints, resume, logging.

``python -m pad_sim.train --agent sa-nmp --logs data/logs --out runs/sa-nmp --init
runs/dense/last.pt --steps 600 --batch-size 4`` trains one agent from expert logs. Under
``torchrun --nproc_per_node=2 -m pad_sim.train --expert-logs data/logs ...`` (torchrun would
read ``--logs`` as its own ``--logs-specs``) the same command runs data-parallel (gloo on
CPU, a ``DistributedSampler`` per rank, rank 0 logs and checkpoints; the checkpoint has the same
shape). What each agent trains (model, mask, loss) is in :mod:`pad_sim.train.tasks`.

Schedule: Adam with L2 weight decay (the paper's ``lambda ||w||^2``), learning rate times 0.1 at
50% and 80% of the steps (the paper decays at 1.0 and 1.6 of 2.0 epochs). A non-finite loss stops
the run with :class:`NonFiniteLossError` naming the step and the loss part. Randomness: explicit
``torch.Generator`` objects for data order; negatives are drawn per sample index
(:mod:`pad_sim.train.dataset`); a resumed run restores the data generator and starts a fresh
permutation of the training frames.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, SequentialSampler

from pad_sim.config import to_dict
from pad_sim.train.checkpoint import (
    CheckpointError,
    load_checkpoint,
    restore_model,
    save_checkpoint,
)

AGENTS = ("dense", "sa-nmp", "road-mask", "vehicle-mask", "proximity-mask", "nmp", "vehicle-seg")


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the message names the step and the loss part."""


@dataclass(frozen=True)
class TrainArgs:
    """Train a PAD learned planner (or the vehicle segmentation net) from expert logs."""

    agent: str
    """What to train: dense, sa-nmp, road-mask, vehicle-mask, proximity-mask, nmp, vehicle-seg."""
    out: str
    """Run folder: last.pt (checkpoint), train.jsonl (metrics), tb/ (TensorBoard)."""
    logs: str = field(default="data/logs", metadata={"aliases": ("--expert-logs",)})
    """Folder of expert EpisodeLog .npz files (python -m pad_sim.envs.record ...). Under torchrun
    (Python 3.11) spell it --expert-logs: torchrun's own parser takes --logs for --logs-specs."""
    init: str | None = None
    """Checkpoint to fine-tune from (e.g. runs/dense/last.pt); keys that match are loaded."""
    resume: bool = False
    """Continue from <out>/last.pt (model, optimizer, schedule, step, generators)."""
    steps: int = 1000
    """Optimisation steps in total (a resumed run continues up to this count)."""
    batch_size: int = 4
    """Samples per step per process."""
    lr: float = 5e-4
    """Initial Adam learning rate (the paper's 1e-4, scaled up for the short schedule)."""
    decay_at: tuple[float, ...] = (0.5, 0.8)
    """Fractions of the steps at which the learning rate is multiplied by 0.1."""
    grad_clip: float = 10.0
    """Clip the global gradient norm to this (0 disables)."""
    seed: int = 0
    """Seed of model init, data order and negatives."""
    val_every_nth_seed: int = 5
    """Split by seed: logs with seed % N == N - 1 are validation, the rest training."""
    workers: int = 1
    """DataLoader worker processes that rasterise samples on the fly (0 = in the main process)."""
    threads: int = 0
    """torch intra-op threads per process (0 = cores / processes)."""
    model: tuple[str, ...] = ()
    """ModelConfig overrides KEY=VALUE (TOML values), e.g. --model width=32."""
    loss: tuple[str, ...] = ()
    """LossConfig overrides KEY=VALUE (TOML values), e.g. --loss lambda_attention=0.1; its
    num_negatives sizes the sampled negatives, its weight_decay is Adam's L2 weight decay."""
    attention_noise_end: float = 1.0
    """sa-nmp only: scale of the Gumbel noise at the end of training. It falls linearly from 1.0
    at step 0 to this value at 3/4 of the steps and stays there (0 = the last quarter trains on
    exactly the thresholded mask used at inference; 1.0 = no annealing)."""
    seg_checkpoint: str | None = None
    """vehicle-mask only: the trained vehicle-seg checkpoint whose output is the static mask."""
    max_train_frames: int = 0
    """Use at most this many training frames (0 = all); for smoke tests."""
    val_batches: int = 8
    """Validation batches per evaluation (0 = no validation), drawn evenly from every validation
    log; ``python -m pad_sim.train.export --evaluate`` scores the whole validation split."""
    val_every: int = 0
    """Evaluate every N steps (0 = only at the end)."""
    checkpoint_every: int = 100
    """Write <out>/last.pt every N steps (and at the end)."""
    log_every: int = 10
    """Print and record train losses every N steps."""
    bf16: str = "auto"
    """bf16 autocast of the forward pass on CPU (losses in fp32): auto (where measured to help
    for this agent, see pad_sim.train.tasks.FAST_PATHS), on or off."""
    channels_last: str = "auto"
    """channels_last memory format for model and inputs: auto, on or off."""
    progress: bool = True
    """tqdm progress bar (rank 0)."""
    tensorboard: bool = True
    """TensorBoard scalars in <out>/tb (rank 0)."""

    def __post_init__(self) -> None:
        if self.agent not in AGENTS:
            raise ValueError(f"TrainArgs.agent: unknown agent {self.agent!r}; choose from {AGENTS}")
        for name in ("steps", "batch_size", "checkpoint_every", "log_every", "val_every_nth_seed"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainArgs.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("workers", "threads", "val_batches", "val_every", "max_train_frames"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainArgs.{name} must be >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"TrainArgs.lr must be > 0, got {self.lr}")
        if not 0 <= self.attention_noise_end <= 1:
            raise ValueError("TrainArgs.attention_noise_end must be in [0, 1], got "
                             f"{self.attention_noise_end}")
        if not all(0 < f < 1 for f in self.decay_at):
            raise ValueError(f"TrainArgs.decay_at must be fractions in (0, 1), got {self.decay_at}")
        for kv in self.model + self.loss:
            if "=" not in kv:
                raise ValueError(f"TrainArgs.model/loss override {kv!r} is not KEY=VALUE")
        for name in ("bf16", "channels_last"):
            if getattr(self, name) not in ("auto", "on", "off"):
                raise ValueError(f"TrainArgs.{name} must be auto, on or off, got "
                                 f"{getattr(self, name)!r}")
        if self.agent == "vehicle-mask" and not self.seg_checkpoint:
            raise ValueError("TrainArgs.seg_checkpoint is required for agent vehicle-mask")


NOISE_ANNEAL_FRACTION = 0.75
"""Share of the steps over which the Gumbel noise scale falls to ``attention_noise_end``."""


def attention_noise(step: int, steps: int, end: float) -> float:
    """Gumbel noise scale for optimisation step ``step`` (0-based) of ``steps``: linear from 1.0
    at step 0 to ``end`` at ``NOISE_ANNEAL_FRACTION * steps``, then ``end``. A pure function of
    the step, so a resumed run continues the same schedule."""
    ramp = max(NOISE_ANNEAL_FRACTION * steps, 1.0)
    return 1.0 + (end - 1.0) * min(step / ramp, 1.0)


def parse_overrides(items: tuple[str, ...]) -> dict[str, Any]:
    """``("a=1", "b=[2, 3]", "c='x'")`` -> ``{"a": 1, "b": [2, 3], "c": "x"}`` (TOML values;
    a bare word that is not valid TOML is taken as a string)."""
    import tomllib

    out: dict[str, Any] = {}
    for kv in items:
        key, value = kv.split("=", 1)
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value
    return out


# --- distributed helpers ---------------------------------------------------------------------
@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_dist() -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return Dist(rank=dist.get_rank(), world=dist.get_world_size())


def _all_max(value: float, d: Dist) -> float:
    if d.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())


def _all_mean(values: dict[str, float], d: Dist) -> dict[str, float]:
    if d.world == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / d.world for k, v in zip(keys, t.tolist(), strict=True)}


# --- the loop --------------------------------------------------------------------------------
def _infinite(loader: DataLoader, epoch0: int):
    epoch = epoch0
    while True:
        sampler = loader.sampler
        if isinstance(sampler, DistributedSampler):
            sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def check_finite(step: int, loss: torch.Tensor, parts: dict[str, torch.Tensor], d: Dist) -> None:
    """Raise :class:`NonFiniteLossError` (on every rank) if the loss is not finite."""
    bad = 0.0 if torch.isfinite(loss.detach()).all() else 1.0
    if _all_max(bad, d) > 0:
        named = [
            f"{k}={float(v.detach().float().mean()):.4g}"
            for k, v in parts.items()
            if not torch.isfinite(v.detach()).all()
        ]
        where = ", ".join(named) if named else f"total={float(loss.detach()):.4g} (another rank)"
        raise NonFiniteLossError(f"non-finite loss at step {step}: {where}")


def _rng_state(gen: torch.Generator) -> dict[str, torch.Tensor]:
    return {"data": gen.get_state(), "torch": torch.get_rng_state()}


def evaluate(task: Any, loader: DataLoader | None, batches: int, fast: tuple[bool, bool],
             d: Dist) -> dict[str, float]:
    """Mean validation metrics over ``batches`` batches (``val_*`` keys), averaged over ranks."""
    if loader is None or batches == 0:
        return {}
    model = task.model
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    with torch.no_grad():
        for i, batch in enumerate(loader):
            if i >= batches:
                break
            metrics = task.evaluate(model, batch, autocast=fast[0], channels_last=fast[1])
            for k, v in metrics.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            n += 1
    model.train()
    return _all_mean({f"val_{k}": v / max(n, 1) for k, v in sums.items()}, d)


def train(args: TrainArgs) -> dict[str, Any]:
    """Run training as ``args`` says; returns the final summary (also ``<out>/summary.json``)."""
    from pad_sim.train import tasks
    from pad_sim.train.dataset import FrameDataset, collate, env_config_of, split_logs

    d = _init_dist()
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // d.world))
    out = Path(args.out)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)  # model init; identical on every rank (DDP also broadcasts)

    # --- data (split by seed) and the network sized to it ---
    train_logs, val_logs = split_logs(args.logs, args.val_every_nth_seed)
    if not train_logs:
        raise ValueError(f"{args.logs}: no training logs (all {len(val_logs)} are validation)")
    probe = FrameDataset(train_logs[:1], num_negatives=1, seed=0, with_negatives=False)
    if len(probe) == 0:
        raise ValueError(f"{train_logs[0]}: no planning frame with a full 3 s expert future")
    in_channels = int(probe[0]["raster"].shape[0])
    grid = env_config_of(probe._log(0)[0]).grid
    task = tasks.build_task(args, in_channels=in_channels, grid=grid)
    use_bf16 = {"on": True, "off": False}.get(args.bf16, task.fast_paths[0])
    use_cl = {"on": True, "off": False}.get(args.channels_last, task.fast_paths[1])
    model = task.model
    if use_cl:
        model = model.to(memory_format=torch.channels_last)

    start_step = 0
    ckpt_path = out / "last.pt"
    resumed: dict[str, Any] | None = None
    if args.resume and ckpt_path.exists():
        resumed = load_checkpoint(ckpt_path, agent=args.agent, model_config=task.model_config_dict)
        restore_model(model, resumed["model"], ckpt_path)
        start_step = int(resumed["step"])
    elif args.resume and d.main:
        print(f"[train] --resume: no {ckpt_path} yet, starting from step 0", file=sys.stderr)
    elif args.init:
        init = load_checkpoint(args.init)
        missing = restore_model(model, init["model"], args.init, strict=False)
        if d.main:
            print(f"[train] initialised from {args.init} (step {init['step']}, agent "
                  f"{init['agent']}); newly initialised: {len(missing)} tensors", file=sys.stderr)

    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=args.lr, weight_decay=task.loss_config.weight_decay)
    milestones = sorted({max(1, int(round(f * args.steps))) for f in args.decay_at})
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones, gamma=0.1)
    data_gen = torch.Generator().manual_seed(args.seed)
    if resumed is not None:
        if resumed.get("optimizer"):
            optimizer.load_state_dict(resumed["optimizer"])
        if resumed.get("scheduler"):
            scheduler.load_state_dict(resumed["scheduler"])
        rng = resumed.get("rng", {})
        if "data" in rng:
            data_gen.set_state(rng["data"])
        if "torch" in rng:
            torch.set_rng_state(rng["torch"])

    ddp_model: torch.nn.Module = model
    if d.world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, find_unused_parameters=task.find_unused_parameters
        )

    ds_kwargs = dict(num_negatives=task.loss_config.num_negatives, seed=args.seed,
                     targets=task.targets, loss_config=task.loss_config,
                     with_negatives=args.agent != "vehicle-seg")
    train_ds = FrameDataset(train_logs, max_frames=args.max_train_frames, **ds_kwargs)
    # validation frames spread evenly over every validation log (not the first few logs' frames)
    val_ds = (FrameDataset(val_logs, max_frames=args.val_batches * args.batch_size * d.world,
                           **ds_kwargs) if val_logs and args.val_batches else None)
    if d.world > 1:
        sampler = DistributedSampler(train_ds, num_replicas=d.world, rank=d.rank,
                                     shuffle=True, seed=args.seed, drop_last=True)
    else:
        sampler = RandomSampler(train_ds, generator=data_gen)
    loader_kwargs: dict[str, Any] = dict(
        batch_size=args.batch_size, collate_fn=collate, num_workers=args.workers,
        persistent_workers=args.workers > 0,
    )
    train_loader = DataLoader(train_ds, sampler=sampler, drop_last=True, **loader_kwargs)
    if len(train_loader) == 0:
        raise ValueError(
            f"{args.logs}: {len(train_ds)} training frames per process is fewer than one batch of "
            f"{args.batch_size}"
        )
    val_loader = None
    if val_ds is not None and len(val_ds) > 0:
        val_sampler = (DistributedSampler(val_ds, num_replicas=d.world, rank=d.rank, shuffle=False)
                       if d.world > 1 else SequentialSampler(val_ds))
        val_loader = DataLoader(val_ds, sampler=val_sampler, **loader_kwargs)

    writer = None
    if d.main and args.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=start_step or None)
    metrics_file = (out / "train.jsonl").open("a") if d.main else None
    if d.main:
        print(f"[train] agent={args.agent} world={d.world} bf16={use_bf16} channels_last={use_cl} "
              f"train_frames={len(train_ds)} "
              f"val_frames={len(val_ds) if val_ds else 0} params="
              f"{sum(p.numel() for p in model.parameters())} steps {start_step}->{args.steps}",
              file=sys.stderr)

    def checkpoint(step: int, metrics: dict[str, float]) -> None:
        if not d.main:
            return
        save_checkpoint(
            ckpt_path, agent=args.agent, step=step, model_state=model.state_dict(),
            model_config=task.model_config_dict, train_config=to_dict(args),
            optimizer_state=optimizer.state_dict(), scheduler_state=scheduler.state_dict(),
            rng=_rng_state(data_gen), metrics=metrics,
        )

    def record(step: int, metrics: dict[str, float]) -> None:
        if not d.main:
            return
        if writer is not None:
            for k, v in metrics.items():
                writer.add_scalar(k.replace("_", "/", 1), v, step)
        metrics_file.write(json.dumps({"step": step, **metrics}) + "\n")
        metrics_file.flush()

    bar = None
    if d.main and args.progress:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, initial=start_step, desc=args.agent, file=sys.stderr,
                   dynamic_ncols=True, mininterval=2.0)
    # epochs consumed so far, so a resumed run continues the same data order
    epoch0 = start_step // len(train_loader)
    batches = _infinite(train_loader, epoch0)
    last: dict[str, float] = {}
    running: dict[str, float] = {}
    n_running = 0
    t_start = time.perf_counter()
    step = start_step
    ddp_model.train()
    try:
        while step < args.steps:
            batch = next(batches)
            noise = attention_noise(step, args.steps, args.attention_noise_end)
            if args.agent == "sa-nmp":
                model.attention_noise = noise
            loss, parts = task.step(ddp_model, batch, autocast=use_bf16, channels_last=use_cl)
            check_finite(step + 1, loss, parts, d)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if args.grad_clip > 0:
                gnorm = torch.nn.utils.clip_grad_norm_(params, args.grad_clip)
            else:
                gnorm = torch.zeros(())
            optimizer.step()
            scheduler.step()
            step += 1
            for k, v in {"loss": loss, **parts}.items():
                running[k] = running.get(k, 0.0) + float(v.detach().float().mean())
            running["grad_norm"] = running.get("grad_norm", 0.0) + float(gnorm)
            n_running += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{float(loss.detach()):.4g}", refresh=False)
            if step % args.log_every == 0 or step == args.steps:
                last = _all_mean({f"train_{k}": v / n_running for k, v in running.items()}, d)
                last["train_lr"] = scheduler.get_last_lr()[0]
                if args.agent == "sa-nmp":
                    last["train_attention_noise"] = noise
                last["train_sec_per_step"] = (time.perf_counter() - t_start) / (step - start_step)
                running, n_running = {}, 0
                if args.val_every and step % args.val_every == 0 and step != args.steps:
                    last.update(evaluate(task, val_loader, args.val_batches, (use_bf16, use_cl), d))
                record(step, last)
                if d.main and not args.progress:
                    print(f"[train] step {step}/{args.steps} " + " ".join(
                        f"{k}={v:.4g}" for k, v in last.items()), file=sys.stderr, flush=True)
            if step % args.checkpoint_every == 0 and step != args.steps:
                checkpoint(step, last)
        final = dict(last)
        final.update(evaluate(task, val_loader, args.val_batches, (use_bf16, use_cl), d))
        record(step, final)
        checkpoint(step, final)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        if metrics_file is not None:
            metrics_file.close()
    summary = {
        "agent": args.agent, "step": step, "world_size": d.world,
        "train_frames": len(train_ds), "val_frames": len(val_ds) if val_ds else 0,
        "train_logs": [str(p) for p in train_logs], "val_logs": [str(p) for p in val_logs],
        "wall_s": time.perf_counter() - t_start, "metrics": final,
        "checkpoint": str(ckpt_path),
    }
    if d.main:
        tmp = out / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, default=str))
        os.replace(tmp, out / "summary.json")
        print(f"[train] done: {json.dumps({k: round(v, 5) for k, v in final.items()})}",
              file=sys.stderr)
    if d.world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return summary


__all__ = ["AGENTS", "CheckpointError", "NonFiniteLossError", "TrainArgs", "attention_noise",
           "check_finite", "evaluate", "parse_overrides", "train"]
