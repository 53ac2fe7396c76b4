"""Benchmark throughput: episodes per second with ``--backend process --workers N`` vs inline.

Every run does the same jobs (agents x modes x suite seeds) side by side in one invocation, with
the expert logs recorded beforehand (a warm-up run whose ``logs/`` every timed run reuses), so
the ratios measure the backends, not the recording. ``--workers`` repeats (``--workers 1
--workers 2``: one process run per count, after the inline one); a table of wall time,
throughput and speed-up over inline follows, and the last line is
``process_over_inline_throughput: <ratio>`` for the last worker count (target >= 1.6 with 2 on
2 cores).

    python benchmarks/backend_throughput.py            # default suite, 3 agents, all modes
    python benchmarks/backend_throughput.py --quick    # smoke suite, 4 episodes
    python benchmarks/backend_throughput.py --workers 1 --workers 2

The runs live in a temporary folder that is removed at the end: it prints only.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from pad_sim.bench.runner import run_benchmark
from pad_sim.bench.suite import load_suite


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke suite, 4 episodes")
    p.add_argument("--episodes", type=int, default=0,
                   help="episodes per family with --quick (0: 4)")
    p.add_argument("--agent", action="append", default=None)
    p.add_argument("--workers", type=int, action="append", default=None,
                   help="process workers (repeat for several runs; default: 2)")
    args = p.parse_args(argv)
    workers_list = args.workers or [2]
    if min(workers_list) < 1:
        p.error(f"--workers must be >= 1, got {min(workers_list)}")
    agents = args.agent or (
        ["constant-velocity"] if args.quick else ["constant-velocity", "dense", "privileged-cost"]
    )
    suite = load_suite("smoke" if args.quick else "default")
    if args.quick:
        suite = suite.with_overrides(episodes=args.episodes or 4, seed=None)
    modes = ["open", "closed-nonreactive", "closed-reactive"]
    root = Path(tempfile.mkdtemp(prefix="pad-throughput-"))
    quiet = lambda *_: None  # noqa: E731
    # Warm-up: record the suite's expert logs once (open loop of the cheapest agent).
    run_benchmark(agents=["constant-velocity"], modes=["open"], suite=suite, out=root / "warmup",
                  progress=False, log=quiet)
    times, counts = {}, {}
    runs = [("inline", "inline", 1)] + [(f"process-{w}", "process", w) for w in workers_list]
    for name, backend, workers in runs:
        out = root / name
        shutil.copytree(root / "warmup" / "logs", out / "logs")
        t0 = time.perf_counter()
        records = run_benchmark(agents=agents, modes=modes, suite=suite, out=out, backend=backend,
                                workers=workers, progress=False, log=quiet)
        times[name] = time.perf_counter() - t0
        counts[name] = len(records)
        failed = sum(r["status"] == "failed" for r in records)
        print(f"{backend:8s} workers={workers}  episodes={len(records)}  failed={failed}  "
              f"wall={times[name]:.1f} s  throughput={len(records) / times[name]:.3f} ep/s")
    shutil.rmtree(root, ignore_errors=True)
    print("\n| backend | workers | episodes | wall [s] | episodes / s | over inline |\n"
          "|---|---:|---:|---:|---:|---:|")
    for name, backend, workers in runs:
        print(f"| {backend} | {workers} | {counts[name]} | {times[name]:.1f} | "
              f"{counts[name] / times[name]:.3f} | {times['inline'] / times[name]:.2f} |")
    last = runs[-1][0]
    print(f"process_over_inline_throughput: {times['inline'] / times[last]:.2f}")


if __name__ == "__main__":
    main()
