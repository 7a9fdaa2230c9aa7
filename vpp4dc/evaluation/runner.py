"""Evaluation: run VPP configurations and baselines over a dataset, frame by frame, resumably.

Layout of an output folder (everything written atomically; a rerun skips what exists and
removes temporary files a killed run left behind):

```text
OUT/run.json                       the methods and options of the run, the hints used
OUT/frames/<frame>/<method>.json   one record per frame and method (metrics, time, determinants)
OUT/frames/<frame>/*.png           RGB, hints, virtual pair, depth and error maps
OUT/colors/<frame>.json            the colour ranges of those pictures (one per frame)
OUT/metrics_frames.csv             every record, one row each
OUT/metrics.csv, OUT/metrics.json  the mean over frames per method
OUT/report.html                    the visual report (see [`vpp4dc.evaluation.report`][vpp4dc.evaluation.report])
```

Errors are reported on pixels with valid ground truth (the paper's protocol), on all of
them and on those that are not hints; ``coverage`` is the share of valid-GT pixels given a
value. Metrics are averaged over frames (each frame weighs the same, as KITTI does).

A record is reused by a rerun only when everything that determined it is equal: its
``determinants`` (see [`record_determinants`][vpp4dc.evaluation.runner.record_determinants]) hold the frame's data (the dataset reader, its
root and every option, hint sampling and seed included, or a hash of an in-memory sample's
arrays), the method's spec, its weights or model file (sha256) and `METRICS_VERSION`.
Otherwise the record is recomputed and counted in `EvalSummary.recomputed`, with what
changed. A frame whose metrics cannot be computed (no ground truth left outside the hints, a
method that gave no depth, values that are not finite) fails with a message: a NaN is never
averaged away silently.
"""

from __future__ import annotations

import csv
import hashlib
import io as _io
import json
import math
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
from vpp4dc.evaluation.metrics import depth_metrics, kitti_leaderboard_metrics
from vpp4dc.evaluation.sparsification import RECORD_KEYS, plot_sparsification, sparsification_record
from vpp4dc.runs.progress import Progress

__all__ = ["LEADERBOARD_KEYS", "LEADERBOARD_PROTOCOL", "LEADERBOARD_UNITS", "METRICS_VERSION", "METRIC_KEYS", "SPLITS", "UNITS",
           "EvalSummary", "check_units", "EvalTask", "MethodSpec", "Progress",
           "evaluate", "frame_identity", "record_determinants", "reusable_record", "stale_reason"]

METRIC_KEYS: tuple[str, ...] = ("mae", "rmse", "imae", "irmse", "rel", "coverage")
SPLITS: tuple[str, ...] = ("all", "non_hint")

#: Version of the code that turns a depth map into a record's metrics (the splits, the metric
#: definitions, what counts as valid). Bump it when that changes: records of another version
#: are recomputed, never mixed with new ones.
METRICS_VERSION = 3  # 3: records hold metrics["sparsification"] (AUSE / AURG)

#: What ``evaluate(units=...)`` / ``eval --units`` accept: ``"paper"`` (metres, holes left out,
#: the splits above) or ``"kitti"`` (also the leaderboard's protocol and units, under ``"kitti"``).
UNITS: tuple[str, ...] = ("paper", "kitti")

#: The leaderboard metrics a ``units="kitti"`` record holds under ``metrics["kitti"]``:
#: ``mae`` / ``rmse`` in mm, ``imae`` / ``irmse`` in 1/km, ``coverage`` (share of GT pixels
#: the method itself predicted); also ``n``, ``filled`` and ``unfilled`` (pixel counts).
LEADERBOARD_KEYS: tuple[str, ...] = ("mae", "rmse", "imae", "irmse", "coverage")

#: The unit suffix of the leaderboard columns in the tables (``kitti_mae_mm``, ``kitti_imae_1km``, ...).
LEADERBOARD_UNITS: dict[str, str] = {"mae": "_mm", "rmse": "_mm", "imae": "_1km", "irmse": "_1km"}

#: One line on how ``units="kitti"`` scores, for outputs and reports.
LEADERBOARD_PROTOCOL = ("KITTI leaderboard protocol: each prediction encoded as its uint16 submission PNG, holes "
                        "filled with the devkit's background interpolation, every ground-truth pixel scored "
                        "(hints included, no caps); MAE/RMSE in mm, iMAE/iRMSE in 1/km, the mean of the "
                        "per-frame values")


def check_units(units: str) -> str:
    """``units`` when it is one of `UNITS` (InputError otherwise)."""
    if units not in UNITS:
        raise InputError(f"units: expected one of {', '.join(UNITS)}, got {units!r}")
    return units


def _metrics(depth: NDArray, sample: Any, label: str, units: str = "paper") -> dict[str, dict[str, float]]:
    """The record's metrics per split (and, ``units="kitti"``, the leaderboard's under ``"kitti"``);
    InputError when a split has nothing to evaluate, the method gave no depth there, or a
    value is not finite (a frame never yields NaN metrics)."""
    result = _paper_metrics(depth, sample, label)
    if units == "kitti":
        lb = kitti_leaderboard_metrics(np.asarray(depth, dtype=np.float64), sample.gt_depth).as_dict()
        if not all(math.isfinite(v) for v in lb.values()):
            raise InputError(f"method {label!r}: leaderboard metrics are not finite ({lb})")
        result["kitti"] = lb
    return result


def _paper_metrics(depth: NDArray, sample: Any, label: str) -> dict[str, dict[str, float]]:
    holes = sample.sparse_depth == 0
    result = {}
    for split, mask in (("all", None), ("non_hint", holes)):
        try:
            m = depth_metrics(depth, sample.gt_depth, mask=mask)
        except InputError as exc:  # no evaluable pixel in this split
            gt = np.asarray(sample.gt_depth)
            n_gt = int((np.isfinite(gt) & (gt > 0)).sum())
            if split == "all" or n_gt == 0:
                raise InputError(f"no valid ground-truth pixel to evaluate ({exc})") from None
            raise InputError(f"all {n_gt} valid ground-truth pixels are hints ({int((~holes).sum())} hints): "
                             "nothing is left to evaluate outside them; use fewer hints (--hints / --density)") from None
        if m.coverage == 0:
            raise InputError(f"method {label!r} gave no depth on any of the {m.n} evaluated pixels ({split})")
        values = {k: float(getattr(m, k)) for k in METRIC_KEYS}
        if not all(math.isfinite(v) for v in values.values()):
            finite = np.asarray(depth)[np.isfinite(depth)]
            span = f"{finite.min():.3g}..{finite.max():.3g} m" if finite.size else "none finite"
            raise InputError(f"method {label!r}: metrics are not finite ({split}: {values}); its depth spans {span}")
        result[split] = values | {"n": int(m.n)}
    return result


def _sample_digest(sample: Any) -> str:
    """sha256 of an in-memory sample's arrays, camera, baseline and hint record."""
    h = hashlib.sha256()
    for part in (getattr(sample, k, None) for k in ("image", "sparse_depth", "gt_depth")):
        try:
            a = np.ascontiguousarray(part)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes() if a.dtype != object else repr(part).encode())
        except Exception:  # not an array: its text (the frame fails later, in its own try)
            h.update(repr(part).encode())
    for k in ("intrinsics", "baseline", "sampling", "metric"):
        h.update(repr(getattr(sample, k, None)).encode())
    return h.hexdigest()


def frame_identity(item: Any) -> dict[str, Any]:
    """What determines a frame's data: ``{"frame", "dataset"}`` for a
    [`FrameLoader`][vpp4dc.datasets.base.FrameLoader] (its reader's
    [`identity`][vpp4dc.datasets.base.FrameDataset.identity]: kind, absolute root, every option, hint
    sampling and seed included; the frame is not read), ``{"frame", "sha256"}`` of the arrays of
    an in-memory sample."""
    from vpp4dc.datasets.base import FrameLoader

    name = file_safe(item.name)
    if isinstance(item, FrameLoader):
        return {"frame": name, "dataset": item.dataset.identity()}
    return {"frame": name, "sha256": _sample_digest(item)}


def _weights_key(spec: MethodSpec) -> dict[str, Any] | None:
    """A method's weights or model: the file's record (sha256), or a shipped tag with the
    distribution (and version) that provides it."""
    learned = spec.options.get("weights") or spec.options.get("model")
    if not learned:
        return None
    if Path(str(learned)).is_file():
        return weights_record(learned)
    from vpp4dc.matching.registry import list_matchers

    try:
        provider = next((f"{r.distribution} {r.version}" for r in list_matchers() if r.name == spec.name), None)
    except Exception:  # a broken registry: the tag alone (building the method reports the problem)
        provider = None
    return {"name": str(learned), "provider": provider}


def record_determinants(method: MethodSpec, frame: Any | None = None, *, weights: Any = "auto",
                        units: str = "paper") -> dict[str, Any]:
    """Everything that determines a record of ``method`` on ``frame`` (a sample or loader; None:
    the method's part only): ``{"metrics_version", "method": {"spec", "weights"}, "data"}``
    (see [`frame_identity`][vpp4dc.evaluation.runner.frame_identity]), and ``"units"`` when not ``"paper"``, as JSON values.
    ``weights`` passes a precomputed weights part."""
    key = _weights_key(method) if isinstance(weights, str) and weights == "auto" else weights
    dets: dict[str, Any] = {"metrics_version": METRICS_VERSION, "method": {"spec": method.as_json(), "weights": key}}
    if check_units(units) != "paper":
        dets["units"] = units
    if frame is not None:
        dets["data"] = frame_identity(frame)
    return json.loads(json.dumps(dets, sort_keys=True, default=str))


def _first_difference(old: Any, new: Any, where: str = "") -> str | None:
    """``"dataset option count: 100 -> 5000"``: the first place two JSON values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new), key=str):
            found = _first_difference(old.get(key), new.get(key), f"{where}.{key}" if where else str(key))
            if found:
                return found
        return None
    if old == new:
        return None
    for prefix, words in _CHANGE_WORDS:
        if where.startswith(prefix):
            where = words + where[len(prefix):]
            break
    return f"{where or 'record'}: {json.dumps(old, default=str)[:80]} -> {json.dumps(new, default=str)[:80]}"


#: How :func:`stale_reason` names the parts of the determinants.
_CHANGE_WORDS: tuple[tuple[str, str], ...] = (
    ("data.dataset.options.", "dataset option "), ("data.dataset.", "dataset "), ("data.sha256", "sample data sha256"),
    ("method.spec.", "method "), ("method.weights", "weights"), ("metrics_version", "metrics code version"),
    ("units", "units"),
)


def _check_sample(sample: Any) -> None:
    shapes = {"image": sample.image.shape[:2], "sparse_depth": sample.sparse_depth.shape[:2],
              "gt_depth": sample.gt_depth.shape[:2]}
    if len(set(shapes.values())) != 1:
        raise InputError(f"sample {sample.name!r}: shapes differ: {shapes}")


def _frame_images(frame_dir: Path, sample: Any, outputs: dict[str, NDArray], completion: Any) -> dict[str, str]:
    """Write the frame's pictures and their colour ranges (see
    [`write_frame_pictures`][vpp4dc.evaluation.report.write_frame_pictures]); ``{role: file name}``."""
    from vpp4dc.evaluation.report import write_frame_pictures

    return write_frame_pictures(frame_dir, sample, outputs, completion)


@attrs.frozen
class EvalSummary:
    """What [`evaluate`][vpp4dc.evaluation.runner.evaluate] did.

    Attributes:
        out: the output folder.
        frames: frame names in order.
        computed: number of (frame, method) records computed in this run.
        skipped: number of records found complete on disk, made with the same settings, and reused.
        failures: ``{frame: error}`` for frames that failed (the run goes on).
        aggregate: ``{method: {split: {metric: mean}}}``.
        recomputed: how many of ``computed`` replaced a record on disk made with other settings
            (dataset or reader options, hint sampling, method, weights, metrics version).
        changes: what differed, one line per kind of change (e.g.
            ``"dataset option count: 100 -> 5000"``).
        hints: the hints the records actually hold, in words (e.g. "100 per frame, random from
            the ground truth, seed 0"), for titles and ``run.json``.
    """

    out: Path
    frames: list[str]
    computed: int
    skipped: int
    failures: dict[str, str]
    aggregate: dict[str, dict[str, dict[str, float]]]
    recomputed: int = 0
    changes: tuple[str, ...] = ()
    hints: str = ""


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
    units: str = "paper",
) -> EvalSummary:
    """Run every method on every sample and write records, tables and pictures under ``out``.

    Args:
        samples: [`Sample`][vpp4dc.datasets.embedded.Sample] objects, a dataset reader, or its
            [`loaders`][vpp4dc.datasets.base.FrameDataset.loaders] (then a frame that cannot be read is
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
            [`Executor`][vpp4dc.runs.executors.base.Executor] (see [`vpp4dc.runs.executors`][vpp4dc.runs.executors]). Records,
            tables and pictures are the same whichever runs them (only ``seconds`` differs).
        workers: parallel workers of ``processes`` / ``ray``.
        address: ``ray`` only: None (a local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        save_depth: also write each method's depth as ``OUT/depth/<method>/<frame>.png``
            (KITTI uint16, m x 256, 0 = none) and ``.npy`` (float32 m, 0 = none).
        batch_size: frames a worker takes at once (>= 1). Consecutive frames of one call that
            share a rig and an image size go to a VPP method's matcher together (its
            ``compute_batch``, e.g. a network on a GPU); records are written when the whole
            call is done, so an interrupted run loses at most that many frames.
        units: ``"paper"`` or ``"kitti"``: records, aggregate and tables also hold the KITTI leaderboard's
            metrics under ``"kitti"`` / ``kitti_*`` (`LEADERBOARD_PROTOCOL`: mm and 1/km, the mean of frames).

    Raises:
        InputError: no method, or duplicate labels, a bad executor option or ``units``.
        OutputError: ``out`` cannot be created or written, another run holds it (see
            [`vpp4dc.runs.locks`][vpp4dc.runs.locks]), or a write fails mid-run (e.g. disk full): the run stops,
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
    check_units(units)
    from vpp4dc.runs.executors import make_executor

    runner = make_executor(executor, workers=workers, address=address, num_gpus=gpus_per_worker(methods))
    out = Path(out)
    from vpp4dc.runs.locks import OutputLock

    # One run per folder; taking the lock is also the "is it writable" check, before any work.
    with OutputLock(out, what="vpp4dc evaluate"):
        return _evaluate(samples, methods, out, labels, resume=resume, images=images, progress=progress,
                         total=total, dataset_note=dataset_note, on_frame=on_frame, executor=runner,
                         save_depth=save_depth, batch_size=batch_size, units=units)


def _check_record(path: Path, determinants: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
    """``(record, None)`` when the record at ``path`` was made with ``determinants`` (the
    ``"data"`` part compared only when given); ``(None, what differs)`` when it was made
    otherwise; ``(None, None)`` when it is missing or unreadable."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None, None
    if not isinstance(rec, dict) or not isinstance(rec.get("metrics"), dict):
        return None, None
    old = rec.get("determinants")
    if not isinstance(old, dict):
        return None, "made by an older vpp4dc that recorded no determinants"
    if "data" not in determinants:
        old = {k: v for k, v in old.items() if k != "data"}
    diff = _first_difference(old, determinants)
    return (rec, None) if diff is None else (None, diff)


def reusable_record(path: Path, method: MethodSpec, frame: Any | None = None) -> dict[str, Any] | None:
    """The record at ``path`` when it can stand for ``method`` on ``frame``: readable and made
    with the same [`record_determinants`][vpp4dc.evaluation.runner.record_determinants] (method spec, weights or model file sha256,
    metrics version and, when ``frame`` is given, the frame's data: dataset, reader options,
    hint sampling). Otherwise None: the method runs again. The label alone never makes a
    record reusable, and a record of an older version (no determinants) is recomputed."""
    return _check_record(path, record_determinants(method, frame))[0]


def stale_reason(path: Path, method: MethodSpec, frame: Any | None = None) -> str | None:
    """What differs between the record at ``path`` and ``method`` on ``frame`` (e.g.
    ``"dataset option count: 100 -> 5000"``); None when it can be reused, is missing or
    is unreadable."""
    return _check_record(path, record_determinants(method, frame))[1]


def _read_records(frame_dir: Path, methods: Sequence[MethodSpec], item: Any,
                  weights: dict[str, Any], units: str = "paper") -> list[dict[str, Any]] | None:
    """Every method's reusable record of a frame, or None when one is missing, unreadable or stale."""
    records = []
    identity = None
    for method in methods:
        path = frame_dir / f"{file_safe(method.label)}.json"
        if not path.is_file():
            return None
        identity = identity if identity is not None else frame_identity(item)
        dets = record_determinants(method, weights=weights[method.label], units=units) | {"data": identity}
        rec, _ = _check_record(path, json.loads(json.dumps(dets, sort_keys=True, default=str)))
        if rec is None:
            return None
        records.append(rec)
    return records


@attrs.frozen
class EvalTask:
    """Consecutive frames of [`evaluate`][vpp4dc.evaluation.runner.evaluate], run by an executor's worker (picklable).

    Each item is a tuple of frames (loaders or samples; one frame unless ``evaluate`` got
    ``batch_size > 1``). The worker reads them, runs the methods it has no reusable record of
    (see [`reusable_record`][vpp4dc.evaluation.runner.reusable_record]; a VPP method on the frames of one rig at once, through
    [`run_batch`][vpp4dc.completion.methods.Method.run_batch]), writes pictures, depth maps and
    records (records last: a record on disk means its frame is complete) and returns one
    ``{"frame", "records", "computed", "skipped", "recomputed", "changes", "failure"}`` per
    frame: metrics only, no pixels.
    """

    methods: tuple[MethodSpec, ...]
    out: Path
    resume: bool = True
    images: bool = True
    save_depth: bool = False
    units: str = "paper"

    def setup(self) -> Callable[[Sequence[Any]], list[dict[str, Any]]]:
        """The per-worker function; matchers are built once, on first use."""
        return _EvalWorker(self)


@attrs.define
class _FrameState:
    """One frame while a worker evaluates it."""

    name: str
    folder: Path
    identity: dict[str, Any] = attrs.field(factory=dict)  # frame_identity(): what determined its data
    sample: Any = None
    failure: str | None = None
    records: list[dict[str, Any]] = attrs.field(factory=list)  # reused from disk
    changes: list[str] = attrs.field(factory=list)  # records on disk made otherwise: what differed
    pending: list[tuple[Path, dict[str, Any]]] = attrs.field(factory=list)  # computed, not written yet
    outputs: dict[str, NDArray] = attrs.field(factory=dict)
    completion: Any = None


#: What a method's run gives a frame: ``(depth, completion, seconds, cpu_seconds)`` or the error.
_Outcome = tuple[NDArray, Any, float, float] | Exception


class _EvalWorker:
    def __init__(self, task: EvalTask) -> None:
        self.task = task
        self.methods: dict[str, Method] = {}
        self.weights: dict[str, Any] = {}  # label -> the weights part of its determinants (hashed once)

    def _determinants(self, spec: MethodSpec, frame: _FrameState) -> dict[str, Any]:
        if spec.label not in self.weights:
            self.weights[spec.label] = _weights_key(spec)
        dets = record_determinants(spec, weights=self.weights[spec.label], units=self.task.units) | {
            "data": frame.identity}
        return json.loads(json.dumps(dets, sort_keys=True, default=str))

    def __call__(self, chunk: Sequence[Any]) -> list[dict[str, Any]]:
        frames = [self._open(item) for item in chunk]
        for spec in self.task.methods:
            todo = [f for f in frames if f.failure is None and not self._reuse(f, spec)]
            for frame, outcome in zip(todo, self._compute(spec, [f.sample for f in todo])):
                if isinstance(outcome, Exception):  # this frame failed; its computed records are dropped
                    frame.failure = f"{type(outcome).__name__}: {outcome}"
                    continue
                try:
                    self._record(frame, spec, outcome)
                except InputError as exc:  # metrics that cannot be computed: the frame fails, saying why
                    frame.failure = f"InputError: {exc}"
        return [self._finish(f) for f in frames]

    def _open(self, item: Any) -> _FrameState:
        from vpp4dc.datasets.base import FrameLoader

        frame = _FrameState(file_safe(item.name), self.task.out / "frames" / file_safe(item.name),
                            frame_identity(item))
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
        """Take the frame's record of ``spec`` from disk when it was made with the same
        determinants (True), else False. A record made otherwise is removed with the method's
        pictures (the folder never shows results of other settings) and what differed is noted."""
        path = frame.folder / f"{file_safe(spec.label)}.json"
        if not self.task.resume or not path.exists():
            return False
        old, change = _check_record(path, self._determinants(spec, frame))
        if old is not None:
            frame.records.append(old)
            return True
        if change is not None:
            frame.changes.append(change)
            for stale in (path, frame.folder / f"{file_safe(spec.label)}_depth.png",
                          frame.folder / f"{file_safe(spec.label)}_error.png"):
                stale.unlink(missing_ok=True)
        return False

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
            "determinants": self._determinants(spec, frame),
            "metrics": _metrics(depth, sample, spec.label, self.task.units)
            | {"sparsification": sparsification_record(depth, comp, sample)},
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
                    "recomputed": 0, "changes": frame.changes, "failure": frame.failure}
        for path, rec in frame.pending:
            write_json(path, rec)
        (frame.folder / "error.json").unlink(missing_ok=True)  # a frame that failed before and now works
        return {"frame": frame.name, "records": records + [rec for _, rec in frame.pending],
                "computed": len(frame.pending), "skipped": len(records), "recomputed": len(frame.changes),
                "changes": frame.changes, "failure": None}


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
    units: str = "paper",
) -> EvalSummary:
    """[`evaluate`][vpp4dc.evaluation.runner.evaluate] once the output folder is locked."""
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out / 'frames'}: cannot be created ({exc.strerror or exc})") from None
    for stale in out.rglob(".*.tmp"):  # left by a run that was killed mid-write
        stale.unlink(missing_ok=True)
    if hasattr(samples, "loaders"):  # a dataset reader: load each frame inside its own try
        samples = samples.loaders()  # type: ignore[union-attr]
    items = list(samples)
    if not items:
        raise InputError("no frame to evaluate (an empty dataset, or a limit that keeps none)")
    frames = [file_safe(item.name) for item in items]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise InputError(f"frame names must be unique (after making them file-safe), got duplicates {dup[:5]}")
    run = {"methods": [m.as_dict() for m in methods], "dataset": dataset_note, "metrics_version": METRICS_VERSION,
           "units": units} | ({"leaderboard_protocol": LEADERBOARD_PROTOCOL} if units == "kitti" else {})
    write_json(out / "run.json", run)
    by_frame: dict[int, list[dict[str, Any]]] = {}
    counts = {"computed": 0, "skipped": 0, "recomputed": 0}
    changes: dict[str, None] = {}  # what differed, in order, once each
    failures: dict[int, str] = {}
    todo = (_frames_to_run(out, items, frames, methods, by_frame, counts, units) if resume
            else list(range(len(items))))
    bar = Progress(len(todo), label=f"eval ({executor.describe()})", skipped=len(items) - len(todo)) if progress else None
    from vpp4dc.runs.executors import WorkerFailure

    task = EvalTask(tuple(methods), out, resume=resume, images=images, save_depth=save_depth, units=units)
    chunks = [todo[s:s + batch_size] for s in range(0, len(todo), batch_size)]
    for k, chunk_result in executor.map(task, [tuple(items[i] for i in chunk) for chunk in chunks]):
        for j, i in enumerate(chunks[k]):
            if isinstance(chunk_result, WorkerFailure):
                failures[i] = chunk_result.error
                write_json(out / "frames" / frames[i] / "error.json", {"frame": frames[i], "error": chunk_result.error})
            else:
                result = chunk_result[j]
                by_frame[i] = result["records"]
                for key in counts:
                    counts[key] += result.get(key, 0)
                changes.update(dict.fromkeys(_change_kind(c) for c in result.get("changes", ())))
                if result["failure"] is not None:
                    failures[i] = result["failure"]
            if bar:
                bar.step(frames[i] + (f" recomputed {counts['recomputed']} (settings changed)" if counts["recomputed"] else ""))
            if on_frame:
                on_frame(frames[i])
    if bar:
        bar.close(f"; {counts['recomputed']} record(s) recomputed (settings changed: {'; '.join(list(changes)[:5])})"
                  if counts["recomputed"] else "")
    records = [rec for i in sorted(by_frame) for rec in by_frame[i]]  # frame order, not completion order
    aggregate = _aggregate(records, labels)
    _write_tables(out, records, aggregate)
    plot_sparsification(out / "sparsification.png", records, labels)
    hints = _describe_hints(records)
    write_json(out / "run.json", run | {"hints": hints, "records": counts | {"failed_frames": len(failures)}})
    return EvalSummary(out, frames, counts["computed"], counts["skipped"],
                       {frames[i]: failures[i] for i in sorted(failures)}, aggregate,
                       recomputed=counts["recomputed"], changes=tuple(changes), hints=hints)


def _change_kind(change: str) -> str:
    """One line per kind of change: ``"dataset option count: 100 -> 5000"`` as it stands,
    a hash that differs (each frame's own) as ``"sample data sha256 changed"``."""
    key = change.split(": ", 1)[0]
    return f"{key} changed" if key.endswith("sha256") else change


def _frames_to_run(out: Path, items: list[Any], frames: list[str], methods: Sequence[MethodSpec],
                   by_frame: dict[int, list[dict[str, Any]]], counts: dict[str, int],
                   units: str = "paper") -> list[int]:
    """The indices of the frames to run; a frame whose every record on disk was made with the
    same determinants is not read again (its records go to ``by_frame``, counted as skipped)."""
    weights = {m.label: _weights_key(m) for m in methods}  # a weights file is hashed once
    todo: list[int] = []
    for i, name in enumerate(frames):
        found = _read_records(out / "frames" / name, methods, items[i], weights, units)
        if found is None:
            todo.append(i)
        else:
            by_frame[i] = found
            counts["skipped"] += len(found)
    return todo


def _describe_hints(records: Sequence[dict[str, Any]]) -> str:
    """The hints records hold, in words: ``"100 per frame, random from the ground truth, seed 0"``,
    ``"2741..2802 per frame, the real sparse input"``; ``""`` without records."""
    if not records:
        return ""
    counts = sorted({int(r.get("hints", 0)) for r in records})
    how = set()
    for r in records:
        s = r.get("sampling")
        if not isinstance(s, dict):
            how.add("the real sparse input")
        else:
            source = "a random subset of the real sparse input" if s.get("source") == "sparse" else "from the ground truth"
            how.add(f"{s.get('method')} {source}, seed {s.get('seed')}" if s.get("source") != "sparse"
                    else f"{source}, seed {s.get('seed')}")
    span = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}..{counts[-1]}"
    return f"{span} per frame, {'; '.join(sorted(how))}"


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
        board = [r["metrics"]["kitti"] for r in rows if isinstance(r["metrics"].get("kitti"), dict)]
        if board:  # units="kitti": the devkit's mean, of the per-frame values
            agg[label]["kitti"] = {k: float(np.mean([b[k] for b in board])) for k in LEADERBOARD_KEYS}
        spars = [r["metrics"]["sparsification"] for r in rows if isinstance(r["metrics"].get("sparsification"), dict)]
        if spars:  # AUSE / AURG of the method's confidence and of the hint-distance baseline
            agg[label]["sparsification"] = {k: float(np.mean([s[k] for s in spars])) for k in RECORD_KEYS}
        agg[label]["time"] = {"seconds": float(np.mean([r["seconds"] for r in rows])) if rows else float("nan"),
                              "frames": float(len(rows))}
    return agg


def _write_tables(out: Path, records: list[dict[str, Any]], aggregate: dict[str, Any]) -> None:
    from vpp4dc.io import write_text

    board = bool(records) and all(isinstance(r["metrics"].get("kitti"), dict) for r in records)
    keys = LEADERBOARD_KEYS if board else ()
    board_cols = [f"kitti_{k}{LEADERBOARD_UNITS.get(k, '')}" for k in keys]
    spars = bool(records) and all(isinstance(r["metrics"].get("sparsification"), dict) for r in records)
    board_cols += list(RECORD_KEYS) if spars else []
    cols = ["frame", "method", "hints", "seconds"] + [f"{s}_{k}" for s in SPLITS for k in METRIC_KEYS] + board_cols
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in records:
        w.writerow([r["frame"], r["method"], r["hints"], f"{r['seconds']:.4f}"]
                   + [f"{r['metrics'][s][k]:.6g}" for s in SPLITS for k in METRIC_KEYS]
                   + [f"{r['metrics']['kitti'][k]:.6g}" for k in keys]
                   + [f"{r['metrics']['sparsification'][k]:.6g}" for k in (RECORD_KEYS if spars else ())])
    write_text(out / "metrics_frames.csv", buf.getvalue())
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "frames", "seconds"] + [f"{s}_{k}" for s in SPLITS for k in METRIC_KEYS] + board_cols)
    for label, a in aggregate.items():
        w.writerow([label, int(a["time"]["frames"]), f"{a['time']['seconds']:.4f}"]
                   + [f"{a[s][k]:.6g}" for s in SPLITS for k in METRIC_KEYS]
                   + [f"{a['kitti'][k]:.6g}" if "kitti" in a else "nan" for k in keys]
                   + [f"{a['sparsification'][k]:.6g}" if "sparsification" in a else "nan"
                      for k in (RECORD_KEYS if spars else ())])
    write_text(out / "metrics.csv", buf.getvalue())
    write_json(out / "metrics.json", aggregate)
