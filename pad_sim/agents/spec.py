"""Planner specs: a learned network (name and weights version) and every field of its cost terms.

A :class:`PlannerSpec` is what a learned planner is: which network's weights it runs and which
terms it adds to the network's cost volume before the argmin (both off: the paper's planner, the
learned cost alone). It is frozen and typed, built in Python or read from TOML::

    name = "sa-nmp-driving"         # * the planner's name: records and reports key on it
    network = "sa-nmp"              # * a learned agent (pad_sim.agents.registry.SHIPPED_LEARNED)
    version = 7                     #   its weights' version (absent: the shipped weights)
    card = "runs/s1/sa-nmp.toml"    #   or an agent card outside agents/ (relative: to this file)
    description = "..."             #   one line
    [forecast]                      #   pad_sim.agents.forecast_cost.ForecastCost fields (strict);
    weight = 10.0                   #   absent: off
    occupancy_weight = 1.0
    [map]                           #   pad_sim.agents.map_cost.MapCost fields (strict);
    weight = 10.0                   #   absent: off
    margin_m = 0.0

Named specs ship with the package as ``pad_sim/planners/<name>.toml``
(:func:`named_planner_spec`); a shipped learned agent's own name is the spec with both terms off
(:func:`default_spec`). Unknown keys, missing keys and bad values are ``ValueError``\\ s naming the
file and the key.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pad_sim.agents.forecast_cost import ForecastCost
from pad_sim.agents.map_cost import MapCost
from pad_sim.agents.registry import LEARNED, SHIPPED_LEARNED
from pad_sim.config import from_mapping, load_toml

__all__ = ["PLANNERS_DIR", "PlannerSpec", "default_spec", "load_planner_spec",
           "named_planner_spec", "planner_spec_names", "spec_from_mapping"]

PLANNERS_DIR = Path(__file__).resolve().parent.parent / "planners"
"""The named specs shipped with the package (``pad_sim/planners/<name>.toml``)."""
_NAME = re.compile(r"[a-z0-9][a-z0-9._-]*(@v[1-9][0-9]*)?")
_KEYS = ("name", "network", "version", "card", "description", "forecast", "map")


@dataclass(frozen=True)
class PlannerSpec:
    """A learned planner: its network's weights and its cost terms (module docstring)."""

    name: str
    """The planner's name (records, reports and the board key on it)."""
    network: str
    """The learned agent whose weights it runs (a :data:`SHIPPED_LEARNED` name)."""
    version: int | None = None
    """Weights version (None: the shipped weights; an older one loads from git history,
    :mod:`pad_sim.agents.cards`)."""
    card: str | None = None
    """An agent card outside ``agents/`` whose weights it runs instead (a training seed of a
    study, a candidate before it ships): an absolute path once read from a file. Not with
    ``version``."""
    forecast: ForecastCost = field(default_factory=ForecastCost)
    """The network's own forecasts added to its cost (weight 0: off)."""
    map: MapCost = field(default_factory=MapCost)
    """The drivable area added to its cost (weight 0: off)."""
    description: str = ""
    """One line: what the planner is."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ValueError(f"planner spec name must be lowercase letters, digits, '.', '_' or "
                             f"'-' (and @vK for another weights version), got {self.name!r}")
        if self.network not in SHIPPED_LEARNED:
            raise ValueError(f"planner spec {self.name!r}: network {self.network!r} is not a "
                             f"learned agent; valid networks: {list(SHIPPED_LEARNED)}")
        if self.version is not None and (not isinstance(self.version, int)
                                         or isinstance(self.version, bool) or self.version < 1):
            raise ValueError(f"planner spec {self.name!r}: version must be an int >= 1, "
                             f"got {self.version!r}")
        if self.card is not None:
            if not isinstance(self.card, str) or not self.card:
                raise ValueError(f"planner spec {self.name!r}: card must be a path, "
                                 f"got {self.card!r}")
            if self.version is not None:
                raise ValueError(f"planner spec {self.name!r}: give a version or a card, "
                                 "not both")
        if not isinstance(self.forecast, ForecastCost) or not isinstance(self.map, MapCost):
            raise ValueError(f"planner spec {self.name!r}: forecast must be a ForecastCost and "
                             "map a MapCost")

    @property
    def adds_terms(self) -> bool:
        """True if the planner adds anything to the learned cost (False: the paper's planner)."""
        return self.forecast.enabled or self.map.enabled

    def with_version(self, version: int | None) -> PlannerSpec:
        """This spec on weights ``version``, named ``NAME@vK`` (None: unchanged)."""
        if version is None:
            return self
        if self.card is not None:
            raise ValueError(f"planner spec {self.name!r} runs the card {self.card}: it has "
                             f"no weights version {version}")
        return dataclasses.replace(self, name=f"{self.name.split('@')[0]}@v{version}",
                                   version=version)

    def to_dict(self) -> dict[str, Any]:
        """Every field, as the TOML file holds it (``version`` left out when None): what
        benchmark records carry as ``planner``; :func:`spec_from_mapping` reads it back."""
        out: dict[str, Any] = {"name": self.name, "network": self.network}
        if self.version is not None:
            out["version"] = self.version
        if self.card is not None:
            out["card"] = self.card
        out["description"] = self.description
        out["forecast"] = dataclasses.asdict(self.forecast)
        out["map"] = dataclasses.asdict(self.map)
        return out


def spec_from_mapping(data: Mapping[str, Any], where: str = "planner spec",
                      base: str | Path | None = None) -> PlannerSpec:
    """Strictly validate a spec mapping (the TOML's content, or a record's ``planner``); a
    relative ``card`` is read from ``base`` (the spec file's folder; None: the working
    directory) and stored absolute, so that a worker process or a record finds the same file."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys are {list(_KEYS)}")
    missing = [k for k in ("name", "network") if k not in data]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    card = data.get("card")
    if isinstance(card, str) and card:
        card = str((Path(base) if base is not None else Path.cwd()).joinpath(card).resolve())
    try:
        return PlannerSpec(
            name=data["name"], network=data["network"], version=data.get("version"), card=card,
            description=str(data.get("description", "")),
            forecast=from_mapping(ForecastCost, data.get("forecast", {}), f"{where} [forecast]"),
            map=from_mapping(MapCost, data.get("map", {}), f"{where} [map]"))
    except (TypeError, ValueError) as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def load_planner_spec(path: str | Path) -> PlannerSpec:
    """Read and validate a planner spec TOML file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"planner spec file not found: {path}")
    return spec_from_mapping(load_toml(path), str(path), base=path.parent)


def planner_spec_names() -> list[str]:
    """The named specs shipped with the package, sorted."""
    return sorted(p.stem for p in PLANNERS_DIR.glob("*.toml"))


def named_planner_spec(name: str) -> PlannerSpec:
    """The shipped spec ``pad_sim/planners/<name>.toml``; a ``ValueError`` listing the names
    for an unknown one. The file's ``name`` must be its stem."""
    path = PLANNERS_DIR / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown planner spec {name!r}; named specs: {planner_spec_names()}")
    spec = load_planner_spec(path)
    if spec.name != name:
        raise ValueError(f"{path}: name {spec.name!r} differs from the file's name {name!r}")
    return spec


def default_spec(network: str) -> PlannerSpec:
    """The paper's planner on ``network``'s shipped weights: the learned cost alone."""
    return PlannerSpec(name=network, network=network,
                       description=LEARNED[network].description if network in LEARNED else "")
