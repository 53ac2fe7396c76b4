"""Benchmark suites: ``<SUITES_DIR>/<name>.toml`` -> a frozen, validated :class:`Suite`.

:data:`SUITES_DIR` is ``benchmarks/`` of a checkout, the package data folder
(``pad_sim/_data/benchmarks``) after ``pip install .`` (:func:`pad_sim.config.data_dir`).

Schema (unknown keys anywhere, and env overrides PAD-v0 would refuse, are a ``ValueError``
naming the suite file, the scenario and the key)::

    name = "default"                  # must match the file name
    description = "..."
    episodes = 3                      # seeds per scenario (CLI --episodes overrides)
    seed = 0                          # first seed (CLI --seed overrides): seed .. seed+episodes-1

    [[scenarios]]
    family = "highway"                # PAD-v0 scenario family
    name = "highway"                  # label in records and reports (default: family); unique
    episodes = 2                      # optional per-scenario override of the suite's episodes
    env = { duration_s = 20.0 }       # PAD-v0 config overrides, passed to gym.make; checked
                                      # when the suite loads (pad_sim.envs.config.make_config)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pad_sim.config import data_dir, load_toml
from pad_sim.envs.config import make_config

SUITES_DIR = data_dir("benchmarks")
"""Where the named suites' files are: ``benchmarks/`` of a checkout, else the package data."""
FAMILIES = ("highway", "merge", "roundabout", "intersection")
"""Scenario families a suite may name (PAD-v0's scenario argument)."""


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario family of a suite with its environment overrides."""

    family: str
    """PAD-v0 scenario family (one of FAMILIES)."""
    name: str = ""
    """Label in records and reports; defaults to ``family``."""
    episodes: int | None = None
    """Seeds of this scenario; None = the suite's ``episodes``."""
    env: dict[str, Any] = field(default_factory=dict)
    """PAD-v0 config overrides (keyword arguments of gym.make)."""

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"scenario family {self.family!r} unknown; valid: {list(FAMILIES)}")
        if not self.name:
            object.__setattr__(self, "name", self.family)
        if self.episodes is not None and (not isinstance(self.episodes, int) or self.episodes < 1):
            raise ValueError(f"scenario {self.name!r}: episodes must be an int >= 1")
        if not isinstance(self.env, dict):
            raise ValueError(f"scenario {self.name!r}: env must be a table of settings")
        reserved = {"scenario", "traffic", "log", "privileged", "render_mode"} & set(self.env)
        if reserved:
            raise ValueError(
                f"scenario {self.name!r}: env may not set {sorted(reserved)} (the runner does)")


@dataclass(frozen=True)
class Suite:
    """A benchmark suite: scenario families x seeds."""

    name: str
    scenarios: tuple[ScenarioSpec, ...]
    description: str = ""
    episodes: int = 3
    """Seeds per scenario."""
    seed: int = 0
    """First seed."""

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ValueError(f"suite {self.name!r}: no scenarios")
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"suite {self.name!r}: episodes must be an int >= 1")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"suite {self.name!r}: seed must be an int >= 0")
        names = [s.name for s in self.scenarios]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"suite {self.name!r}: duplicate scenario names {dup}")

    def seeds(self, spec: ScenarioSpec) -> list[int]:
        """Seeds of scenario ``spec``: seed, seed + 1, ..."""
        n = spec.episodes if spec.episodes is not None else self.episodes
        return list(range(self.seed, self.seed + n))

    def with_overrides(self, *, episodes: int | None = None, seed: int | None = None) -> Suite:
        """The suite with the CLI's --episodes (every scenario) and --seed applied."""
        scenarios = self.scenarios
        if episodes is not None:
            scenarios = tuple(
                ScenarioSpec(family=s.family, name=s.name, episodes=None, env=dict(s.env))
                for s in scenarios
            )
        return Suite(
            name=self.name, scenarios=scenarios, description=self.description,
            episodes=self.episodes if episodes is None else episodes,
            seed=self.seed if seed is None else seed,
        )


def suite_names(directory: Path = SUITES_DIR) -> list[str]:
    """The named suites: the TOML files in ``directory`` (:data:`SUITES_DIR`)."""
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def parse_suite(data: dict[str, Any], where: str = "suite") -> Suite:
    """Validate a suite mapping strictly; every ``ValueError`` starts with ``where`` (the suite
    file) and names the scenario and key. Each scenario's ``env`` is checked as PAD-v0 will
    apply it (:func:`pad_sim.envs.config.make_config` on the family's preset)."""
    allowed = {"name", "description", "episodes", "seed", "scenarios"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(allowed)}")
    if "name" not in data:
        raise ValueError(f"{where}: missing key 'name'")
    raw = data.get("scenarios", [])
    if not isinstance(raw, list):
        raise ValueError(f"{where}: scenarios must be an array of tables ([[scenarios]])")
    spec_keys = {"family", "name", "episodes", "env"}
    specs = []
    for i, s in enumerate(raw):
        if not isinstance(s, dict):
            raise ValueError(f"{where}: scenarios[{i}]: expected a table")
        bad = sorted(set(s) - spec_keys)
        if bad:
            raise ValueError(
                f"{where}: scenarios[{i}]: unknown key(s) {bad}; valid keys are {sorted(spec_keys)}"
            )
        if "family" not in s:
            raise ValueError(f"{where}: scenarios[{i}]: missing key 'family'")
        try:
            spec = ScenarioSpec(**{k: (dict(v) if isinstance(v, dict) and k == "env" else v)
                                   for k, v in s.items()})
        except ValueError as e:
            raise ValueError(f"{where}: scenarios[{i}]: {e}") from None
        _check_env(spec, f"{where}: scenarios[{i}] ({spec.name!r}) env")
        specs.append(spec)
    try:
        return Suite(
            name=data["name"], scenarios=tuple(specs), description=data.get("description", ""),
            episodes=data.get("episodes", 3), seed=data.get("seed", 0),
        )
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _check_env(spec: ScenarioSpec, where: str) -> None:
    """``ValueError`` starting with ``where`` unless PAD-v0 takes ``spec.env`` for its family;
    the config's own class name (``EnvConfig.lidar: ...``) becomes the key's path in the suite
    (``env.lidar: ...``)."""
    try:
        make_config(spec.family, **spec.env)
    except (ValueError, TypeError) as e:
        text = str(e)
        if text.startswith("EnvConfig."):
            text = text[len("EnvConfig."):]
        elif text.startswith("EnvConfig: "):
            text = text[len("EnvConfig: "):]
        raise ValueError(f"{where}: {text}; fix the suite file") from None


def load_suite(name_or_path: str, directory: Path = SUITES_DIR) -> Suite:
    """Load the named suite ``<directory>/<name>.toml`` or a suite file: ``name_or_path`` is a
    path when it ends in ``.toml`` or names a folder. A missing file fails with ``suite file not
    found: PATH``, an unknown name with the valid ones; errors in the file name it."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or len(p.parts) > 1:
        if not p.is_file():
            raise ValueError(f"suite file not found: {name_or_path} (give an existing .toml "
                             f"file, or a suite's name: {suite_names(directory)})")
        path = p
    else:
        path = Path(directory) / f"{name_or_path}.toml"
        if not path.is_file():
            raise ValueError(f"unknown suite {name_or_path!r}; valid suites: "
                             f"{suite_names(directory)} (files in {directory}), or a path to a "
                             "suite .toml file")
    return parse_suite(load_toml(path), where=f"suite file {path}")
