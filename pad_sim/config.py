"""Strict construction of frozen config dataclasses from mappings and TOML presets.

highway-env silently ignores typos in its config dicts; PAD refuses them by name.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; nested dataclass fields take nested mappings.

    Raises ``ValueError`` naming any unknown key (with its dotted path) and listing valid keys.
    """
    where = where or cls.__name__
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a table of settings, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(
            f"{where}: unknown config key(s) {unknown}; valid keys are {sorted(fields)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        hint = hints.get(key)
        if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
            value = from_mapping(hint, value, f"{where}.{key}")
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


def replace_strict(obj: T, overrides: Mapping[str, Any]) -> T:
    """``dataclasses.replace`` that merges nested mappings and rejects unknown keys by name."""
    merged = merge(to_dict(obj), overrides)
    return from_mapping(type(obj), merged)


def to_dict(obj: Any) -> Any:
    """Dataclass -> plain dict (tuples become lists) for JSON/TOML records."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge; ``overrides`` wins."""
    out = dict(base)
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; errors name the file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None


REPO_ROOT = Path(__file__).resolve().parent.parent
"""Checkout root: holds the data folders ``envs/``, ``agents/``, ``benchmarks/`` (in a
non-editable install this is site-packages: use :func:`data_dir` for the data)."""

PACKAGE_DATA = Path(__file__).resolve().parent / "_data"
"""Where a built wheel carries the data folders (``setup.py`` copies them in at build time)."""

DATA_FOLDERS = ("envs", "agents", "benchmarks")


def data_dir(name: str) -> Path:
    """The data folder ``name`` (``envs``: scenario presets, ``agents``: cards and weights,
    ``benchmarks``: suites): the checkout's own folder when this package runs from a pad-sim
    checkout (editable install, tests), else the copy installed with the package
    (``pad_sim/_data/<name>``)."""
    if name not in DATA_FOLDERS:
        raise ValueError(f"unknown data folder {name!r}; valid: {list(DATA_FOLDERS)}")
    if (REPO_ROOT / "pyproject.toml").is_file() and (REPO_ROOT / name).is_dir():
        return REPO_ROOT / name
    return PACKAGE_DATA / name


CACHE_ENV = "PAD_CACHE"
"""Environment variable naming the cache folder (``--cache-dir`` wins over it)."""


def cache_dir(override: str | Path | None = None) -> Path:
    """The shared cache folder (expert logs, archived weights): ``override`` (``--cache-dir``),
    else ``$PAD_CACHE``, else ``$XDG_CACHE_HOME/pad-sim``, else ``~/.cache/pad-sim``."""
    if override:
        return Path(override).expanduser()
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "pad-sim"
