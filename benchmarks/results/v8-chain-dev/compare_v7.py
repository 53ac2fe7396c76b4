"""weights-v8.md E2-E6 for one agent: v8 dev records against the kept v7 ones, paired by
(mode, family, seed).

    python benchmarks/results/v8-chain-dev/compare_v7.py AGENT V8_RECORDS V7_RECORDS [...]

Prints, per closed mode, the at-fault and off-road counts of both with the discordant pairs and
the exact McNemar p (:mod:`pad_sim.stats`), the reactive progress ratio's median per family,
and the v8 open-loop L2 at 3 s (frame-weighted, as the report's open-loop table).
"""

import gzip
import json
import statistics
import sys
from collections import defaultdict

from pad_sim.stats import discordant, mcnemar_exact


def read(path: str) -> list[dict]:
    op = gzip.open if path.endswith(".gz") else open
    with op(path, "rt") as f:
        return [r for r in map(json.loads, filter(str.strip, f)) if r["status"] == "ok"]


def main(agent: str, v8_path: str, *v7_paths: str) -> None:
    def key(r: dict) -> tuple:
        return r["mode"], r["family"], r["seed"]

    v8 = {key(r): r for r in read(v8_path) if r["agent"] == agent}
    v7 = {key(r): r for path in v7_paths for r in read(path) if r["agent"] == agent}
    for mode in ("closed-reactive", "closed-nonreactive"):
        ks = sorted(k for k in v8 if k[0] == mode and k in v7)
        for m in ("collision_at_fault", "off_road"):
            x = [v8[k]["metrics"].get(m, 0) > 0 for k in ks]
            y = [v7[k]["metrics"].get(m, 0) > 0 for k in ks]
            only8, only7 = discordant(x, y)
            print(f"{agent} {mode} {m}: v8 {sum(x)}/{len(ks)}, v7 {sum(y)}/{len(ks)}; v8 only "
                  f"{only8}, v7 only {only7}; exact McNemar p = {mcnemar_exact(only8, only7):.3f}")
        if mode == "closed-reactive" and ks:
            fam = defaultdict(lambda: ([], []))
            for k in ks:
                fam[k[1]][0].append(v8[k]["metrics"]["progress_ratio"])
                fam[k[1]][1].append(v7[k]["metrics"]["progress_ratio"])
            print("  reactive progress ratio, median per family (v8 | v7): " + ", ".join(
                f"{f} {statistics.median(a):.2f} | {statistics.median(b):.2f}"
                for f, (a, b) in sorted(fam.items())))
    ol = [r for k, r in v8.items() if k[0] == "open"]
    if ol:
        n = sum(r["metrics"]["frames"] for r in ol)
        l2 = sum(r["metrics"]["l2_3s"] * r["metrics"]["frames"] for r in ol) / n
        print(f"{agent} open: {len(ol)} logs, {n:.0f} frames, L2 at 3 s {l2:.3f} m")


if __name__ == "__main__":
    main(*sys.argv[1:])
