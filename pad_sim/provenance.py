"""Provenance: which code, packages and weights produced a record, a run file or a summary.

``run_provenance()`` (computed once per process) is::

    {"commit": "40 hex" | None,     # `git rev-parse HEAD` in the package's own checkout;
                                    # None outside a checkout (a non-editable install)
     "dirty": bool | None,          # tracked files differ from the commit
                                    # (`git status --porcelain --untracked-files=no`)
     "versions": {"pad-sim": ..., "torch": ..., "highway-env": ..., "gymnasium": ...,
                  "numpy": ...}}    # importlib.metadata; None where not installed

``with_weights(weights)`` adds an agent's ``weights_sha256`` (verified against the file at every
load) and ``weights_version`` (both None for agents without weights; the agents layer finds them:
:func:`pad_sim.agents.factory.agent_provenance`). Every benchmark record carries that under the
key ``provenance``; records written before provenance existed have none and count as
``unknown``.

Two records come from the same *state* when commit, dirty flag, package versions and weights
agree (:func:`state_key`). :func:`states` counts the states of a set of records,
:func:`resume_conflicts` says why a run may not be continued by this process, and
:func:`report_lines` is the provenance section of a report (it says so when records are mixed).
Importing this module is cheap (no torch, no git until a function is called).
"""

from __future__ import annotations

import functools
import subprocess
from collections import Counter
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("pad-sim", "torch", "highway-env", "gymnasium", "numpy")
"""Distributions whose versions every record names."""

PACKAGE_ROOT = Path(__file__).resolve().parent.parent
"""Where a checkout of pad-sim would have its root (the folder above ``pad_sim/``)."""

UNKNOWN = "unknown"


def _git(root: Path, *args: str) -> str | None:
    try:
        p = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                           timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout if p.returncode == 0 else None


def code_state(root: str | Path = PACKAGE_ROOT) -> dict[str, Any]:
    """``{"commit", "dirty"}`` of the git checkout whose top level is ``root`` and which holds
    pad-sim (``pyproject.toml`` naming it); ``None`` for both anywhere else, e.g. a package
    installed into site-packages (even one that lies inside some other repository)."""
    root = Path(root).resolve()
    pyproject = root / "pyproject.toml"
    if not pyproject.is_file() or 'name = "pad-sim"' not in pyproject.read_text():
        return {"commit": None, "dirty": None}
    top = _git(root, "rev-parse", "--show-toplevel")
    commit = _git(root, "rev-parse", "HEAD")
    if top is None or commit is None or Path(top.strip()).resolve() != root:
        return {"commit": None, "dirty": None}
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def package_versions(names: Iterable[str] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution (None: not installed)."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


@functools.cache
def run_provenance() -> dict[str, Any]:
    """Commit, dirty flag and package versions of this process (computed once; copy before
    mutating)."""
    return {**code_state(), "versions": package_versions()}


NO_WEIGHTS = {"weights_sha256": None, "weights_version": None}
"""The weights part of the provenance of an agent without weights."""


def with_weights(weights: dict[str, Any] | None = None) -> dict[str, Any]:
    """The provenance stored in a record: :func:`run_provenance` plus the agent's ``weights``
    (``weights_sha256``, ``weights_version`` and, for a card outside ``agents/``, ``card``;
    None: :data:`NO_WEIGHTS`)."""
    prov = run_provenance()
    return {**prov, "versions": dict(prov["versions"]), **(weights or NO_WEIGHTS)}


# --- reading records back -------------------------------------------------------------------
def state_key(prov: dict[str, Any] | None) -> str:
    """One line naming a provenance state; ``unknown`` for a record without provenance."""
    if not prov:
        return UNKNOWN
    commit = prov.get("commit")
    code = (commit[:12] if commit else "no-checkout") + ("+dirty" if prov.get("dirty") else "")
    versions = prov.get("versions") or {}
    pkgs = " ".join(f"{k}={versions.get(k) or '?'}" for k in PACKAGES)
    parts = [code, pkgs]
    if prov.get("weights_sha256"):
        parts.append(f"weights v{prov.get('weights_version') or '?'} "
                     f"{prov['weights_sha256'][:12]}")
    return " | ".join(parts)


def _code_key(prov: dict[str, Any] | None) -> str:
    """The state without the weights (a run mixes agents, each with its own weights)."""
    if not prov:
        return UNKNOWN
    return state_key({k: v for k, v in prov.items() if not k.startswith("weights_")})


def states(records: Iterable[dict[str, Any]]) -> Counter:
    """Code state (commit, dirty, versions; weights aside) -> number of records."""
    return Counter(_code_key(r.get("provenance")) for r in records)


def is_mixed(records: Iterable[dict[str, Any]]) -> bool:
    """True when the records come from more than one state: different code or package
    versions, records without provenance next to ones with it, or one agent name with
    different weights."""
    records = list(records)
    if len(states(records)) > 1:
        return True
    weights: dict[str, set] = {}
    for r in records:
        p = r.get("provenance") or {}
        weights.setdefault(r["agent"], set()).add(p.get("weights_sha256"))
    return any(len(v) > 1 for v in weights.values())


def summary_of(records: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """The ``provenance`` column of a summary row: ``{"states": {state: records}, "mixed"}``."""
    records = list(records)
    by_state = Counter(state_key(r.get("provenance")) for r in records)
    return {"states": dict(sorted(by_state.items())), "mixed": is_mixed(records)}


def resume_conflicts(existing: Iterable[dict[str, Any]],
                     mine: Mapping[str, dict[str, Any]]) -> list[str]:
    """Why records already in a run do not match what this process would write (``mine``: agent
    name -> the provenance its records would carry): one line per differing state (records
    without provenance are ``unknown``); empty when they match. A dirty tree at the same commit
    matches (its edits cannot be told apart)."""
    existing = list(existing)
    now = _code_key(run_provenance())
    out: list[str] = []
    for state, n in sorted(states(existing).items()):
        if state.replace("+dirty", "") != now.replace("+dirty", ""):
            out.append(f"{n} record(s) from {state} (this run: {now})")
    for agent, prov in mine.items():
        old = Counter((r.get("provenance") or {}).get("weights_sha256") for r in existing
                      if r["agent"] == agent)
        for sha, n in sorted(old.items(), key=lambda kv: str(kv[0])):
            if sha != prov["weights_sha256"]:
                out.append(f"{n} record(s) of {agent} with weights {str(sha)[:12]} "
                           f"(this run: {str(prov['weights_sha256'])[:12]})")
    return out


def report_lines(records: Iterable[dict[str, Any]]) -> list[str]:
    """The ``## Provenance`` section of a report: each code state (commit, dirty flag, package
    versions) and each agent's weights with their record counts, after a warning when the
    records are mixed (:func:`is_mixed`)."""
    records = list(records)
    code = states(records)
    weights = Counter()
    for r in records:
        p = r.get("provenance") or {}
        if p.get("weights_sha256"):
            weights[(r["agent"], p.get("weights_version"), p["weights_sha256"])] += 1
    lines = ["## Provenance", ""]
    if is_mixed(records):
        multi = sorted({a for a, _, _ in weights
                        if sum(1 for b, _, _ in weights if b == a) > 1})
        lines += [f"**Mixed records: {len(code)} code state(s)"
                  + (f", several weights for {', '.join(f'`{a}`' for a in multi)}" if multi
                     else "")
                  + f" (`{UNKNOWN}`: written before records carried provenance). Differences "
                  "between agents may come from the code, not from the agents.**", ""]
    lines += ["Code (commit, package versions):", ""]
    lines += [f"- {n} record(s): {state}" for state, n in sorted(code.items())]
    if weights:
        lines += ["", "Weights (learned agents):", ""]
        lines += [f"- `{a}` v{v or '?'} sha256 {sha[:12]}: {n} record(s)"
                  for (a, v, sha), n in sorted(weights.items(), key=lambda kv: str(kv[0]))]
    return lines + [""]
