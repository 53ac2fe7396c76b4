"""The benchmark's execution backends: its expert-log and episode tasks run through
:func:`pad_sim.parallel.run_tasks` (``inline`` / ``process`` / ``ray``, each task with a
wall-clock timeout).

A task that fails becomes a failure record whose ``error`` is the message this module's
:func:`run_tasks` reports (an exception, ``"timeout: episode ran past T s ..."``, a crashed
worker). The runner's task functions are deterministic given their task, so the set of records
is the same on every backend; they arrive in completion order, which differs between backends.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from pad_sim import parallel


def run_tasks(
    fn: Callable[[Any], dict[str, Any]], tasks: Sequence[Any], *, backend: str = "inline",
    workers: int = 1, timeout_s: float | None = None, on_result: parallel.OnResult,
    ray_address: str | None = None,
) -> None:
    """Run the benchmark tasks ``fn`` over ``tasks``: :func:`pad_sim.parallel.run_tasks`, whose
    timeout messages then name an episode (the records' ``error``)."""
    parallel.run_tasks(fn, tasks, backend=backend, workers=workers, timeout_s=timeout_s,
                       on_result=on_result, ray_address=ray_address, task_name="episode")
