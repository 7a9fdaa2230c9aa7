"""The executor abstraction: run one picklable task over many frames, in-process or in parallel.

A *task* ([`FrameTask`][vpp4dc.runs.executors.base.FrameTask]) describes the work of a run (the methods, the output folder,
the options) and is small and picklable. Each worker calls [`FrameTask.setup`][vpp4dc.runs.executors.base.FrameTask.setup] **once**
(this builds the matchers, loads weights) and then applies the returned function to one
item at a time. Items are small and picklable too (a frame name and its dataset reader, not
pixels): the worker reads the frame, computes, writes its outputs itself and returns only a
small result (paths and metrics) to the driver.

An [`Executor`][vpp4dc.runs.executors.base.Executor] yields ``(index, result)`` pairs as results arrive, in any order; the
caller orders them by index, so the outputs never depend on the executor, the number of
workers or the order of completion. An item whose worker failed outside the task's own
error handling (a crashed process, a lost Ray actor) is yielded as a [`WorkerFailure`][vpp4dc.runs.executors.base.WorkerFailure].
"""

from __future__ import annotations

import os
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from typing import Any, ClassVar, Protocol, runtime_checkable

import attrs

__all__ = ["EXECUTORS", "Executor", "FrameTask", "WorkerFailure", "limit_threads"]

#: Names accepted by :func:`vpp4dc.runs.executors.make_executor` and ``--executor``.
EXECUTORS: tuple[str, ...] = ("local", "processes", "ray")


@runtime_checkable
class FrameTask(Protocol):
    """The work of a run; must be picklable (it is sent to every worker once)."""

    def setup(self) -> Callable[[Any], Any]:
        """Build the per-worker state (matchers, patterns) and return ``item -> result``."""
        ...  # pragma: no cover - protocol


@attrs.frozen
class WorkerFailure:
    """An item whose worker died or raised outside the task's own error handling.

    Attributes:
        error: ``"ExceptionType: message"``.
    """

    error: str


class Executor(ABC):
    """Runs a [`FrameTask`][vpp4dc.runs.executors.base.FrameTask] over items and streams the results back.

    Attributes:
        name: the executor's name (one of `EXECUTORS`).
        workers: number of parallel workers (1 for ``local``).
    """

    name: ClassVar[str] = ""
    workers: int = 1

    @abstractmethod
    def map(self, task: FrameTask, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Apply the task to every item; yield ``(index in items, result)`` as results arrive.

        Errors the task raises for an item propagate (the task records per-frame errors
        itself and raises only what must stop the run, e.g. a full disk); a worker that dies
        yields [`WorkerFailure`][vpp4dc.runs.executors.base.WorkerFailure] for the items it held. Closing the iterator early
        (an exception in the caller, Ctrl-C) stops the workers.
        """

    def describe(self) -> str:
        """A short description for logs and progress lines, e.g. ``processes x2``."""
        return f"{self.name} x{self.workers}" if self.workers != 1 else self.name


def limit_threads(threads: int = 1) -> None:
    """Limit OpenCV, BLAS/OpenMP and (when imported) torch to ``threads`` threads in this process.

    Called in every worker of the ``processes`` and ``ray`` executors so N workers on N
    cores do not oversubscribe them. The ``local`` executor keeps the libraries' defaults.
    """
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    import cv2

    cv2.setNumThreads(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(threads)
        except RuntimeError:  # pragma: no cover - torch refuses once its pool has started
            pass


def describe_error(exc: BaseException) -> str:
    """``"ExceptionType: message"`` for failure records."""
    return f"{type(exc).__name__}: {exc}"
