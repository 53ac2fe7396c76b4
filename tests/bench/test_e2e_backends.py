"""The same records on the inline and process backends (real PAD-v0, smoke suite)."""

from __future__ import annotations

import subprocess
import sys

from pad_sim.bench import report
from pad_sim.bench.records import sorted_records, without_timing
from pad_sim.bench.runner import run_benchmark
from pad_sim.bench.suite import load_suite
from pad_sim.config import REPO_ROOT

SMOKE = load_suite("smoke")


def cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pad_sim.bench", *args], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_same_records_inline_and_process(tmp_path):
    kw = dict(agents=["constant-velocity"], modes=["open", "closed-nonreactive",
                                                   "closed-reactive"],
              suite=SMOKE, progress=False, log=lambda s: None)
    a = run_benchmark(out=tmp_path / "inline", backend="inline", **kw)
    b = run_benchmark(out=tmp_path / "process", backend="process", workers=2, **kw)
    assert len(a) == 6 and all(r["status"] != "failed" for r in a), a
    assert [without_timing(r) for r in sorted_records(a)] == \
        [without_timing(r) for r in sorted_records(b)]

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in report.TIMING_COLUMNS} for r in rows]

    assert strip(report.summarise(a)) == strip(report.summarise(b))
