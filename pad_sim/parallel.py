"""Run a list of independent tasks in parallel, each with a wall-clock timeout.

``run_tasks(fn, tasks, backend=..., workers=..., timeout_s=..., on_result=...)`` calls
``fn(task) -> dict`` for every task and reports each outcome as it arrives through
``on_result(index, result, error)``: ``result`` is fn's dict (``error`` None), or ``result`` is
None and ``error`` a message (exception, timeout, crashed worker). No task is ever dropped.

- ``inline``: in this process, one after another; the timeout is a SIGALRM interval timer
  (main thread only; it interrupts Python code, not a blocking C call).
- ``process``: N spawned worker processes (multiprocessing spawn context, one pipe each). A
  task that runs past the timeout gets its worker killed (SIGKILL) and replaced; a worker that
  dies (segfault, os._exit) is reported and replaced. concurrent.futures' ProcessPoolExecutor
  is not used because it cannot kill one hung worker without breaking the whole pool.
- ``ray``: Ray core remote functions (``import ray`` only here); ``address`` as for
  ``ray.init`` (None = a local cluster with ``workers`` CPUs); hung tasks are cancelled with
  ``force=True``.

Ctrl-C (SIGINT) stops a run: ``run_tasks`` raises ``KeyboardInterrupt`` in the caller, after
every outcome reported so far went through ``on_result``. The process backend's workers ignore
SIGINT (a terminal's Ctrl-C reaches the whole process group), so none prints a traceback; the
caller kills the busy ones at once and stops the idle ones. The ray backend cancels its tasks in
flight.

Outcomes arrive in completion order, which differs between backends; when ``fn`` is
deterministic given its task, the set of results is the same on every backend. This module is
part of the core: it imports nothing from :mod:`pad_sim.envs`, :mod:`pad_sim.agents` or
:mod:`pad_sim.bench`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait as mp_wait
from typing import Any

from pad_sim.config import REPO_ROOT

BACKENDS = ("inline", "process", "ray")
STARTUP_GRACE_S = 300.0
"""Process backend: extra time a fresh worker gets to start (imports) before its first task's
clock starts; the task's own timeout starts when the worker reports it has begun."""

OnResult = Callable[[int, dict[str, Any] | None, str | None], None]


def describe_exception(e: BaseException) -> str:
    """One-line error with the innermost frame, for failure records."""
    tb = traceback.extract_tb(e.__traceback__)
    where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
    return f"{type(e).__name__}: {e}{where}"


def run_tasks(
    fn: Callable[[Any], dict[str, Any]], tasks: Sequence[Any], *, backend: str = "inline",
    workers: int = 1, timeout_s: float | None = None, on_result: OnResult,
    ray_address: str | None = None, task_name: str = "task",
) -> None:
    """Run ``fn`` over ``tasks`` on ``backend``; see the module docstring. ``task_name`` names
    a task in the timeout messages (``"timeout: <task_name> ran past <timeout_s> s ..."``)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends: {list(BACKENDS)}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if timeout_s is not None and timeout_s <= 0:
        raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
    if not tasks:
        return
    if backend == "inline":
        _run_inline(fn, tasks, timeout_s, on_result, task_name)
    elif backend == "process":
        _run_process(fn, tasks, workers, timeout_s, on_result, task_name)
    else:
        _run_ray(fn, tasks, workers, timeout_s, on_result, ray_address, task_name)


# --- inline ---------------------------------------------------------------------------------
class _Timeout(BaseException):
    """Raised by the SIGALRM handler (a BaseException so task code cannot swallow it)."""


def _run_inline(fn, tasks, timeout_s, on_result, task_name) -> None:
    use_alarm = timeout_s is not None and threading.current_thread() is threading.main_thread()

    def handler(signum, frame):
        raise _Timeout()

    for i, task in enumerate(tasks):
        old = signal.signal(signal.SIGALRM, handler) if use_alarm else None
        try:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, timeout_s)
            result = fn(task)
        except _Timeout:
            result, error = None, f"timeout: {task_name} ran past {timeout_s:g} s"
        except Exception as e:  # noqa: BLE001 - any task failure becomes a failure record
            result, error = None, describe_exception(e)
        else:
            error = None
        finally:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, old)
        on_result(i, result, error)


# --- process --------------------------------------------------------------------------------
def _worker_main(conn) -> None:
    """Worker loop: receive (fn, task), send ("ok", result) or ("error", message). SIGINT is
    ignored here (and blocked until then, inherited from :class:`_Worker`'s start): Ctrl-C is
    the parent's to handle, which then kills or stops this worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by _Worker's start
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, task = msg  # unpickling imports fn's module: not counted in the task's time
        conn.send(("start", None))
        try:
            out = ("ok", fn(task))
        except Exception as e:  # noqa: BLE001
            out = ("error", describe_exception(e))
        conn.send(out)


class _Worker:
    def __init__(self, ctx) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child,), daemon=True)
        # SIGINT is blocked while the worker starts: the spawned interpreter inherits the
        # blocked signal, so a Ctrl-C during its start-up (imports) cannot print a traceback
        # there (_worker_main then ignores it), and one reaching this process meanwhile stays
        # pending and raises KeyboardInterrupt here once unblocked. Ignoring it instead (SIG_IGN)
        # lost a Ctrl-C that arrived while a worker started.
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self.proc.start()
        except BaseException:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            raise
        try:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending Ctrl-C raises here
        except KeyboardInterrupt:
            self.proc.kill()
            self.proc.join(5)
            child.close()
            self.conn.close()
            raise
        child.close()
        self.index: int | None = None
        self.deadline = float("inf")

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)
        self.conn.close()


def _run_process(fn, tasks, workers, timeout_s, on_result, task_name) -> None:
    ctx = mp.get_context("spawn")
    # one BLAS/torch thread per worker: N workers share the cores; also keeps numerics the same
    env_before = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    for k in env_before:
        os.environ[k] = "1"
    try:
        pool = [_Worker(ctx) for _ in range(min(workers, len(tasks)))]
    finally:
        for k, v in env_before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    pending = deque(range(len(tasks)))
    try:
        while pending or any(w.index is not None for w in pool):
            for w in pool:
                if w.index is None and pending:
                    w.index = pending.popleft()
                    # the clock starts when the worker says "start" (after its imports);
                    # until then a grace period covers a fresh worker's start-up
                    w.deadline = (time.monotonic() + timeout_s + STARTUP_GRACE_S
                                  if timeout_s else float("inf"))
                    w.conn.send((fn, tasks[w.index]))
            busy = [w for w in pool if w.index is not None]
            wait_s = max(0.0, min(w.deadline for w in busy) - time.monotonic())
            ready = mp_wait([w.conn for w in busy] + [w.proc.sentinel for w in busy],
                            timeout=None if wait_s == float("inf") else wait_s)
            now = time.monotonic()
            for slot, w in enumerate(pool):
                if w.index is None:
                    continue
                error = result = None
                done = False
                if w.conn in ready or w.proc.sentinel in ready:
                    try:
                        while not done and w.conn.poll():
                            kind, payload = w.conn.recv()
                            if kind == "start":
                                w.deadline = (time.monotonic() + timeout_s if timeout_s
                                              else float("inf"))
                                continue
                            result, error = (payload, None) if kind == "ok" else (None, payload)
                            done = True
                    except (EOFError, OSError):
                        pass
                    if not done and not w.proc.is_alive():
                        error = f"crash: worker process died (exit code {w.proc.exitcode})"
                        done = True
                        w.kill()
                        pool[slot] = _Worker(ctx)
                if not done and now >= w.deadline:
                    error = f"timeout: {task_name} ran past {timeout_s:g} s (worker killed)"
                    done = True
                    w.kill()
                    pool[slot] = _Worker(ctx)
                if done:
                    index = w.index
                    w.index = None
                    on_result(index, result, error)
    finally:
        # busy workers are killed at once (an interrupt or an error in on_result leaves their
        # tasks unreported; nothing waits for them), idle ones are asked to stop
        for w in pool:
            if w.index is not None:
                w.kill()
                continue
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        for w in pool:
            w.proc.join(5)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()


# --- ray ------------------------------------------------------------------------------------
def _ray_call(fn, task):
    return fn(task)


def _run_ray(fn, tasks, workers, timeout_s, on_result, address, task_name) -> None:
    try:
        import ray  # lazy: ray is optional and heavy; only this backend needs it
    except ImportError:
        raise ValueError("backend 'ray' needs Ray: pip install 'pad-sim[ray]'") from None
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "ignore_reinit_error": True}
        if address is None:
            kwargs["num_cpus"] = workers
            pythonpath = os.pathsep.join(
                p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p
            )
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": pythonpath,
                                                  "OMP_NUM_THREADS": "1"}}
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
    fn_ref = ray.put(fn)
    pending = deque(range(len(tasks)))
    inflight: dict[Any, tuple[int, float]] = {}
    try:
        _ray_loop(ray, remote, fn_ref, tasks, workers, timeout_s, on_result, task_name, pending,
                  inflight)
    except BaseException:  # Ctrl-C or an error in on_result: nothing keeps running
        for ref in inflight:
            ray.cancel(ref, force=True)
        raise


def _ray_loop(ray, remote, fn_ref, tasks, workers, timeout_s, on_result, task_name, pending,
              inflight) -> None:
    while pending or inflight:
        while pending and len(inflight) < workers:
            i = pending.popleft()
            ref = remote.remote(fn_ref, tasks[i])
            inflight[ref] = (i, time.monotonic() + timeout_s if timeout_s else float("inf"))
        first_deadline = min(d for _, d in inflight.values())
        wait_s = max(0.01, first_deadline - time.monotonic())
        ready, _ = ray.wait(list(inflight), num_returns=1,
                            timeout=None if wait_s == float("inf") else wait_s)
        for ref in ready:
            i, _ = inflight.pop(ref)
            try:
                result, error = ray.get(ref), None
            except Exception as e:  # noqa: BLE001 - RayTaskError, WorkerCrashedError, ...
                cause = getattr(e, "cause", None)
                result, error = None, (describe_exception(cause) if cause else
                                       f"{type(e).__name__}: {str(e).splitlines()[0]}")
            on_result(i, result, error)
        now = time.monotonic()
        for ref, (i, deadline) in list(inflight.items()):
            if now >= deadline:
                ray.cancel(ref, force=True)
                inflight.pop(ref)
                on_result(i, None,
                          f"timeout: {task_name} ran past {timeout_s:g} s (task cancelled)")
