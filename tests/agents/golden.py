"""Golden outputs of every shipped learned agent on one fixed frame.

The golden frame is :mod:`pad_sim.diagnostics.golden_frame`'s (planning step :data:`STEP` of the
expert log :data:`LOG`, ``tests/data/golden/frame_log.npz``). ``frame.npz`` holds that frame's
observation and ego motion; ``<agent>.npz`` each agent's plan, its cost volume on a 4-pixel
lattice (and the whole volume's sum, sum of squares, min and max) and its mask sparsity.

Regenerate after a change that is meant to alter what the agents see or do (the raster, the
sampler, the weights)::

    python -m tests.agents.golden --regenerate

and commit ``tests/data/golden/`` with the change that made it necessary.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from pad_sim.diagnostics.golden_frame import GOLDEN_DIR as DATA
from pad_sim.diagnostics.golden_frame import LOG, STEP, frame

__all__ = ["DATA", "LOG", "STEP", "check", "frame", "outputs", "regenerate", "stored_frame"]

STRIDE = 4
PLAN_ATOL_M = 1e-4
COST_RTOL = 1e-4
COST_ATOL = 1e-4


def stored_frame() -> tuple[np.ndarray, dict[str, Any]]:
    """``(obs, info)`` as stored at the last regeneration (obs, speed, curvature only)."""
    with np.load(DATA / "frame.npz") as z:
        return z["obs"], {"ego_speed_mps": float(z["speed_mps"]),
                          "ego_curvature_1pm": float(z["curvature_1pm"])}


def outputs(agent: Any, obs: np.ndarray, info: dict[str, Any]) -> dict[str, np.ndarray]:
    """What is compared: the plan, the cost volume (lattice + moments), the sparsity."""
    agent.reset(info)
    plan = agent.act(obs, info)
    cv = np.asarray(plan.cost_volume, dtype=np.float64)
    return {"plan": plan.trajectory,
            "cost_lattice": cv[:, ::STRIDE, ::STRIDE].astype(np.float32),
            "cost_moments": np.array([cv.sum(), (cv ** 2).sum(), cv.min(), cv.max()]),
            "sparsity": np.array(plan.stats["sparsity"])}


def check(name: str, agent: Any) -> None:
    """``AssertionError`` naming what differs if ``agent`` (the shipped ``name``) no longer
    produces its golden outputs on the stored golden observation."""
    obs, info = stored_frame()
    got = outputs(agent, obs, info)
    with np.load(DATA / f"{name}.npz") as z:
        want = {k: z[k] for k in z.files}
    np.testing.assert_allclose(got["plan"], want["plan"], rtol=0, atol=PLAN_ATOL_M,
                               err_msg=f"{name}: plan changed")
    np.testing.assert_allclose(got["cost_lattice"], want["cost_lattice"], rtol=COST_RTOL,
                               atol=COST_ATOL, err_msg=f"{name}: cost volume changed")
    np.testing.assert_allclose(got["cost_moments"], want["cost_moments"], rtol=COST_RTOL,
                               atol=COST_ATOL, err_msg=f"{name}: cost volume moments changed")
    np.testing.assert_allclose(got["sparsity"], want["sparsity"], rtol=0, atol=1e-6,
                               err_msg=f"{name}: mask sparsity changed")


def regenerate() -> list[Path]:
    """Write ``frame.npz`` and every shipped agent's ``<name>.npz`` from the current code."""
    from pad_sim.agents import make_agent
    from pad_sim.agents.registry import SHIPPED_LEARNED

    obs, info = frame()
    written = [DATA / "frame.npz"]
    np.savez_compressed(written[0], obs=obs.astype(np.float32), step=STEP,
                        speed_mps=info["ego_speed_mps"], curvature_1pm=info["ego_curvature_1pm"])
    obs, info = stored_frame()
    for name in SHIPPED_LEARNED:
        path = DATA / f"{name}.npz"
        np.savez_compressed(path, **outputs(make_agent(name), obs, info))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.agents.golden", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--regenerate", action="store_true", help="rewrite tests/data/golden/*")
    a = p.parse_args(argv)
    if not a.regenerate:
        p.print_help()
        return 2
    for path in regenerate():
        print(f"wrote {path.relative_to(DATA.parents[2])} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
