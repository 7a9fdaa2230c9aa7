"""The ``ray`` executor: Ray actors, each building the task once, frames streamed in batches.

Needs the optional extra ``vpp4dc[ray]``; `ray` is imported only when this executor
runs. With ``address=None`` a local Ray instance is started for the run (``num_cpus`` =
``workers``) and shut down at its end; ``address="auto"`` or ``"ray://HOST:10001"``
connects to an existing cluster, which is left running. When Ray is already initialised
in this process (a notebook, a test fixture) that instance is used as it is. A local instance
started here is watched by [`RayWatchdog`][vpp4dc.runs.executors.ray_watchdog.RayWatchdog]: when the
driver dies (SIGKILL, SIGTERM, the OOM killer) its Ray processes, agents included, are ended
within seconds instead of being left running.

Each actor reserves ``num_cpus`` CPUs and ``num_gpus`` GPUs (give ``num_gpus=1`` for a
learned matcher on CUDA so Ray places one actor per GPU), limits its libraries to that
many threads, and calls [`setup`][vpp4dc.runs.executors.base.FrameTask.setup] once. The driver
keeps two batches in flight per actor and yields results as they come back; workers write
the frames' outputs themselves, so only paths and metrics travel to the driver. Every
node must have vpp4dc (and the matcher's plugin) installed and see the dataset and output
folders at the same paths (a shared file system), see ``docs/scale.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

from vpp4dc.errors import InputError, PluginError
from vpp4dc.runs.executors.base import (
    Executor,
    FrameTask,
    WorkerFailure,
    describe_error,
    limit_threads,
)
from vpp4dc.runs.executors.ray_watchdog import RayWatchdog

__all__ = ["RayExecutor", "import_ray"]


def import_ray() -> Any:
    """``import ray``, or a [`PluginError`][vpp4dc.errors.PluginError] saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise PluginError(
            f"--executor ray needs Ray: pip install 'vpp4dc[ray]' ({type(exc).__name__}: {exc})"
        ) from None
    return ray


class _FrameActor:
    """Body of the Ray actor: one per worker, the task built once."""

    def __init__(self, task: FrameTask, threads: int) -> None:
        limit_threads(threads)
        self.fn = task.setup()
        limit_threads(threads)

    def run(self, batch: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
        return [(i, self.fn(item)) for i, item in batch]


class RayExecutor(Executor):
    """Ray actors streaming batches of frames.

    Args:
        workers: number of actors (default: as many as the cluster's CPUs / GPUs allow).
        address: None (start a local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        batch_size: frames per actor call (>= 1).
        num_cpus: CPUs reserved by each actor (also its thread limit).
        num_gpus: GPUs reserved by each actor (0 for CPU matchers).
        init_options: more keyword arguments of ``ray.init`` (e.g. ``runtime_env``).
    """

    name = "ray"

    def __init__(self, workers: int | None = None, *, address: str | None = None, batch_size: int = 2,
                 num_cpus: float = 1, num_gpus: float = 0, init_options: dict[str, Any] | None = None) -> None:
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise InputError(f"workers: must be an integer >= 1, got {workers!r}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise InputError(f"batch_size: must be an integer >= 1, got {batch_size!r}")
        if not num_cpus > 0 or num_gpus < 0:
            raise InputError(f"num_cpus must be > 0 and num_gpus >= 0, got {num_cpus!r}, {num_gpus!r}")
        if address is not None and not (address == "auto" or address.startswith("ray://") or ":" in address):
            raise InputError(f"--address: expected 'auto', 'ray://HOST:PORT' or HOST:PORT, got {address!r}")
        self.requested = workers
        self.workers = workers or 1
        self.address = address
        self.batch_size = batch_size
        self.num_cpus = num_cpus
        self.num_gpus = num_gpus
        self.init_options = dict(init_options or {})
        self._watchdog: RayWatchdog | None = None

    def _connect(self, ray: Any) -> bool:
        """Initialise Ray when needed; True when this run started it (and must shut it down)."""
        if ray.is_initialized():
            return False
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                   "logging_level": "ERROR", "configure_logging": True}
        options.update(self.init_options)
        if self.address is None:  # a local instance sized for the run (all CPUs when workers is None)
            if self.requested:
                options.setdefault("num_cpus", math.ceil(self.requested * self.num_cpus))
            self._watchdog = RayWatchdog()  # ends the instance's processes if this driver dies
            try:
                ray.init(**options)
            except BaseException:
                self._stop_watchdog()
                raise
            self._watchdog.scan()
        else:
            ray.init(address=self.address, **options)
        return True

    def _stop_watchdog(self) -> None:
        if self._watchdog is not None:
            self._watchdog.close()
            self._watchdog = None

    def _actor_count(self, ray: Any) -> int:
        if self.requested:
            return self.requested
        resources = ray.cluster_resources()
        count = int(resources.get("CPU", 1) // self.num_cpus)
        if self.num_gpus:
            count = min(count, int(resources.get("GPU", 0) // self.num_gpus))
        if count < 1:
            raise InputError(f"the Ray cluster has no room for an actor with num_cpus={self.num_cpus}, "
                             f"num_gpus={self.num_gpus} (resources: {resources})")
        return count

    def map(self, task: FrameTask, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if not items:
            return
        ray = import_ray()
        started = self._connect(ray)
        actors: list[Any] = []
        try:
            self.workers = self._actor_count(ray)
            actor_cls = ray.remote(_FrameActor).options(
                num_cpus=self.num_cpus, num_gpus=self.num_gpus, max_restarts=2, max_task_retries=0)
            threads = max(1, int(self.num_cpus))
            actors = [actor_cls.remote(task, threads) for _ in range(min(self.workers, len(items)))]
            batches = [[(i, items[i]) for i in range(s, min(s + self.batch_size, len(items)))]
                       for s in range(0, len(items), self.batch_size)]
            todo = iter(batches)
            running: dict[Any, tuple[Any, list[tuple[int, Any]]]] = {}

            def submit(actor: Any) -> None:
                batch = next(todo, None)
                if batch is not None:
                    running[actor.run.remote(batch)] = (actor, batch)

            for actor in actors:  # two batches in flight per actor: no idle gap between calls
                submit(actor)
                submit(actor)
            while running:
                ready, _ = ray.wait(list(running), num_returns=1)
                ref = ready[0]
                actor, batch = running.pop(ref)
                try:
                    results = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the task raised: stop the run with its error
                    cause = exc.as_instanceof_cause()
                    raise (cause.cause if getattr(cause, "cause", None) is not None else cause) from None
                except ray.exceptions.RayError as exc:  # the actor died: its frames failed, go on
                    results = [(i, WorkerFailure(describe_error(exc))) for i, _ in batch]
                yield from results
                submit(actor)
        finally:  # also when the caller stops early (Ctrl-C): no actor keeps writing after the run
            for actor in actors:
                ray.kill(actor)
            if started:
                ray.shutdown()
                self._stop_watchdog()
