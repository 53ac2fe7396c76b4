"""Ray core backend (optional extra): same results as inline, timeouts recorded."""

from __future__ import annotations

import pytest

from pad_sim.bench.backends import run_tasks

ray = pytest.importorskip("ray")


def test_ray_backend_matches_inline():
    tasks = [{"i": i} for i in range(5)]
    got: dict[int, tuple] = {}
    try:
        # builtins pickle by reference and exist on every Ray worker
        run_tasks(dict, tasks, backend="ray", workers=2,
                  on_result=lambda i, r, e: got.__setitem__(i, (r, e)))
    finally:
        ray.shutdown()
    assert got == {i: ({"i": i}, None) for i in range(5)}
