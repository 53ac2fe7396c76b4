"""Episode records: one JSON object per line in ``OUT/records.jsonl``, crash-safe.

Each record is written as one line, flushed and fsynced before the next episode is counted
as finished, so a ``kill -9`` loses at most the line being written. On ``--resume`` the file is
read back, a torn (unparsable or unterminated) last line is truncated away, and the keys
``(agent, mode, scenario, seed)`` already present are skipped: no finished episode is lost,
none is duplicated. ``--retry-failed`` also reruns the ``failed`` ones (the old lines move to
``records.failed.jsonl``: see :func:`set_aside_failed`).

A committed (kept) records file is gzipped, ``records.jsonl.gz``: :func:`read_records` reads it
when given its path, or when given ``records.jsonl`` and only the ``.gz`` exists.

Record schema (keys sorted when written)::

    key       "agent|mode|scenario|seed"
    agent, mode, scenario, family, seed
    status    "ok" | "failed" | "excluded"
    error     str | null          (failed: the exception / timeout / crash; excluded: why)
    metrics   {name: float | null} (open: per-log frame means + frames; closed: per episode)
    stats     {backbone_gflops, sparsity, ...}  mean over the episode's plans (Plan.stats)
    config    {suite, env overrides, sim settings}: what is needed to rerun the episode
    timing    {planning_latency_ms, backbone_latency_ms, wall_s}: wall-clock, NOT reproducible
    provenance {commit, dirty, versions: {pad-sim, torch, highway-env, gymnasium, numpy},
              weights_sha256, weights_version}   what produced it (pad_sim.provenance; absent
              in records written before provenance existed: "unknown")

Everything except ``timing`` is identical, bit for bit, on every backend. Lines are in
completion order (which differs between backends); compare them as a set, or sorted by key.
"""

from __future__ import annotations

import gzip
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

RECORDS_FILE = "records.jsonl"
GZ_SUFFIX = ".gz"
"""A kept (committed) records file is gzipped: ``records.jsonl.gz`` beside where
``records.jsonl`` would be. Readers take either; writers only write the plain file."""
MODES = ("open", "closed-nonreactive", "closed-reactive")
"""Evaluation modes; ``all`` on the command line means every one of these."""


def record_key(agent: str, mode: str, scenario: str, seed: int) -> str:
    """The identity of an episode record."""
    return f"{agent}|{mode}|{scenario}|{int(seed)}"


def clean(value: Any) -> Any:
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python, tuples -> lists."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, str | bytes):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(record: dict[str, Any]) -> str:
    """Canonical one-line JSON of a record (sorted keys, no NaN)."""
    return json.dumps(clean(record), sort_keys=True, allow_nan=False, separators=(",", ":"))


def resolve_records_path(path: str | Path) -> Path:
    """The file to read for a records path: ``path`` itself if it exists, else ``path + ".gz"``
    if that exists (a kept, gzipped records file), else ``path`` (which does not exist)."""
    path = Path(path)
    if not path.exists() and path.suffix != GZ_SUFFIX:
        gz = path.with_name(path.name + GZ_SUFFIX)
        if gz.exists():
            return gz
    return path


def read_records(path: str | Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """Read a records file. A torn last line (no newline or not JSON) is ignored, and with
    ``repair=True`` truncated from the file. A corrupt line elsewhere is an error.

    ``path`` may name a gzipped file (``records.jsonl.gz``), and a plain path that does not exist
    is read from ``path + ".gz"`` when that exists (:func:`resolve_records_path`). A gzipped file
    is read-only: ``repair`` never rewrites it. A missing file reads as no records."""
    path = resolve_records_path(path)
    if not path.exists():
        return []
    gzipped = path.suffix == GZ_SUFFIX
    raw = gzip.decompress(path.read_bytes()) if gzipped else path.read_bytes()
    *complete, _torn = raw.split(b"\n")  # _torn: bytes after the last newline (writer died)
    records: list[dict[str, Any]] = []
    good_end = 0
    for i, line in enumerate(complete):
        try:
            rec = json.loads(line) if line.strip() else None
            if rec is not None and (not isinstance(rec, dict) or "key" not in rec):
                raise ValueError("not a record")
        except ValueError:
            if i == len(complete) - 1:
                break  # a damaged final line: treat as torn
            raise ValueError(f"{path}: corrupt record on line {i + 1}") from None
        if rec is not None:
            records.append(rec)
        good_end += len(line) + 1
    if repair and not gzipped and good_end < len(raw):
        with path.open("r+b") as f:
            f.truncate(good_end)
            f.flush()
            os.fsync(f.fileno())
    return records


FAILED_FILE = "records.failed.jsonl"
"""Where ``--retry-failed`` moves the failed records it reruns (kept, not lost)."""


def set_aside_failed(path: str | Path) -> list[dict[str, Any]]:
    """Move the ``failed`` records of a records file to :data:`FAILED_FILE` beside it (appended,
    fsynced), then rewrite the records file without them (temp file + ``os.replace``, so a
    crash leaves either the old or the new file). Returns the records set aside."""
    path = Path(path)
    records = read_records(path, repair=True)
    failed = [r for r in records if r.get("status") == "failed"]
    if not failed:
        return []
    with (path.parent / FAILED_FILE).open("a", encoding="utf-8") as f:
        f.writelines(dumps(r) + "\n" for r in failed)
        f.flush()
        os.fsync(f.fileno())
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as f:
        f.writelines(dumps(r) + "\n" for r in records if r.get("status") != "failed")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return failed


class RecordWriter:
    """Append records one line at a time; each line is flushed and fsynced."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("a", encoding="utf-8")
        self.keys: set[str] = set()

    def write(self, record: dict[str, Any]) -> None:
        if record["key"] in self.keys:
            raise ValueError(f"duplicate record {record['key']!r}")
        self._f.write(dumps(record) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())
        self.keys.add(record["key"])

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def sorted_records(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records in canonical order (agent, mode, scenario, seed)."""
    return sorted(records, key=lambda r: (r["agent"], r["mode"], r["scenario"], int(r["seed"])))


def without_timing(record: dict[str, Any]) -> dict[str, Any]:
    """The reproducible part of a record (everything but ``timing``)."""
    return {k: v for k, v in record.items() if k != "timing"}
