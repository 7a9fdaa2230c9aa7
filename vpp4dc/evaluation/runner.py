"""Evaluation: run VPP configurations and baselines over a dataset, frame by frame, resumably.

Layout of an output folder (everything written atomically; a rerun skips what exists and
removes temporary files a killed run left behind)::

    OUT/run.json                       the methods and options of the run
    OUT/frames/<frame>/<method>.json   one record per frame and method (metrics, time)
    OUT/frames/<frame>/*.png           RGB, hints, virtual pair, depth and error maps
    OUT/metrics_frames.csv             every record, one row each
    OUT/metrics.csv, OUT/metrics.json  the mean over frames per method
    OUT/report.html                    the visual report (see :mod:`vpp4dc.evaluation.report`)

Errors are reported on pixels with valid ground truth (the paper's protocol), on all of
them and on those that are not hints; ``coverage`` is the share of valid-GT pixels given a
value. Metrics are averaged over frames (each frame weighs the same, as KITTI does).
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.methods import (
    Method,
    MethodSpec,
    build_method,
    file_safe,
    gpus_per_worker,
    weights_record,
    write_json,
    write_outputs,
)
from vpp4dc.errors import InputError, OutputError
from vpp4dc.evaluation.metrics import depth_metrics

__all__ = ["METRIC_KEYS", "SPLITS", "EvalSummary", "EvalTask", "MethodSpec", "Progress", "evaluate", "reusable_record"]

METRIC_KEYS: tuple[str, ...] = ("mae", "rmse", "imae", "irmse", "rel", "coverage")
SPLITS: tuple[str, ...] = ("all", "non_hint")


def _metrics(depth: NDArray, sample: Any) -> dict[str, dict[str, float]]:
    holes = sample.sparse_depth == 0
    result = {}
    for split, mask in (("all", None), ("non_hint", holes)):
        try:
            m = depth_metrics(depth, sample.gt_depth, mask=mask)
            result[split] = {k: float(getattr(m, k)) for k in METRIC_KEYS} | {"n": int(m.n)}
        except InputError:  # no evaluable pixel in this split
            result[split] = {k: float("nan") for k in METRIC_KEYS} | {"n": 0}
    return result


def _check_sample(sample: Any) -> None:
    shapes = {"image": sample.image.shape[:2], "sparse_depth": sample.sparse_depth.shape[:2],
              "gt_depth": sample.gt_depth.shape[:2]}
    if len(set(shapes.values())) != 1:
        raise InputError(f"sample {sample.name!r}: shapes differ: {shapes}")


class Progress:
    """A plain progress line on standard error: done/total, frames/s and ETA."""

    def __init__(self, total: int | None, label: str = "eval", stream: Any = None) -> None:
        self.total, self.label, self.done = total, label, 0
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.perf_counter()

    def step(self, note: str = "") -> None:
        self.done += 1
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        if self.total:
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            bar = "#" * int(20 * self.done / self.total)
            text = f"\r{self.label} [{bar:<20}] {self.done}/{self.total} {rate:.2f} frames/s ETA {eta:.0f}s {note}"
        else:
            text = f"\r{self.label} {self.done} frames {rate:.2f} frames/s {note}"
        print(text[:160].ljust(60), end="", file=self.stream, flush=True)

    def close(self) -> str:
        elapsed = time.perf_counter() - self.start
        line = f"{self.label}: {self.done} frames in {elapsed:.1f} s ({self.done / elapsed if elapsed else 0:.2f} frames/s)"
        print("\r" + line.ljust(60), file=self.stream, flush=True)
        return line


def _frame_images(frame_dir: Path, sample: Any, outputs: dict[str, NDArray], completion: Any) -> dict[str, str]:
    """Write the frame's pictures (shared colour scale) and return {role: file name}."""
    from vpp4dc.visualize import colorize_depth, colorize_error, pair_images
    from vpp4dc.io import write_image

    gt = sample.gt_depth
    valid = gt[np.isfinite(gt) & (gt > 0)]
    vmin = float(np.percentile(valid, 2)) if valid.size else None
    vmax = float(np.percentile(valid, 98)) if valid.size else None
    files: dict[str, str] = {}

    def put(name: str, rgb: NDArray) -> None:
        write_image(frame_dir / name, rgb)
        files[name[:-4]] = name

    put("rgb.png", np.ascontiguousarray(sample.image))
    put("gt.png", colorize_depth(gt, vmin=vmin, vmax=vmax))
    hints = colorize_depth(sample.sparse_depth, vmin=vmin, vmax=vmax)
    hints = _dilate_points(hints, sample.sparse_depth > 0)
    put("hints.png", hints)
    if completion is not None and completion.pair is not None:
        left, right = pair_images(completion.pair)
        put("virtual_left.png", left)
        put("virtual_right.png", right)
    err_max = float(np.percentile(valid, 98)) * 0.05 if valid.size else 1.0
    for label, depth in outputs.items():
        d = np.nan_to_num(depth, nan=0.0)
        put(f"{file_safe(label)}_depth.png", colorize_depth(d, vmin=vmin, vmax=vmax))
        put(f"{file_safe(label)}_error.png", colorize_error(d, gt, max_error=err_max))
    return files


def _dilate_points(rgb: NDArray[np.uint8], mask: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """Make single hint pixels visible (3×3) in a picture."""
    import cv2

    grown = cv2.dilate(rgb, np.ones((3, 3), np.uint8))
    near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    out = rgb.copy()
    out[near] = grown[near]
    return out


@attrs.frozen
class EvalSummary:
    """What :func:`evaluate` did.

    Attributes:
        out: the output folder.
        frames: frame names in order.
        computed: number of (frame, method) records computed in this run.
        skipped: number of records found complete on disk and reused.
        failures: ``{frame: error}`` for frames that failed (the run goes on).
        aggregate: ``{method: {split: {metric: mean}}}``.
    """

    out: Path
    frames: list[str]
    computed: int
    skipped: int
    failures: dict[str, str]
    aggregate: dict[str, dict[str, dict[str, float]]]


def evaluate(
    samples: Iterable[Any],
    methods: Sequence[MethodSpec],
    out: str | Path,
    *,
    resume: bool = True,
    images: bool = True,
    progress: bool = True,
    total: int | None = None,
    dataset_note: str = "",
    on_frame: Callable[[str], None] | None = None,
    executor: str | Any = "local",
    workers: int | None = None,
    address: str | None = None,
    save_depth: bool = False,
    batch_size: int = 1,
) -> EvalSummary:
    """Run every method on every sample and write records, tables and pictures under ``out``.

    Args:
        samples: :class:`~vpp4dc.datasets.embedded.Sample` objects, a dataset reader, or its
            :meth:`~vpp4dc.datasets.FrameDataset.loaders` (then a frame that cannot be read is
            recorded as failed and the run goes on; with a parallel executor the workers read
            the frames, so pass loaders rather than samples).
        methods: what to run; labels must be unique.
        out: output folder (created).
        resume: reuse records already on disk (a killed run loses nothing it finished); a frame
            whose every record exists is not even read again.
        images: write the per-frame pictures for the report.
        progress: print a progress line on standard error (frames/s, ETA) and a throughput line.
        total: kept for compatibility; the progress bar counts the frames left to compute
            (the samples are listed first, so any iterable works).
        dataset_note: a line about the dataset for ``run.json`` and the report.
        on_frame: called in this process with each frame name once it is finished (for tests
            and UIs), in the order frames finish.
        executor: ``"local"`` (default), ``"processes"``, ``"ray"`` or an
            :class:`~vpp4dc.runs.executors.Executor` (see :mod:`vpp4dc.runs.executors`). Records,
            tables and pictures are the same whichever runs them (only ``seconds`` differs).
        workers: parallel workers of ``processes`` / ``ray``.
        address: ``ray`` only: None (a local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        save_depth: also write each method's depth as ``OUT/depth/<method>/<frame>.png``
            (KITTI uint16, m x 256, 0 = none) and ``.npy`` (float32 m, 0 = none).
        batch_size: frames a worker takes at once (>= 1). Consecutive frames of one call that
            share a rig and an image size go to a VPP method's matcher together (its
            ``compute_batch``, e.g. a network on a GPU); records are written when the whole
            call is done, so an interrupted run loses at most that many frames.

    Raises:
        InputError: no method, or duplicate labels, or a bad executor option.
        OutputError: ``out`` cannot be created or written, another run holds it (see
            :mod:`vpp4dc.runs.locks`), or a write fails mid-run (e.g. disk full): the run stops,
            records already written stay, and a rerun resumes from them.

    A frame that fails for any other reason (unreadable file, bad shapes, a matcher's error,
    a worker process that died) is recorded in ``failures`` and in
    ``OUT/frames/<frame>/error.json``; the run goes on.
    """
    labels = [m.label for m in methods]
    if len(set(labels)) != len(labels):
        raise InputError(f"method labels must be unique, got {labels}")
    if not methods:
        raise InputError("no method to evaluate")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size: must be an integer >= 1, got {batch_size!r}")
    from vpp4dc.runs.executors import make_executor

    runner = make_executor(executor, workers=workers, address=address, num_gpus=gpus_per_worker(methods))
    out = Path(out)
    from vpp4dc.runs.locks import OutputLock

    # One run per folder; taking the lock is also the "is it writable" check, before any work.
    with OutputLock(out, what="vpp4dc evaluate"):
        return _evaluate(samples, methods, out, labels, resume=resume, images=images, progress=progress,
                         total=total, dataset_note=dataset_note, on_frame=on_frame, executor=runner,
                         save_depth=save_depth, batch_size=batch_size)


def reusable_record(path: Path, method: MethodSpec) -> dict[str, Any] | None:
    """The record at ``path`` when it can stand for ``method``: readable, made with the same
    options (records of older versions carry none and are trusted) and, for a weights or
    model file, the same file (sha256). Otherwise None: the method runs again. The label
    alone never makes a record reusable: a default method that changed (another runtime,
    the SGM fallback) has another spec, so its records are recomputed."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(rec, dict):
        return None
    if "spec" in rec and rec["spec"] != method.as_json():
        return None
    weights = method.options.get("weights") or method.options.get("model")
    old = rec.get("weights")
    if weights and isinstance(old, dict) and "sha256" in old and Path(str(weights)).is_file():
        if weights_record(weights) != {k: old.get(k) for k in ("file", "bytes", "sha256")}:
            return None
    return rec


def _read_records(frame_dir: Path, methods: Sequence[MethodSpec]) -> list[dict[str, Any]] | None:
    """Every method's reusable record of a frame, or None when one is missing, unreadable or stale."""
    records = []
    for method in methods:
        rec = reusable_record(frame_dir / f"{file_safe(method.label)}.json", method)
        if rec is None:
            return None
        records.append(rec)
    return records


@attrs.frozen
class EvalTask:
    """Consecutive frames of :func:`evaluate`, run by an executor's worker (picklable).

    Each item is a tuple of frames (loaders or samples; one frame unless ``evaluate`` got
    ``batch_size > 1``). The worker reads them, runs the methods it has no record of (a VPP
    method on the frames of one rig at once, through
    :meth:`~vpp4dc.completion.methods.Method.run_batch`), writes pictures, depth maps and
    records (records last: a record on disk means its frame is complete) and returns one
    ``{"frame", "records", "computed", "skipped", "failure"}`` per frame: metrics only, no pixels.
    """

    methods: tuple[MethodSpec, ...]
    out: Path
    resume: bool = True
    images: bool = True
    save_depth: bool = False

    def setup(self) -> Callable[[Sequence[Any]], list[dict[str, Any]]]:
        """The per-worker function; matchers are built once, on first use."""
        return _EvalWorker(self)


@attrs.define
class _FrameState:
    """One frame while a worker evaluates it."""

    name: str
    folder: Path
    sample: Any = None
    failure: str | None = None
    records: list[dict[str, Any]] = attrs.field(factory=list)  # reused from disk
    pending: list[tuple[Path, dict[str, Any]]] = attrs.field(factory=list)  # computed, not written yet
    outputs: dict[str, NDArray] = attrs.field(factory=dict)
    completion: Any = None


#: What a method's run gives a frame: ``(depth, completion, seconds, cpu_seconds)`` or the error.
_Outcome = tuple[NDArray, Any, float, float] | Exception


class _EvalWorker:
    def __init__(self, task: EvalTask) -> None:
        self.task = task
        self.methods: dict[str, Method] = {}

    def __call__(self, chunk: Sequence[Any]) -> list[dict[str, Any]]:
        frames = [self._open(item) for item in chunk]
        for spec in self.task.methods:
            todo = [f for f in frames if f.failure is None and not self._reuse(f, spec)]
            for frame, outcome in zip(todo, self._compute(spec, [f.sample for f in todo])):
                if isinstance(outcome, Exception):  # this frame failed; its computed records are dropped
                    frame.failure = f"{type(outcome).__name__}: {outcome}"
                else:
                    self._record(frame, spec, outcome)
        return [self._finish(f) for f in frames]

    def _open(self, item: Any) -> _FrameState:
        from vpp4dc.datasets.base import FrameLoader

        frame = _FrameState(file_safe(item.name), self.task.out / "frames" / file_safe(item.name))
        try:
            frame.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{frame.folder}: cannot be created ({exc.strerror or exc})") from None
        try:
            frame.sample = item.load() if isinstance(item, FrameLoader) else item  # a bad file fails this frame only
            _check_sample(frame.sample)
        except OutputError:
            raise
        except Exception as exc:
            frame.failure = f"{type(exc).__name__}: {exc}"
        return frame

    def _reuse(self, frame: _FrameState, spec: MethodSpec) -> bool:
        """Take the frame's record of ``spec`` from disk when it can stand (True), else False."""
        path = frame.folder / f"{file_safe(spec.label)}.json"
        old = reusable_record(path, spec) if self.task.resume and path.exists() else None
        if old is not None:  # unreadable or made otherwise: recomputed
            frame.records.append(old)
        return old is not None

    def _compute(self, spec: MethodSpec, samples: list[Any]) -> list[_Outcome]:
        """Run ``spec`` on the samples: together when there are several, one by one when
        that fails (so the error lands on the frame that caused it)."""
        if not samples:
            return []
        try:
            method = self.methods.get(spec.label) or self.methods.setdefault(spec.label, build_method(spec))
            if len(samples) > 1:
                t0, c0 = time.perf_counter(), time.process_time()
                outs = method.run_batch(samples)
                seconds, cpu = (time.perf_counter() - t0) / len(samples), (time.process_time() - c0) / len(samples)
                return [(depth, comp, seconds, cpu) for depth, comp in outs]
        except OutputError:
            raise
        except Exception as exc:
            if spec.label not in self.methods or len(samples) == 1:
                return [exc] * len(samples)
        outcomes: list[_Outcome] = []
        for sample in samples:
            try:
                t0, c0 = time.perf_counter(), time.process_time()
                depth, comp = self.methods[spec.label].run(sample)
                outcomes.append((depth, comp, time.perf_counter() - t0, time.process_time() - c0))
            except OutputError:
                raise
            except Exception as exc:
                outcomes.append(exc)
        return outcomes

    def _record(self, frame: _FrameState, spec: MethodSpec, outcome: tuple[NDArray, Any, float, float]) -> None:
        depth, comp, seconds, cpu_seconds = outcome
        sample = frame.sample
        if comp is not None and frame.completion is None:
            frame.completion = comp
        frame.outputs[spec.label] = depth
        frame.pending.append((frame.folder / f"{file_safe(spec.label)}.json", {
            "frame": frame.name,
            "method": spec.label,
            "seconds": seconds,
            "cpu_seconds": cpu_seconds,
            "hints": int((sample.sparse_depth > 0).sum()),
            "sampling": attrs.asdict(sample.sampling) if sample.sampling is not None else None,
            "metric": bool(getattr(sample, "metric", True)),
            "weights": self.methods[spec.label].weights,
            "spec": spec.as_json(),
            "metrics": _metrics(depth, sample),
        }))

    def _finish(self, frame: _FrameState) -> dict[str, Any]:
        """Write the frame's pictures, depth maps and records (records last); its result."""
        task, records = self.task, frame.records
        if frame.failure is None:
            try:
                if task.images and frame.outputs:
                    _frame_images(frame.folder, frame.sample, frame.outputs, frame.completion)
                if task.save_depth:
                    _save_depths(task.out, frame.name, frame.outputs)
            except OutputError:  # disk full, folder gone: every later frame would fail too
                raise
            except Exception as exc:  # a failed frame is recorded and the run goes on
                frame.failure = f"{type(exc).__name__}: {exc}"
        if frame.failure is not None:
            write_json(frame.folder / "error.json", {"frame": frame.name, "error": frame.failure})
            return {"frame": frame.name, "records": records, "computed": 0, "skipped": len(records),
                    "failure": frame.failure}
        for path, rec in frame.pending:
            write_json(path, rec)
        (frame.folder / "error.json").unlink(missing_ok=True)  # a frame that failed before and now works
        return {"frame": frame.name, "records": records + [rec for _, rec in frame.pending],
                "computed": len(frame.pending), "skipped": len(records), "failure": None}


def _save_depths(out: Path, frame: str, outputs: dict[str, NDArray]) -> None:
    """``OUT/depth/<method>/<frame>.png`` (KITTI uint16) and ``.npy`` (float32 m); 0 = no estimate."""
    for label, depth in outputs.items():
        folder = out / "depth" / file_safe(label)
        write_outputs({"png": folder / f"{frame}.png", "npy": folder / f"{frame}.npy"}, depth)


def _evaluate(
    samples: Iterable[Any],
    methods: Sequence[MethodSpec],
    out: Path,
    labels: list[str],
    *,
    resume: bool,
    images: bool,
    progress: bool,
    total: int | None,
    dataset_note: str,
    on_frame: Callable[[str], None] | None,
    executor: Any,
    save_depth: bool,
    batch_size: int,
) -> EvalSummary:
    """:func:`evaluate` once the output folder is locked."""
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out / 'frames'}: cannot be created ({exc.strerror or exc})") from None
    for stale in out.rglob(".*.tmp"):  # left by a run that was killed mid-write
        stale.unlink(missing_ok=True)
    write_json(out / "run.json", {"methods": [m.as_dict() for m in methods], "dataset": dataset_note})
    if hasattr(samples, "loaders"):  # a dataset reader: load each frame inside its own try
        samples = samples.loaders()  # type: ignore[union-attr]
    items = list(samples)
    frames = [file_safe(item.name) for item in items]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise InputError(f"frame names must be unique (after making them file-safe), got duplicates {dup[:5]}")
    by_frame: dict[int, list[dict[str, Any]]] = {}
    computed = skipped = 0
    failures: dict[int, str] = {}
    todo: list[int] = []
    for i, name in enumerate(frames):  # a frame with every record on disk is not read again
        found = _read_records(out / "frames" / name, methods) if resume else None
        if found is None:
            todo.append(i)
        else:
            by_frame[i] = found
            skipped += len(found)
    bar = Progress(len(todo), label=f"eval ({executor.describe()})") if progress else None
    from vpp4dc.runs.executors import WorkerFailure

    task = EvalTask(tuple(methods), out, resume=resume, images=images, save_depth=save_depth)
    chunks = [todo[s:s + batch_size] for s in range(0, len(todo), batch_size)]
    for k, chunk_result in executor.map(task, [tuple(items[i] for i in chunk) for chunk in chunks]):
        for j, i in enumerate(chunks[k]):
            if isinstance(chunk_result, WorkerFailure):
                failures[i] = chunk_result.error
                write_json(out / "frames" / frames[i] / "error.json", {"frame": frames[i], "error": chunk_result.error})
            else:
                result = chunk_result[j]
                by_frame[i] = result["records"]
                computed += result["computed"]
                skipped += result["skipped"]
                if result["failure"] is not None:
                    failures[i] = result["failure"]
            if bar:
                bar.step(frames[i])
            if on_frame:
                on_frame(frames[i])
    if bar:
        bar.close()
    records = [rec for i in sorted(by_frame) for rec in by_frame[i]]  # frame order, not completion order
    aggregate = _aggregate(records, labels)
    _write_tables(out, records, aggregate)
    return EvalSummary(out, frames, computed, skipped, {frames[i]: failures[i] for i in sorted(failures)}, aggregate)


def _aggregate(records: list[dict[str, Any]], labels: Sequence[str]) -> dict[str, dict[str, dict[str, float]]]:
    agg: dict[str, dict[str, dict[str, float]]] = {}
    for label in labels:
        rows = [r for r in records if r["method"] == label]
        agg[label] = {}
        for split in SPLITS:
            agg[label][split] = {}
            for key in METRIC_KEYS:
                vals = [r["metrics"][split][key] for r in rows if not math.isnan(r["metrics"][split][key])]
                agg[label][split][key] = float(np.mean(vals)) if vals else float("nan")
        agg[label]["time"] = {"seconds": float(np.mean([r["seconds"] for r in rows])) if rows else float("nan"),
                              "frames": float(len(rows))}
    return agg


def _write_tables(out: Path, records: list[dict[str, Any]], aggregate: dict[str, Any]) -> None:
    from vpp4dc.io import write_text

    cols = ["frame", "method", "hints", "seconds"] + [f"{s}_{k}" for s in SPLITS for k in METRIC_KEYS]
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in records:
        w.writerow([r["frame"], r["method"], r["hints"], f"{r['seconds']:.4f}"]
                   + [f"{r['metrics'][s][k]:.6g}" for s in SPLITS for k in METRIC_KEYS])
    write_text(out / "metrics_frames.csv", buf.getvalue())
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "frames", "seconds"] + [f"{s}_{k}" for s in SPLITS for k in METRIC_KEYS])
    for label, a in aggregate.items():
        w.writerow([label, int(a["time"]["frames"]), f"{a['time']['seconds']:.4f}"]
                   + [f"{a[s][k]:.6g}" for s in SPLITS for k in METRIC_KEYS])
    write_text(out / "metrics.csv", buf.getvalue())
    write_json(out / "metrics.json", aggregate)
