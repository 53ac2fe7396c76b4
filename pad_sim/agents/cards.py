"""Agent cards: the schema, reading and checking them, and where each weights version lives.

A learned agent ships as a card ``agents/<name>.toml`` and its weights ``agents/<name>/v<K>.pt``
(``agents/`` in a checkout, ``pad_sim/_data/agents`` in an installed wheel:
:func:`pad_sim.config.data_dir`). Only the current version ships. Older versions stay in git
history at :data:`ARCHIVE_COMMIT`: inside a checkout that holds it, :func:`card_path` copies the
card and weights of ``NAME@vK`` from there into the cache (``<cache>/archive/<commit>/``,
:func:`pad_sim.config.cache_dir`); elsewhere it says which commit to check out. A version
exported *beside* the shipped one (``python -m pad_sim.train.export --beside``, for weights
measured and not shipped) lives at the commit that added it: :data:`ARCHIVES` names each
version's commit.
This module does not import torch.

Agent card schema (TOML; written by ``pad_sim.train.export``). Unknown keys anywhere
are errors; ``*`` = required::

    name = "sa-nmp"                 # * registry name; must match the factory
    agent = "sa-nmp"                #   training task that produced it
    description = "..."             #   one line
    weights = "sa-nmp/v7.pt"        # * path relative to the card: a state dict (str -> tensor;
                                    #   float16 tensors are cast back to float32); weights_only
    sha256 = "64 hex digits"        # * of the weights file, verified at every load

    [model]                         # * ModelConfig fields (strict), [model.grid] = GridSpec fields
    in_channels = 36
    channel_names = ["lidar_t0_z0", "...", "route"]  # the trained-on channels (checked at plan)
    mask = "learned"                #   must be the factory's mask (sa-nmp: learned, dense: none,
                                    #   road-mask: road, vehicle-mask: vehicle,
                                    #   proximity-mask: proximity, nmp: none + backbone "nmp")

    [training]                      # * how to reproduce the weights
    data_command = "python -m pad_sim.envs.record ..."   # * exact command(s) for the expert logs
    train_command = "python -m pad_sim.train ..."        # * exact command(s), with the --init chain
    seed = 0                        # * training seed
    data_seeds = "highway 0:20"     #   seed range(s) of the logs
    val_every_nth_seed = 5
    train_steps = 600
    batch_size = 4
    lr = 1e-3
    init = "runs/dense/last.pt"
    loss_overrides = ["lambda_attention=0.05"]

    [metrics]                       #   optional: name -> number (e.g. val_plan)

    [planner]                       #   optional: SamplerConfig overrides for planning
    num_samples = 2000              #   (pad_sim.sampler.SamplerConfig fields, strict)
    seed = 0                        #   the sampler's seed (not a SamplerConfig field)

    version = 7                     #   the weights' version (cards of older versions: the
                                    #   archive, below)
    [provenance]                    #   optional: where the weights come from
    commit = "40 hex digits"        #   the code commit that trained and exported them
    dirty = false                   #   that tree had uncommitted edits
    source = "..."                  #   how the card was made (export, recovered from git)
    [provenance.versions]           #   package versions at export (pad-sim, torch, ...)
"""

from __future__ import annotations

import hashlib
import re
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.registry import LEARNED, SHIPPED_LEARNED
from pad_sim.config import REPO_ROOT, cache_dir, data_dir, from_mapping, load_toml
from pad_sim.sampler import SamplerConfig

__all__ = ["ARCHIVES", "ARCHIVE_COMMIT", "ARCHIVED_ONLY", "ARCHIVED_VERSIONS", "AgentCard",
           "CardError", "TrainingRecord", "archive_reachable", "archived_versions", "card_info",
           "card_path", "current_version", "load_card", "parse_card", "sha256_of", "train_hint"]

AGENTS_DIR = data_dir("agents")
"""Cards and weights of the shipped agents."""
ARCHIVE_COMMIT = "79a8ef47e9d850dc668d453791edcf6a3a981da0"
"""The last commit whose tree holds every earlier weights version (``agents/<name>/v<k>.toml``
and ``.pt``), every superseded result folder and the frozen recipes."""
ARCHIVES: dict[int, str] = {1: ARCHIVE_COMMIT, 2: ARCHIVE_COMMIT, 3: ARCHIVE_COMMIT,
                            4: ARCHIVE_COMMIT, 6: ARCHIVE_COMMIT,
                            # dense only (ARCHIVED_ONLY; docs/weights-v8.md, decision 1)
                            8: "533e08948c2d5771bda8c42cdefae8f7f81df55d"}
"""Each archived version of every learned agent -> the commit whose tree holds its card and
weights (``agents/<name>/v<k>.toml`` and ``.pt``)."""
ARCHIVED_ONLY: dict[int, frozenset[str]] = {8: frozenset({"dense"})}
"""Archived versions that hold only some agents (a version exported beside the shipped one for
some of them) -> those agents; every other archived version holds every shipped learned agent."""
ARCHIVED_VERSIONS: tuple[int, ...] = tuple(sorted(ARCHIVES))
"""The versions that live in git history (:data:`ARCHIVES`), of every agent or some
(:data:`ARCHIVED_ONLY`; :func:`archived_versions` gives one agent's)."""


def archived_versions(name: str) -> tuple[int, ...]:
    """The versions of learned agent ``name`` that live in git history."""
    return tuple(v for v in sorted(ARCHIVES) if name in ARCHIVED_ONLY.get(v, SHIPPED_LEARNED))
NOT_KEPT: dict[int, str] = {
    5: "the occupancy header fine-tuned with the v4 network failed its dev rule; v6 is the "
       "header alone over the frozen v4 network (docs/archive.md)",
}
"""Versions that were trained, measured on dev and never shipped: version numbers skip them."""
EXPECTED: dict[str, dict[str, str]] = {n: LEARNED[n].model_keys for n in SHIPPED_LEARNED}
"""Registry name -> the ModelConfig.mask / backbone its card must have (from the registry)."""


class CardError(ValueError):
    """An agent card or its weights file is missing, malformed or does not match."""


def train_hint(name: str) -> str:
    return (
        f"train them with `python -m pad_sim.train --agent {name} --logs data/logs "
        f"--out runs/{name}` (record logs first: `python -m pad_sim.envs.record ...`), then "
        f"export with `python -m pad_sim.train.export --checkpoint runs/{name}/last.pt "
        f"--name {name}`"
    )


@dataclass(frozen=True, kw_only=True)
class TrainingRecord:
    """The ``[training]`` table of an agent card: how the weights were made."""

    data_command: str
    train_command: str
    seed: int
    data_seeds: str = ""
    val_every_nth_seed: int | None = None
    train_steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    init: str = ""
    loss_overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("data_command", "train_command"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name).strip():
                raise ValueError(
                    f"[training].{name} must be a non-empty string (the exact command)"
                )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"[training].seed must be an int, got {self.seed!r}")


@dataclass(frozen=True, kw_only=True)
class AgentCard:
    """A parsed, validated agent card (schema: module docstring)."""

    name: str
    weights: str
    sha256: str
    model: ModelConfig
    training: TrainingRecord
    agent: str = ""
    description: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    planner: dict[str, Any] = field(default_factory=dict)
    version: int | None = None
    """Version of the weights (None: a card from before versions)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """``commit`` (that trained and exported the weights), ``dirty``, ``source``, ``versions``."""

    def __post_init__(self) -> None:
        if self.name not in EXPECTED:
            raise ValueError(f"card name {self.name!r} is not a learned agent ({sorted(EXPECTED)})")
        if not re.fullmatch(r"[0-9a-f]{64}", str(self.sha256)):
            raise ValueError(f"card sha256 must be 64 lowercase hex digits, got {self.sha256!r}")
        if not self.weights or Path(self.weights).is_absolute() or ".." in Path(self.weights).parts:
            raise ValueError(
                f"card weights must be a file name next to the card, got {self.weights!r}"
            )
        want = EXPECTED[self.name]
        got = {"mask": self.model.mask, "backbone": self.model.backbone}
        if got != want:
            raise ValueError(f"card {self.name!r}: [model] must have {want}, got {got}")
        for k, v in self.metrics.items():
            if not isinstance(v, int | float) or isinstance(v, bool):
                raise ValueError(f"[metrics].{k} must be a number, got {v!r}")


def parse_card(data: Mapping[str, Any], where: str = "agent card") -> AgentCard:
    """Strictly validate a card mapping (unknown / missing keys, types) -> :class:`AgentCard`."""
    allowed = {
        "name",
        "agent",
        "description",
        "weights",
        "sha256",
        "model",
        "training",
        "metrics",
        "planner",
        "version",
        "provenance",
    }
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise CardError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(allowed)}")
    missing = sorted({"name", "weights", "sha256", "model", "training"} - set(data))
    if missing:
        raise CardError(f"{where}: missing key(s) {missing}")
    try:
        model = from_mapping(ModelConfig, data["model"], f"{where} [model]")
        training = from_mapping(TrainingRecord, data["training"], f"{where} [training]")
        planner = dict(data.get("planner", {}))
        if planner:
            from_mapping(
                SamplerConfig,
                {k: v for k, v in planner.items() if k != "seed"},
                f"{where} [planner]",
            )
        return AgentCard(
            name=data["name"],
            weights=data["weights"],
            sha256=data["sha256"],
            model=model,
            training=training,
            agent=data.get("agent", ""),
            description=data.get("description", ""),
            metrics=dict(data.get("metrics", {})),
            planner=planner,
            version=_version(data.get("version")),
            provenance=_provenance(data.get("provenance", {})),
        )
    except CardError:
        raise
    except (ValueError, TypeError) as e:
        raise CardError(f"{where}: {e}") from None


def _version(v: Any) -> int | None:
    if v is None:
        return None
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ValueError(f"version must be an int >= 1, got {v!r}")
    return v


def _provenance(p: Any) -> dict[str, Any]:
    if not isinstance(p, Mapping):
        raise ValueError("[provenance] must be a table")
    unknown = sorted(set(p) - {"commit", "dirty", "source", "versions"})
    if unknown:
        raise ValueError(f"[provenance]: unknown key(s) {unknown}; valid keys are "
                         "['commit', 'dirty', 'source', 'versions']")
    if "commit" in p and not re.fullmatch(r"[0-9a-f]{40}", str(p["commit"])):
        raise ValueError(f"[provenance].commit must be 40 hex digits, got {p['commit']!r}")
    return dict(p)


def load_card(path: str | Path) -> AgentCard:
    """Read and validate an agent card TOML file."""
    path = Path(path)
    if not path.is_file():
        raise CardError(f"agent card not found: {path}")
    try:
        data = load_toml(path)
    except ValueError as e:
        raise CardError(str(e)) from None
    return parse_card(data, str(path))


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()




def current_version(name: str, agents_dir: str | Path | None = None) -> int | None:
    """The version of ``name``'s shipped card (None without a card or a version)."""
    path = Path(agents_dir or AGENTS_DIR) / f"{name}.toml"
    if not path.is_file():
        return None
    version = load_toml(path).get("version")
    return version if isinstance(version, int) else None


def archive_reachable(commit: str = ARCHIVE_COMMIT, root: str | Path = REPO_ROOT) -> bool:
    """True if ``root`` is a git checkout that holds ``commit``."""
    try:
        subprocess.run(["git", "-C", str(root), "cat-file", "-e", f"{commit}^{{commit}}"],
                       check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return True


def _archive_hint(name: str, version: int) -> str:
    commit = ARCHIVES.get(version, ARCHIVE_COMMIT)
    return (f"version {version} of {name!r} is not shipped; it lives in git history at commit "
            f"{commit} (agents/{name}/v{version}.toml and .pt): run from a pad-sim "
            f"checkout that holds that commit and NAME@vK loads it from there, or "
            f"`git checkout {commit[:12]}` and use it as the current tree did")


def archived_card(name: str, version: int, cache: str | Path | None = None) -> Path:
    """The card of archived ``version`` of ``name``, copied with its weights out of git history
    (the version's commit, :data:`ARCHIVES`) into ``<cache>/archive/<commit>/<name>/`` on first
    use; the weights' sha256 is checked at load time (:func:`pad_sim.agents.learned.load_weights`).
    A :class:`CardError` saying which commit to check out when history is not reachable."""
    commit = ARCHIVES.get(version, ARCHIVE_COMMIT)
    folder = cache_dir(cache) / "archive" / commit[:12] / name
    card = folder / f"v{version}.toml"
    weights = folder / f"v{version}.pt"
    if card.is_file() and weights.is_file():
        return card
    if not archive_reachable(commit):
        raise CardError(_archive_hint(name, version))
    folder.mkdir(parents=True, exist_ok=True)
    for path in (card, weights):
        blob = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "show", f"{commit}:agents/{name}/{path.name}"],
            check=False, capture_output=True, timeout=120)
        if blob.returncode != 0:
            raise CardError(f"{_archive_hint(name, version)}; git show failed: "
                            f"{blob.stderr.decode(errors='replace').strip()}")
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_bytes(blob.stdout)
        tmp.replace(path)  # whole files only: a killed copy leaves no half card or weights
    return card


def card_path(name: str, version: int | None = None, agents_dir: str | Path | None = None,
              cache: str | Path | None = None) -> Path:
    """The card of ``version`` of ``name`` (None or the shipped version: the shipped card; an
    archived one: :func:`archived_card`). An unknown version is a ``ValueError`` that lists the
    versions there are."""
    agents_dir = Path(agents_dir or AGENTS_DIR)
    current = agents_dir / f"{name}.toml"
    if version is None or version == current_version(name, agents_dir):
        return current
    if int(version) in archived_versions(name):
        return archived_card(name, int(version), cache)
    why = f" (v{int(version)} was not kept: {NOT_KEPT[int(version)]})" \
        if int(version) in NOT_KEPT else ""
    have = sorted({*archived_versions(name), current_version(name, agents_dir) or 0} - {0})
    raise ValueError(f"agent {name!r} has no version {version}{why}; versions: "
                     f"{[v for v in have if v is not None]}")


def card_info(name: str, version: int | None = None,
              agents_dir: str | Path | None = None) -> dict[str, Any] | None:
    """``{"path", "sha256", "version"}`` of the card ``name`` at ``version`` loads; None when
    there is none (no such card, or an archived version out of reach)."""
    try:
        path = card_path(name, version, agents_dir)
    except ValueError:
        return None
    if not path.is_file():
        return None
    data = load_toml(path)
    return {"path": str(path), "sha256": data.get("sha256"), "version": data.get("version")}
