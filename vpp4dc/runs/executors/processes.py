"""The ``processes`` executor: a pool of worker processes on this machine.

Workers are started with the ``spawn`` method (safe with the threads OpenCV, torch and
ONNX Runtime start; the same on Linux, macOS and Windows). Each one receives the task
once through the pool's initializer, limits its libraries to one thread each
([`limit_threads`][vpp4dc.runs.executors.base.limit_threads], so N workers on N cores do not
oversubscribe), builds its matchers once and watches its parent: a worker exits within
`PARENT_POLL_S` seconds of the driver's death ([`watch_parent`][vpp4dc.runs.executors.processes.watch_parent]), so killing only
the driver leaves no process behind. Items are streamed: at most
``2 * workers`` are in flight, so a 90 000-frame run does not queue 90 000 futures.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from vpp4dc.errors import InputError
from vpp4dc.runs.executors.base import (
    Executor,
    FrameTask,
    WorkerFailure,
    describe_error,
    limit_threads,
)
from vpp4dc.validation import process_cpus

__all__ = ["ProcessExecutor"]

_WORKER_FN: Callable[[Any], Any] | None = None


#: Seconds between two checks of a worker that its parent (the driver) is still alive.
PARENT_POLL_S = 0.5


def watch_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Start a daemon thread that ends this process (``os._exit(1)``) once ``parent_pid`` is
    no longer its parent: the driver was killed (SIGKILL, SIGTERM, the OOM killer, a
    scheduler's timeout) and this process was re-parented. Without it, spawn workers outlive a
    killed driver and hold its stdout open (a wrapper waiting for EOF hangs); once they are
    gone the resource tracker sees its pipe close and exits too. Polls ``os.getppid()`` every
    ``poll_s`` seconds, so it also works while the worker is deep in a long frame."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    thread = threading.Thread(target=watch, name="vpp4dc-parent-watch", daemon=True)
    thread.start()
    return thread


def _init_worker(task: FrameTask, threads: int | None, parent_pid: int | None = None) -> None:
    """Pool initializer: watch the parent, limit threads, build the task's state once per process."""
    global _WORKER_FN
    watch_parent(parent_pid if parent_pid is not None else os.getppid())
    if threads is not None:
        limit_threads(threads)
    _WORKER_FN = task.setup()
    if threads is not None:
        limit_threads(threads)  # again: setup may have imported torch


def _run_item(item: Any) -> Any:
    assert _WORKER_FN is not None, "worker used before its initializer ran"
    return _WORKER_FN(item)


class ProcessExecutor(Executor):
    """A pool of ``workers`` processes, each building the task once.

    Args:
        workers: number of processes (default: the CPUs this process may use).
        threads_per_worker: threads each worker's OpenCV / BLAS / torch may use (default 1);
            None keeps the libraries' defaults.
        start_method: ``"spawn"`` (default) or ``"forkserver"``.
    """

    name = "processes"

    def __init__(self, workers: int | None = None, *, threads_per_worker: int | None = 1,
                 start_method: str = "spawn") -> None:
        if workers is None:
            workers = process_cpus()
        if not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers: must be an integer >= 1, got {workers!r}")
        if start_method not in ("spawn", "forkserver"):
            raise InputError(f"start_method: expected 'spawn' or 'forkserver', got {start_method!r}")
        self.workers = workers
        self.threads_per_worker = threads_per_worker
        self.start_method = start_method

    def _pool(self, task: FrameTask) -> ProcessPoolExecutor:
        # spawn workers are children of this process; forkserver ones of the fork server, which
        # exits itself when this process dies: either way the worker watches its own parent
        parent = os.getpid() if self.start_method == "spawn" else None  # None: the worker's parent at start
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(self.start_method),
            initializer=_init_worker,
            initargs=(task, self.threads_per_worker, parent),
        )

    def map(self, task: FrameTask, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if not items:
            return
        todo = iter(range(len(items)))
        pool = self._pool(task)
        running: dict[Future[Any], int] = {}
        try:
            while True:
                while len(running) < 2 * self.workers:
                    i = next(todo, None)
                    if i is None:
                        break
                    running[pool.submit(_run_item, items[i])] = i
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for fut in sorted(done, key=running.__getitem__):
                    i = running.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool as exc:  # a worker died (crash, OOM kill)
                        broken = True
                        yield i, WorkerFailure(describe_error(exc))
                        continue
                    yield i, result
                if broken:  # every item in flight is lost with the pool: fail them, start a new pool
                    for i in sorted(running.values()):
                        yield i, WorkerFailure("BrokenProcessPool: a worker process died while this frame was in flight")
                    running.clear()
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._pool(task)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
