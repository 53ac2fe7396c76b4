"""The parallel task runner (pad_sim.parallel) and the benchmark's use of it
(pad_sim.bench.backends): every task reported once, same results everywhere, timeouts
and crashes recorded."""

from __future__ import annotations

import os
import time

import pytest

from pad_sim.bench import backends
from pad_sim.parallel import run_tasks


def square_task(x: int) -> dict:
    return {"x": x, "y": x * x}


def misbehaving_task(x: str) -> dict:
    if x == "hang":
        time.sleep(60)
    if x == "crash":
        os._exit(3)
    if x == "raise":
        raise RuntimeError("boom")
    return {"x": x}


def collect(fn, tasks, **kw):
    out: dict[int, tuple] = {}

    def on_result(i, result, error):
        assert i not in out, "reported twice"
        out[i] = (result, error)

    run_tasks(fn, tasks, on_result=on_result, **kw)
    assert sorted(out) == list(range(len(tasks)))
    return out


@pytest.mark.parametrize("backend,workers", [("inline", 1), ("process", 2)])
def test_results_are_the_same_on_every_backend(backend, workers):
    out = collect(square_task, list(range(7)), backend=backend, workers=workers)
    assert out == {i: ({"x": i, "y": i * i}, None) for i in range(7)}


@pytest.mark.parametrize("backend", ["inline", "process"])
def test_failures_are_recorded_never_dropped(backend):
    tasks = ["ok1", "raise", "hang", "ok2"] + (["crash", "ok3"] if backend == "process" else [])
    t0 = time.monotonic()
    out = collect(misbehaving_task, tasks, backend=backend, workers=2, timeout_s=2.0)
    assert time.monotonic() - t0 < 40  # the hung task was cut, not waited for
    assert out[0] == ({"x": "ok1"}, None) and out[3] == ({"x": "ok2"}, None)
    assert out[1][0] is None and "RuntimeError: boom" in out[1][1]
    assert out[2][0] is None and out[2][1].startswith("timeout")
    if backend == "process":
        assert out[4][0] is None and out[4][1].startswith("crash")
        assert out[5] == ({"x": "ok3"}, None)  # the replaced worker keeps going


def test_bad_backend_arguments():
    with pytest.raises(ValueError, match="valid backends"):
        run_tasks(square_task, [1], backend="threads", on_result=lambda *a: None)
    with pytest.raises(ValueError, match="workers"):
        run_tasks(square_task, [1], backend="process", workers=0, on_result=lambda *a: None)


@pytest.mark.parametrize("module,noun", [(backends, "episode"), (None, "task")])
def test_timeout_messages_name_what_timed_out(module, noun):
    """The benchmark's failure records say an episode timed out; the core runner says a task."""
    run = module.run_tasks if module is not None else run_tasks
    out = {}
    run(misbehaving_task, ["hang"], backend="inline", timeout_s=0.5,
        on_result=lambda i, result, error: out.setdefault(i, (result, error)))
    assert out == {0: (None, f"timeout: {noun} ran past 0.5 s")}


def test_a_ctrl_c_while_a_worker_starts_is_not_lost(monkeypatch):
    """A SIGINT that reaches the parent while a process worker starts raises KeyboardInterrupt
    once the start is done (it used to be ignored there), the worker is gone, and a worker that
    starts normally ignores SIGINT and runs tasks with SIGINT unblocked."""
    import multiprocessing as mp
    import signal

    from pad_sim import parallel

    ctx = mp.get_context("spawn")
    start = ctx.Process.start

    def start_and_interrupt(self):
        os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C in the middle of the start
        start(self)

    monkeypatch.setattr(ctx.Process, "start", start_and_interrupt)
    before = set(mp.active_children())
    # Python's own handler, also where pytest runs as a shell's background job (SIGINT ignored)
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            parallel._Worker(ctx)
    finally:
        signal.signal(signal.SIGINT, handler)
    assert set(mp.active_children()) == before  # killed and reaped
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    monkeypatch.setattr(ctx.Process, "start", start)
    out = collect(child_signal_state, [0], backend="process", workers=1)
    assert out == {0: ({"ignored": True, "blocked": False}, None)}


def child_signal_state(_task) -> dict:
    import signal

    return {"ignored": signal.getsignal(signal.SIGINT) is signal.SIG_IGN,
            "blocked": signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])}
