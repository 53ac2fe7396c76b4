"""Speed of NMP planning inference: sample N trajectories and score them against a cost volume.

Times ``TrajectorySampler.sample`` + ``cost_volume.select`` (bilinear sum over T waypoints and
argmin) at the default raster size (``GridSpec()``: 160 x 96, T = 6), N = 2,000 by default, over
varied ego states. Target: median under 5 ms in total on one core.

    python benchmarks/sampler_speed.py            # 500 timed plans
    python benchmarks/sampler_speed.py --quick    # 50

The last line printed is ``sample_and_score_ms_median: <x>``. It prints only and writes no file.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pad_sim.conventions import PLAN_STEPS
from pad_sim.cost_volume import select
from pad_sim.grid import GridSpec
from pad_sim.sampler import SamplerConfig, TrajectorySampler


def main(argv: list[str] | None = None) -> float:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-samples", type=int, default=2000, help="N trajectories per plan")
    ap.add_argument("--repeats", type=int, default=500, help="timed plans")
    ap.add_argument("--quick", action="store_true", help="50 repeats")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                    help="cost volume dtype")
    args = ap.parse_args(argv)
    repeats = 50 if args.quick else args.repeats

    grid = GridSpec()
    rng = np.random.default_rng(0)
    volume = rng.random((PLAN_STEPS, *grid.shape)).astype(args.dtype)
    sampler = TrajectorySampler(SamplerConfig(num_samples=args.num_samples), seed=0)
    speeds = rng.uniform(0.0, 35.0, repeats)
    curvatures = rng.uniform(-0.02, 0.02, repeats)

    for i in range(min(10, repeats)):  # warm-up
        select(volume, sampler.sample(speeds[i], curvatures[i]), grid)
    t_sample, t_score, t_total = [], [], []
    for v, k in zip(speeds, curvatures, strict=True):
        t0 = time.perf_counter()
        trajs = sampler.sample(v, k)
        t1 = time.perf_counter()
        select(volume, trajs, grid)
        t2 = time.perf_counter()
        t_sample.append(t1 - t0)
        t_score.append(t2 - t1)
        t_total.append(t2 - t0)
    ms = {name: 1e3 * float(np.median(x)) for name, x in
          (("sample", t_sample), ("score", t_score), ("total", t_total))}
    print(f"N={args.num_samples} T={PLAN_STEPS} grid={grid.height}x{grid.width} "
          f"dtype={args.dtype} repeats={repeats}")
    print(f"sample_ms_median: {ms['sample']:.3f}")
    print(f"score_ms_median: {ms['score']:.3f}")
    print(f"sample_and_score_ms_median: {ms['total']:.3f}")
    return ms["total"]


if __name__ == "__main__":
    main()
