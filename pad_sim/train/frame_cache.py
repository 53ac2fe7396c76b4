"""An on-disk cache of training samples: the raster, the labels and the negatives of a frame,
computed once and read back bit for bit by every later run.

A :class:`~pad_sim.train.dataset.FrameDataset` sample costs about 0.03 - 0.08 s to make: the
LiDAR raster and the negatives' violation flags. With ``--workers 0`` that is as long as the
model's step (docs/training.md). Every agent of a recipe trains on the same logs, with the same
seed and data order, so the six runs (and every training seed of the attention study) make the
same samples again. With ``--frame-cache DIR`` the first run writes each sample it makes and
the others read it.

- **Key:** the sha256 of the log file's bytes, the simulation step, the dataset seed and sample
  index (the negatives are drawn from ``(seed, index)``), whether the sample has negatives, and
  the loss-config fields that choose them (:data:`NEGATIVE_FIELDS`), with
  :data:`CACHE_VERSION`. A DAgger log's label is part of the sample: its sidecar's sha256 is in
  the key too. Anything else (the model, the other loss weights, the task's targets) does not
  change a cached sample, and the targets are recomputed from the cached labels.
- **Lossless:** every raster channel whose values are 0 / 1 is bit-packed, and any other
  channel is stored as indices into its own sorted values (``ego_history`` has 11). The raster
  read back equals the one made, bit for bit (tested).
- **Filling it first:** ``python -m pad_sim.train.frame_cache --summary S.json --fill-workers
  2 TRAINING FLAGS...`` makes every training and validation sample of the run those flags
  describe (``python -m pad_sim.train``'s own flags, ``--frame-cache`` among them), in parallel,
  and writes a summary last. Every agent's run after it is then compute-bound.
- **Files:** one ``.npz`` per sample under ``DIR/<key[:2]>/<key>.npz``, written to a temporary
  name and renamed, so two runs that share a cache never read a half-written file. A file that
  fails to load is made again and overwritten. The labels are pickled: a cache is this
  machine's own scratch data, never something to download.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CACHE_VERSION", "NEGATIVE_FIELDS", "SampleCache", "pack_raster", "unpack_raster"]

CACHE_VERSION = 1
"""Bumped whenever what a sample holds, or how it is made, changes."""
NEGATIVE_FIELDS = ("negative_pool_factor", "hard_negative_share",
                   "near_actor_share", "near_actor_m", "violation_collision",
                   "violation_drivable", "violation_lane", "ego_length_m", "ego_width_m")
"""The ``LossConfig`` fields that choose a frame's negatives and their violation weights
(:func:`pad_sim.train.dataset.frame_negatives`)."""
SAMPLE_ARRAYS = ("expert", "ego_state", "ego_motion", "negatives", "violations", "negative_kind")
"""The sample's arrays besides the raster (those present are stored)."""


def pack_raster(raster: np.ndarray) -> dict[str, np.ndarray]:
    """A raster ``(C, H, W)`` float32 as arrays: the 0 / 1 channels bit-packed, the others as
    uint8 (or uint16) indices into their sorted values."""
    r = np.asarray(raster)
    if r.ndim != 3 or r.dtype != np.float32:
        raise ValueError(f"pack_raster: need a (C, H, W) float32 raster, got {r.shape} {r.dtype}")
    binary = np.array([bool(np.isin(c, (0.0, 1.0)).all()) for c in r])
    out = {"shape": np.array(r.shape, np.int64), "binary": binary,
           "bits": np.packbits(r[binary].astype(bool).ravel())}
    for k in np.flatnonzero(~binary):
        values, index = np.unique(r[k], return_inverse=True)
        out[f"values{k}"] = values
        out[f"index{k}"] = index.reshape(r.shape[1:]).astype(
            np.uint8 if len(values) <= 256 else np.uint16)
    return out


def unpack_raster(packed: Any) -> np.ndarray:
    """The raster :func:`pack_raster` stored, bit for bit."""
    shape = tuple(int(v) for v in packed["shape"])
    binary = np.asarray(packed["binary"], dtype=bool)
    out = np.empty(shape, np.float32)
    n = int(binary.sum()) * shape[1] * shape[2]
    bits = np.unpackbits(packed["bits"], count=n).reshape(-1, shape[1], shape[2])
    out[binary] = bits.astype(np.float32)
    for k in np.flatnonzero(~binary):
        out[k] = packed[f"values{k}"][packed[f"index{k}"]]
    return out


class SampleCache:
    """The samples of a :class:`~pad_sim.train.dataset.FrameDataset`, on disk under ``root``."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._file_sha: dict[tuple[str, int, int], str] = {}

    def file_sha(self, path: str | Path) -> str:
        """sha256 of a file's bytes (remembered per path, size and mtime)."""
        p = Path(path)
        st = p.stat()
        ident = (str(p.resolve()), st.st_size, st.st_mtime_ns)
        if ident not in self._file_sha:
            self._file_sha[ident] = hashlib.sha256(p.read_bytes()).hexdigest()
        return self._file_sha[ident]

    def key(self, log: str | Path, step: int, *, seed: int, index: int, num_negatives: int,
            loss_config: Any, label_file: str | Path | None = None) -> str:
        """The key of one sample (module docstring); ``num_negatives`` 0: no negatives."""
        fields = ({f: getattr(loss_config, f) for f in NEGATIVE_FIELDS} if num_negatives
                  else {})
        parts = [CACHE_VERSION, self.file_sha(log), int(step), int(seed), int(index),
                 int(num_negatives), sorted(fields.items()),
                 self.file_sha(label_file) if label_file is not None else None]
        return hashlib.sha256(repr(parts).encode()).hexdigest()

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    def load(self, key: str) -> tuple[np.ndarray, Any, tuple[str, ...], dict[str, np.ndarray]
                                      ] | None:
        """``(raster, labels, channel names, arrays)`` of a cached sample, or None when it is
        not there or its file does not load (then it is made again)."""
        p = self.path(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                raster = unpack_raster(z)
                labels = pickle.loads(z["labels"].tobytes())
                names = tuple(str(n) for n in z["channel_names"])
                arrays = {k: z[k] for k in SAMPLE_ARRAYS if k in z.files}
        except (OSError, ValueError, KeyError, EOFError, pickle.UnpicklingError):
            return None
        return raster, labels, names, arrays

    def save(self, key: str, raster: np.ndarray, labels: Any, channel_names: tuple[str, ...],
             arrays: dict[str, np.ndarray]) -> None:
        """Store a sample (atomically: a temporary file renamed into place)."""
        p = self.path(key)
        p.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, **pack_raster(raster),
                 labels=np.frombuffer(pickle.dumps(labels, protocol=5), np.uint8),
                 channel_names=np.array(channel_names, dtype=str),
                 **{k: np.asarray(v) for k, v in arrays.items() if k in SAMPLE_ARRAYS})
        tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, p)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m pad_sim.train.frame_cache", allow_abbrev=False,
        description="Fill a --frame-cache with every sample of the run the training flags "
                    "describe (the flags of python -m pad_sim.train, after these options).")
    ap.add_argument("--summary", required=True, help="write the summary JSON here, last")
    ap.add_argument("--fill-workers", type=int, default=2, help="loader processes (0: inline)")
    known, rest = ap.parse_known_args(argv)
    from pad_sim.cli_args import parse
    from pad_sim.train.loop import TrainArgs, fill_frame_cache

    args = parse(TrainArgs, rest, prog="python -m pad_sim.train.frame_cache ... TRAINING FLAGS")
    try:
        summary = fill_frame_cache(args, known.fill_workers)
    except ValueError as e:
        print(f"frame_cache: {e}", file=sys.stderr)
        return 2
    out = Path(known.summary)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    os.replace(tmp, out)
    print(f"[frame-cache] {summary['frames']} frames, {summary['made']} made, "
          f"{summary['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
