"""Export a training checkpoint to a shipped agent: ``agents/<name>.pt`` + ``agents/<name>.toml``.

``python -m pad_sim.train.export --checkpoint runs/sa-nmp/last.pt --name sa-nmp
--data-command "python -m pad_sim.envs.record ..." --train-command "python -m pad_sim.train ..."``

The ``.pt`` file holds only the model's state dict (tensors; loads with ``weights_only=True``).
The agent card (TOML, schema of :mod:`pad_sim.agents.learned`) names the weights file and its
sha256 (verified at load), the model config, the exact data and training commands, the seeds,
the seed range of the data, the training steps and the final validation losses.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from pad_sim.config import REPO_ROOT
from pad_sim.train.checkpoint import load_checkpoint


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


# --- export ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExportArgs:
    """Export a training checkpoint to agents/<name>.pt and the agent card agents/<name>.toml."""

    checkpoint: str
    """Training checkpoint (runs/<name>/last.pt)."""
    name: str
    """Agent name (the registry name: sa-nmp, dense, ...)."""
    out_dir: str = str(REPO_ROOT / "agents")
    """Folder of shipped agents."""
    data_command: str = ""
    """The exact command that recorded the expert logs."""
    train_command: str = ""
    """The exact training command(s) that produced the checkpoint (and its --init chain)."""
    data_seeds: str = ""
    """Seed range of the expert logs, e.g. 'highway 0:20, merge 0:20'."""
    description: str = ""
    """One line about the agent."""
    half: bool = False
    """Store float tensors as float16 (halves the file; loaded back as float32)."""

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"ExportArgs.name must be a plain agent name, got {self.name!r}")


def export(args: ExportArgs, *, extra: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``<out_dir>/<name>.pt`` (state dict only) and ``<out_dir>/<name>.toml``."""
    ckpt = load_checkpoint(args.checkpoint)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = {
        k: (v.half() if args.half and v.is_floating_point() else v).contiguous()
        for k, v in ckpt["model"].items()
    }
    weights = out_dir / f"{args.name}.pt"
    tmp = weights.with_name(weights.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, weights)
    train_cfg = ckpt["train_config"]
    metrics = {k: v for k, v in ckpt.get("metrics", {}).items() if k.startswith("val_")}
    card: dict[str, Any] = {
        "name": args.name,
        "agent": ckpt["agent"],
        "description": args.description or None,
        "weights": weights.name,
        "sha256": sha256_file(weights),
        "model": ckpt["model_config"],
        "training": {
            "data_command": args.data_command or None,
            "train_command": args.train_command or None,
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
    }
    if extra:
        card.update(extra)
    path = out_dir / f"{args.name}.toml"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(
        f"# Agent card for {args.name!r}, written by pad_sim.train.export from "
        f"{Path(args.checkpoint).as_posix()}\n" + to_toml(card)
    )
    os.replace(tmp, path)
    return weights, path


def main(argv: list[str] | None = None) -> None:
    from pad_sim.train.cli import parse

    args = parse(ExportArgs, argv, prog="python -m pad_sim.train.export")
    weights, card = export(args)
    print(f"wrote {weights} ({weights.stat().st_size / 1e6:.2f} MB) and {card}")


if __name__ == "__main__":
    main()
