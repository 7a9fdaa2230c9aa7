"""Executors for dataset-scale runs: ``local``, ``processes`` and ``ray`` (see ``docs/scale.md``).

[`make_executor`][vpp4dc.runs.executors.make_executor] builds one by name; [`vpp4dc.evaluation.runner`][vpp4dc.evaluation.runner] and [`vpp4dc.runs.folder`][vpp4dc.runs.folder]
run their per-frame tasks through it. Importing this package imports neither Ray nor torch.
"""

from __future__ import annotations

from typing import Any

from vpp4dc.errors import InputError
from vpp4dc.runs.executors.base import EXECUTORS, Executor, FrameTask, WorkerFailure, limit_threads
from vpp4dc.runs.executors.local import LocalExecutor
from vpp4dc.runs.executors.processes import ProcessExecutor

__all__ = [
    "EXECUTORS",
    "Executor",
    "FrameTask",
    "LocalExecutor",
    "ProcessExecutor",
    "WorkerFailure",
    "limit_threads",
    "make_executor",
]


def make_executor(
    name: str | Executor = "local",
    *,
    workers: int | None = None,
    address: str | None = None,
    num_gpus: float = 0,
    batch_size: int = 2,
    **options: Any,
) -> Executor:
    """An executor by name.

    Args:
        name: ``"local"``, ``"processes"`` or ``"ray"`` (an [`Executor`][vpp4dc.runs.executors.base.Executor] is returned as is).
        workers: parallel workers (``processes``: default all CPUs; ``ray``: default what the
            cluster holds). Must be 1 or None for ``local``.
        address: Ray only: None (local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        num_gpus: Ray only: GPUs per actor.
        batch_size: Ray only: frames per actor call.
        **options: more keyword arguments of the executor class.

    Raises:
        InputError: unknown name, or an option that does not apply to it.
    """
    if isinstance(name, Executor):
        return name
    if name == "local":
        if workers not in (None, 1) or address is not None:
            raise InputError("--executor local runs in this process: --workers and --address need "
                             "--executor processes or ray")
        return LocalExecutor()
    if name == "processes":
        if address is not None:
            raise InputError("--address applies to --executor ray only")
        return ProcessExecutor(workers, **options)
    if name == "ray":
        from vpp4dc.runs.executors.ray_executor import RayExecutor

        return RayExecutor(workers, address=address, num_gpus=num_gpus, batch_size=batch_size, **options)
    raise InputError(f"executor: expected one of {EXECUTORS}, got {name!r}")
