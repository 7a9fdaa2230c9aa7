"""``vpp4dc complete`` on a whole dataset folder: resumable, through any executor.

Layout of the output folder (every file written atomically)::

    OUT/<frame>_depth.png        KITTI uint16 depth (m x 256, 0 = no estimate)
    OUT/<frame>_depth.npy        float32 depth in metres (0 = no estimate)
    OUT/<frame>_depth_color.png  a coloured preview
    OUT/<frame>_error.json       only for a frame that failed: its error (removed once it works)
    OUT/summary.json             the run: frames, computed, skipped, failures, throughput

A frame is complete when its three outputs exist; a rerun skips complete frames (unless
``overwrite``), recomputes the others and retries failed ones. The workers read the frames,
write the outputs and return only paths and numbers to the driver.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import attrs

from vpp4dc.completion.methods import (
    Method,
    MethodSpec,
    build_method,
    file_safe,
    gpus_per_worker,
    output_paths,
    write_json,
    write_outputs,
)
from vpp4dc.errors import InputError, OutputError
from vpp4dc.evaluation.runner import Progress

__all__ = ["CompleteSummary", "CompleteTask", "complete_folder", "output_paths"]


@attrs.frozen
class CompleteTask:
    """One frame of :func:`complete_folder`, run by an executor's worker (picklable).

    Returns ``{"frame", "outputs", "hints", "valid_fraction", "seconds", "failure"}``.
    """

    method: MethodSpec
    out: Path

    def setup(self) -> Callable[[Any], dict[str, Any]]:
        """Build the matcher once; return ``loader -> result``."""
        method = build_method(self.method)
        return lambda item: _complete_one(method, self.out, item)


def _complete_one(method: Method, out: Path, item: Any) -> dict[str, Any]:
    from vpp4dc.datasets.base import FrameLoader

    name = file_safe(item.name)
    paths = output_paths(out, name)
    error_file = out / f"{name}_error.json"
    try:
        sample = item.load() if isinstance(item, FrameLoader) else item
        t0 = time.perf_counter()
        depth, completion = method.run(sample)
        seconds = time.perf_counter() - t0
        write_outputs(paths, depth)  # the preview last: the three files present mean the frame is complete
        error_file.unlink(missing_ok=True)
    except OutputError:  # disk full, folder gone: stop the run
        raise
    except Exception as exc:  # this frame failed; the run goes on
        failure = f"{type(exc).__name__}: {exc}"
        write_json(error_file, {"frame": name, "error": failure})
        return {"frame": name, "outputs": {}, "hints": 0, "valid_fraction": 0.0, "seconds": 0.0, "failure": failure}
    return {
        "frame": name,
        "outputs": {k: str(v) for k, v in paths.items()},
        "hints": int((sample.sparse_depth > 0).sum()),
        "valid_fraction": float(completion.valid.mean()) if completion is not None else 1.0,
        "seconds": seconds,
        "failure": None,
    }


@attrs.frozen
class CompleteSummary:
    """What :func:`complete_folder` did.

    Attributes:
        out: the output folder.
        frames: frame names in order.
        computed: frames completed in this run.
        skipped: frames whose outputs were already complete.
        failures: ``{frame: error}`` (also in ``OUT/<frame>_error.json``).
        seconds: wall time of the run (s).
        executor: the executor that ran it, e.g. ``processes x2``.
    """

    out: Path
    frames: list[str]
    computed: int
    skipped: int
    failures: dict[str, str]
    seconds: float
    executor: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "output": str(self.out),
            "frames": len(self.frames),
            "computed": self.computed,
            "skipped": self.skipped,
            "failures": self.failures,
            "seconds": round(self.seconds, 3),
            "frames_per_s": round(self.computed / self.seconds, 3) if self.seconds > 0 else None,
            "executor": self.executor,
        }


def complete_folder(
    loaders: Sequence[Any],
    method: MethodSpec,
    out: str | Path,
    *,
    overwrite: bool = False,
    executor: str | Any = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    on_frame: Callable[[str], None] | None = None,
) -> CompleteSummary:
    """Complete every frame of a dataset and write ``OUT/<frame>_depth.png|.npy|_color.png``.

    Args:
        loaders: :class:`~vpp4dc.datasets.FrameLoader` objects (``dataset.loaders()``) or
            samples; frame names must be unique.
        method: the VPP configuration (``kind="vpp"``); ``baseline_m=None`` uses each
            frame's suggested baseline.
        out: output folder (created, locked for the run).
        overwrite: recompute frames whose outputs exist (default: skip them: resume).
        executor: ``"local"``, ``"processes"``, ``"ray"`` or an executor object
            (see :func:`vpp4dc.runs.executors.make_executor`).
        workers: parallel workers of ``processes`` / ``ray``.
        address: ``ray`` only: None (a local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        progress: print a progress line (frames/s, ETA) and a throughput line on stderr.
        on_frame: called in this process with each frame name as it finishes.

    Raises:
        InputError: a baseline method, duplicate frame names or a bad executor option.
        OutputError: ``out`` cannot be written or another run holds it; a write fails mid-run.
    """
    if method.kind != "vpp":
        raise InputError(f"complete: method {method.label!r} is a baseline; give a matcher")
    from vpp4dc.runs.executors import WorkerFailure, make_executor
    from vpp4dc.runs.locks import OutputLock

    runner = make_executor(executor, workers=workers, address=address, num_gpus=gpus_per_worker([method]))
    out = Path(out)
    items = list(loaders)
    frames = [file_safe(item.name) for item in items]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise InputError(f"frame names must be unique (after making them file-safe), got duplicates {dup[:5]}")
    with OutputLock(out, what="vpp4dc complete --input-folder"):
        for stale in out.glob(".*.tmp"):  # left by a run that was killed mid-write
            stale.unlink(missing_ok=True)
        todo = [i for i, f in enumerate(frames)
                if overwrite or not all(p.is_file() for p in output_paths(out, f).values())]
        bar = Progress(len(todo), label=f"complete ({runner.describe()})") if progress else None
        failures: dict[int, str] = {}
        computed = 0
        t0 = time.perf_counter()
        for k, result in runner.map(CompleteTask(method, out), [items[i] for i in todo]):
            i = todo[k]
            if isinstance(result, WorkerFailure):
                failures[i] = result.error
                write_json(out / f"{frames[i]}_error.json", {"frame": frames[i], "error": result.error})
            elif result["failure"] is not None:
                failures[i] = result["failure"]
            else:
                computed += 1
            if bar:
                bar.step(frames[i])
            if on_frame:
                on_frame(frames[i])
        seconds = time.perf_counter() - t0
        if bar:
            bar.close()
        summary = CompleteSummary(out, frames, computed, len(frames) - len(todo),
                                  {frames[i]: failures[i] for i in sorted(failures)}, seconds, runner.describe())
        write_json(out / "summary.json", summary.as_dict())
    return summary
