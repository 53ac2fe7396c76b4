"""Versioned weights of the learned agents: where each version's card lives (no torch here).

Layout of the agents folder (``agents/`` in a checkout, ``pad_sim/_data/agents`` in an installed
wheel: :func:`pad_sim.config.data_dir`)::

    agents/<name>.toml         the current card: a copy of the newest version's card whose
                               ``weights = "<name>/v<K>.pt"``
    agents/<name>/v<k>.toml    the card of version k (``version = k``, ``weights = "v<k>.pt"``,
    agents/<name>/v<k>.pt      ``[provenance].commit``); written once, never rewritten

Versions are integers counted per agent (1, 2, ...); ``pad_sim.train.export`` adds the next one.
An agent spec names one: ``"sa-nmp"`` is the current version, ``"sa-nmp@v1"`` version 1 (also
``make_agent("sa-nmp", version=1)``). Benchmark records keep the spec as the agent's name, so
two versions of one agent are two agents in a report. ``"sa-nmp+forecast"`` (and
``"sa-nmp+forecast@v1"``) plans with the same weights, adding the model's own forecasts to its
cost (:mod:`pad_sim.agents.forecast_cost`); ``"sa-nmp+forecast3"`` with weight 3 and
``"sa-nmp+forecast10g1.5"`` with weight 10 and margins growing by 1.5 m per second of horizon,
``"sa-nmp+forecast10o5"`` adding the occupancy header's probabilities at weight 5.
``"sa-nmp+map"`` adds the drivable area instead (:mod:`pad_sim.agents.map_cost`;
``"sa-nmp+map3"``: weight 3, ``"sa-nmp+map3m0.5"``: weight 3 and a 0.5 m margin),
``"sa-nmp+forecast+map"`` both (:func:`planner_variant`).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from pad_sim.config import data_dir

AGENTS_DIR = data_dir("agents")
FORECAST_SUFFIX = "+forecast"
"""Agent-name suffix of a learned agent planning with its forecasts in its cost."""
MAP_SUFFIX = "+map"
"""Agent-name suffix of a learned agent planning with the drivable area in its cost."""
NOT_KEPT: dict[int, str] = {
    5: "docs/results/v5-chain.md: the occupancy header fine-tuned with the v4 network failed "
       "its dev rule; v6 is the header alone over the frozen v4 network",
}
"""Versions that were trained, measured on dev and never shipped, and where that is written: the
version numbers of the shipped cards skip them."""
_SPEC = re.compile(r"(?P<name>[^@]+)@v(?P<version>[1-9][0-9]*)")
_NUMBER = r"[0-9]+(?:\.[0-9]+)?"
_VARIANT = re.compile(
    rf"(?P<name>.+?)(?P<forecast>\+forecast(?:(?P<fw>{_NUMBER})(?:g(?P<fg>{_NUMBER}))?"
    rf"(?:o(?P<fo>{_NUMBER}))?)?)?"
    rf"(?P<map>\+map(?:(?P<mw>{_NUMBER})(?:m(?P<mm>{_NUMBER}))?)?)?")


def planner_variant(name: str) -> tuple[str, dict[str, dict[str, float]]] | None:
    """The agent and the terms its planner adds that a variant name (without a version) spells:
    ``"dense+forecast3"`` -> ``("dense", {"forecast_cost": {"weight": 3.0, "growth_mps": 0.0}})``,
    ``"dense+forecast10g1.5+map2m0.5"`` -> ``("dense", {"forecast_cost": {"weight": 10.0,
    "growth_mps": 1.5}, "map_cost": {"weight": 2.0, "margin_m": 0.5}})``,
    ``"dense+forecast10o5"``: boxes at weight 10 and the occupancy header's probabilities at 5
    (``"occupancy_weight": 5.0``; ``"dense+forecast0o5"``: the probabilities alone); a suffix
    without a number (``"dense+forecast+map"``) gives ``{}``: the default variant's fields
    (:data:`pad_sim.agents.registry.FORECAST_VARIANT`, ``MAP_VARIANT``). Keys are
    :class:`~pad_sim.agents.forecast_cost.ForecastCost` / :class:`~pad_sim.agents.map_cost.MapCost`
    fields. None for a name without a variant suffix (``+forecast`` comes before ``+map``)."""
    m = _VARIANT.fullmatch(name)
    if m is None or not (m["forecast"] or m["map"]):
        return None
    terms: dict[str, dict[str, float]] = {}
    if m["forecast"]:
        terms["forecast_cost"] = ({} if m["fw"] is None else
                                  {"weight": float(m["fw"]), "growth_mps": float(m["fg"] or 0.0)})
        if m["fo"] is not None:
            terms["forecast_cost"]["occupancy_weight"] = float(m["fo"])
    if m["map"]:
        terms["map_cost"] = {} if m["mw"] is None else {"weight": float(m["mw"])}
        if m["mm"] is not None:
            terms["map_cost"]["margin_m"] = float(m["mm"])
    return m["name"], terms


def split_spec(spec: str) -> tuple[str, int | None]:
    """``"sa-nmp@v2"`` -> ``("sa-nmp", 2)``; ``"sa-nmp"`` -> ``("sa-nmp", None)``."""
    if "@" not in spec:
        return spec, None
    m = _SPEC.fullmatch(spec)
    if m is None:
        raise ValueError(f"bad agent spec {spec!r}: write NAME or NAME@vK (e.g. sa-nmp@v1)")
    return m["name"], int(m["version"])


def versions(name: str, agents_dir: str | Path | None = None) -> list[int]:
    """The versions of ``name`` present (sorted); empty for agents without versioned weights."""
    folder = Path(agents_dir or AGENTS_DIR) / name
    found = (re.fullmatch(r"v([1-9][0-9]*)\.toml", p.name) for p in folder.glob("v*.toml"))
    return sorted(int(m[1]) for m in found if m)


def card_path(name: str, version: int | None = None,
              agents_dir: str | Path | None = None) -> Path:
    """The card of ``version`` of ``name`` (None: the current card). An unknown version is a
    ``ValueError`` that lists the versions there are."""
    agents_dir = Path(agents_dir or AGENTS_DIR)
    if version is None:
        return agents_dir / f"{name}.toml"
    path = agents_dir / name / f"v{int(version)}.toml"
    if not path.is_file():
        have = versions(name, agents_dir)
        why = f" (v{int(version)} was not kept: {NOT_KEPT[int(version)]})" \
            if int(version) in NOT_KEPT else ""
        raise ValueError(f"agent {name!r} has no version {version} in {agents_dir / name}{why}; "
                         f"versions: {have or 'none'}")
    return path


def card_info(spec: str, agents_dir: str | Path | None = None) -> dict[str, Any] | None:
    """``{"path", "sha256", "version"}`` of the card an agent spec loads; None when there is no
    card (reference agents, untrained learned agents)."""
    name, version = split_spec(spec)
    name = name.split("+")[0]  # NAME+forecast[...][+map[...]]: the same weights
    try:
        path = card_path(name, version, agents_dir)
    except ValueError:
        return None
    if not path.is_file():
        return None
    with path.open("rb") as f:
        data = tomllib.load(f)
    return {"path": str(path), "sha256": data.get("sha256"), "version": data.get("version")}
