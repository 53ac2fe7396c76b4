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
from torch.utils.data import (
    DataLoader,
    DistributedSampler,
    RandomSampler,
    Sampler,
    SequentialSampler,
)

from pad_sim.agents.registry import LEARNED
from pad_sim.config import to_dict
from pad_sim.train import tasks
from pad_sim.train.checkpoint import (
    CheckpointError,
    is_card_init,
    load_checkpoint,
    load_init,
    restore_model,
    save_checkpoint,
)
from pad_sim.train.dataset import (
    DiagnosticFrames,
    FrameDataset,
    RasterSpec,
    collate,
    diagnostic_frames,
    raster_spec,
    split_logs,
)
from pad_sim.train.tasks import Task, attention_noise, parse_overrides

AGENTS = tuple(LEARNED)
"""Everything ``--agent`` trains (:data:`pad_sim.agents.registry.LEARNED`)."""


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the message names the step and the loss part."""


@dataclass(frozen=True)
class TrainArgs:
    """Train a PAD learned planner (or the vehicle segmentation net) from expert logs."""

    agent: str
    """What to train: a pad_sim.agents.registry.LEARNED name (dense, sa-nmp, road-mask,
    vehicle-mask, proximity-mask, nmp, vehicle-seg)."""
    out: str
    """Run folder: last.pt (checkpoint), train.jsonl (metrics), tb/ (TensorBoard; tag
    train/<key> or val/<key> for each metric), diagnostic_frames.json."""
    logs: tuple[str, ...] = field(default=("data/logs",),
                                  metadata={"aliases": ("--expert-logs",)})
    """Folder of EpisodeLog .npz files, searched recursively: expert logs (python -m
    pad_sim.envs.record ...) and DAgger rounds (python -m pad_sim.train.dagger ...). Repeat it to
    train on several folders at once (--logs data/logs-v4 --logs data/dagger/r1). Under torchrun
    (Python 3.11) spell it --expert-logs: torchrun's own parser takes --logs for --logs-specs."""
    init: str | None = None
    """Checkpoint to fine-tune from (e.g. runs/dense/last.pt), or agent weights whose verified
    weights start it (a card, agents/dense.toml, or a version, dense@v3); keys that match are
    loaded."""
    resume: bool = False
    """Continue from <out>/last.pt (model, optimizer, schedule, step, generators, the epoch's
    data order): the run ends where it would have without the interruption."""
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
    attention_keep_start: float = 0.0
    """sa-nmp with a top-k mask (``--model attention_keep=Q``) only: the kept share at step 0.
    It falls to Q over the first half of the steps along gradual pruning's cubic, so the gated
    blocks first train on (nearly) every tile (1.0 = dense) and the mask then keeps the tiles
    the losses need most; 0 = Q at every step."""
    train_only: tuple[str, ...] = ()
    """Train only these top-level submodules of the network (e.g. --train-only occupancy, with
    an --init whose other weights stay as they are: SANMP.freeze_except); the rest is frozen in
    eval mode and computes exactly what it computes at inference. Empty: everything trains."""
    seg_checkpoint: str | None = None
    """vehicle-mask only: the trained vehicle-seg checkpoint whose output is the static mask
    (not needed when ``--init`` is a vehicle-mask card: its segmentation net is in the card)."""
    max_train_frames: int = 0
    """Use at most this many training frames (0 = all); for smoke tests."""
    frame_cache: str | None = None
    """A folder of cached training samples (pad_sim.train.frame_cache): each sample made is
    written there and read back, bit for bit, by every later run on the same logs, seed and
    negatives (the six agents of a recipe, the training seeds of a study). None: no cache."""
    val_batches: int = 8
    """Validation batches per evaluation (0 = no validation), drawn evenly from every validation
    log; ``python -m pad_sim.train.export --evaluate`` scores the whole validation split."""
    val_every: int = 0
    """Evaluate every N steps (0 = only at the end)."""
    diag_frames: int = 8
    """Validation frames (fixed, spread evenly over the validation frames) on which every
    validation also measures whether the cost volume sees the other cars
    (pad_sim.cost_diagnostics: val_diag_actor_pct, val_diag_offroad_pct, val_diag_actor_rise_sd;
    rank 0; listed in <out>/diagnostic_frames.json). 0 = off."""
    checkpoint_every: int = 100
    """Write <out>/last.pt every N steps (and at the end)."""
    log_every: int = 10
    """Print and record train losses every N steps."""
    bf16: str = "auto"
    """bf16 autocast of the forward pass on CPU (losses in fp32): auto (where measured to help
    for this agent, pad_sim.agents.registry.LearnedSpec.fast_paths, and only on a CPU with
    native bf16: cpu_has_native_bf16), on or off."""
    channels_last: str = "auto"
    """channels_last memory format for model and inputs: auto, on or off."""
    progress: bool = True
    """tqdm progress bar (rank 0)."""
    tensorboard: bool = True
    """TensorBoard scalars in <out>/tb (rank 0)."""

    def __post_init__(self) -> None:
        if isinstance(self.logs, str | Path):  # one folder (the old spelling, old checkpoints)
            object.__setattr__(self, "logs", (str(self.logs),))
        else:
            object.__setattr__(self, "logs", tuple(str(p) for p in self.logs))
        if not self.logs:
            raise ValueError("TrainArgs.logs: name at least one log folder")
        if self.agent not in AGENTS:
            raise ValueError(f"TrainArgs.agent: unknown agent {self.agent!r}; choose from {AGENTS}")
        for name in ("steps", "batch_size", "checkpoint_every", "log_every", "val_every_nth_seed"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainArgs.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("workers", "threads", "val_batches", "val_every", "max_train_frames",
                     "diag_frames"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainArgs.{name} must be >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"TrainArgs.lr must be > 0, got {self.lr}")
        if not 0 <= self.attention_keep_start <= 1:
            raise ValueError("TrainArgs.attention_keep_start must be in [0, 1], got "
                             f"{self.attention_keep_start}")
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
        if LEARNED[self.agent].needs_seg_checkpoint and not (
                self.seg_checkpoint or is_card_init(self.init)):
            raise ValueError(f"TrainArgs.seg_checkpoint is required for agent {self.agent} "
                             "(or --init a card of it, which holds its segmentation net)")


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
class _SkipFirst(Sampler):
    """A sampler that drops the first ``skip`` indices of its next pass over ``inner`` (then
    passes whole): a run resumed mid-epoch continues the epoch's order where it stopped, without
    loading the frames it already trained on."""

    def __init__(self, inner: Sampler) -> None:
        self.inner, self.skip = inner, 0

    def __iter__(self):
        it, skip, self.skip = iter(self.inner), self.skip, 0
        for _ in range(skip):
            next(it, None)
        yield from it

    def __len__(self) -> int:
        return len(self.inner)

    def set_epoch(self, epoch: int) -> None:
        if isinstance(self.inner, DistributedSampler):
            self.inner.set_epoch(epoch)


class _Batches:
    """The endless batch stream of a run. At each epoch start it notes the data generator's
    state (the sampler then draws that epoch's order from it), which the checkpoint keeps, so a
    run resumed mid-epoch draws the same order again and skips what it already used."""

    def __init__(self, loader: DataLoader, data_gen: torch.Generator, epoch0: int) -> None:
        self.loader, self.data_gen, self.epoch = loader, data_gen, epoch0
        self.epoch_state = data_gen.get_state()
        self._it = None

    def start_epoch(self) -> None:
        self.epoch_state = self.data_gen.get_state()
        self.loader.sampler.set_epoch(self.epoch)
        self._it = iter(self.loader)
        self.epoch += 1

    def __next__(self):
        if self._it is None:
            self.start_epoch()
        try:
            return next(self._it)
        except StopIteration:
            self.start_epoch()
            return next(self._it)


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


def _rng_state(gen: torch.Generator, epoch_state: torch.Tensor,
               model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The generators a resume needs: the data generator now and at the current epoch's start
    (its order is drawn from that), torch's global one, and the model's own for the attention
    noise (SA-NMP's ``generator``), when it has one."""
    state = {"data": gen.get_state(), "data_epoch": epoch_state, "torch": torch.get_rng_state()}
    noise = getattr(model, "generator", None)
    if isinstance(noise, torch.Generator):
        state["attention"] = noise.get_state()
    return state


def diagnose(task: Task, frames: DiagnosticFrames | None) -> dict[str, float]:
    """The task's cost-volume diagnostics on ``frames`` (``val_diag_*`` keys; the model in eval
    mode, no grad, fp32, back in train mode after) and, for a model with a mask, its coverage
    and each loss term's gradient on its logits (``val_mask_*``: :meth:`Task.mask_diagnostics`;
    no parameter's ``.grad`` is touched)."""
    if frames is None:
        return {}
    model = task.model
    model.eval()
    with torch.no_grad():
        out = task.diagnostics(model, frames)
    out.update(task.mask_diagnostics(model, frames))  # takes the gradients it needs
    model.train()
    return {f"val_{k}": v for k, v in out.items()}


def evaluate(task: Task, loader: DataLoader | None, batches: int, fast: Any = None,
             d: Dist | None = None) -> dict[str, float]:
    """Mean validation metrics over ``batches`` batches (``val_*`` keys), averaged over ranks.

    The network runs in fp32 without channels_last, as at inference (``fast`` is accepted for
    callers of the old signature and ignored)."""
    d = d or Dist()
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
            metrics = task.evaluate(model, batch)
            for k, v in metrics.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            n += 1
    model.train()
    return _all_mean({f"val_{k}": v / max(n, 1) for k, v in sums.items()}, d)


def cpu_has_native_bf16(cpuinfo: str | None = None) -> bool:
    """Whether the CPU computes bf16 natively (the ``avx512_bf16`` or ``amx_bf16`` flag of
    ``/proc/cpuinfo``). Without it torch's CPU autocast emulates bf16: a dense training step took
    8.2x as long with it on a 2-core AMD EPYC (AVX2; ``benchmarks/train_step_speed.py``, 2.40 s
    against 0.29 s), so ``--bf16 auto`` is off there whatever the agent's fast paths. No cpuinfo
    (not Linux): off."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    flags = set(cpuinfo.split())
    return bool({"avx512_bf16", "amx_bf16"} & flags)


@dataclass
class _Run:
    """What one training run holds while it runs (built step by step by :func:`train`)."""

    args: TrainArgs
    d: Dist
    out: Path
    task: Task
    bf16: bool
    channels_last: bool
    train_logs: list[Path]
    val_logs: list[Path]
    start_step: int = 0
    resumed: dict[str, Any] | None = None
    diag: DiagnosticFrames | None = None
    """Rank 0's fixed validation frames of the cost-volume diagnostics."""
    batches: Any = None
    """The training batch stream (:class:`_Batches`)."""

    @property
    def model(self) -> torch.nn.Module:
        return self.task.model

    @property
    def ckpt_path(self) -> Path:
        return self.out / "last.pt"


def train(args: TrainArgs) -> dict[str, Any]:
    """Run training as ``args`` says; returns the final summary (also ``<out>/summary.json``).

    The steps, in order: processes and threads; the logs, split by seed, and their raster
    contract; the task (network, targets, loss) sized to it; the starting weights (resume,
    ``--init`` or fresh); optimizer and schedule; data loaders; the optimisation loop with
    logging, validation and checkpoints; the summary.
    """
    d = _init_dist()
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // d.world))
    run = _setup(args, d)
    _load_start_weights(run)
    if args.train_only:
        run.model.freeze_except(args.train_only)
    params = [p for p in run.model.parameters() if p.requires_grad]
    optimizer, scheduler, data_gen = _optimizer(run, params)
    train_ds, train_loader, val_ds, val_loader = _loaders(run, data_gen)
    _start_batches(run, train_loader, data_gen)
    if d.main and run.val_logs and args.diag_frames:
        spread = FrameDataset(run.val_logs, num_negatives=1, seed=args.seed, with_negatives=False,
                              max_frames=args.diag_frames)  # evenly over every validation log
        run.diag = diagnostic_frames(spread, args.diag_frames)
        if run.diag is not None:
            (run.out / "diagnostic_frames.json").write_text(json.dumps(
                [{"log": p, "step": s} for p, s in run.diag.frames], indent=1))
    ddp_model: torch.nn.Module = run.model
    if d.world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            run.model, find_unused_parameters=run.task.find_unused_parameters)
    if d.main:
        print(f"[train] agent={args.agent} world={d.world} bf16={run.bf16} "
              f"channels_last={run.channels_last} train_frames={len(train_ds)} "
              f"val_frames={len(val_ds) if val_ds else 0} "
              f"params={sum(p.numel() for p in run.model.parameters())} "
              f"steps {run.start_step}->{args.steps}", file=sys.stderr)

    def checkpoint(step: int, metrics: dict[str, float]) -> None:
        if d.main:
            save_checkpoint(
                run.ckpt_path, agent=args.agent, step=step, model_state=run.model.state_dict(),
                model_config=run.task.model_config_dict, train_config=to_dict(args),
                optimizer_state=optimizer.state_dict(), scheduler_state=scheduler.state_dict(),
                rng=_rng_state(data_gen, run.batches.epoch_state, run.model),
                metrics=metrics,
            )

    t_start = time.perf_counter()
    with _Recorder(run) as recorder:
        final, step = _optimise(run, ddp_model, params, optimizer, scheduler, train_loader,
                                val_loader, recorder, checkpoint)
    summary = {
        "agent": args.agent, "step": step, "world_size": d.world,
        "train_frames": len(train_ds), "val_frames": len(val_ds) if val_ds else 0,
        "train_logs": [str(p) for p in run.train_logs],
        "val_logs": [str(p) for p in run.val_logs],
        "wall_s": time.perf_counter() - t_start, "metrics": final,
        "checkpoint": str(run.ckpt_path),
    }
    if d.main:
        tmp = run.out / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, default=str))
        os.replace(tmp, run.out / "summary.json")
        print(f"[train] done: {json.dumps({k: round(v, 5) for k, v in final.items()})}",
              file=sys.stderr)
    if d.world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return summary


def _setup(args: TrainArgs, d: Dist) -> _Run:
    """The run folder, the logs split by seed, their raster contract and the task sized to it."""
    out = Path(args.out)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)  # model init; identical on every rank (DDP also broadcasts)
    train_logs, val_logs = split_logs(list(args.logs), args.val_every_nth_seed)
    if not train_logs:
        raise ValueError(f"{', '.join(args.logs)}: no training logs (all {len(val_logs)} are "
                         "validation)")
    spec: RasterSpec = raster_spec(train_logs + val_logs)
    task = tasks.build_task(args, spec)
    bf16 = {"on": True, "off": False}.get(args.bf16, task.fast_paths[0] and cpu_has_native_bf16())
    channels_last = {"on": True, "off": False}.get(args.channels_last, task.fast_paths[1])
    if channels_last:
        task.model = task.model.to(memory_format=torch.channels_last)
    return _Run(args=args, d=d, out=out, task=task, bf16=bf16, channels_last=channels_last,
                train_logs=train_logs, val_logs=val_logs)


def _load_start_weights(run: _Run) -> None:
    """Resume from ``<out>/last.pt`` (``--resume``), else initialise from ``--init``, else keep
    the fresh initialisation."""
    args, d = run.args, run.d
    if args.resume and run.ckpt_path.exists():
        run.resumed = load_checkpoint(run.ckpt_path, agent=args.agent,
                                      model_config=run.task.model_config_dict)
        restore_model(run.model, run.resumed["model"], run.ckpt_path)
        run.start_step = int(run.resumed["step"])
        return
    if args.resume and d.main:
        print(f"[train] --resume: no {run.ckpt_path} yet, starting from step 0", file=sys.stderr)
    if args.init:  # a first start with --resume takes its --init too, on every rank
        init = load_init(args.init)
        missing = restore_model(run.model, init["model"], args.init, strict=False)
        frozen_seg = [k for k in missing if k.startswith("vehicle_net.")]
        if LEARNED[args.agent].needs_seg_checkpoint and not args.seg_checkpoint and frozen_seg:
            raise CheckpointError(f"{args.init}: holds no segmentation net for {args.agent} "
                                  f"(missing {frozen_seg[0]}, ...); pass --seg-checkpoint")
        if d.main:
            print(f"[train] initialised from {args.init} (step {init['step']}, agent "
                  f"{init['agent']}); newly initialised: {len(missing)} tensors", file=sys.stderr)


def _optimizer(run: _Run, params: list[torch.nn.Parameter]):
    """Adam with L2 weight decay and the step schedule (both restored from the resumed
    checkpoint, if any), and the data-order generator (a resume restores it in
    :func:`_start_batches`, with the others)."""
    args = run.args
    optimizer = torch.optim.Adam(params, lr=args.lr,
                                 weight_decay=run.task.loss_config.weight_decay)
    milestones = sorted({max(1, int(round(f * args.steps))) for f in args.decay_at})
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones, gamma=0.1)
    data_gen = torch.Generator().manual_seed(args.seed)
    if run.resumed is not None:
        if run.resumed.get("optimizer"):
            optimizer.load_state_dict(run.resumed["optimizer"])
        if run.resumed.get("scheduler"):
            scheduler.load_state_dict(run.resumed["scheduler"])
    return optimizer, scheduler, data_gen


def _start_batches(run: _Run, train_loader: DataLoader, data_gen: torch.Generator) -> None:
    """``run.batches``, from the epoch ``run.start_step`` is in, and a resumed run's generators.
    It draws that epoch's order again from the data generator's state at the epoch's start,
    skips the batches it already trained on, and only then takes torch's generator back,
    because opening the loader draws from it."""
    rng = run.resumed.get("rng", {}) if run.resumed is not None else {}
    if "data_epoch" in rng:
        data_gen.set_state(rng["data_epoch"])
        train_loader.sampler.skip = (run.start_step % len(train_loader)) * run.args.batch_size
    elif "data" in rng:  # a checkpoint from before data_epoch: a new order from here
        data_gen.set_state(rng["data"])
    run.batches = _Batches(train_loader, data_gen, run.start_step // len(train_loader))
    if run.resumed is None:
        return
    run.batches.start_epoch()
    if "torch" in rng:
        torch.set_rng_state(rng["torch"])
    noise = getattr(run.model, "generator", None)
    if "attention" in rng and isinstance(noise, torch.Generator):
        noise.set_state(rng["attention"])


def _datasets(run: _Run) -> tuple[FrameDataset, FrameDataset | None]:
    """``(train_ds, val_ds)`` of a run; validation frames are spread evenly over every
    validation log (not the first few logs' frames)."""
    args, d, task = run.args, run.d, run.task
    ds_kwargs = dict(num_negatives=task.loss_config.num_negatives, seed=args.seed,
                     targets=task.targets, loss_config=task.loss_config,
                     with_negatives=task.needs_negatives, cache=args.frame_cache)
    train_ds = FrameDataset(run.train_logs, max_frames=args.max_train_frames, **ds_kwargs)
    val_ds = (FrameDataset(run.val_logs, max_frames=args.val_batches * args.batch_size * d.world,
                           **ds_kwargs) if run.val_logs and args.val_batches else None)
    return train_ds, val_ds


def fill_frame_cache(args: TrainArgs, workers: int = 1) -> dict[str, Any]:
    """Make every training and validation sample of the run ``args`` describes into its
    ``--frame-cache`` (``workers`` loader processes, 0: in this one; samples already there are
    read, not made), so
    that every run after it reads them (``python -m pad_sim.train.frame_cache``). Returns a
    summary: frames, how many were made, wall time."""
    if not args.frame_cache:
        raise ValueError("fill_frame_cache: the training arguments name no --frame-cache")
    run = _setup(args, Dist())
    datasets = [ds for ds in _datasets(run) if ds is not None]
    before = sum(1 for _ in Path(args.frame_cache).rglob("*.npz"))
    t0 = time.perf_counter()
    for ds in datasets:
        loader = DataLoader(_Made(ds), batch_size=None, num_workers=workers)
        for k, _ in enumerate(loader, 1):
            if args.progress and k % 500 == 0:
                print(f"[frame-cache] {k}/{len(ds)}", file=sys.stderr)
    after = sum(1 for _ in Path(args.frame_cache).rglob("*.npz"))
    return {"frames": sum(len(ds) for ds in datasets), "made": after - before,
            "cache": str(args.frame_cache), "wall_s": time.perf_counter() - t0}


class _Made(torch.utils.data.Dataset):
    """A dataset's samples made (and cached) in a loader worker; only a 0 comes back."""

    def __init__(self, ds: FrameDataset) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> int:
        self.ds[i]
        return 0


def _loaders(run: _Run, data_gen: torch.Generator):
    """``(train_ds, train_loader, val_ds, val_loader)`` (:func:`_datasets`)."""
    args, d = run.args, run.d
    train_ds, val_ds = _datasets(run)
    if d.world > 1:
        sampler = DistributedSampler(train_ds, num_replicas=d.world, rank=d.rank,
                                     shuffle=True, seed=args.seed, drop_last=True)
    else:
        sampler = RandomSampler(train_ds, generator=data_gen)
    sampler = _SkipFirst(sampler)
    loader_kwargs: dict[str, Any] = dict(
        batch_size=args.batch_size, collate_fn=collate, num_workers=args.workers,
        persistent_workers=args.workers > 0,
    )
    train_loader = DataLoader(train_ds, sampler=sampler, drop_last=True, **loader_kwargs)
    if len(train_loader) == 0:
        raise ValueError(
            f"{', '.join(args.logs)}: {len(train_ds)} training frames per process is fewer than "
            f"one batch of {args.batch_size}"
        )
    val_loader = None
    if val_ds is not None and len(val_ds) > 0:
        val_sampler = (DistributedSampler(val_ds, num_replicas=d.world, rank=d.rank, shuffle=False)
                       if d.world > 1 else SequentialSampler(val_ds))
        val_loader = DataLoader(val_ds, sampler=val_sampler, **loader_kwargs)
    return train_ds, train_loader, val_ds, val_loader


class _Recorder:
    """Rank 0's metric sinks: ``train.jsonl``, TensorBoard and the progress bar."""

    def __init__(self, run: _Run) -> None:
        self.run = run
        self.writer = None
        self.file = None
        self.bar = None

    def __enter__(self) -> _Recorder:
        run, args = self.run, self.run.args
        if not run.d.main:
            return self
        if args.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as e:  # tensorboard is a dependency, but training need not fail
                print(f"[train] warning: no TensorBoard scalars ({e}); train.jsonl only",
                      file=sys.stderr)
            else:
                self.writer = SummaryWriter(str(run.out / "tb"),
                                            purge_step=run.start_step or None)
        self.file = (run.out / "train.jsonl").open("a")
        if args.progress:
            from tqdm import tqdm

            self.bar = tqdm(total=args.steps, initial=run.start_step, desc=args.agent,
                            file=sys.stderr, dynamic_ncols=True, mininterval=2.0)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sink in (self.bar, self.writer, self.file):
            if sink is not None:
                sink.close()

    def tick(self, loss: torch.Tensor) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{float(loss.detach()):.4g}", refresh=False)

    def record(self, step: int, metrics: dict[str, float]) -> None:
        if not self.run.d.main:
            return
        if self.writer is not None:
            for k, v in metrics.items():
                self.writer.add_scalar(k.replace("_", "/", 1), v, step)
        self.file.write(json.dumps({"step": step, **metrics}) + "\n")
        self.file.flush()
        if not self.run.args.progress:
            print(f"[train] step {step}/{self.run.args.steps} " + " ".join(
                f"{k}={v:.4g}" for k, v in metrics.items()), file=sys.stderr, flush=True)


def _optimise(run: _Run, ddp_model: torch.nn.Module, params, optimizer, scheduler,
              train_loader: DataLoader, val_loader: DataLoader | None, recorder: _Recorder,
              checkpoint) -> tuple[dict[str, float], int]:
    """The optimisation loop from ``run.start_step`` to ``args.steps``: one batch, the task's
    per-step hook, loss, finiteness check, backward, clip, step; log means every ``log_every``
    steps (with validation every ``val_every``), checkpoint every ``checkpoint_every``; at the
    end a full validation, the last record and the last checkpoint. Returns (final metrics,
    step)."""
    args, d, task = run.args, run.d, run.task
    def evaluate_now() -> dict[str, float]:
        metrics = evaluate(task, val_loader, args.val_batches, d=d)
        if d.main:
            metrics.update(diagnose(task, run.diag))
        return metrics

    batches = run.batches
    last: dict[str, float] = {}
    running: dict[str, float] = {}
    n_running = 0
    t_start = time.perf_counter()
    step = run.start_step
    ddp_model.train()
    while step < args.steps:
        batch = next(batches)
        logged = task.before_step(step, args.steps)
        loss, parts = task.step(ddp_model, batch, autocast=run.bf16,
                                channels_last=run.channels_last)
        check_finite(step + 1, loss, parts, d)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = (torch.nn.utils.clip_grad_norm_(params, args.grad_clip) if args.grad_clip > 0
                 else torch.zeros(()))
        optimizer.step()
        scheduler.step()
        step += 1
        for k, v in {"loss": loss, **parts}.items():
            running[k] = running.get(k, 0.0) + float(v.detach().float().mean())
        running["grad_norm"] = running.get("grad_norm", 0.0) + float(gnorm)
        n_running += 1
        recorder.tick(loss)
        if step % args.log_every == 0 or step == args.steps:
            last = _all_mean({f"train_{k}": v / n_running for k, v in running.items()}, d)
            last["train_lr"] = scheduler.get_last_lr()[0]
            last.update({f"train_{k}": v for k, v in logged.items()})
            last["train_sec_per_step"] = (time.perf_counter() - t_start) / (step - run.start_step)
            running, n_running = {}, 0
            if args.val_every and step % args.val_every == 0 and step != args.steps:
                last.update(evaluate_now())
            recorder.record(step, last)
        if step % args.checkpoint_every == 0 and step != args.steps:
            checkpoint(step, last)
    final = dict(last)
    final.update(evaluate_now())
    recorder.record(step, final)
    checkpoint(step, final)
    return final, step


__all__ = ["AGENTS", "CheckpointError", "NonFiniteLossError", "TrainArgs", "attention_noise",
           "check_finite", "evaluate", "parse_overrides", "train"]
