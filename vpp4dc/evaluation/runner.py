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
import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError, OutputError
from vpp4dc.evaluation.metrics import depth_metrics

METRIC_KEYS: tuple[str, ...] = ("mae", "rmse", "imae", "irmse", "rel", "coverage")
SPLITS: tuple[str, ...] = ("all", "non_hint")


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", name).strip("_") or "frame"


@attrs.frozen
class MethodSpec:
    """One method of an evaluation.

    Attributes:
        label: unique name in tables and file names.
        kind: ``"vpp"`` (a matcher on virtual pairs) or ``"baseline"`` (a registered baseline).
        name: the matcher or baseline name.
        options: its options.
        pattern: pattern name (vpp only).
        pattern_options: pattern options (vpp only).
        baseline_m: virtual baseline in metres; None = the sample's suggestion (vpp only).
        seed: pattern seed (vpp only).
        projector_options: options of :class:`~vpp4dc.projection.projector.VirtualPatternProjector`
            (e.g. ``{"pad": false}``; vpp only).
        fusion: options of :class:`~vpp4dc.completion.fusion.Fusion` (e.g. ``{"radius": 2}``), or None for
            no fusion (vpp only).
        direction: where the virtual target camera sits: ``right`` (default), ``left``,
            ``below`` or ``above`` (vpp only).
    """

    label: str
    kind: str
    name: str
    options: dict[str, Any] = attrs.field(factory=dict)
    pattern: str = "random"
    pattern_options: dict[str, Any] = attrs.field(factory=dict)
    baseline_m: float | None = None
    seed: int = 0
    projector_options: dict[str, Any] = attrs.field(factory=dict)
    fusion: dict[str, Any] | None = None
    direction: str = "right"

    def __attrs_post_init__(self) -> None:
        if self.kind not in ("vpp", "baseline"):
            raise InputError(f"method {self.label!r}: kind must be 'vpp' or 'baseline', got {self.kind!r}")

    @classmethod
    def parse(cls, text: str) -> MethodSpec:
        """From ``nearest`` / ``linear`` / ``ip_basic`` (baselines), ``vpp:MATCHER[:PATTERN]``,
        or a JSON object with the attributes above (``label`` optional)."""
        text = text.strip()
        if text.startswith("{"):
            try:
                d = json.loads(text)
            except json.JSONDecodeError as exc:
                raise InputError(f"method {text!r}: not valid JSON ({exc.msg})") from None
            if not isinstance(d, dict) or not ("name" in d or "matcher" in d):
                raise InputError(f"method {text!r}: a JSON method needs a 'matcher' (VPP) or a 'name' (baseline)")
            d.setdefault("kind", "vpp" if "pattern" in d or "matcher" in d else "baseline")
            if "matcher" in d:
                d["name"] = d.pop("matcher")
            d.setdefault("label", _default_label(d))
            unknown = set(d) - {f.name for f in attrs.fields(cls)}
            if unknown:
                raise InputError(f"method {text!r}: unknown keys {sorted(unknown)}")
            return cls(**d)
        if text.startswith("vpp:"):
            parts = text.split(":")
            if len(parts) not in (2, 3) or not parts[1]:
                raise InputError(f"method {text!r}: expected vpp:MATCHER or vpp:MATCHER:PATTERN")
            pattern = parts[2] if len(parts) == 3 else "random"
            return cls(label=f"vpp-{parts[1]}-{pattern}", kind="vpp", name=parts[1], pattern=pattern)
        if not text or ":" in text:
            raise InputError(f"method {text!r}: expected a baseline name, vpp:MATCHER[:PATTERN] or JSON")
        return cls(label=text, kind="baseline", name=text)

    def as_dict(self) -> dict[str, Any]:
        return attrs.asdict(self)


def _default_label(d: dict[str, Any]) -> str:
    name = d.get("name") or d.get("matcher")
    if d.get("kind", "vpp") == "baseline":
        return str(name)
    return f"vpp-{name}-{d.get('pattern', 'random')}"


class _Runner:
    """Builds each method's objects once and runs them on samples."""

    def __init__(self, method: MethodSpec) -> None:
        from vpp4dc.matching.registry import create_baseline, create_matcher, create_pattern

        self.method = method
        self.weights = _weights_record(method.options.get("weights"))
        if method.kind == "vpp":
            self.matcher = create_matcher(method.name, **method.options)
            resolved = getattr(self.matcher, "weights_file", None)  # e.g. a shipped name -> its file
            if resolved is not None and self.weights is not None and self.weights.get("missing"):
                self.weights = {"name": str(method.options["weights"]), **(_weights_record(resolved) or {})}
            self.pattern = create_pattern(method.pattern, **method.pattern_options)
            from vpp4dc.projection.projector import VirtualPatternProjector

            self.projector = VirtualPatternProjector(**method.projector_options)
            from vpp4dc.completion.fusion import Fusion

            self.fusion = Fusion(**method.fusion) if method.fusion is not None else None
        else:
            self.baseline = create_baseline(method.name, **method.options)

    def run(self, sample: Any) -> tuple[NDArray[np.float32], Any]:
        """Dense depth (0 / NaN = none) and, for VPP, the Completion."""
        if self.method.kind == "baseline":
            return self.baseline.complete(sample.image, sample.sparse_depth), None
        from vpp4dc.completion.pipeline import Pipeline
        from vpp4dc.geometry.rig import VirtualRig

        b = self.method.baseline_m if self.method.baseline_m is not None else sample.baseline
        pipe = Pipeline(
            rig=VirtualRig(sample.intrinsics, baseline=b, direction=self.method.direction),
            matcher=self.matcher,
            pattern=self.pattern,
            projector=self.projector,
            seed=self.method.seed,
            fusion=self.fusion,
        )
        out = pipe.complete(sample.image, sample.sparse_depth)
        return out.depth, out


def _weights_record(path: Any) -> dict[str, Any] | None:
    """File name, size and sha256 of a learned matcher's weights, recorded with its results."""
    if not path:
        return None
    from vpp4dc.io import file_sha256

    p = Path(str(path))
    if not p.is_file():
        return {"file": p.name, "missing": True}
    return {"file": p.name, "bytes": p.stat().st_size, "sha256": file_sha256(p)}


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


def _write_json(path: Path, value: Any) -> None:
    from vpp4dc.io import write_text

    write_text(path, json.dumps(value, indent=2, allow_nan=True))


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
    from vpp4dc.io import write_image
    from vpp4dc.evaluation.visualize import colorize_depth, colorize_error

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
        for side in ("left", "right"):
            img = np.clip(getattr(completion.pair, side), 0, 255).astype(np.uint8)
            if img.shape[2] == 1:
                img = np.repeat(img, 3, axis=2)
            put(f"virtual_{side}.png", img)
    err_max = float(np.percentile(valid, 98)) * 0.05 if valid.size else 1.0
    for label, depth in outputs.items():
        d = np.nan_to_num(depth, nan=0.0)
        put(f"{_safe(label)}_depth.png", colorize_depth(d, vmin=vmin, vmax=vmax))
        put(f"{_safe(label)}_error.png", colorize_error(d, gt, max_error=err_max))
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
    from vpp4dc.runs.executors import make_executor

    runner = make_executor(executor, workers=workers, address=address, num_gpus=_gpus_per_worker(methods))
    out = Path(out)
    from vpp4dc.runs.locks import OutputLock

    # One run per folder; taking the lock is also the "is it writable" check, before any work.
    with OutputLock(out, what="vpp4dc evaluate"):
        return _evaluate(samples, methods, out, labels, resume=resume, images=images, progress=progress,
                         total=total, dataset_note=dataset_note, on_frame=on_frame, executor=runner,
                         save_depth=save_depth)


def _gpus_per_worker(methods: Sequence[MethodSpec]) -> float:
    """1 when a method runs its matcher on CUDA (``"device": "cuda..."``), else 0."""
    for m in methods:
        device = str(m.options.get("device", "")) if m.kind == "vpp" else ""
        if device.startswith("cuda"):
            return 1.0
    return 0.0


def _spec_json(method: MethodSpec) -> dict[str, Any]:
    """The method's options as its records store them (JSON round trip: tuples become lists)."""
    return json.loads(json.dumps(attrs.asdict(method), sort_keys=True, default=str))


def _reusable(path: Path, method: MethodSpec) -> dict[str, Any] | None:
    """The record at ``path`` when it can stand for ``method``: readable, made with the same
    options (records of older versions carry none and are trusted) and, for a weights file,
    the same file (sha256). Otherwise None: the method runs again."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(rec, dict):
        return None
    if "spec" in rec and rec["spec"] != _spec_json(method):
        return None
    weights = method.options.get("weights")
    old = rec.get("weights")
    if weights and isinstance(old, dict) and "sha256" in old and Path(str(weights)).is_file():
        if _weights_record(weights) != {k: old.get(k) for k in ("file", "bytes", "sha256")}:
            return None
    return rec


def _read_records(frame_dir: Path, methods: Sequence[MethodSpec]) -> list[dict[str, Any]] | None:
    """Every method's reusable record of a frame, or None when one is missing, unreadable or stale."""
    records = []
    for method in methods:
        rec = _reusable(frame_dir / f"{_safe(method.label)}.json", method)
        if rec is None:
            return None
        records.append(rec)
    return records


@attrs.frozen
class EvalTask:
    """One frame of :func:`evaluate`, run by an executor's worker (picklable).

    The worker reads the frame, runs the methods it has no record of, writes pictures, depth
    maps and records (records last: a record on disk means its frame is complete) and returns
    ``{"frame", "records", "computed", "skipped", "failure"}``: metrics only, no pixels.
    """

    methods: tuple[MethodSpec, ...]
    out: Path
    resume: bool = True
    images: bool = True
    save_depth: bool = False

    def setup(self) -> Callable[[Any], dict[str, Any]]:
        """The per-worker function; matchers are built once, on first use."""
        return _EvalWorker(self)


class _EvalWorker:
    def __init__(self, task: EvalTask) -> None:
        self.task = task
        self.runners: dict[str, _Runner] = {}

    def __call__(self, item: Any) -> dict[str, Any]:
        from vpp4dc.datasets.base import FrameLoader

        task = self.task
        name = _safe(item.name)
        frame_dir = task.out / "frames" / name
        try:
            frame_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{frame_dir}: cannot be created ({exc.strerror or exc})") from None
        outputs: dict[str, NDArray] = {}
        pending: list[tuple[Path, dict[str, Any]]] = []
        records: list[dict[str, Any]] = []
        completion = None
        skipped = 0
        try:
            sample = item.load() if isinstance(item, FrameLoader) else item  # a bad file fails this frame only
            _check_sample(sample)
            for method in task.methods:
                path = frame_dir / f"{_safe(method.label)}.json"
                if task.resume and path.exists():
                    old = _reusable(path, method)  # unreadable or made otherwise: recomputed
                    if old is not None:
                        records.append(old)
                        skipped += 1
                        continue
                runner = self.runners.get(method.label) or self.runners.setdefault(method.label, _Runner(method))
                t0, c0 = time.perf_counter(), time.process_time()
                depth, comp = runner.run(sample)
                seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
                if comp is not None and completion is None:
                    completion = comp
                outputs[method.label] = depth
                rec = {
                    "frame": name,
                    "method": method.label,
                    "seconds": seconds,
                    "cpu_seconds": cpu_seconds,
                    "hints": int((sample.sparse_depth > 0).sum()),
                    "sampling": attrs.asdict(sample.sampling) if sample.sampling is not None else None,
                    "metric": bool(getattr(sample, "metric", True)),
                    "weights": runner.weights,
                    "spec": _spec_json(method),
                    "metrics": _metrics(depth, sample),
                }
                pending.append((path, rec))
            # pictures and depth maps first, records last: a record on disk means its frame is complete
            if task.images and outputs:
                _frame_images(frame_dir, sample, outputs, completion)
            if task.save_depth:
                _save_depths(task.out, name, outputs)
            for path, rec in pending:
                _write_json(path, rec)
                records.append(rec)
            (frame_dir / "error.json").unlink(missing_ok=True)  # a frame that failed before and now works
        except OutputError:  # disk full, folder gone: every later frame would fail too
            raise
        except Exception as exc:  # a failed frame is recorded and the run goes on
            failure = f"{type(exc).__name__}: {exc}"
            _write_json(frame_dir / "error.json", {"frame": name, "error": failure})
            return {"frame": name, "records": records, "computed": 0, "skipped": skipped, "failure": failure}
        return {"frame": name, "records": records, "computed": len(pending), "skipped": skipped, "failure": None}


def _save_depths(out: Path, frame: str, outputs: dict[str, NDArray]) -> None:
    """``OUT/depth/<method>/<frame>.png`` (KITTI uint16) and ``.npy`` (float32 m); 0 = no estimate."""
    from vpp4dc.io import write_depth

    for label, depth in outputs.items():
        d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        folder = out / "depth" / _safe(label)
        write_depth(folder / f"{frame}.npy", d, format="npy")
        write_depth(folder / f"{frame}.png", np.minimum(d, 255.0), format="kitti")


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
) -> EvalSummary:
    """:func:`evaluate` once the output folder is locked."""
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out / 'frames'}: cannot be created ({exc.strerror or exc})") from None
    for stale in out.rglob(".*.tmp"):  # left by a run that was killed mid-write
        stale.unlink(missing_ok=True)
    _write_json(out / "run.json", {"methods": [m.as_dict() for m in methods], "dataset": dataset_note})
    if hasattr(samples, "loaders"):  # a dataset reader: load each frame inside its own try
        samples = samples.loaders()  # type: ignore[union-attr]
    items = list(samples)
    frames = [_safe(item.name) for item in items]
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
    for k, result in executor.map(task, [items[i] for i in todo]):
        i = todo[k]
        if isinstance(result, WorkerFailure):
            failures[i] = result.error
            _write_json(out / "frames" / frames[i] / "error.json", {"frame": frames[i], "error": result.error})
        else:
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
    _write_json(out / "metrics.json", aggregate)
