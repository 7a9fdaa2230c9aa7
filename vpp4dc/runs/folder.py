"""``vpp4dc complete`` on a whole dataset folder: resumable, through any executor.

Layout of the output folder (every file written atomically):

```text
OUT/<frame>_depth.png        KITTI uint16 depth (m x 256, 0 = no estimate)
OUT/<frame>_depth.npy        float32 depth in metres (0 = no estimate)
OUT/<frame>_depth_color.png  a coloured preview
OUT/<frame>_error.json       only for a frame that failed: its error (removed once it works)
OUT/config.json              what determines the outputs (see [`run_config`][vpp4dc.runs.folder.run_config])
OUT/method.json              the method's spec alone (as before config.json)
OUT/summary.json             the run: frames, computed, skipped, failures, throughput
```

A frame's three outputs are written as one set ([`write_outputs`][vpp4dc.completion.methods.write_outputs]:
temporaries first, then renamed, the preview last), so a frame is complete when its three
outputs exist; a rerun (under the folder lock: temporaries a killed run left are deleted first)
skips complete frames (unless ``overwrite``), recomputes the others and retries failed ones.

The run's configuration (method, weights file hash, matcher distribution and version, vpp4dc
version, the dataset's identity: kind, absolute root and reader options) is recorded in
``config.json`` inside the lock before any frame is computed. A rerun whose configuration
differs refuses, naming each difference (``key: old -> new``), instead of mixing two
configurations' frames; with ``overwrite`` the old outputs of this run's frames are deleted
first (so an interrupted or failing rerun never leaves old-configuration frames beside new
ones), and a folder holding frames this run does not recompute (e.g. a smaller ``--limit``)
is refused. The workers read the frames, write the outputs and return only paths and numbers
to the driver.
"""

from __future__ import annotations

import json
import pickle
import re
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import attrs
import numpy as np

from vpp4dc.completion.methods import (
    MethodSpec,
    build_method,
    file_safe,
    gpus_per_worker,
    output_paths,
    remove_outputs,
    weights_record,
    write_json,
    write_outputs,
)
from vpp4dc.errors import InputError, OutputError
from vpp4dc.runs.progress import Progress

if TYPE_CHECKING:
    from vpp4dc.completion.pipeline import Completion, Pipeline

__all__ = [
    "CONFIG_FILE",
    "METHOD_FILE",
    "CompleteSummary",
    "CompleteTask",
    "PipelineTask",
    "check_run_config",
    "complete_folder",
    "config_differences",
    "output_paths",
    "run_config",
]

#: The record of what determines a folder run's outputs (see :func:`run_config`).
CONFIG_FILE = "config.json"

#: The method's spec alone, as recorded before :data:`CONFIG_FILE` (still written; an old
#: folder with only this file is checked against it).
METHOD_FILE = "method.json"


@attrs.frozen
class CompleteTask:
    """One frame of [`complete_folder`][vpp4dc.runs.folder.complete_folder], run by an executor's worker (picklable).

    Returns ``{"frame", "outputs", "hints", "valid_fraction", "seconds", "failure"}``.
    """

    method: MethodSpec
    out: Path
    submission: Mapping[str, Path] | None = None

    def setup(self) -> Callable[[Any], dict[str, Any]]:
        """Build the matcher (or baseline) once; return ``loader -> result``."""
        method = build_method(self.method)
        return lambda item: _complete_one(method.run, self.out, item, self.submission)


@attrs.frozen
class PipelineTask:
    """One frame of [`complete_folder`][vpp4dc.runs.folder.complete_folder] given a composed
    [`Pipeline`][vpp4dc.completion.pipeline.Pipeline]: each frame is completed with its own
    intrinsics and the pipeline's baseline, direction, matcher and pattern (picklable when the
    pipeline is). Returns what [`CompleteTask`][vpp4dc.runs.folder.CompleteTask] returns."""

    pipeline: Pipeline
    out: Path
    submission: Mapping[str, Path] | None = None

    def setup(self) -> Callable[[Any], dict[str, Any]]:
        """Return ``loader -> result``."""
        pipe = self.pipeline

        def run(sample: Any) -> tuple[Any, Completion]:
            result = pipe.complete(sample.image, sample.sparse_depth, getattr(sample, "intrinsics", None))
            return result.depth, result

        return lambda item: _complete_one(run, self.out, item, self.submission)


def _complete_one(run: Callable[[Any], tuple[Any, Completion | None]], out: Path, item: Any,
                  submission: Mapping[str, Path] | None = None) -> dict[str, Any]:
    from vpp4dc.datasets.base import FrameLoader

    name = file_safe(item.name)
    paths = output_paths(out, name)
    error_file = out / f"{name}_error.json"
    try:
        sample = item.load() if isinstance(item, FrameLoader) else item
        t0 = time.perf_counter()
        depth, completion = run(sample)
        seconds = time.perf_counter() - t0
        if completion is not None:  # no hint left (all dropped or zero): a failure, never an all-zero file
            from vpp4dc.completion.pipeline import require_depth

            require_depth(completion, f"frame {name!r}")
        elif not (np.isfinite(depth) & (depth > 0)).any():  # a baseline with nothing to interpolate
            raise InputError(f"frame {name!r}: no valid depth ({int((sample.sparse_depth > 0).sum())} hints)")
        if submission is not None and name in submission:  # before the set: its preview means "complete"
            from vpp4dc.datasets.kitti_dc_official import write_submission

            write_submission(depth, submission[name], shape=np.shape(sample.sparse_depth))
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


def _matcher_provider(name: str) -> dict[str, str] | None:
    """``{"distribution", "version"}`` of the registered matcher ``name`` (None when unknown)."""
    try:
        from vpp4dc.matching.registry import list_matchers

        for entry in list_matchers():
            if entry.name == name:
                return {"distribution": entry.distribution, "version": entry.version}
    except Exception:  # a broken registry is reported when the matcher is built
        return None
    return None


def run_config(method: MethodSpec, inputs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Everything that determines the outputs of [`complete_folder`][vpp4dc.runs.folder.complete_folder] (JSON values):
    ``method`` (the spec, baseline included), ``weights`` (file name, bytes and sha256 of a
    ``weights`` / ``model`` file; a shipped tag is identified by the matcher's distribution
    version), ``matcher`` (distribution and version), ``vpp4dc`` (the core version) and
    ``inputs`` (e.g. the dataset's identity: kind, absolute root, reader options)."""
    from vpp4dc import __version__

    learned = method.options.get("weights") or method.options.get("model") if method.kind == "vpp" else None
    config = {"method": method.as_json(), "weights": weights_record(learned),
              "matcher": _matcher_provider(method.name) if method.kind == "vpp" else None,
              "vpp4dc": __version__, "inputs": dict(inputs or {})}
    return json.loads(json.dumps(config, sort_keys=True, default=repr))


def _described(value: Any) -> Any:
    """A JSON-able, run-independent description of a pipeline part (its repr without addresses)."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))


def pipeline_config(pipeline: Pipeline, inputs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """[`run_config`][vpp4dc.runs.folder.run_config] of a composed [`Pipeline`][vpp4dc.completion.pipeline.Pipeline]: its
    parts under ``method`` (``kind: "pipeline"``, the matcher's ``name`` and ``options``,
    pattern, projector, baseline in m, direction, seed, fill_holes, fusion; the intrinsics are
    each frame's), the matcher's
    weights / model file, distribution and version, the core version and ``inputs``."""
    from vpp4dc import __version__

    matcher = pipeline.matcher
    options = getattr(matcher, "options", None)
    learned = next((getattr(matcher, k) for k in ("weights", "model") if isinstance(getattr(matcher, k, None), str)),
                   None)
    parts = {"kind": "pipeline", "name": matcher.info.name,
             "options": options if isinstance(options, dict) else _described(matcher),
             "pattern": _described(pipeline.pattern), "projector": _described(pipeline.projector),
             "baseline_m": pipeline.rig.baseline, "direction": pipeline.rig.direction, "seed": int(pipeline.seed),
             "fill_holes": pipeline.fill_holes, "fusion": _described(pipeline.fusion)}
    config = {"method": parts, "weights": weights_record(learned), "matcher": _matcher_provider(matcher.info.name),
              "vpp4dc": __version__, "inputs": dict(inputs or {})}
    return json.loads(json.dumps(config, sort_keys=True, default=repr))


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=repr)
    return text if len(text) <= 80 else text[:77] + "..."


def config_differences(old: Any, new: Any, key: str = "") -> list[str]:
    """``["key: old -> new", ...]`` for every leaf where two JSON records differ (nested keys
    joined by ``.``; a missing key shows as ``(none)``)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new), key=str):
            sub = f"{key}.{k}" if key else str(k)
            if k not in old or k not in new:
                out.append(f"{sub}: {_short(old[k]) if k in old else '(none)'} -> "
                           f"{_short(new[k]) if k in new else '(none)'}")
            else:
                out += config_differences(old[k], new[k], sub)
        return out
    return [] if old == new else [f"{key or '(record)'}: {_short(old)} -> {_short(new)}"]


def _read_record(path: Path) -> tuple[bool, Any]:
    """``(exists, value)``; an unreadable or corrupt file is ``(True, None)``."""
    if not path.exists():
        return False, None
    try:
        return True, json.loads(path.read_text())
    except (OSError, ValueError):
        return True, None


def _frames_present(out: Path) -> set[str]:
    """Frames with any output (or error record) in ``out``."""
    suffixes = [p.name[1:] for p in output_paths(Path(), "x").values()] + ["_error.json"]
    suffixes.sort(key=len, reverse=True)  # _depth_color.png before _depth.png
    found = set()
    for p in out.iterdir():
        for suffix in suffixes:
            if p.name.endswith(suffix) and len(p.name) > len(suffix):
                found.add(p.name[: -len(suffix)])
                break
    return found


def _config_change(out: Path, config: dict[str, Any]) -> list[str]:
    """The differences between ``out``'s record and ``config`` (empty: same, or a new folder)."""
    exists, old = _read_record(out / CONFIG_FILE)
    if exists:
        return config_differences(old, config) if isinstance(old, dict) else [f"{CONFIG_FILE}: unreadable"]
    exists, legacy = _read_record(out / METHOD_FILE)
    if exists:  # written by an older vpp4dc: only the method is known
        return config_differences(legacy, config["method"], "method") if isinstance(legacy, dict) \
            else [f"{METHOD_FILE}: unreadable"]
    done = sorted(f for f in _frames_present(out))
    return [f"{CONFIG_FILE}: (none, yet {len(done)} frames such as {done[0]!r} are there) -> this run"] if done else []


def check_run_config(out: Path, config: dict[str, Any], frames: Sequence[str], *, overwrite: bool) -> list[str]:
    """Compare the record in ``out`` with ``config`` ([`run_config`][vpp4dc.runs.folder.run_config]), then record it
    (``config.json`` and ``method.json``); call it holding ``out``'s lock. Returns the differences.

    A difference refuses unless ``overwrite``; with it, the outputs of ``frames`` made with the
    old configuration are deleted before any is recomputed.

    Raises:
        InputError: the configuration differs and ``overwrite`` is False (the message names each
            difference), or ``overwrite`` with ``out`` holding frames that are not in ``frames``.
    """
    diffs = _config_change(out, config)
    if diffs and not overwrite:
        old = _read_record(out / CONFIG_FILE)[1]
        old_method = old.get("method") if isinstance(old, dict) else _read_record(out / METHOD_FILE)[1]
        what = "configuration"
        if isinstance(old_method, dict) and old_method != config["method"]:
            new = config["method"]
            what = (f"method ({old_method.get('name')!r}, pattern {old_method.get('pattern')!r}; this run: "
                    f"{new['name']!r}, pattern {new['pattern']!r})")
        raise InputError(f"{out} was completed with another {what}: {'; '.join(diffs[:8])}"
                         f"{' ...' if len(diffs) > 8 else ''}. Resuming would mix them; pass --overwrite to "
                         "recompute every frame, or another -o")
    if diffs:
        extra = sorted(_frames_present(out) - set(frames))
        if extra:
            raise InputError(f"{out} holds {len(extra)} frames of another configuration that this run does not "
                             f"recompute ({', '.join(extra[:5])}{', ...' if len(extra) > 5 else ''}): they would be "
                             "mixed with this run's; delete them or choose another -o")
        for frame in frames:  # old-configuration outputs never survive beside new ones
            remove_outputs(output_paths(out, frame))
            (out / f"{frame}_error.json").unlink(missing_ok=True)
    write_json(out / CONFIG_FILE, config)
    write_json(out / METHOD_FILE, config["method"])
    return diffs


@attrs.frozen
class CompleteSummary:
    """What [`complete_folder`][vpp4dc.runs.folder.complete_folder] did.

    Attributes:
        out: the output folder.
        frames: frame names in order.
        computed: frames completed in this run.
        skipped: frames whose outputs were already complete.
        failures: ``{frame: error}`` (also in ``OUT/<frame>_error.json``).
        seconds: wall time of the run (s).
        executor: the executor that ran it, e.g. ``processes x2``.
        submission: ``{"folder", "files", "format"}`` of the benchmark submission written
            beside the outputs, or None.
    """

    out: Path
    frames: list[str]
    computed: int
    skipped: int
    failures: dict[str, str]
    seconds: float
    executor: str
    submission: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """The summary as JSON values (what ``summary.json`` and ``complete`` print)."""
        return {
            "output": str(self.out),
            "frames": len(self.frames),
            "computed": self.computed,
            "skipped": self.skipped,
            "failures": self.failures,
            "seconds": round(self.seconds, 3),
            "frames_per_s": round(self.computed / self.seconds, 3) if self.seconds > 0 else None,
            "executor": self.executor,
        } | ({"submission": self.submission} if self.submission is not None else {})


def _unique_frames(items: Sequence[Any]) -> list[str]:
    """The file-safe frame names of ``items`` (InputError naming duplicates)."""
    frames = [file_safe(item.name) for item in items]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise InputError(f"frame names must be unique (after making them file-safe), got duplicates {dup[:5]}")
    return frames


def _frames_todo(out: Path, frames: Sequence[str], overwrite: bool, targets: Mapping[str, Path] | None) -> list[int]:
    """The frames to compute: all with ``overwrite``, else those missing an output or their submission file."""
    return [i for i, f in enumerate(frames)
            if overwrite or not all(p.is_file() for p in output_paths(out, f).values())
            or (targets is not None and f in targets and not targets[f].is_file())]


def _submission_note(targets: Mapping[str, Path] | None, frames: Sequence[str]) -> dict[str, Any] | None:
    """``{"folder", "files", "format"}`` of the submission files that exist after the run."""
    if targets is None:
        return None
    done = [targets[f] for f in frames if f in targets and targets[f].is_file()]
    folders = sorted({str(p.parent) for p in targets.values()})
    return {"folder": folders[0] if len(folders) == 1 else folders, "files": len(done), "of": len(targets),
            "format": "KITTI depth completion submission: uint16 PNG, depth m x 256 (0 = none), named and "
                      "sized as the inputs; zip the folder's files for the benchmark server"}


def _folder_task(method: Any, out: Path, executor: Any, inputs: Mapping[str, Any] | None,
                 submission: Mapping[str, Path] | None = None) -> tuple[Any, dict[str, Any], float]:
    """``(task, config, GPUs per worker)`` of [`complete_folder`][vpp4dc.runs.folder.complete_folder] for a spec or a pipeline."""
    from vpp4dc.completion.pipeline import Pipeline

    if isinstance(method, Pipeline):
        if executor != "local":
            try:
                pickle.dumps(method)
            except Exception as exc:
                raise InputError(f"complete_folder: the pipeline cannot be sent to {executor!r} workers (it does not "
                                 f"pickle: {type(exc).__name__}: {exc}); use executor='local' or a MethodSpec") from None
        device = str(getattr(method.matcher, "device", ""))
        return (PipelineTask(method, out, submission), pipeline_config(method, inputs),
                1.0 if device.startswith("cuda") else 0.0)
    if not isinstance(method, MethodSpec):
        raise InputError(f"complete_folder: method must be a MethodSpec or a Pipeline, got {type(method).__name__}")
    return CompleteTask(method, out, submission), run_config(method, inputs), gpus_per_worker([method])


def complete_folder(
    loaders: Sequence[Any],
    method: MethodSpec | Pipeline,
    out: str | Path,
    *,
    overwrite: bool = False,
    executor: str | Any = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    on_frame: Callable[[str], None] | None = None,
    inputs: Mapping[str, Any] | None = None,
    submission: Mapping[str, str | Path] | None = None,
) -> CompleteSummary:
    """Complete every frame of a dataset and write ``OUT/<frame>_depth.png|.npy|_color.png``.

    Args:
        loaders: [`FrameLoader`][vpp4dc.datasets.base.FrameLoader] objects (``dataset.loaders()``) or
            samples; frame names must be unique.
        method: a [`MethodSpec`][vpp4dc.completion.methods.MethodSpec] as ``eval`` takes (VPP: ``baseline_m=None`` uses
            each frame's suggested baseline; or a baseline, e.g. ``nearest``), or a composed
            [`Pipeline`][vpp4dc.completion.pipeline.Pipeline] (each frame with its own intrinsics,
            the pipeline's baseline; recorded by [`pipeline_config`][vpp4dc.runs.folder.pipeline_config]; with the
            ``processes`` / ``ray`` executors it must pickle).
        out: output folder (created, locked for the run).
        overwrite: recompute frames whose outputs exist (default: skip them: resume).
        executor: ``"local"``, ``"processes"``, ``"ray"`` or an executor ([`make_executor`][vpp4dc.runs.executors.make_executor]).
        workers: parallel workers of ``processes`` / ``ray``.
        address: ``ray`` only: None (a local instance), ``"auto"`` or ``"ray://HOST:PORT"``.
        progress: print a progress line (frames/s, ETA) and a throughput line on stderr.
        on_frame: called in this process with each frame name as it finishes.
        inputs: what else determines the outputs, recorded in ``config.json`` (``vpp4dc
            complete --input-folder``: the dataset's identity, kind, absolute root, options).
        submission: ``{frame name: .png}`` written as the KITTI benchmark takes them too
            ([`submission_folder`][vpp4dc.datasets.kitti_dc_official.submission_folder]); a frame without its file is incomplete.

    Raises:
        InputError: not a method, duplicate frame names or a bad executor option; ``out``
            was completed with another configuration (see [`check_run_config`][vpp4dc.runs.folder.check_run_config]).
        OutputError: ``out`` cannot be written or another run holds it; a write fails mid-run.
    """
    targets = {file_safe(k): Path(v) for k, v in submission.items()} if submission is not None else None
    task, config, gpus = _folder_task(method, Path(out), executor, inputs, targets)
    from vpp4dc.runs.executors import WorkerFailure, make_executor
    from vpp4dc.runs.locks import OutputLock

    runner = make_executor(executor, workers=workers, address=address, num_gpus=gpus)
    out = Path(out)
    items = list(loaders)
    frames = _unique_frames(items)
    with OutputLock(out, what="vpp4dc complete --input-folder"):
        for stale in out.glob(".*.tmp"):  # left by a run that was killed mid-write
            stale.unlink(missing_ok=True)
        check_run_config(out, config, frames, overwrite=overwrite)
        todo = _frames_todo(out, frames, overwrite, targets)
        bar = Progress(len(todo), label=f"complete ({runner.describe()})", skipped=len(frames) - len(todo)) if progress else None
        failures: dict[int, str] = {}
        computed = 0
        t0 = time.perf_counter()
        for k, result in runner.map(task, [items[i] for i in todo]):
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
                                  {frames[i]: failures[i] for i in sorted(failures)}, seconds, runner.describe(),
                                  _submission_note(targets, frames))
        write_json(out / "summary.json", summary.as_dict())
    return summary
