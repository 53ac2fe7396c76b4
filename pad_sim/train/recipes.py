"""The training recipe runner: a recipe is a TOML file of stages, run in dependency order.

``python -m pad_sim.train.recipes GROUP [NAME ...] [--recipe FILE]`` runs the stages of one group
of a recipe (default :data:`DEFAULT_RECIPE`, the chain of the shipped agents, whose groups are
``record``, ``train`` and ``export``). A ``NAME`` is a target of ``[targets.GROUP]`` (an agent
name mapped to its stage) or a stage name; then only what it needs of the group runs. ``list``
prints every stage and whether it is done; ``restore`` is the helper a stage calls to copy files
out of git history (:func:`restore`).

A recipe holds ``[vars]``, ``[targets.<group>]`` and ``[[stage]]`` tables, and optionally
``include = [{recipe = "FILE", groups = ["record"]}]`` (before the tables): the stages of those
groups of another recipe, expanded with that recipe's variables (``--set`` reaches them too),
so two chains share one definition of, e.g., their expert logs. A stage has a
``name``, a ``group``, a ``command`` (an argument list; a leading ``python`` is this interpreter),
an ``output`` (the path it creates), and optionally ``inputs`` (paths that must exist before it
starts), ``depends_on`` (stage names) and ``log`` (the file its stdout and stderr go to; for a
training stage, one whose command starts with :data:`TRAIN_PREFIX`, ``train.log`` beside its
output). Relative paths are relative to :attr:`Recipe.root`, where the commands run. The contract:

- a stage is *done* when its output exists and is not older than its inputs and its
  dependencies' outputs. Done stages are skipped, so running the same command again after an
  interruption resumes; a stage that runs again makes every selected stage after it run again.
- A training stage's output is its run's ``summary.json`` (the trainer writes it last,
  atomically). A run folder without it whose ``last.pt`` loads for the stage's agent and is newer
  than the stage's inputs continues from that checkpoint (``--resume``); any other unfinished
  folder is moved to ``<folder>.interrupted-<k>``, a finished one that is stale to
  ``<folder>.stale-<k>``, and the stage starts over.
- A stage starts when its dependencies are done and its inputs exist. A needed stage of another
  group that is not done is a :class:`RecipeError` naming it (``train`` never records, ``export``
  never trains).
- Up to ``--jobs`` stages run at once, each a subprocess in its own process group. When one exits
  non-zero the others are stopped and :class:`StageFailed` names it and its status (the CLI
  prints it and exits 1; a :class:`RecipeError` exits 2). ``<runs>/timing.txt`` (when the recipe
  has a ``runs`` variable) gets a timestamped ``START`` / ``END`` / ``RESUME`` / ``FAILED`` line
  per event.

Substitution, in every string of a stage: ``{var}`` is ``[vars].var`` (values may use other
variables; ``--set var=value`` replaces one); a list item that is exactly ``{var}`` of a list
variable is replaced by that list's items; ``{chain:STAGE}`` is :meth:`Recipe.chain`, filled in
when the stage runs; ``{description:AGENT}`` is the registry's description of a learned agent.
Any other ``{word}`` or ``{word:arg}`` is an error naming it.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pad_sim.agents.registry import LEARNED
from pad_sim.config import REPO_ROOT

DEFAULT_RECIPE = Path(__file__).with_name("recipes.toml")
TRAIN_PREFIX = ("python", "-m", "pad_sim.train")
"""A stage whose command starts with these three items is a training run: part of the cards'
command chain (``python -m pad_sim.train.export`` is not)."""
_TOKEN = re.compile(r"\{([a-z_][a-z0-9_]*)(?::([A-Za-z0-9_.-]+))?\}")
_STAGE_KEYS = {"name", "group", "command", "output", "inputs", "depends_on", "log"}


class RecipeError(ValueError):
    """A recipe file is malformed, or a stage cannot start (missing input, unknown name)."""


class StageFailed(RuntimeError):
    """A stage exited with a non-zero status; the chain stopped."""

    def __init__(self, stage: str, status: int, log: str | None) -> None:
        where = f" (log: {log})" if log else ""
        super().__init__(f"stage {stage!r} failed with exit status {status}{where}; "
                         "the chain stopped")
        self.stage, self.status = stage, status


@dataclass(frozen=True)
class Stage:
    """One stage with its variables expanded (``{chain:..}`` stays until it runs)."""

    name: str
    group: str
    command: tuple[str, ...]
    output: str
    inputs: tuple[str, ...] = ()
    depends_on: tuple[str, ...] = ()
    log: str | None = None

    @property
    def is_training(self) -> bool:
        return self.command[:3] == TRAIN_PREFIX


@dataclass
class Recipe:
    """A parsed recipe: stages by name (in file order), variables, per-group targets."""

    stages: dict[str, Stage]
    vars: dict[str, Any]
    targets: dict[str, dict[str, str]] = field(default_factory=dict)
    root: Path = REPO_ROOT
    """Relative paths in the recipe are relative to this folder (commands run in it)."""

    @property
    def groups(self) -> list[str]:
        """The stages' groups, in the order they first appear."""
        return list(dict.fromkeys(st.group for st in self.stages.values()))

    def path(self, p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else self.root / q

    def resolve(self, stage: Stage) -> list[str]:
        """The stage's command with every ``{chain:STAGE}`` filled in."""
        def sub(m: re.Match) -> str:
            if m.group(1) != "chain":
                return m.group(0)
            if m.group(2) not in self.stages:
                raise RecipeError(f"stage {stage.name!r}: {m.group(0)} names no stage")
            return self.chain(m.group(2))

        return [_TOKEN.sub(sub, a) for a in stage.command]

    def chain(self, name: str) -> str:
        """The training commands that led to stage ``name``, as a card records them: depth first
        over its training dependencies in ``depends_on`` order, each once, joined by `` && ``.
        A training command that starts from a card (``--init <path>.toml``) is preceded by the
        ``[training] train_command`` that card records (a :class:`RecipeError` when the card is
        missing or records none)."""
        order: list[str] = []

        def visit(n: str) -> None:
            st = self.stages[n]
            for dep in st.depends_on:
                if self.stages[dep].is_training:
                    visit(dep)
            if st.is_training and n not in order:
                order.append(n)

        visit(name)
        commands: list[str] = []
        for n in order:
            cmd = self.resolve(self.stages[n])
            init = cmd[cmd.index("--init") + 1] if "--init" in cmd[:-1] else ""
            if init.endswith(".toml"):
                card = self.path(init)
                if not card.is_file():
                    raise RecipeError(f"stage {n!r}: --init card {card} does not exist")
                recorded = tomllib.loads(card.read_text()).get("training", {}).get(
                    "train_command")
                if not recorded:
                    raise RecipeError(f"stage {n!r}: --init card {card} records no "
                                      "[training] train_command")
                if recorded not in commands:
                    commands.append(recorded)
            commands.append(" ".join(cmd))
        return " && ".join(commands)

    def is_done(self, stage: Stage) -> bool:
        out = self.path(stage.output)
        if not out.exists():
            return False
        t = out.stat().st_mtime
        before = [self.path(p) for p in stage.inputs]
        before += [self.path(self.stages[d].output) for d in stage.depends_on]
        return all(not p.exists() or p.stat().st_mtime <= t for p in before)

    def select(self, group: str, names: Sequence[str] = ()) -> list[str]:
        """Stage names to run for ``group`` (all of it, or the named targets and what they need
        of the same group), in file order. Raises :class:`RecipeError` for an unknown group or
        name, or a needed stage of another group that is not done."""
        if group not in self.groups:
            raise RecipeError(f"no stage of group {group!r}; the recipe's groups: {self.groups}")
        aliases = self.targets.get(group, {})
        in_group = [n for n, s in self.stages.items() if s.group == group]
        wanted: list[str] = []
        for name in names:
            target = aliases.get(name, name)
            if target not in in_group:
                choices = sorted(set(aliases) | set(in_group))
                raise RecipeError(f"unknown {group} target {name!r}; choose from {choices}")
            wanted.append(target)
        need: set[str] = set()

        def visit(n: str) -> None:
            if n in need:
                return
            st = self.stages[n]
            if st.group != group:
                if not self.is_done(st):
                    raise RecipeError(
                        f"stage {n!r} ({st.group}) is needed but not done: run "
                        f"`python -m pad_sim.train.recipes {st.group}` first")
                return
            need.add(n)
            for dep in st.depends_on:
                visit(dep)

        for n in wanted or in_group:
            visit(n)
        return [n for n in self.stages if n in need]


# --- loading -----------------------------------------------------------------------------------
def load_recipe(path: str | Path = DEFAULT_RECIPE, overrides: Mapping[str, str] | None = None,
                root: str | Path = REPO_ROOT) -> Recipe:
    """Parse and validate a recipe TOML: unknown keys, unknown substitutions, unknown or cyclic
    dependencies and duplicate names are :class:`RecipeError` s that name them. ``overrides``
    replace ``[vars]`` values (``logs``, ``runs``...); an unknown one is an error."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise RecipeError(f"{path}: {e}") from None
    unknown = sorted(set(data) - {"include", "vars", "targets", "stage"})
    if unknown:
        raise RecipeError(f"{path}: unknown key(s) {unknown}; valid: "
                          "['include', 'stage', 'targets', 'vars']")
    variables = dict(data.get("vars", {}))
    stages, targets, shared = _included(path, data.get("include", []), overrides or {}, root)
    for k, v in (overrides or {}).items():
        if k not in variables and k not in shared:
            raise RecipeError(f"{path}: --set {k}: no such variable; valid: "
                              f"{sorted(set(variables) | shared)}")
        if k in variables:
            variables[k] = v
    for i, raw in enumerate(data.get("stage", [])):
        where = f"{path} stage {raw.get('name', i)!r}"
        bad = sorted(set(raw) - _STAGE_KEYS)
        if bad:
            raise RecipeError(f"{where}: unknown key(s) {bad}; valid: {sorted(_STAGE_KEYS)}")
        for key in ("name", "group", "command", "output"):
            if key not in raw:
                raise RecipeError(f"{where}: missing {key!r}")
        st = Stage(
            name=raw["name"], group=raw["group"],
            command=tuple(_expand_list(raw["command"], variables, where)),
            output=_expand(raw["output"], variables, where),
            inputs=tuple(_expand_list(raw.get("inputs", []), variables, where)),
            depends_on=tuple(_expand_list(raw.get("depends_on", []), variables, where)),
            log=_expand(raw["log"], variables, where) if "log" in raw else None,
        )
        if st.log is None and st.is_training:
            st = replace(st, log=str(Path(st.output).parent / "train.log"))
        if st.name in stages:
            raise RecipeError(f"{where}: duplicate stage name")
        stages[st.name] = st
    for group, names in data.get("targets", {}).items():
        targets.setdefault(group, {}).update(names)
    recipe = Recipe(stages=stages, vars=variables, targets=targets, root=Path(root))
    _check_graph(recipe, path)
    return recipe


def _included(path: Path, includes: Any, overrides: Mapping[str, str], root: str | Path
              ) -> tuple[dict[str, Stage], dict[str, dict[str, str]], set[str]]:
    """The stages and targets that ``include = [{recipe = "FILE", groups = [...]}]`` takes from
    other recipes (FILE relative to ``path``'s folder; each expanded with its own variables and
    the ``overrides`` it defines), and the names of those variables (``--set`` may set them)."""
    stages: dict[str, Stage] = {}
    targets: dict[str, dict[str, str]] = {}
    shared: set[str] = set()
    if not isinstance(includes, list):
        raise RecipeError(f"{path}: include must be a list of {{recipe, groups}} tables")
    for inc in includes:
        if not isinstance(inc, dict) or set(inc) != {"recipe", "groups"}:
            raise RecipeError(f"{path}: each include needs exactly the keys 'recipe' and "
                              f"'groups', got {inc!r}")
        other = path.parent / inc["recipe"]
        try:
            names = set(tomllib.loads(other.read_text()).get("vars", {}))
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise RecipeError(f"{path}: include {inc['recipe']!r}: {e}") from None
        sub = load_recipe(other, {k: v for k, v in overrides.items() if k in names}, root)
        missing = sorted(set(inc["groups"]) - set(sub.groups))
        if missing:
            raise RecipeError(f"{path}: include {inc['recipe']!r} has no group {missing}; its "
                              f"groups: {sub.groups}")
        for name, st in sub.stages.items():
            if st.group in inc["groups"]:
                stages[name] = st
        for group in inc["groups"]:
            if group in sub.targets:
                targets.setdefault(group, {}).update(sub.targets[group])
        shared |= names
    return stages, targets, shared


def _expand(text: Any, variables: Mapping[str, Any], where: str, depth: int = 0) -> str:
    if not isinstance(text, str):
        return str(text)
    if depth > 8:
        raise RecipeError(f"{where}: variables nest too deep (a cycle?) in {text!r}")

    def sub(m: re.Match) -> str:
        kind, arg = m.group(1), m.group(2)
        if arg is None:
            if kind not in variables:
                raise RecipeError(f"{where}: unknown variable {{{kind}}}")
            value = variables[kind]
            if isinstance(value, list):
                raise RecipeError(f"{where}: list variable {{{kind}}} must stand alone as a "
                                  "list item")
            return _expand(value, variables, where, depth + 1)
        if kind == "chain":
            return m.group(0)  # filled in when the stage runs
        if kind == "description":
            if arg not in LEARNED:
                raise RecipeError(f"{where}: {m.group(0)}: not a learned agent")
            return LEARNED[arg].description
        raise RecipeError(f"{where}: unknown substitution {m.group(0)!r}; this runner knows "
                          "{var}, {chain:STAGE} and {description:AGENT} (a recipe written for "
                          "another runner runs at its own commit: docs/training.md)")

    return _TOKEN.sub(sub, text)


def _expand_list(items: Any, variables: Mapping[str, Any], where: str, depth: int = 0
                 ) -> list[str]:
    if not isinstance(items, list):
        raise RecipeError(f"{where}: expected a list, got {items!r}")
    out: list[str] = []
    for item in items:
        m = _TOKEN.fullmatch(item) if isinstance(item, str) else None
        if m and m.group(2) is None and isinstance(variables.get(m.group(1)), list):
            if depth > 8:
                raise RecipeError(f"{where}: list variables nest too deep at {item!r}")
            out.extend(_expand_list(variables[m.group(1)], variables, where, depth + 1))
        else:
            out.append(_expand(item, variables, where))
    return out


def _check_graph(recipe: Recipe, path: Path) -> None:
    for st in recipe.stages.values():
        for dep in st.depends_on:
            if dep not in recipe.stages:
                raise RecipeError(f"{path} stage {st.name!r}: depends on unknown stage {dep!r}")
    for group, aliases in recipe.targets.items():
        for alias, target in aliases.items():
            if target not in recipe.stages:
                raise RecipeError(f"{path} [targets.{group}].{alias}: no stage {target!r}")
    state: dict[str, int] = {}

    def visit(n: str, trail: tuple[str, ...]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise RecipeError(f"{path}: dependency cycle {' -> '.join((*trail, n))}")
        state[n] = 1
        for dep in recipe.stages[n].depends_on:
            visit(dep, (*trail, n))
        state[n] = 2

    for n in recipe.stages:
        visit(n, ())


# --- running -----------------------------------------------------------------------------------
def run(recipe: Recipe, group: str, names: Sequence[str] = (), *, jobs: int = 2,
        dry_run: bool = False, echo=print) -> list[str]:
    """Run the selected stages (:meth:`Recipe.select`) that are not done, ``jobs`` at a time, in
    dependency order; returns the names run (with ``dry_run``: the names that would run, each
    echoed with its command, ``{chain:..}`` unfilled). Raises :class:`StageFailed` (after
    stopping the other running stages) when a stage exits non-zero, :class:`RecipeError` when
    one cannot start or exits 0 without writing its output."""
    if jobs < 1:
        raise RecipeError(f"jobs must be >= 1, got {jobs}")
    selected = recipe.select(group, names)
    stale = {n for n in selected if not recipe.is_done(recipe.stages[n])}
    grew = True
    while grew:  # a stage that will run again makes every selected stage after it stale too
        more = {n for n in selected if n not in stale
                and any(d in stale for d in recipe.stages[n].depends_on)}
        stale |= more
        grew = bool(more)
    todo = [n for n in selected if n in stale]
    for n in selected:
        if n not in todo:
            echo(f"[recipes] {n}: done ({recipe.stages[n].output})")
    if dry_run:
        for n in todo:
            echo(f"[recipes] would run {n}: {' '.join(recipe.stages[n].command)}")
        return todo
    pending = list(todo)
    running: dict[str, tuple[subprocess.Popen, Any]] = {}
    finished: list[str] = []
    try:
        while pending or running:
            for n in [n for n in pending if _ready(recipe, n, pending, running)]:
                if len(running) >= jobs:
                    break
                pending.remove(n)
                running[n] = _start(recipe, recipe.stages[n], echo)
            time.sleep(0.05)
            for n, (proc, log) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                del running[n]
                if log is not None:
                    log.close()
                st = recipe.stages[n]
                if rc != 0:
                    _note(recipe, f"FAILED {n} status {rc}")
                    raise StageFailed(n, rc, st.log)
                if not recipe.path(st.output).exists():
                    _note(recipe, f"FAILED {n} no output")
                    raise RecipeError(f"stage {n!r} exited 0 but did not write its output "
                                      f"{st.output}; the chain stopped")
                _note(recipe, f"END {n}")
                echo(f"[recipes] {n}: done")
                finished.append(n)
            if pending and not running and not any(
                    _ready(recipe, n, pending, running) for n in pending):
                raise RecipeError(f"stages {pending} cannot start (dependencies not done)")
    finally:
        for n, (proc, log) in running.items():
            _stop(proc)
            if log is not None:
                log.close()
            echo(f"[recipes] {n}: stopped")
    return finished


def _ready(recipe: Recipe, name: str, pending: list[str], running: Mapping[str, Any]) -> bool:
    st = recipe.stages[name]
    return not any(d in pending or d in running for d in st.depends_on)


def _start(recipe: Recipe, st: Stage, echo) -> tuple[subprocess.Popen, Any]:
    missing = [p for p in st.inputs if not recipe.path(p).exists()]
    if missing:
        raise RecipeError(f"stage {st.name!r} cannot start: input(s) {missing} do not exist")
    cmd = recipe.resolve(st)
    step = _resumable_step(recipe, st, cmd)
    if step is not None:
        cmd = [*cmd, "--resume"]
        _note(recipe, f"RESUME {st.name} from step {step}")
        echo(f"[recipes] {st.name}: resuming the interrupted run from its step-{step} checkpoint")
    else:
        _move_aside_interrupted(recipe, st, echo)
    argv = [sys.executable, *cmd[1:]] if cmd[0] == "python" else cmd
    log = None
    if st.log:
        log_path = recipe.path(st.log)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log = log_path.open("w" if step is None else "a")
    else:
        recipe.path(st.output).parent.mkdir(parents=True, exist_ok=True)
    _note(recipe, f"START {st.name}")
    echo(f"[recipes] {st.name}: {' '.join(cmd)}")
    proc = subprocess.Popen(argv, cwd=recipe.root, stdout=log, stderr=subprocess.STDOUT
                            if log is not None else None, start_new_session=True)
    return proc, log


def _resumable_step(recipe: Recipe, st: Stage, cmd: Sequence[str]) -> int | None:
    """The step of the checkpoint an interrupted training run left (``last.pt`` that loads for
    the stage's agent, in a run folder without its summary, newer than the stage's inputs and its
    dependencies' outputs), or None. Such a stage runs again with ``--resume``: the trainer
    continues from that checkpoint up to the stage's ``--steps``, appending to its
    ``train.jsonl``. A finished run (its summary written) that runs again is stale, never
    resumed."""
    if not st.is_training or "--resume" in cmd or recipe.path(st.output).exists():
        return None
    ckpt = recipe.path(st.output).parent / "last.pt"
    if not ckpt.is_file():
        return None
    written = ckpt.stat().st_mtime
    before = [recipe.path(i) for i in st.inputs]
    before += [recipe.path(recipe.stages[d].output) for d in st.depends_on]
    if any(p.exists() and p.stat().st_mtime > written for p in before):
        return None  # an input or a dependency changed since (re-run upstream): start over
    from pad_sim.train.checkpoint import CheckpointError, load_checkpoint  # lazy: torch

    agent = cmd[cmd.index("--agent") + 1] if "--agent" in cmd else None
    try:
        return int(load_checkpoint(ckpt, agent=agent)["step"])
    except (CheckpointError, KeyError, ValueError):
        return None  # corrupt or foreign: moved aside, the stage starts over


def _move_aside_interrupted(recipe: Recipe, st: Stage, echo) -> None:
    """Move a training run folder that will not be resumed out of the way (the trainer would
    append to its train.jsonl): to ``<folder>.interrupted-<k>`` when it has no summary, to
    ``<folder>.stale-<k>`` when it has one."""
    if not st.is_training:
        return
    folder = recipe.path(st.output).parent
    if folder.is_dir() and any(folder.iterdir()):
        kind = "stale" if recipe.path(st.output).exists() else "interrupted"
        k = 1
        while folder.with_name(f"{folder.name}.{kind}-{k}").exists():
            k += 1
        aside = folder.with_name(f"{folder.name}.{kind}-{k}")
        folder.rename(aside)
        what = "the stale finished run" if kind == "stale" else "the unfinished run"
        echo(f"[recipes] {st.name}: moved {what} to {aside}")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def _note(recipe: Recipe, what: str) -> None:
    """Append a timestamped line to ``<runs>/timing.txt`` (when the recipe has a ``runs`` var)."""
    runs = recipe.vars.get("runs")
    if not runs:
        return
    path = recipe.path(str(runs)) / "timing.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(f"{what} {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n")


# --- the restore helper ------------------------------------------------------------------------
def restore(commit: str, paths: Sequence[str], out: str | Path,
            root: str | Path = REPO_ROOT) -> list[Path]:
    """Copy each repository path as it is at ``commit`` to ``out/<path>``, bytes unchanged, in
    the order given, each written atomically (so the last path is written last). Returns the
    files written. Raises :class:`RecipeError` when ``root`` is not a git checkout holding
    ``commit`` (a shallow clone, a copy without ``.git``) or a path is not in it."""
    def git(*args: str) -> subprocess.CompletedProcess:
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True)
        except OSError as e:
            raise RecipeError(f"restore: cannot run git: {e}") from None

    if git("cat-file", "-e", f"{commit}^{{commit}}").returncode != 0:
        raise RecipeError(f"restore: commit {commit} is not in the git history at {root} (a "
                          "shallow clone or a copy without .git): fetch it, e.g. `git fetch "
                          f"--unshallow`, or check out a full clone")
    written = []
    for p in paths:
        shown = git("show", f"{commit}:{p}")
        if shown.returncode != 0:
            raise RecipeError(f"restore: {commit}:{p}: {shown.stderr.decode().strip()}")
        dest = Path(out) / p
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".tmp")
        tmp.write_bytes(shown.stdout)
        os.replace(tmp, dest)
        written.append(dest)
    return written


# --- CLI ---------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m pad_sim.train.recipes",
        description="Run one group of a training recipe (GROUP [NAME ...]: record, train, "
                    "export in the default recipe), list its stages, or restore files from git "
                    "history (restore --commit C --out DIR PATH ...).")
    p.add_argument("command", help="a group of the recipe, list, or restore")
    p.add_argument("names", nargs="*", help="targets (agent or stage names; none = the group), "
                                            "or restore's repository paths")
    p.add_argument("--recipe", default=str(DEFAULT_RECIPE), help="recipe TOML")
    p.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                   help="override a [vars] value, e.g. --set runs=runs/try2")
    p.add_argument("--jobs", type=int, default=2, help="stages run at once")
    p.add_argument("--dry-run", action="store_true", help="say what would run, run nothing")
    p.add_argument("--commit", help="restore: the commit to read the paths at")
    p.add_argument("--out", help="restore: the folder to write them under")
    a = p.parse_intermixed_args(argv)
    try:
        if a.command == "restore":
            if not (a.commit and a.out and a.names):
                raise RecipeError("usage: restore --commit COMMIT --out DIR PATH ...")
            for path in restore(a.commit, a.names, a.out):
                print(f"restored {path}")
            return 0
        overrides = dict(kv.split("=", 1) for kv in a.set if "=" in kv)
        if len(overrides) != len(a.set):
            raise RecipeError(f"--set takes VAR=VALUE, got {a.set}")
        recipe = load_recipe(a.recipe, overrides)
        if a.command == "list":
            for st in recipe.stages.values():
                state = "done" if recipe.is_done(st) else "todo"
                deps = ", ".join(st.depends_on) or "-"
                print(f"{st.group:8s} {st.name:22s} {state}  after: {deps}")
            return 0
        if a.command not in recipe.groups:
            raise RecipeError(f"unknown command {a.command!r}; choose a group of the recipe "
                              f"{recipe.groups}, list or restore")
        run(recipe, a.command, a.names, jobs=a.jobs, dry_run=a.dry_run)
    except RecipeError as e:
        print(f"pad_sim.train.recipes: error: {e}", file=sys.stderr)
        return 2
    except StageFailed as e:
        print(f"pad_sim.train.recipes: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
