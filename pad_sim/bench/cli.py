"""``python -m pad_sim.bench``: the command line, built from the :class:`BenchArgs` dataclass
(one attribute docstring per field = its ``--help`` text).

Examples::

    python -m pad_sim.bench --agent sa-nmp
    python -m pad_sim.bench --agent expert --agent constant-velocity --mode all --episodes 20 \\
        --suite main --backend process --workers 2 --out results/run1
    python -m pad_sim.bench ... --out results/run1 --resume
    python -m pad_sim.bench ... --out results/run1 --resume --retry-failed

Bad input exits with status 2 and one line on stderr, ``python -m pad_sim.bench: error: ...``,
that names the problem and its fix, before anything is written: no OUT folder and no
OUT/run.json from a refused run. Ctrl-C stops a run without a traceback, keeps the records
written so far and ends with the command that resumes it (status 130).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from pad_sim.agents import (
    UnknownAgentError,
    agent_description,
    agent_label,
    agent_names,
    agent_weights,
    make_agent,
    named_planner_spec,
    planner_spec_names,
)
from pad_sim.bench import report
from pad_sim.bench.records import MODES, RECORDS_FILE
from pad_sim.bench.runner import parse_videos, run_benchmark
from pad_sim.bench.suite import SUITES_DIR, Suite, load_suite, suite_names
from pad_sim.cli_args import build_parser as build_dataclass_parser
from pad_sim.parallel import BACKENDS
from pad_sim.provenance import run_provenance

MODE_CHOICES = (*MODES, "all")
PROG = "python -m pad_sim.bench"
INTERRUPTED_STATUS = 130
"""Exit status after Ctrl-C (128 + SIGINT, the shell's convention)."""


@dataclass(frozen=True)
class BenchArgs:
    """Benchmark PAD agents in open loop and closed loop (non-reactive and reactive traffic)."""

    agent: tuple[str, ...] = ("sa-nmp",)
    """Agent to evaluate (repeat the flag for several): an agent's name, a named planner spec
    (NAME-driving), or a planner spec .toml file; NAME@vK: version K of the weights (e.g.
    sa-nmp@v4). The lists: below."""
    mode: tuple[str, ...] = ("all",)
    """open | closed-nonreactive | closed-reactive | all; repeat the flag for several
    (--mode open --mode closed-reactive)."""
    suite: str = "default"
    """A suite's name (the names: below; their files NAME.toml are in the package data folder,
    benchmarks/ of a checkout) or a path to a suite .toml file."""
    episodes: int | None = None
    """Seeds per scenario family (overrides the suite's episodes)."""
    seed: int | None = None
    """First seed (overrides the suite's seed); seeds are seed .. seed + episodes - 1."""
    backend: str = "inline"
    """inline | process | ray."""
    workers: int = 1
    """Parallel episodes (process and ray backends)."""
    out: str = ""
    """Output folder (records.jsonl, summary.json, report.md, plots);
    default results/<suite>-<time>."""
    resume: bool = False
    """Continue the run in --out: finished episodes are kept and skipped, none is run twice."""
    retry_failed: bool = False
    """With --resume: rerun the failed episodes too (their old records move to
    records.failed.jsonl)."""
    allow_mixed: bool = False
    """With --resume: continue a run whose records came from another commit, package versions
    or weights (or carry no provenance); the report then says the records are mixed."""
    episode_timeout_s: float = 900.0
    """Wall-clock limit of one episode [s]; a longer one is cut and recorded as a failure."""
    videos: str = "failures"
    """Every closed-loop episode that collided or left the road gets a video (10 fps, one frame
    per simulation step, ending on the event); K adds videos of the first K (scenario, seed)
    pairs of every agent and closed-loop mode (0 or failures: the failures only). MP4 (H.264)
    in OUT/videos through imageio-ffmpeg's bundled ffmpeg (GIF only without any ffmpeg)."""
    cache_dir: str = ""
    """Cache of expert logs shared between runs; default $PAD_CACHE, else
    $XDG_CACHE_HOME/pad-sim, else ~/.cache/pad-sim."""
    board: bool = True
    """Build the HTML results board OUT/board/index.html (--no-board to skip)."""
    ray_address: str | None = None
    """Ray cluster address for --backend ray (e.g. auto); default: a local Ray with
    --workers CPUs."""
    progress: bool = True
    """Show progress bars (--no-progress to hide)."""

    def __post_init__(self) -> None:
        bad, labels = [], []
        for agent in self.agent:
            try:
                labels.append(agent_label(agent))
            except UnknownAgentError:
                bad.append(agent)
            except ValueError as e:  # a known agent with an option it cannot take, a bad spec
                bad.append(f"{agent} ({e})")
        if bad:
            raise ValueError(f"unknown agent(s) {bad}; agents: {agent_names()}; planner specs: "
                             f"{planner_spec_names()} (or a spec .toml file)")
        if len(set(labels)) != len(labels):
            raise ValueError(f"agent given twice: {list(self.agent)} (names {labels})")
        bad_modes = [m for m in self.mode if m not in MODE_CHOICES]
        if bad_modes:
            raise ValueError(f"unknown mode(s) {bad_modes}; valid modes: {list(MODE_CHOICES)} "
                             "(repeat --mode for several)")
        twice = sorted({m for m in self.mode if self.mode.count(m) > 1})
        if twice:
            raise ValueError(f"--mode {twice[0]} given twice: give each mode once")
        if "all" in self.mode and len(self.mode) > 1:
            raise ValueError(f"--mode all already runs every mode: drop the other --mode flags "
                             f"({[m for m in self.mode if m != 'all']})")
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; valid backends: {list(BACKENDS)}")
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise ValueError("--backend ray needs Ray: pip install 'pad-sim[ray]', or use "
                             "--backend process")
        load_suite(self.suite)  # unknown suite / bad schema -> ValueError with the choices
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {self.episodes}")
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if self.episode_timeout_s <= 0:
            raise ValueError(f"--episode-timeout-s must be > 0, got {self.episode_timeout_s}")
        parse_videos(self.videos)  # a number >= 0 or "failures"
        if self.resume and not self.out:
            raise ValueError("--resume needs the --out folder of the run to continue")
        if self.retry_failed and not self.resume:
            raise ValueError("--retry-failed needs --resume")
        self._check_out()

    def _check_out(self) -> None:
        """``--out`` must be a folder (or not exist yet); ``--resume`` needs one with records,
        a new run one without."""
        if not self.out:
            return
        out = Path(self.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {self.out} is a file, not a folder: give a folder path (a "
                             "new one, or an earlier run's with --resume)")
        records = out / RECORDS_FILE
        has_records = records.is_file() and records.stat().st_size > 0
        if self.resume and not out.is_dir():
            raise ValueError(f"--resume: there is no run folder {self.out}: give the --out of "
                             "the run to continue, or drop --resume to start a new run there")
        if self.resume and not has_records:
            raise ValueError(f"--resume: {self.out} has no records ({RECORDS_FILE} is missing "
                             "or empty): drop --resume to start a new run there")
        if not self.resume and has_records:
            raise ValueError(f"--out {self.out} already has records: add --resume to continue "
                             "that run, or choose another --out")

    @property
    def modes(self) -> list[str]:
        """The modes to run, in :data:`pad_sim.bench.records.MODES` order."""
        return [m for m in MODES if "all" in self.mode or m in self.mode]


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown once: repeatable flags say theirs in their own help, so no
    ``(default: None)`` after it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or "default [" in (action.help or ""):
            return action.help or ""
        return super()._get_help_string(action)


def agents_epilog() -> str:
    """The ``--help`` epilog: every agent, named planner spec and suite, one line each with
    what it is (:func:`pad_sim.agents.agent_description`, the spec's and the suite's
    ``description``), and where the suite files are (:data:`pad_sim.bench.suite.SUITES_DIR`:
    a checkout's benchmarks/, the package data folder after ``pip install .``)."""
    specs = {n: named_planner_spec(n).description for n in planner_spec_names()}
    suites = {n: load_suite(n).description for n in suite_names()}
    width = max(map(len, [*agent_names(), *specs, *suites]), default=0)
    lines = ["agents (--agent NAME; repeat for several):"]
    lines += [f"  {n:<{width}} {agent_description(n)}".rstrip() for n in agent_names()]
    lines += ["", "named planner specs (pad_sim/planners/NAME.toml; a deviation from the paper, "
              "whose planner is the learned cost alone):"]
    lines += [f"  {n:<{width}} {d}".rstrip() for n, d in specs.items()]
    lines += ["", "any planner spec file: --agent my_planner.toml (docs/agents.md); "
              "NAME@vK: weights version K"]
    lines += ["", f"suites (--suite NAME: the file NAME.toml in {SUITES_DIR}; or --suite "
                  "PATH.toml, any suite file):"]
    lines += [f"  {n:<{width}} {d}".rstrip() for n, d in suites.items()]
    lines += ["", "examples:", "  python -m pad_sim.bench --agent sa-nmp",
              "  python -m pad_sim.bench --agent sa-nmp-driving --agent dense-driving",
              "  python -m pad_sim.bench --agent sa-nmp --agent expert --mode closed-reactive "
              "--videos 1",
              "  python -m pad_sim.bench --agent dense --videos failures --out results/run1",
              "  python -m pad_sim.bench.board results/run1      # the results board"]
    return "\n".join(lines)


def fail(message: str) -> NoReturn:
    """Exit with status 2 and the one line ``python -m pad_sim.bench: error: MESSAGE``."""
    print(f"{PROG}: error: {' '.join(message.split())}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The parser of :class:`BenchArgs` with the agent and suite lists in its help. Its errors
    are one line (no usage block) and flags are never abbreviated (``--ou`` is not ``--out``),
    so the command a run records and prints to resume it is the one typed."""
    parser = build_dataclass_parser(BenchArgs, prog=PROG)
    parser.formatter_class = _HelpFormatter
    parser.epilog = agents_epilog()
    parser.allow_abbrev = False
    parser.error = lambda message: fail(f"{message} ({PROG} --help lists the options)")
    return parser


def parse_args(argv: list[str] | None = None) -> BenchArgs:
    """Parse and validate; bad values exit at once (status 2, one line) naming the valid
    choices."""
    parser = build_parser()
    ns = vars(parser.parse_args(argv))
    kwargs = {}
    for f in dataclasses.fields(BenchArgs):
        value = ns[f.name]
        if value is None and f.name in ("agent", "mode"):
            continue  # a repeatable flag not given: keep the field default
        kwargs[f.name] = tuple(value) if isinstance(value, list) else value
    try:
        return BenchArgs(**kwargs)
    except ValueError as e:
        fail(str(e))


def resume_command(argv: list[str], out: Path, *, resume: bool = True) -> str:
    """The command that continues the run ``argv`` writes into ``out``: ``argv`` with its
    ``--out`` replaced by ``out`` and ``--resume`` added once (``resume=False``: removed, the
    command that starts the run again in ``out``)."""
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--out":
            skip = True
        elif not arg.startswith("--out=") and arg not in ("--resume", "--no-resume"):
            kept.append(arg)
    return f"{PROG} " + shlex.join([*kept, "--out", str(out), *(["--resume"] if resume else [])])


def check_agents_build(names: tuple[str, ...]) -> None:
    """Build every agent once so a missing weight file fails now (:func:`fail`: status 2, one
    line), not in episode 1 of N."""
    for name in names:
        try:
            make_agent(name)
        except Exception as e:  # noqa: BLE001 - any reason is reported the same way
            fail(f"agent {name!r} cannot be built: {type(e).__name__}: {e}")


def _count_records(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except OSError:
        return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark of the command line ``argv`` (default ``sys.argv[1:]``); 0 when done,
    :data:`INTERRUPTED_STATUS` after Ctrl-C (with the command that resumes the run), 2 on bad
    input (:func:`fail`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    out: Path | None = None
    try:
        args = parse_args(argv)
        check_agents_build(args.agent)
        suite = load_suite(args.suite).with_overrides(episodes=args.episodes, seed=args.seed)
        out = Path(args.out or f"results/{suite.name}-{time.strftime('%Y%m%d-%H%M%S')}")
        return _run(args, argv, suite, out)
    except KeyboardInterrupt:
        n = _count_records(out / RECORDS_FILE) if out is not None else 0
        if n:
            message = (f"interrupted: the {n} records written so far are kept in "
                       f"{out / RECORDS_FILE}; resume with:\n{resume_command(argv, out)}")
        elif out is not None:
            message = ("interrupted before any record was written; start again with:\n"
                       + resume_command(argv, out, resume=False))
        else:
            message = "interrupted before the run started; nothing was written"
        print(f"\n{message}", file=sys.stderr, flush=True)
        return INTERRUPTED_STATUS


def _run(args: BenchArgs, argv: list[str], suite: Suite, out: Path) -> int:
    """Create ``out``, write its run file, run, report. A run the runner refuses before any
    record (records of another code state, ...) leaves ``out`` as it found it."""
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        fail(f"--out {out}: cannot create the folder ({e.strerror}): choose another --out")
    command = f"{PROG} " + shlex.join(argv)
    run_file = out / ("run.json" if not args.resume else f"run-resume-{int(time.time())}.json")
    run_file.write_text(json.dumps({"command": command, "args": dataclasses.asdict(args),
                                    "provenance": {**run_provenance(), "agents": {
                                        agent_label(a): agent_weights(a) for a in args.agent}}},
                                   indent=1) + "\n")
    records_path = out / RECORDS_FILE
    before = _count_records(records_path)
    try:
        records = run_benchmark(
            agents=list(args.agent), modes=args.modes, suite=suite, out=out,
            backend=args.backend, workers=args.workers, resume=args.resume,
            retry_failed=args.retry_failed, allow_mixed=args.allow_mixed,
            episode_timeout_s=args.episode_timeout_s, videos=args.videos,
            ray_address=args.ray_address, progress=args.progress, cache=args.cache_dir or None,
        )
    except ValueError as e:  # refused before any episode ran: leave nothing behind
        if _count_records(records_path) == before:
            run_file.unlink(missing_ok=True)
            if created:
                if records_path.is_file() and records_path.stat().st_size == 0:
                    records_path.unlink()
                if not any(out.iterdir()):
                    out.rmdir()
        fail(str(e))
    rows = report.summarise(records)
    report.write_report(records, rows, out, command=command, suite_name=suite.name)
    if args.board:
        from pad_sim.bench.board import build_board

        index = build_board(out)
        print(f"results board: {index} (opens as a file; or python -m pad_sim.bench.board {out})")
    print(report.terminal_table(rows, scenario="all"))
    bad = report.failures(records)
    n_fail = sum(r["status"] == "failed" for r in bad)
    n_excl = sum(r["status"] == "excluded" for r in bad)
    print(f"\n{len(records)} records ({n_fail} failed, {n_excl} excluded) in {out}/"
          f"records.jsonl; report: {out}/report.md")
    return 0
