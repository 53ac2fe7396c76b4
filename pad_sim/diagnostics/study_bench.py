"""The attention study's benchmark runs for one training seed, and the manifest that its analysis
reads (docs/attention-study.md).

``python -m pad_sim.diagnostics.study_bench --cards runs/study/s1/cards --seed 1 --out
runs/study/bench`` benchmarks every configuration whose card ``<config>.toml`` lies in
``--cards`` (the eight of the pre-registration, and any other card there, e.g. a lambda_A
sweep point), each on its own learned cost:

1. it writes a planner spec per card, ``OUT/s<K>/specs/<config>.toml`` (``name = <config>``,
   the card's network, ``card = <the card, absolute>``), so records name the configuration and
   carry the card's path and sha256;
2. it runs ``python -m pad_sim.bench`` for each: ``--suite <open-suite> --mode all`` (the
   open loop and both closed loops) into ``OUT/s<K>/<config>/<open-suite>`` and ``--suite
   <closed-suite> --mode closed-reactive`` into ``OUT/s<K>/<config>/<closed-suite>``, each
   resumable (``--resume``: a run killed half way goes on where it stopped);
3. it writes ``OUT/study.toml``, the manifest of every seed and configuration found under
   ``OUT`` (``python -m pad_sim.diagnostics.attention_study --manifest OUT/study.toml``).

``--manifest-only`` skips 1 and 2. ``--dry-run`` prints the bench commands. The suites default to
the pre-registration's (``test`` and ``final-study``): they are run once per configuration and
seed, after every choice is fixed on ``dev``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from pad_sim.agents.cards import load_card
from pad_sim.config import load_toml
from pad_sim.diagnostics.attention_study import CONFIGURATIONS

__all__ = ["bench_commands", "main", "write_manifest", "write_specs"]


def suite_name(suite: str) -> str:
    """The name records give a suite: a path's ``name`` field (its stem without one), or the
    name itself."""
    if suite.endswith(".toml"):
        return str(load_toml(suite).get("name", Path(suite).stem))
    return suite


def write_specs(cards: Path, seed: int, out: Path, only: Sequence[str] = ()) -> dict[str, Path]:
    """A planner spec per card ``cards/<config>.toml`` (those in ``only`` if given): the
    configuration's name, the card's network, the card's absolute path. Returns config -> spec."""
    found = sorted(p for p in Path(cards).glob("*.toml") if not only or p.stem in only)
    missing = sorted(set(only) - {p.stem for p in found})
    if missing:
        raise ValueError(f"no card for {missing} in {cards}")
    if not found:
        raise ValueError(f"no agent card (*.toml) in {cards}")
    specs = {}
    folder = Path(out) / f"s{seed}" / "specs"
    folder.mkdir(parents=True, exist_ok=True)
    for card_file in found:
        card = load_card(card_file)  # a bad card fails here, naming its file
        spec = folder / f"{card_file.stem}.toml"
        spec.write_text(f"# the attention study's configuration {card_file.stem!r}, training "
                        f"seed {seed}, on its own learned cost\n"
                        f"name = {json.dumps(card_file.stem)}\n"
                        f"network = {json.dumps(card.name)}\n"
                        f"card = {json.dumps(str(card_file.resolve()))}\n")
        specs[card_file.stem] = spec
    return specs


def bench_commands(specs: dict[str, Path], seed: int, out: Path, *, open_suite: str,
                   closed_suite: str, extra: Sequence[str] = ()) -> list[list[str]]:
    """The ``python -m pad_sim.bench`` commands of one seed: per configuration, every mode on
    ``open_suite`` and the reactive loop on ``closed_suite``."""
    cmds = []
    for config, spec in specs.items():
        where = Path(out) / f"s{seed}" / config
        for suite, mode in ((open_suite, "all"), (closed_suite, "closed-reactive")):
            run = where / suite_name(suite)
            resume = ["--resume"] if (run / "run.json").is_file() else []  # a run to go on with
            cmds.append([sys.executable, "-m", "pad_sim.bench", "--agent", str(spec), *resume,
                         "--videos", "0", "--no-board", *extra, "--suite", suite, "--mode",
                         mode, "--out", str(run)])
    return cmds


def write_manifest(out: Path, *, open_suite: str, closed_suite: str) -> Path:
    """``OUT/study.toml``: each configuration benchmarked under ``OUT/s<K>/<config>/`` with its
    seeds in order (a configuration missing at some seed is listed with the seeds it has, in
    order: the analysis pairs seed entries by position, so the note in the file says so)."""
    out = Path(out)
    seeds = sorted((int(p.name[1:]), p) for p in out.glob("s*") if p.name[1:].isdigit())
    configs: dict[str, list[str]] = {}
    for _, folder in seeds:
        for config in sorted(p.name for p in folder.iterdir() if p.is_dir() and p.name != "specs"):
            files = [folder / config / suite / "records.jsonl*" for suite in
                     (open_suite, closed_suite)]
            if all(list(f.parent.glob(f.name)) for f in files):
                configs.setdefault(config, []).append(f"{folder.name}/{config}/*/records.jsonl*")
    if not configs:
        raise ValueError(f"no benchmarked configuration under {out}/s<K>/<config>/")
    order = [c for c in CONFIGURATIONS if c in configs] + sorted(set(configs) - set(CONFIGURATIONS))
    lines = [f"# written by python -m pad_sim.diagnostics.study_bench from {out}; seed entries",
             "# are paired by position across configurations",
             f"open_suite = {json.dumps(open_suite)}", f"closed_suite = {json.dumps(closed_suite)}"]
    for config in order:
        lines += ["", f"[configurations.{json.dumps(config)}]",
                  f"seeds = {json.dumps(configs[config])}"]
    path = out / "study.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.study_bench",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--cards", help="folder of one training seed's cards, <config>.toml")
    ap.add_argument("--seed", type=int, help="the training seed K of those cards")
    ap.add_argument("--out", required=True, help="the study's benchmark folder")
    ap.add_argument("--only", action="append", default=[], help="benchmark this configuration "
                    "only (repeat)")
    ap.add_argument("--open-suite", default="test", help="every mode on it (a suite's name or "
                    ".toml path; the pre-registration's: test)")
    ap.add_argument("--closed-suite", default="final-study", help="the reactive loop on it (the "
                    "pre-registration's: final-study)")
    ap.add_argument("--bench-arg", action="append", default=[],
                    help="one more argument for every bench command (e.g. --bench-arg=--backend "
                         "--bench-arg=process)")
    ap.add_argument("--manifest-only", action="store_true")
    ap.add_argument("--dry-run", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        if not args.manifest_only:
            if args.cards is None or args.seed is None:
                ap.error("--cards and --seed are needed unless --manifest-only")
            specs = write_specs(Path(args.cards), args.seed, out, args.only)
            for cmd in bench_commands(specs, args.seed, out, open_suite=args.open_suite,
                                      closed_suite=args.closed_suite, extra=args.bench_arg):
                print(shlex.join(cmd), flush=True)
                if not args.dry_run:
                    subprocess.run(cmd, check=True)
        if args.dry_run:
            return 0
        path = write_manifest(out, open_suite=suite_name(args.open_suite),
                              closed_suite=suite_name(args.closed_suite))
    except (ValueError, subprocess.CalledProcessError) as e:
        print(f"study_bench: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
