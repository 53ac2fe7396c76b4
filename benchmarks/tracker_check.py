"""Does the tracker execute the plan? Re-planned circles, before and after, side by side.

    python benchmarks/tracker_check.py [--before COMMIT]

For each speed and lateral acceleration, the ego drives 3 s on highway-env's kinematic bicycle
(:mod:`pad_sim.bicycle`, Euler steps of 0.1 s), re-planning every 0.5 s the sampler's circle
anchor at its own speed and curvature, and the script prints the realised share of the planned
heading change (1.0 = exact) and the largest distance from the circle the first plan lies on.

``after``: this checkout's sampler and tracker. ``before``: the tracker of ``--before`` (default
9287a42, the v0.3.0 release) loaded from git, fed what planners sent it then: the circle from the
origin along the body heading (no slip), as the old sampler's anchor.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from pad_sim import bicycle
from pad_sim.config import REPO_ROOT
from pad_sim.conventions import PLAN_TIMES_S
from pad_sim.envs import tracker as new_tracker
from pad_sim.sampler import SamplerConfig, TrajectorySampler

DT = 0.1
SPEEDS = (5.0, 10.0, 20.0, 30.0)
LAT_ACCELS = (0.5, 2.0, 4.0)


def _old_tracker(commit: str):
    src = subprocess.run(["git", "-C", str(REPO_ROOT), "show", f"{commit}:pad_sim/envs/tracker.py"],
                         capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "old_tracker.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("old_tracker", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["old_tracker"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _body_circle(speed: float, kappa: float) -> np.ndarray:
    """The old anchor: the circle from the origin along the body heading, (T, 3)."""
    s = speed * PLAN_TIMES_S
    phi = kappa * s
    return np.stack([np.sin(phi) / kappa, (1 - np.cos(phi)) / kappa, phi], -1)


def run(speed: float, kappa: float, trk, plans) -> tuple[float, float]:
    """(realised / planned heading change over 3 s, max distance [m] from the first circle)."""
    pose, v, delta = np.zeros(3), speed, 0.0
    beta = plans.slip(kappa, speed)
    centre = np.array([-np.sin(beta), np.cos(beta)]) / kappa
    worst = 0.0
    for k in range(30):
        if k % 5 == 0:
            now = kappa if k == 0 else float(bicycle.curvature_from_steering(delta))
            tp = trk.make_plan(plans.anchor(v, now), pose)
            t0 = k
        a, delta = trk.control(tp, pose, v, DT * (k - t0), DT, bicycle.VEHICLE_LENGTH_M)
        pose, v = bicycle.step(pose, v, a, delta, DT)
        worst = max(worst, abs(np.hypot(*(pose[:2] - centre)) - 1.0 / abs(kappa)))
    return pose[2] / (kappa * speed * 3.0), worst


class _After:
    sampler = TrajectorySampler(SamplerConfig(num_samples=4), 0)

    def anchor(self, v, k):
        return self.sampler.sample(v, k)[2]

    def slip(self, k, v):
        return float(bicycle.travel_slip(k, v, DT))


class _Before:
    def anchor(self, v, k):
        return _body_circle(v, k)

    def slip(self, k, v):
        return 0.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", default="9287a42")
    args = ap.parse_args(argv)
    old = _old_tracker(args.before)
    print("| speed [m/s] | lateral accel [m/s^2] | curvature [1/m] | heading realised before | "
          "after | max off the circle before [m] | after [m] |")
    print("|---|---|---|---|---|---|---|")
    for v in SPEEDS:
        for lat in LAT_ACCELS:
            k = lat / v**2
            rb, wb = run(v, k, old, _Before())
            ra, wa = run(v, k, new_tracker, _After())
            print(f"| {v:.0f} | {lat:.1f} | {k:.4f} | {rb:.3f} | {ra:.4f} | {wb:.2f} | {wa:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
