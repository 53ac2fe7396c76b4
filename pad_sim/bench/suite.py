"""Benchmark suites: ``benchmarks/<name>.toml`` -> a frozen, validated :class:`Suite`.

Schema (unknown keys anywhere are a ``ValueError`` naming them)::

    name = "default"                  # must match the file name
    description = "..."
    episodes = 3                      # seeds per scenario (CLI --episodes overrides)
    seed = 0                          # first seed (CLI --seed overrides): seed .. seed+episodes-1

    [[scenarios]]
    family = "highway"                # PAD-v0 scenario family
    name = "highway"                  # label in records and reports (default: family); unique
    episodes = 2                      # optional per-scenario override of the suite's episodes
    env = { duration_s = 20.0 }       # PAD-v0 config overrides, passed to gym.make (the env
                                      # validates them and names unknown keys)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pad_sim.config import data_dir, load_toml

SUITES_DIR = data_dir("benchmarks")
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
    """Suites shipped in ``benchmarks/`` (TOML files)."""
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def parse_suite(data: dict[str, Any], where: str = "suite") -> Suite:
    """Validate a suite mapping strictly."""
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
            raise ValueError(f"{where}.scenarios[{i}]: expected a table")
        bad = sorted(set(s) - spec_keys)
        if bad:
            raise ValueError(
                f"{where}.scenarios[{i}]: unknown key(s) {bad}; valid keys are {sorted(spec_keys)}"
            )
        if "family" not in s:
            raise ValueError(f"{where}.scenarios[{i}]: missing key 'family'")
        specs.append(ScenarioSpec(**{k: (dict(v) if k == "env" else v) for k, v in s.items()}))
    return Suite(
        name=data["name"], scenarios=tuple(specs), description=data.get("description", ""),
        episodes=data.get("episodes", 3), seed=data.get("seed", 0),
    )


def load_suite(name_or_path: str, directory: Path = SUITES_DIR) -> Suite:
    """Load ``benchmarks/<name>.toml`` (or a path to a TOML file); unknown names fail with the
    valid choices."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        path = p
    else:
        path = Path(directory) / f"{name_or_path}.toml"
        if not path.exists():
            raise ValueError(
                f"unknown suite {name_or_path!r}; valid suites: {suite_names(directory)}")
    suite = parse_suite(load_toml(path), where=str(path))
    return suite
