"""Export a training checkpoint as the next version of a shipped agent.

Writes the weights ``agents/<name>/v<k>.pt`` and the card ``agents/<name>.toml`` (``version = k``,
``weights = "<name>/v<k>.pt"``), with ``k`` one more than the newest version there is (the
shipped card's and the archived ones, :mod:`pad_sim.agents.cards`) or ``--version K``. A weights
file is never overwritten; the previous version's stay in git history, where
``make_agent("NAME@vK")`` finds them once :data:`pad_sim.agents.cards.ARCHIVES` names the commit
that holds them.

``python -m pad_sim.train.export --checkpoint runs/sa-nmp/last.pt --name sa-nmp
--data-command "python -m pad_sim.envs.record ..." --train-command "python -m pad_sim.train ..."``

The ``.pt`` file holds only the model's state dict (tensors; loads with ``weights_only=True``).
The agent card (TOML, schema of :mod:`pad_sim.agents.cards`) names the weights file and its
sha256 (verified at load), the model config, the exact data and training commands, the seeds,
the seed range of the data, the training steps and the final validation losses, and its
``[provenance]``: the commit the export ran at (``dirty`` when the tree had uncommitted edits)
and the package versions (:mod:`pad_sim.provenance`). Train and export on one commit
(``scripts/train_agents.sh`` does), so that this commit is also the one that trained.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from pad_sim.agents.cards import archived_versions, current_version, load_card, sha256_of
from pad_sim.config import data_dir
from pad_sim.provenance import run_provenance
from pad_sim.train.checkpoint import load_checkpoint


# --- a small TOML writer (tomllib only reads) --------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        raise ValueError("TOML has no null; drop the key")
    raise ValueError(f"cannot write {type(v).__name__} to TOML")


def to_toml(data: dict[str, Any], _prefix: str = "") -> str:
    """Serialise nested dicts of str/int/float/bool/lists to TOML (``None`` values are dropped)."""
    lines: list[str] = []
    tables: list[tuple[str, dict[str, Any]]] = []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{_key(k)} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{_prefix}.{_key(k)}" if _prefix else _key(k)
        body = to_toml(v, name)
        out += ("\n\n" if out else "") + f"[{name}]" + ("\n" + body if body else "")
    return out + ("\n" if not _prefix else "")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


# --- evaluation -----------------------------------------------------------------------------
def evaluate_checkpoint(path: str | Path, *, logs: str | None = None, batches: int = 0,
                        batch_size: int = 4, frames: int = 0) -> dict[str, float]:
    """Validation metrics (``val_*``) of a training checkpoint on the validation seeds of its
    training logs (or ``logs``), with the current :meth:`pad_sim.train.tasks.Task.evaluate`;
    ``batches=0``: the whole validation split. ``frames > 0``: only that many frames, evenly
    spaced over the split (every family and log, not the first logs' frames), and the result
    holds ``val_frames``. A run that trained with ``--frame-cache`` reads its validation samples
    from that cache when the folder is there, and adds the ones it lacks, as training does (the
    samples it would make, bit for bit: :mod:`pad_sim.train.frame_cache`); a folder that is not
    there is not created."""
    import numpy as np
    from torch.utils.data import DataLoader, Subset

    from pad_sim.config import from_mapping
    from pad_sim.train import tasks
    from pad_sim.train.checkpoint import restore_model
    from pad_sim.train.dataset import FrameDataset, collate, raster_spec, split_logs
    from pad_sim.train.loop import TrainArgs, evaluate

    if frames < 0:
        raise ValueError(f"evaluate_checkpoint: frames must be >= 0, got {frames}")
    ckpt = load_checkpoint(path)
    # the run's --init stays: nothing loads it here (the checkpoint holds every weight), and a
    # vehicle-mask fine-tuned from its card has no --seg-checkpoint without it
    cfg = dict(ckpt["train_config"], progress=False, tensorboard=False, resume=False)
    if logs:
        cfg["logs"] = logs
    args = from_mapping(TrainArgs, cfg)
    _, val = split_logs(args.logs, args.val_every_nth_seed)
    if not val:
        named = [args.logs] if isinstance(args.logs, str | Path) else list(args.logs)
        raise ValueError(f"{', '.join(map(str, named))}: no validation logs (seeds with seed % "
                         f"{args.val_every_nth_seed} == {args.val_every_nth_seed - 1})")
    task = tasks.build_task(args, raster_spec(val))
    restore_model(task.model, ckpt["model"], path)
    ds = FrameDataset(val, num_negatives=task.loss_config.num_negatives, seed=args.seed,
                      targets=task.targets, loss_config=task.loss_config,
                      with_negatives=task.needs_negatives,
                      cache=args.frame_cache if args.frame_cache and Path(args.frame_cache).is_dir()
                      else None)
    if 0 < frames < len(ds):
        ds = Subset(ds, np.linspace(0, len(ds) - 1, frames).round().astype(int).tolist())
    loader = DataLoader(ds, batch_size=batch_size, collate_fn=collate)
    metrics = evaluate(task, loader, batches or len(loader))
    if frames:
        metrics["val_frames"] = float(len(ds))
    return metrics


# --- command chains -------------------------------------------------------------------------
def command_chain(checkpoint: str | Path, commands_file: str | Path) -> str:
    """The exact training commands that produced ``checkpoint``, in order, joined by `` && ``:
    its own command and, recursively, those of its ``--init`` and ``--seg-checkpoint``
    checkpoints (an ``--init`` card contributes the chain its card records).
    ``commands_file`` holds one ``python -m pad_sim.train ...`` line per run (the run is matched
    by its ``--out`` folder). Raises ``ValueError`` naming a run with no line."""
    lines = Path(commands_file).read_text().splitlines()
    by_out: dict[str, str] = {}
    for line in lines:
        words = line.split()
        if "--out" in words:
            by_out[Path(words[words.index("--out") + 1]).as_posix()] = line.strip()
    order: list[str] = []

    def visit(ckpt_path: Path) -> None:
        if ckpt_path.suffix == ".toml":  # --init from a shipped card: its own recorded chain
            chain = load_card(ckpt_path).training.train_command
            if chain not in order:
                order.append(chain)
            return
        cfg = load_checkpoint(ckpt_path)["train_config"]
        for dep in (cfg.get("init"), cfg.get("seg_checkpoint")):
            if dep:
                visit(Path(dep))
        out = Path(cfg["out"]).as_posix()
        if out not in by_out:
            raise ValueError(f"{commands_file}: no command line with --out {out}")
        if by_out[out] not in order:
            order.append(by_out[out])

    visit(Path(checkpoint))
    return " && ".join(order)


# --- export ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExportArgs:
    """Export a training checkpoint as the next version of an agent: agents/<name>/v<k>.pt and
    its card agents/<name>.toml."""

    checkpoint: str
    """Training checkpoint (runs/<name>/last.pt)."""
    name: str
    """Agent name (the registry name: sa-nmp, dense, ...)."""
    out_dir: str = str(data_dir("agents"))
    """Folder of shipped agents."""
    data_command: str = ""
    """The exact command that recorded the expert logs."""
    train_command: str = ""
    """The exact training command(s) that produced the checkpoint (and its --init chain)."""
    commands_file: str = ""
    """Instead of --train-command: a file of the training commands run (one per line); the chain
    of the checkpoint (its --init / --seg-checkpoint ancestors) is composed from it."""
    data_seeds: str = ""
    """Seed range of the expert logs, e.g. 'highway 0:20, merge 0:20'."""
    description: str = ""
    """One line about the agent."""
    half: bool = False
    """Store float tensors as float16 (halves the file; loaded back as float32)."""
    evaluate: bool = False
    """Re-run validation with the current code for the card's metrics (the whole validation
    split, or --evaluate-frames of it)."""
    evaluate_frames: int = 0
    """With --evaluate: that many validation frames, evenly spaced over the split (0: all). The
    card's metrics then hold val_frames."""
    version: int = 0
    """The version to write (0: one more than the newest there is)."""
    beside: bool = False
    """Write the version beside the shipped one instead of shipping it: its card goes to
    ``<out_dir>/<name>/v<k>.toml`` (weights ``v<k>.pt`` beside it, an archived version's
    layout) and the shipped card ``<out_dir>/<name>.toml`` is left as it is. Commit it, remove
    it from the tree in the next commit, and name the first commit in
    :data:`pad_sim.agents.cards.ARCHIVES`: ``NAME@vK`` then loads it from git history
    (docs/provenance_and_releases.md)."""

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"ExportArgs.name must be a plain agent name, got {self.name!r}")
        if self.version < 0:
            raise ValueError(f"ExportArgs.version must be >= 0, got {self.version}")
        if self.evaluate_frames < 0:
            raise ValueError(f"ExportArgs.evaluate_frames must be >= 0, got {self.evaluate_frames}")


def export(args: ExportArgs, *, extra: dict[str, Any] | None = None,
           metrics: dict[str, float] | None = None) -> tuple[Path, Path]:
    """Write version ``k`` (``args.version``, else the next one): ``<out_dir>/<name>/v<k>.pt``
    (state dict only), then its card ``<out_dir>/<name>.toml`` (with ``args.beside``:
    ``<out_dir>/<name>/v<k>.toml``, the shipped card untouched). Returns the weights and the
    card. An existing weights file is never replaced.

    ``metrics`` (e.g. from :func:`evaluate_checkpoint`) replace the checkpoint's last ``val_*``.
    """
    ckpt = load_checkpoint(args.checkpoint)
    train_command = args.train_command
    if not train_command and args.commands_file:
        train_command = command_chain(args.checkpoint, args.commands_file)
    out_dir = Path(args.out_dir)
    beside = sorted(int(p.stem[1:]) for p in (out_dir / args.name).glob("v*.toml")
                    if p.stem[1:].isdigit()) if (out_dir / args.name).is_dir() else []
    version = args.version or max((*archived_versions(args.name), *beside,
                                   current_version(args.name, out_dir) or 0)) + 1
    (out_dir / args.name).mkdir(parents=True, exist_ok=True)
    state = {
        k: (v.half() if args.half and v.is_floating_point() else v).contiguous()
        for k, v in ckpt["model"].items()
    }
    weights = out_dir / args.name / f"v{version}.pt"
    tmp = weights.with_name(weights.name + ".tmp")
    torch.save(state, tmp)
    try:
        os.link(tmp, weights)  # fails if the version exists: versions are not rewritten
    except FileExistsError:
        raise FileExistsError(f"{weights} already exists: versions are not rewritten; pass "
                              "--version K for another") from None
    finally:
        tmp.unlink()
    train_cfg = ckpt["train_config"]
    if metrics is None:
        metrics = {k: v for k, v in ckpt.get("metrics", {}).items() if k.startswith("val_")}
    card: dict[str, Any] = {
        "name": args.name,
        "agent": ckpt["agent"],
        "description": args.description or None,
        "version": version,
        "weights": weights.name if args.beside else f"{args.name}/{weights.name}",
        "sha256": sha256_of(weights),
        "model": ckpt["model_config"],
        "training": {
            "data_command": args.data_command or None,
            "train_command": train_command or None,
            "data_seeds": args.data_seeds or None,
            "seed": train_cfg.get("seed"),
            "val_every_nth_seed": train_cfg.get("val_every_nth_seed"),
            "train_steps": int(ckpt["step"]),
            "batch_size": train_cfg.get("batch_size"),
            "lr": train_cfg.get("lr"),
            "init": train_cfg.get("init"),
            "loss_overrides": list(train_cfg.get("loss") or []),
        },
        "metrics": metrics,
        "provenance": _provenance(run_provenance(), args.checkpoint),
    }
    if extra:
        card.update(extra)
    header = (f"# Agent card for {args.name!r} v{version}, written by pad_sim.train.export from "
              f"{Path(args.checkpoint).as_posix()}\n")
    path = (out_dir / args.name / f"v{version}.toml" if args.beside
            else out_dir / f"{args.name}.toml")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(header + to_toml(card))
    os.replace(tmp, path)
    return weights, path


def _provenance(prov: dict[str, Any], checkpoint: str) -> dict[str, Any]:
    """The card's ``[provenance]``: the exporting commit (absent outside a checkout), whether
    the tree was dirty, the package versions (only the installed ones: TOML has no null)."""
    return {"commit": prov["commit"], "dirty": prov["dirty"],
            "source": f"pad_sim.train.export --checkpoint {Path(checkpoint).as_posix()}",
            "versions": {k: v for k, v in prov["versions"].items() if v is not None}}


def main(argv: list[str] | None = None) -> None:
    from pad_sim.cli_args import parse

    args = parse(ExportArgs, argv, prog="python -m pad_sim.train.export")
    metrics = (evaluate_checkpoint(args.checkpoint, frames=args.evaluate_frames)
               if args.evaluate else None)
    weights, card = export(args, metrics=metrics)
    print(f"wrote {weights} ({weights.stat().st_size / 1e6:.2f} MB), its card and {card}")


if __name__ == "__main__":
    main()
