"""EpisodeLog: the compact vector record of an episode. It is the dataset, the input of the
metrics, and what non-reactive traffic replays.

Schema (version :data:`SCHEMA_VERSION`), one ``.npz`` file per episode:

- ``states``  ``(S, V, STATE_DIM)`` float64: every vehicle at every simulation step, world frame.
  Vehicle 0 is the ego. Rows of absent vehicles are NaN.
- ``valid``   ``(S, V)`` bool: vehicle present at that step.
- ``plans``   ``(P, T, 3)`` float64: each planning step's ego plan (ego frame at planning time).
- ``plan_steps`` ``(P,)`` int64: the simulation step at which each plan was made.
- ``events``  ``(S, len(EVENT_NAMES))`` float64: per-step event flags/values, columns EVENT_NAMES.
- ``collided_with`` ``(S,)`` int64: vehicle index the ego overlapped at that step, -1 if none.
- map polylines (``map_<kind>_<i>``) and ``meta`` (JSON: schema_version, scenario, seed,
  sim_dt_s, plan_every, config, ids of highway-env vehicles, summary).

``load`` checks the version, the shapes and the checksum and refuses a corrupt or newer file.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.conventions import PLAN_STEPS, STATE_DIM
from pad_sim.scene import MapGeometry, Scene

SCHEMA_VERSION = 1

EVENT_NAMES = (
    "collision",  # 1 if the ego box overlaps another vehicle's box
    "collision_at_fault",  # 1 if that collision is the ego's fault
    "lane_violation",  # 1 if an ego box corner is across a solid line or off the drivable area
    "off_road",  # 1 if an ego box corner is outside the drivable area
    "wrong_way",  # 1 if the ego drives against its lane's direction
    "route_progress_m",  # arc length along the route reached so far [m]
)

_MAP_KINDS = ("centerlines", "solid_lines", "dashed_lines", "lane_polygons")


class LogError(ValueError):
    """A log file is corrupt, truncated, of a newer schema or inconsistent."""


@dataclass(frozen=True)
class EpisodeLog:
    states: np.ndarray
    valid: np.ndarray
    plans: np.ndarray
    plan_steps: np.ndarray
    events: np.ndarray
    collided_with: np.ndarray
    map: MapGeometry
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        s, v = self.valid.shape
        checks = [
            (self.states.shape == (s, v, STATE_DIM), f"states {self.states.shape}"),
            (self.plans.ndim == 3 and self.plans.shape[1:] == (PLAN_STEPS, 3),
             f"plans {self.plans.shape}"),
            (self.plan_steps.shape == (self.plans.shape[0],),
             f"plan_steps {self.plan_steps.shape}"),
            (self.events.shape == (s, len(EVENT_NAMES)), f"events {self.events.shape}"),
            (self.collided_with.shape == (s,), f"collided_with {self.collided_with.shape}"),
        ]
        bad = [msg for ok, msg in checks if not ok]
        if bad:
            raise LogError(f"inconsistent EpisodeLog (S={s}, V={v}): bad shapes {bad}")

    # --- views -------------------------------------------------------------------------------
    @property
    def num_steps(self) -> int:
        return self.valid.shape[0]

    @property
    def sim_dt_s(self) -> float:
        return float(self.meta["sim_dt_s"])

    def event(self, name: str) -> np.ndarray:
        """Column ``name`` of the per-step events, shape ``(S,)``."""
        if name not in EVENT_NAMES:
            raise KeyError(f"unknown event {name!r}; events are {EVENT_NAMES}")
        return self.events[:, EVENT_NAMES.index(name)]

    def scene(self, step: int) -> Scene:
        """The :class:`Scene` at simulation step ``step`` (only vehicles present then)."""
        present = np.flatnonzero(self.valid[step])
        others = present[present != 0]
        return Scene(
            time_s=step * self.sim_dt_s,
            ego=self.states[step, 0].copy(),
            actors=self.states[step, others].copy(),
            actor_ids=others.astype(np.int64),
        )

    # --- files -------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write atomically (temp file + rename) so a killed writer never leaves a half file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "states": self.states, "valid": self.valid, "plans": self.plans,
            "plan_steps": self.plan_steps, "events": self.events,
            "collided_with": self.collided_with, "map_route": self.map.route,
        }
        for kind in _MAP_KINDS:
            for i, line in enumerate(getattr(self.map, kind)):
                arrays[f"map_{kind}_{i}"] = line
        meta = dict(self.meta, schema_version=SCHEMA_VERSION)
        meta["checksum"] = _checksum(arrays)
        arrays["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
        return path


def load(path: str | Path) -> EpisodeLog:
    """Read a log written by :meth:`EpisodeLog.save`; refuse corrupt, truncated or newer files."""
    path = Path(path)
    try:
        arrays = read_npz(path.read_bytes())
    except FileNotFoundError:
        raise LogError(f"{path}: no such log file") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error) as e:
        raise LogError(f"{path}: corrupt or truncated log file ({e})") from None
    if "meta" not in arrays:
        raise LogError(f"{path}: not an EpisodeLog (no meta record)")
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LogError(f"{path}: corrupt meta record ({e})") from None
    version = meta.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise LogError(
            f"{path}: log schema version {version!r} is newer than this pad-sim reads "
            f"({SCHEMA_VERSION}); upgrade pad-sim"
        )
    if meta.pop("checksum", None) != _checksum(arrays):
        raise LogError(f"{path}: checksum mismatch (the file was modified or corrupted)")
    required = ("states", "valid", "plans", "plan_steps", "events", "collided_with", "map_route")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise LogError(f"{path}: missing arrays {missing}")
    geometry = {
        kind: tuple(arrays[k] for k in sorted(
            (k for k in arrays if k.startswith(f"map_{kind}_")),
            key=lambda k: int(k.rsplit("_", 1)[1]),
        ))
        for kind in _MAP_KINDS
    }
    return EpisodeLog(
        states=arrays["states"], valid=arrays["valid"], plans=arrays["plans"],
        plan_steps=arrays["plan_steps"], events=arrays["events"],
        collided_with=arrays["collided_with"],
        map=MapGeometry(route=arrays["map_route"], **geometry), meta=meta,
    )


_NPY_HEADER = re.compile(
    r"^\{'descr': '([<>|=][biufc]\d+)', 'fortran_order': (True|False), "
    r"'shape': \(([\d, ]*)\), \}\s*$")


def read_npz(raw: bytes) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` archive, as ``np.load(allow_pickle=False)`` returns them
    (same dtypes, shapes, memory order and values; writable copies), read a few times faster.

    A log's map is stored as one small array per polyline (a highway log has about 1,600 of
    them), and ``np.load`` parses each ``.npy`` header with ``ast.literal_eval``: that was most
    of the time of reading a log. Headers of plain dtypes (booleans, integers, floats, complex)
    are matched here with one regular expression; any other header (structured or object dtypes,
    unusual spacing) falls back to ``np.lib.format``, which also refuses object arrays."""
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        for info in zf.infolist():
            name = info.filename
            data = zf.read(info)
            key = name[:-4] if name.endswith(".npy") else name
            out[key] = _npy_array(data)
    return out


def _npy_array(data: bytes) -> np.ndarray:
    if data[:6] != b"\x93NUMPY":
        raise ValueError("not a .npy entry (bad magic)")
    major = data[6]
    if major == 1:
        (hlen,), start = np.frombuffer(data, "<u2", 1, 8), 10
    elif major in (2, 3):
        (hlen,), start = np.frombuffer(data, "<u4", 1, 8), 12
    else:
        raise ValueError(f"unknown .npy format version {major}")
    header = data[start:start + int(hlen)].decode("latin1")
    m = _NPY_HEADER.match(header)
    if m is None:
        return np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
    dtype = np.dtype(m.group(1))
    shape = tuple(int(x) for x in m.group(3).split(",") if x.strip())
    count = math.prod(shape)
    offset = start + int(hlen)
    if len(data) - offset < count * dtype.itemsize:
        raise ValueError(f"truncated .npy entry: {len(data) - offset} bytes for {shape} {dtype}")
    flat = np.frombuffer(data, dtype, count, offset)
    order = "F" if m.group(2) == "True" else "C"
    return flat.reshape(shape, order=order).copy(order=order)


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()
