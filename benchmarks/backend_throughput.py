"""Benchmark throughput: episodes per second with ``--backend process --workers 2`` vs inline.

Both runs do the same jobs (agents x modes x suite seeds) side by side in one invocation, with
the expert logs recorded beforehand (a warm-up run whose ``logs/`` both timed runs reuse), so
the ratio measures the backends, not the recording. Last line:
``process_over_inline_throughput: <ratio>`` (target >= 1.6 on 2 cores).

    python benchmarks/backend_throughput.py            # default suite, 3 agents, all modes
    python benchmarks/backend_throughput.py --quick    # smoke suite, 4 episodes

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
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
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
    times = {}
    for name, backend, workers in (("inline", "inline", 1), ("process", "process", args.workers)):
        out = root / name
        shutil.copytree(root / "warmup" / "logs", out / "logs")
        t0 = time.perf_counter()
        records = run_benchmark(agents=agents, modes=modes, suite=suite, out=out, backend=backend,
                                workers=workers, progress=False, log=quiet)
        times[name] = time.perf_counter() - t0
        failed = sum(r["status"] == "failed" for r in records)
        print(f"{name:8s} workers={workers}  episodes={len(records)}  failed={failed}  "
              f"wall={times[name]:.1f} s  throughput={len(records) / times[name]:.3f} ep/s")
    shutil.rmtree(root, ignore_errors=True)
    print(f"process_over_inline_throughput: {times['inline'] / times['process']:.2f}")


if __name__ == "__main__":
    main()
