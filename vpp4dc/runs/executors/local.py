"""The ``local`` executor: every item in this process, in order (the reference the others match)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from vpp4dc.runs.executors.base import Executor, FrameTask

__all__ = ["LocalExecutor"]


class LocalExecutor(Executor):
    """Run items one after the other in the calling process (libraries keep their thread defaults)."""

    name = "local"

    def __init__(self) -> None:
        self.workers = 1

    def map(self, task: FrameTask, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if not items:
            return
        fn = task.setup()
        for i, item in enumerate(items):
            yield i, fn(item)
