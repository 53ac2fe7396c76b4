"""Training checkpoints: atomic save, strict load with ``weights_only=True``.

A checkpoint is one ``torch.save`` file holding only plain containers and tensors, so it loads
with ``torch.load(weights_only=True)`` (no pickled code runs)::

    {"format": "pad-sim-checkpoint", "version": 1,
     "agent": str,                     # dense, sa-nmp, ..., vehicle-seg
     "step": int,                      # optimisation steps completed
     "model": state_dict, "optimizer": state_dict, "scheduler": state_dict,
     "model_config": dict,             # ModelConfig as a plain dict (config.to_dict)
     "train_config": dict,             # TrainArgs as a plain dict
     "rng": {name: uint8 tensor},      # torch.Generator states
     "metrics": dict}                  # last train / val losses

Writes go to ``<name>.tmp`` then ``os.replace`` onto the final name, so a killed writer never
leaves a half file under the real name. Every failure to read names the file and the problem.
"""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from pad_sim.agents.cards import CardError, card_path
from pad_sim.agents.factory import split_version
from pad_sim.agents.learned import load_card, load_weights

FORMAT = "pad-sim-checkpoint"
VERSION = 1
REQUIRED_KEYS = ("format", "version", "agent", "step", "model", "model_config", "train_config")


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, truncated, of another format or does not match."""


def save_checkpoint(
    path: str | Path,
    *,
    agent: str,
    step: int,
    model_state: dict[str, torch.Tensor],
    model_config: dict[str, Any],
    train_config: dict[str, Any],
    optimizer_state: dict[str, Any] | None = None,
    scheduler_state: dict[str, Any] | None = None,
    rng: dict[str, torch.Tensor] | None = None,
    metrics: dict[str, float] | None = None,
) -> Path:
    """Write a checkpoint atomically (temp file + ``os.replace``); returns the final path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "agent": str(agent),
        "step": int(step),
        "model": {k: v.detach().cpu() for k, v in model_state.items()},
        "optimizer": optimizer_state or {},
        "scheduler": scheduler_state or {},
        "model_config": dict(model_config),
        "train_config": dict(train_config),
        "rng": dict(rng or {}),
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
    }
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(
    path: str | Path,
    *,
    agent: str | None = None,
    model_config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` with ``weights_only=True``.

    ``agent`` / ``model_config``, when given, must match what the file records (a fine-tune may
    pass only ``model_config`` keys that must agree). Raises :class:`CheckpointError` naming the
    file and the problem for a missing, truncated, corrupt, foreign or mismatched file.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read checkpoint ({e})") from None
    if not raw:
        raise CheckpointError(f"{path}: empty checkpoint file (0 bytes)")
    if not raw.startswith(b"PK\x03\x04"):
        raise CheckpointError(
            f"{path}: corrupt or truncated checkpoint ({len(raw)} bytes): not a torch.save zip file"
        )
    try:
        ckpt = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"{path}: checkpoint holds objects that weights_only loading refuses ({e})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError) as e:
        raise CheckpointError(
            f"{path}: corrupt or truncated checkpoint ({len(raw)} bytes): {e}"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a pad-sim training checkpoint (format != {FORMAT!r})")
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    if not isinstance(ckpt["version"], int) or ckpt["version"] > VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {ckpt['version']!r} is newer than this pad-sim reads "
            f"({VERSION})"
        )
    if agent is not None and ckpt["agent"] != agent:
        raise CheckpointError(f"{path}: checkpoint is for agent {ckpt['agent']!r}, not {agent!r}")
    if model_config is not None:
        diff = {
            k: (ckpt["model_config"].get(k, "<absent>"), v)
            for k, v in model_config.items()
            if ckpt["model_config"].get(k, "<absent>") != v
        }
        if diff:
            raise CheckpointError(
                f"{path}: model config mismatch (key: (file, expected)): {diff}"
            )
    return ckpt


def is_card_init(init: str | Path | None) -> bool:
    """True if an ``--init`` names agent weights (a card ``.toml`` or ``NAME@vK``), not a
    training checkpoint."""
    return init is not None and (str(init).endswith(".toml") or "@v" in str(init))


def load_init(path: str | Path) -> dict[str, Any]:
    """The start of a fine-tune (``--init``): a training checkpoint (:func:`load_checkpoint`),
    an agent card (``.toml``, e.g. ``agents/dense.toml``) or a weights version ``NAME@vK``
    (``dense@v3``: archived versions load from git history, :mod:`pad_sim.agents.cards`), whose
    weights are read with their sha256 verified. A card gives ``{"model", "step", "agent",
    "card"}`` (``step``: the card's training steps), so a chain whose ``runs/`` is gone can start
    again from what it shipped. Raises :class:`CheckpointError` naming the file."""
    if not is_card_init(path):
        return load_checkpoint(path)
    if not str(path).endswith(".toml"):
        try:
            path = card_path(*split_version(str(path)))
        except ValueError as e:
            raise CheckpointError(f"--init {path}: {e}") from None
    path = Path(path)
    try:
        card = load_card(path)
        model = load_weights(card, path)
    except CardError as e:
        raise CheckpointError(f"{path}: cannot initialise from this card: {e}") from None
    return {"model": model.state_dict(), "step": card.training.train_steps or 0,
            "agent": card.name, "card": card}


def restore_model(
    model: torch.nn.Module, state: dict[str, torch.Tensor], path: str | Path, *, strict: bool = True
) -> list[str]:
    """``model.load_state_dict(state)`` with a :class:`CheckpointError` naming ``path`` on a
    mismatch (missing / unexpected keys, wrong shapes). Returns the missing keys (non-strict)."""
    own = model.state_dict()
    bad_shapes = [
        f"{k}: file {tuple(v.shape)} vs model {tuple(own[k].shape)}"
        for k, v in state.items()
        if k in own and tuple(v.shape) != tuple(own[k].shape)
    ]
    if bad_shapes:
        raise CheckpointError(f"{path}: parameter shapes do not match the model: {bad_shapes[:5]}")
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if strict and (missing or unexpected):
        raise CheckpointError(
            f"{path}: state dict does not match the model: missing {missing[:8]}, "
            f"unexpected {unexpected[:8]}"
        )
    model.load_state_dict({k: v for k, v in state.items() if k in own}, strict=False)
    return missing
