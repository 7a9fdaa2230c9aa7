"""The ``vpp4dc`` command line: ``plugins``, ``complete``, ``demo`` (plugins may add more)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vpp4dc import __version__
from vpp4dc.completion.methods import MethodChoice, choice_from_args, json_options
from vpp4dc.errors import InputError, MissingFileError, VPP4DCError


def read_intrinsics(spec: str) -> Any:
    """Intrinsics from a file ([`vpp4dc.io.read_intrinsics`][vpp4dc.io.read_intrinsics]) or from the string ``fx,fy,cx,cy``."""
    from vpp4dc.geometry.camera import Intrinsics

    path = Path(spec)
    if path.exists():
        from vpp4dc.io import read_intrinsics as read_intrinsics_text

        return read_intrinsics_text(path, "--intrinsics")  # a directory, words, NaN: DataFileError naming it
    parts = spec.split(",")
    if len(parts) == 4:
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"--intrinsics: expected fx,fy,cx,cy numbers, got {spec!r}") from None
        return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy)
    raise MissingFileError(f"--intrinsics: {spec!r} is neither an existing file with a 3x3 K nor 'fx,fy,cx,cy'")


def _add_pipeline_options(p: argparse.ArgumentParser, *, baseline_required: bool) -> None:
    p.add_argument("--baseline", type=float, required=baseline_required, default=None,
                   help="virtual baseline in metres (paper: KITTI 0.54, DDAD 0.30, NYU 0.15, VOID 0.10)")
    p.add_argument("--direction", default="right", choices=["right", "left", "below", "above"],
                   help="where the virtual target camera sits (default: right, as in the paper)")
    p.add_argument("--matcher", default=None,
                   help="registered matcher name (see `vpp4dc plugins`; default: the shipped network vpp-synth "
                        "through ONNX Runtime or torch, else sgm with a note)")
    p.add_argument("--matcher-options", default=None, help="JSON object of options of --matcher")
    p.add_argument("--weights", default=None, help="local weights file of a learned matcher (same as the 'weights' option)")
    p.add_argument("--model", default=None,
                   help="local exported model of a runtime matcher, e.g. --matcher onnx (same as the 'model' option)")
    p.add_argument("--pattern", default=None,
                   help="pattern name: random, rgb, adaptive, or a plugin's (default: adaptive for the default "
                        "network, random otherwise)")
    p.add_argument("--pattern-options", default=None, help='JSON object of pattern options, e.g. \'{"patch_size": 5}\'')
    p.add_argument("--fill", type=float, default=0.0, help="grey level 0..255 where nothing is painted")
    p.add_argument("--no-padding", action="store_true", help="do not extend the field of view on the left")
    p.add_argument("--seed", type=int, default=0, help="seed of the random pattern")
    p.add_argument("--fusion", default=None, choices=["linear", "nearest"],
                   help="fill the matcher's holes from this interpolation of the hints (default: nearest estimate)")
    p.add_argument("--fusion-radius", type=float, default=float("inf"),
                   help="with --fusion: also hand pixels farther than this many px from every hint to the interpolation")
    p.add_argument("--ensemble", type=int, default=None, metavar="N",
                   help="test-time ensemble: run N pattern seeds per frame and fuse them by the per-pixel median "
                        "(N times the matcher's time; default 1, see docs/tuning.md)")


def _add_executor_options(p: argparse.ArgumentParser) -> None:
    """``--executor``, ``--workers``, ``--address`` of dataset-scale runs (see docs/scale.md)."""
    p.add_argument("--executor", default="local", choices=["local", "processes", "ray"],
                   help="run frames in this process (local), a pool of worker processes, or Ray actors")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel workers (processes: default all CPUs; ray: default what the cluster holds)")
    p.add_argument("--address", default=None,
                   help="--executor ray: 'auto' or ray://HOST:PORT of an existing cluster (default: a local Ray)")


def _executor_options(args: argparse.Namespace) -> dict[str, Any]:
    return {"executor": args.executor, "workers": args.workers, "address": args.address}


def cmd_plugins(args: argparse.Namespace) -> int:
    from vpp4dc.matching.registry import report

    print(json.dumps(report(), indent=2))
    return 0


def cmd_complete_folder(args: argparse.Namespace) -> int:
    """``complete --input-folder DIR``: every frame of a dataset, resumable, through an executor."""
    from vpp4dc.runs.folder import complete_folder
    from vpp4dc.runs.locks import check_output_outside_inputs

    single = [f"--{k.replace('_', '-')}" for k in ("image", "sparse", "points", "extrinsics", "intrinsics", "focal", "points_unit",
                                                   "ply", "ply_stride", "min_confidence") if getattr(args, k, None) is not None]
    if single:
        raise InputError(f"--input-folder reads images, hints and intrinsics from the dataset; {', '.join(single)} "
                         "apply to a single --image only")
    check_output_outside_inputs(args.output, [args.input_folder])
    method = choice_from_args(args).announce().spec  # option errors before the dataset is scanned
    if method.kind == "baseline":
        from vpp4dc.completion.methods import build_method

        build_method(method)  # an unknown name or option before the dataset is scanned
    dataset, options = _open_dataset(argparse.Namespace(dataset=args.input_folder, kind=args.kind,
                                                        dataset_options=args.dataset_options))
    from vpp4dc.datasets.kitti_dc_official import dataset_submission

    submission, note = dataset_submission(dataset, args.output)  # KITTI selection folders: OUT/submission/
    if note:
        print(note, file=sys.stderr)
    identity = dataset.identity() if hasattr(dataset, "identity") else {
        "kind": type(dataset).__name__, "root": str(Path(args.input_folder).resolve()), "options": options}
    # the run's whole configuration is checked against OUT/config.json inside the folder lock
    summary = complete_folder(dataset.loaders(args.limit), method, args.output, overwrite=args.overwrite,
                              inputs={"dataset": identity}, progress=not args.quiet, submission=submission,
                              **_executor_options(args))
    print(json.dumps(summary.as_dict(), indent=2))
    return 1 if summary.failures and len(summary.failures) == len(summary.frames) else 0


def _check_single_frame_flags(args: argparse.Namespace) -> None:
    if args.image is None:
        raise InputError("give --image (one frame) or --input-folder (a dataset folder)")
    from vpp4dc.completion.methods import MethodSpec

    spec = MethodSpec.parse(args.method) if args.method else None  # a baseline or vpp JSON with baseline_m
    if args.baseline is None and (spec is None or spec.kind == "vpp" and spec.baseline_m is None):
        raise InputError("--baseline: the virtual baseline in metres is needed for a single --image")
    if args.executor != "local" or args.workers is not None or args.address is not None:
        raise InputError("--executor, --workers and --address apply to --input-folder runs")
    if args.kind is not None or args.dataset_options is not None or args.limit is not None:
        raise InputError("--kind, --dataset-options and --limit apply to --input-folder runs")


def _read_single_frame(args: argparse.Namespace, needs_camera: bool = True) -> tuple[np.ndarray, np.ndarray, Any, list[Path]]:
    """``(image, sparse depth (m), intrinsics, input files)`` of ``complete --image``; intrinsics
    None when no flag gives them and nothing needs them (an interpolation baseline on --sparse)."""
    from vpp4dc.geometry.camera import Extrinsics, Intrinsics
    from vpp4dc.geometry.conversions import (
        describe_projection,
        filter_occluded_points,
        project_points,
    )
    from vpp4dc.geometry.units import points_in_metres
    from vpp4dc.io import read_depth, read_image, read_matrix

    image = read_image(args.image)
    h, w = image.shape[:2]
    if args.intrinsics:
        intrinsics = read_intrinsics(args.intrinsics)
    elif args.focal:
        intrinsics = Intrinsics.from_focal(args.focal, w, h)
    elif not needs_camera and args.points is None:
        intrinsics = None
    else:
        raise InputError("give --intrinsics (3x3 K file or fx,fy,cx,cy) or --focal (px)")
    if intrinsics is not None:
        intrinsics.check_image((h, w), f"--intrinsics {args.intrinsics}" if args.intrinsics else "--focal")
    if (args.sparse is None) == (args.points is None):
        raise InputError("give exactly one of --sparse (a sparse depth map) or --points (3-D points)")
    if args.sparse is not None:
        sparse = read_depth(args.sparse, format=args.sparse_format, invalid="error")
        inputs = [Path(args.image), Path(args.sparse)]
    else:
        path = Path(args.points)
        pts = points_in_metres(read_points(path), args.points_unit, f"--points {path}")
        extr = Extrinsics.from_matrix(read_matrix(args.extrinsics, "--extrinsics")) if args.extrinsics else None
        sparse = project_points(pts, intrinsics, (h, w), extr)
        if not sparse.any():
            raise InputError(f"--points {path}: no point lands in the image ({describe_projection(pts, intrinsics, (h, w), extr)}); "
                             "check --extrinsics (camera-from-sensor) and --intrinsics")
        inputs = [Path(args.image), path]
    if args.filter_occluded:
        sparse = filter_occluded_points(sparse)
    return image, sparse, intrinsics, inputs


def _check_single_outputs(paths: dict[str, Path], *, overwrite: bool) -> None:
    """Under the image's lock: refuse outputs that exist (unless ``overwrite``), except those of
    a write that was killed mid-way (they are vpp4dc's: recomputed, with a note); delete that
    write's temporaries."""
    from vpp4dc.completion.methods import outputs_state, remove_leftovers

    state = outputs_state(paths)
    if state == "interrupted":
        print(f"vpp4dc complete: note: replacing the outputs of an interrupted earlier run "
              f"({', '.join(p.name for p in paths.values())})", file=sys.stderr)
        remove_leftovers(paths)
    elif state != "absent" and not overwrite:
        p = next(p for p in paths.values() if p.exists())
        raise InputError(f"output {p} exists; pass --overwrite to replace it")


def cmd_complete(args: argparse.Namespace) -> int:
    """``complete --image``: one frame (``--input-folder``: `cmd_complete_folder`)."""
    if args.input_folder is not None:
        return cmd_complete_folder(args)
    _check_single_frame_flags(args)
    from vpp4dc.completion.methods import build_method, finite_depth, output_paths, write_outputs
    from vpp4dc.visualize import depth_legend
    from vpp4dc.runs.locks import OutputLock, image_lock_name

    choice = choice_from_args(args).announce()  # option errors before any file is read
    if args.min_confidence is not None:
        from vpp4dc.completion.confidence import check_min_confidence

        check_min_confidence(args.min_confidence, "--min-confidence")
    needs_camera = choice.spec.kind == "vpp" or args.ply is not None
    image, sparse, intrinsics, inputs = _read_single_frame(args, needs_camera=needs_camera)
    out = Path(args.output)
    stem = Path(args.image).stem
    paths = output_paths(out, stem)
    resolved_inputs = {p.resolve() for p in inputs}
    for p in paths.values():
        if p.resolve() in resolved_inputs:
            raise InputError(f"output {p} would overwrite an input file; choose another -o")
    ply = _ply_target(args, resolved_inputs | {p.resolve() for p in paths.values()})
    # one run per output stem (other images may share the folder, not a folder run); fails here if unwritable
    with OutputLock(out, what=f"vpp4dc complete {stem}", name=image_lock_name(stem)):
        _check_single_outputs(paths, overwrite=args.overwrite)
        method = build_method(choice.spec, matcher=choice.matcher)
        result = _complete_single(method, image, sparse, intrinsics, args)  # never an all-zero depth file
        written = _confident_depth(result, sparse, args.min_confidence)
        ply_data = _ply_data(args, result, written, image, intrinsics) if ply is not None else None  # before writing
        outputs = write_outputs(paths, written)
        if ply is not None and ply_data is not None:
            from vpp4dc.io import write_bytes

            write_bytes(ply, ply_data[0])
            outputs["ply"] = str(ply)
    summary = {
        "outputs": outputs,
        "method": {"matcher": choice.spec.name, "options": choice.spec.options, "pattern": choice.spec.pattern,
                   "reason": choice.reason} if choice.spec.kind == "vpp" else
                  {"baseline": choice.spec.name, "options": choice.spec.options, "reason": choice.reason},
        "hints": len(result.hints),
        "valid_fraction": float(result.valid.mean()),
        "preview_colors": depth_legend(finite_depth(written)),  # the colour bar of _depth_color.png
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()},
    }
    print(json.dumps(summary, indent=2))
    return 0


def _complete_single(method: Any, image: np.ndarray, sparse: np.ndarray, intrinsics: Any,
                     args: argparse.Namespace) -> Any:
    """One frame through a built method: the [`Completion`][vpp4dc.completion.pipeline.Completion] of a VPP method, or
    for an interpolation baseline an object with its ``depth``, ``valid``, ``hints`` and (empty)
    ``timings``. InputError when there is no valid depth at all."""
    import types

    from vpp4dc.completion.pipeline import require_depth

    depth, result = method.complete(image, sparse, intrinsics, args.baseline)
    if result is not None:
        require_depth(result, f"--image {args.image}")
        return result
    valid = np.isfinite(depth) & (depth > 0)
    ys, xs = np.nonzero(sparse > 0)
    if not valid.any():
        raise InputError(f"--image {args.image}: {method.spec.name} gave no valid depth ({len(ys)} hints)")
    return types.SimpleNamespace(depth=depth, valid=valid, hints=ys, timings={}, confidence=None)


def _confident_depth(result: Any, sparse: np.ndarray, min_confidence: float | None) -> np.ndarray:
    """``result.depth`` with the pixels below ``--min-confidence`` left empty (0) (a baseline's
    confidence from its hints alone); InputError when none is left (never an empty depth file)."""
    from vpp4dc.completion.confidence import confidence_map, threshold_depth

    if min_confidence is None:
        return np.asarray(result.depth)
    conf = getattr(result, "confidence", None)
    if conf is None:
        conf = confidence_map(np.asarray(sparse) > 0, depth=result.depth)
    depth = threshold_depth(result.depth, conf, min_confidence)
    if not (depth > 0).any():
        raise InputError(f"--min-confidence {min_confidence:g}: no pixel is that confident (the highest confidence "
                         f"is {float(np.max(conf)):.3g}); lower it")
    return depth


def _ply_target(args: argparse.Namespace, taken: set[Path]) -> Path | None:
    """The ``--ply`` file of ``complete --image`` (None without it): not an input or another
    output, not an existing file without ``--overwrite``."""
    if args.ply is None:
        if args.ply_stride is not None:
            raise InputError("--ply-stride applies with --ply FILE")
        return None
    ply = Path(args.ply)
    if ply.resolve() in taken:
        raise InputError(f"--ply {ply} would overwrite an input or another output file; choose another name")
    if ply.is_dir():
        raise InputError(f"--ply {ply} is a folder; give a file name such as cloud.ply")
    if ply.exists() and not args.overwrite:
        raise InputError(f"output {ply} exists; pass --overwrite to replace it")
    return ply


def _ply_data(args: argparse.Namespace, result: Any, depth: Any, image: Any, intrinsics: Any) -> tuple[bytes, int]:
    """The PLY bytes of ``complete --ply``: ``depth`` (the written one, after ``--min-confidence``)
    with ``result``'s confidence, in the camera frame or the sensor's with ``--extrinsics``."""
    from vpp4dc.geometry.camera import Extrinsics
    from vpp4dc.io import read_matrix
    from vpp4dc.pointcloud import ply_bytes

    extr = Extrinsics.from_matrix(read_matrix(args.extrinsics, "--extrinsics")) if args.extrinsics else None
    confidence = getattr(result, "confidence", None)
    stride = 1 if args.ply_stride is None else args.ply_stride
    try:
        return ply_bytes(depth, intrinsics, image, confidence, stride=stride, extrinsics=extr)
    except InputError as exc:
        raise InputError(f"--ply {args.ply}: {exc}") from None


def read_points(path: Path) -> np.ndarray:
    """``(N, >=3)`` points from ``.npy`` or ``.npz`` (key ``data``, else the only array), or the
    ``x y z`` of a ``.ply`` point cloud ([`read_ply`][vpp4dc.pointcloud.read_ply]), as stored:
    ``complete`` converts them with ``--points-unit`` (metres by default; integer arrays need it)."""
    if not path.exists():
        raise MissingFileError(f"--points: {path} does not exist")
    if path.suffix.lower() == ".ply":
        from vpp4dc.pointcloud import read_ply

        points = read_ply(path).points
        if len(points) == 0:
            raise InputError(f"--points {path}: the PLY file has no vertex")
        return points
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                key = "data" if "data" in data.files else (data.files[0] if len(data.files) == 1 else None)
                if key is None:
                    raise InputError(f"--points {path}: no 'data' array among {data.files}")
                return np.asarray(data[key])
        return np.asarray(np.load(path, allow_pickle=False))
    except InputError:
        raise
    except Exception as exc:  # numpy's parsers raise many kinds on a corrupt file
        raise InputError(f"--points {path}: could not read points ({type(exc).__name__}: {exc})") from None


def _open_dataset(args: argparse.Namespace, **extra: Any) -> tuple[Any, dict[str, Any]]:
    """The dataset named by ``eval`` / ``sweep`` arguments, with the hint options ``extra``."""
    from vpp4dc.datasets import open_dataset

    options = json_options(args.dataset_options, "dataset")
    options.update(extra)
    return open_dataset(args.dataset, args.kind, **options), options


def _hint_grid(args: argparse.Namespace) -> list[dict[str, Any]]:
    """``--density 0.05,0.01`` / ``--hints 500,1500`` -> one reader option set per value."""
    grid: list[dict[str, Any]] = []
    for flag, key, cast in (("density", "density", float), ("hints", "count", int)):
        text = getattr(args, flag)
        if text is None:
            continue
        try:
            values = [cast(v) for v in str(text).split(",") if v.strip()]
        except ValueError:
            raise InputError(f"--{flag}: expected a number or a comma-separated list, got {text!r}") from None
        grid += [{key: v} for v in values]
    return grid or [{}]


def _check_hints_apply(dataset: Any, hint_options: dict[str, Any]) -> None:
    """Refuse ``--hints`` / ``--density`` that the reader would ignore: its first frame has
    real sparse input that it uses as it is (``sampling`` None). A first frame that cannot be
    read is left to the run (it fails alone, with its message)."""
    if not hint_options or not len(dataset):
        return
    try:
        sample = dataset.load(dataset.names()[0])
    except Exception:  # noqa: BLE001 - reported by the run itself, frame by frame
        return
    if getattr(sample, "sampling", None) is None:
        (key, value), = hint_options.items()
        flag = "--hints" if key == "count" else "--density"
        source = (getattr(sample, "info", None) or {}).get("hints_from", "the dataset's sparse input")
        raise InputError(f"{flag} {value:g}: the frames of {dataset.root} have real sparse input ({source}) that "
                         f"{type(dataset).__name__} uses as it is, so {flag} would be ignored; drop {flag}, or make "
                         "the reader sample hints from the ground truth (e.g. --dataset-options "
                         "'{\"use_velodyne\": false}' for KITTI DC)")


#: The methods ``eval`` runs without ``--method``, after the default method (see
#: :func:`default_eval_methods`).
DEFAULT_EVAL_METHODS = ("vpp:sgm:random", "nearest", "linear", "ip_basic")


def default_eval_methods() -> tuple[MethodChoice, list[Any]]:
    """``eval`` without ``--method``: the default method
    ([`default_method`][vpp4dc.completion.methods.default_method], labelled ``vpp-synth-onnx`` /
    ``vpp-synth-torch``) beside `DEFAULT_EVAL_METHODS` (VPP + SGM and the baselines);
    when the default falls back to SGM, just `DEFAULT_EVAL_METHODS`. Returns the
    choice and the [`MethodSpec`][vpp4dc.completion.methods.MethodSpec] list."""
    from vpp4dc.completion.methods import MethodSpec, default_method

    choice = default_method()
    rest = [MethodSpec.parse(m) for m in DEFAULT_EVAL_METHODS]
    return choice, ([choice.spec] if choice.runtime else []) + rest


def cmd_eval(args: argparse.Namespace) -> int:
    from vpp4dc.completion.methods import MethodSpec
    from vpp4dc.evaluation.report import write_report
    from vpp4dc.evaluation.runner import evaluate
    from vpp4dc.runs.locks import check_output_outside_inputs

    grid = _hint_grid(args)
    check_output_outside_inputs(args.output, [args.dataset])
    if args.method:
        methods = [MethodSpec.parse(m) for m in args.method]
    else:
        choice, methods = default_eval_methods()
        choice.announce()
    results: list[dict[str, Any]] = []
    for hint_options in grid:
        dataset, options = _open_dataset(args, **hint_options)
        _check_hints_apply(dataset, hint_options)
        out = Path(args.output)
        if len(grid) > 1:  # one sub-folder per hint setting, e.g. OUT/count-500
            (key, value), = hint_options.items()
            out = out / f"{key}-{value:g}"
        total = len(dataset) if args.limit is None else min(len(dataset), args.limit)
        samples = dataset.loaders(total)  # frames are read one by one; a bad one fails alone
        note = f"{type(dataset).__name__} at {args.dataset} ({total} frames), options {json.dumps(options)}"
        summary = evaluate(samples, methods, out, resume=not args.no_resume, images=not args.no_images,
                           total=total, dataset_note=note, save_depth=args.save_depth, batch_size=args.batch_size,
                           units=args.units, progress=not args.quiet, **_executor_options(args))
        if not args.no_report:
            write_report(out, title=f"vpp4dc eval: {Path(args.dataset).name}, hints {summary.hints or 'none'}")
        results.append({
            "output": str(summary.out),
            "hints": hint_options,
            "frames": len(summary.frames),
            "computed": summary.computed,
            "skipped": summary.skipped,
            "recomputed": summary.recomputed,
            "changes": list(summary.changes),
            "hints_used": summary.hints,
            "failures": summary.failures,
            "non_hint_mae_m": {k: v["non_hint"]["mae"] for k, v in summary.aggregate.items()},
            "non_hint_rmse_m": {k: v["non_hint"]["rmse"] for k, v in summary.aggregate.items()},
            "sparsification": {k: v["sparsification"] for k, v in summary.aggregate.items() if "sparsification" in v},
        } | (_leaderboard_summary(summary.aggregate) if args.units == "kitti" else {}))
    print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
    failed_all = any(r["failures"] and len(r["failures"]) == r["frames"] for r in results)
    return 1 if failed_all else 0


def _leaderboard_summary(aggregate: dict[str, Any]) -> dict[str, Any]:
    """``eval --units kitti``: the leaderboard's columns per method and how they were scored."""
    from vpp4dc.evaluation.runner import LEADERBOARD_PROTOCOL

    columns = {"mae_mm": "mae", "rmse_mm": "rmse", "imae_1_km": "imae", "irmse_1_km": "irmse", "coverage": "coverage"}
    return {"kitti_leaderboard": {label: {name: a["kitti"][key] for name, key in columns.items()}
                                  for label, a in aggregate.items() if "kitti" in a},
            "kitti_protocol": LEADERBOARD_PROTOCOL}


def cmd_sweep(args: argparse.Namespace) -> int:
    from vpp4dc.evaluation.sweep import run_sweep

    grid = _hint_grid(args)
    if len(grid) > 1:
        raise InputError("sweep: give one --density or --hints value")
    from vpp4dc.runs.locks import check_output_outside_inputs

    check_output_outside_inputs(args.output, [args.dataset])
    dataset, _ = _open_dataset(args, **grid[0])
    _check_hints_apply(dataset, grid[0])
    total = len(dataset) if args.limit is None else min(len(dataset), args.limit)
    samples = dataset.loaders(total)
    baselines = [float(v) for v in args.baselines.split(",")]
    sizes = [int(v) for v in args.sizes.split(",")]
    result = run_sweep(args.sweep, samples, args.output, matcher=args.matcher,
                       options=json_options(args.matcher_options, "matcher"), pattern=args.pattern,
                       baselines=baselines, sizes=sizes, total=total, progress=not args.quiet)
    print((Path(args.output) / "table.md").read_text(), end="")
    return 0 if not result["failures"] else 1


def cmd_demo(args: argparse.Namespace) -> int:
    from vpp4dc.demo import run_demo

    return run_demo(args)


def _add_eval_parsers(sub: Any) -> None:
    """The ``eval`` and ``sweep`` sub-commands."""
    p = sub.add_parser("eval", help="evaluate VPP configurations and baselines on a dataset folder")
    p.add_argument("dataset", help="dataset folder (KITTI DC, NYU, VOID, Middlebury, DDAD-like or the user layout)")
    p.add_argument("--kind", default=None, help="kitti_dc, nyu, void, middlebury, ddad or folder (default: detected)")
    p.add_argument("--dataset-options", default=None, help="JSON object of reader options, e.g. '{\"crop\": \"paper\"}'")
    p.add_argument("--density", default=None,
                   help="fraction of GT pixels sampled as hints; a comma-separated list runs each (OUT/density-X)")
    p.add_argument("--hints", default=None,
                   help="number of hints sampled from the GT (or kept of a folder dataset's real sparse/ points); "
                        "a comma-separated list runs each (OUT/count-N)")
    p.add_argument("--method", action="append", default=None,
                   help="a baseline name (nearest, linear, ip_basic), vpp:MATCHER[:PATTERN], or a JSON object "
                        "(repeatable; default: the default method of `complete`, the shipped network, then "
                        f"{' '.join(DEFAULT_EVAL_METHODS)})")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N frames (N >= 1)")
    p.add_argument("-o", "--output", required=True, help="output folder (a rerun resumes it)")
    p.add_argument("--no-resume", action="store_true", help="recompute records that already exist")
    p.add_argument("--no-images", action="store_true", help="write no per-frame pictures")
    p.add_argument("--no-report", action="store_true", help="write no HTML report")
    p.add_argument("--save-depth", action="store_true",
                   help="also write OUT/depth/<method>/<frame>.png (KITTI uint16) and .npy (float32 m)")
    p.add_argument("--batch-size", type=int, default=1,
                   help="frames a worker takes at once; frames of one size go to a batching matcher together")
    p.add_argument("--units", default="paper", choices=["paper", "kitti"],
                   help="kitti: also score as the KITTI leaderboard does (holes filled by the devkit's interpolation, "
                        "every GT pixel; MAE/RMSE in mm, iMAE/iRMSE in 1/km) beside the paper's metres")
    p.add_argument("-q", "--quiet", action="store_true", help="print no progress (bar or lines) on standard error")
    _add_executor_options(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("sweep", help="the paper's sweeps: virtual baseline (Fig. 6) or patch size x adaptive x padding (Tab. 1)")
    p.add_argument("sweep", choices=["baseline", "patch"])
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--kind", default=None)
    p.add_argument("--dataset-options", default=None)
    p.add_argument("--density", default=None, help="fraction of GT pixels sampled as hints")
    p.add_argument("--hints", default=None, help="number of hints sampled from the GT")
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--matcher", default="sgm")
    p.add_argument("--matcher-options", default=None)
    p.add_argument("--pattern", default="random", help="pattern of the baseline sweep")
    p.add_argument("--baselines", default="0.05,0.1,0.2,0.3,0.54,1.0", help="metres, comma separated")
    p.add_argument("--sizes", default="1,3,5,7", help="patch sizes of the patch sweep")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("-q", "--quiet", action="store_true", help="print no progress (bar or lines) on standard error")
    p.set_defaults(func=cmd_sweep)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vpp4dc", description="Depth completion as virtual stereo (VPP4DC).")
    parser.add_argument("--version", action="version", version=f"vpp4dc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plugins", help="list installed plugins, matchers, patterns and broken plugins (JSON)")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("complete", help="complete one frame (or a dataset folder): RGB + sparse depth -> dense depth")
    p.add_argument("--image", default=None, help="RGB image (PNG/JPG)")
    p.add_argument("--input-folder", default=None,
                   help="complete every frame of this dataset folder instead (writes OUT/<frame>_depth.*; resumable)")
    p.add_argument("--kind", default=None, help="--input-folder: kitti_dc, nyu, void, middlebury, ddad or folder")
    p.add_argument("--dataset-options", default=None, help="--input-folder: JSON object of reader options")
    p.add_argument("--limit", type=int, default=None, help="--input-folder: only the first N frames")
    p.add_argument("--sparse", help="sparse depth map (.png KITTI uint16/256, .npy, .npz, .pfm)")
    p.add_argument("--sparse-format", default=None, choices=["kitti", "mm", "npy", "npz", "pfm"],
                   help="format of --sparse (default: by extension; mm = uint16 millimetres)")
    p.add_argument("--points", help="3-D points (.npy or .npz key 'data', N x >=3 metres, or a .ply point cloud) "
                                    "instead of --sparse")
    p.add_argument("--extrinsics", help="4x4 camera-from-sensor matrix (text) for --points (and the frame of --ply)")
    p.add_argument("--ply", default=None, metavar="FILE",
                   help="also write the completed depth as a coloured point cloud (binary PLY, confidence per vertex; "
                        "camera frame, or the sensor's with --extrinsics)")
    p.add_argument("--ply-stride", type=int, default=None, metavar="N",
                   help="--ply: keep every N-th row and column (default 1)")
    p.add_argument("--points-unit", default=None, choices=["m", "cm", "mm"],
                   help="unit of --points (default: metres for float arrays; integer arrays need it)")
    p.add_argument("--filter-occluded", action="store_true", help="drop LiDAR points seen through foreground (7x7, 1 m)")
    p.add_argument("--focal", type=float, help="focal length in px (principal point at the centre)")
    p.add_argument("--intrinsics", help="3x3 K file or fx,fy,cx,cy")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs (inputs are never replaced)")
    p.add_argument("--method", default=None,
                   help="the whole method, as eval takes it: nearest, linear, ip_basic, vpp:MATCHER[:PATTERN] or a "
                        "JSON object (instead of --matcher, --pattern, ...; --baseline still sets a VPP one's)")
    _add_pipeline_options(p, baseline_required=False)
    p.add_argument("--min-confidence", type=float, default=None, metavar="T",
                   help="leave pixels whose confidence (0..1, Completion.confidence) is below T empty (0)")
    p.add_argument("-q", "--quiet", action="store_true", help="--input-folder: print no progress (bar or lines) on standard error")
    _add_executor_options(p)
    p.set_defaults(func=cmd_complete)

    p = sub.add_parser("demo", help="run the pipeline on the embedded Motorcycle sample and compare with interpolation")
    p.add_argument("--density", type=float, default=0.05, help="fraction of ground-truth pixels used as hints")
    p.add_argument("--hints", type=int, default=None, help="number of hints (instead of --density)")
    p.add_argument("--hint-seed", type=int, default=0, help="seed of the hint sampling")
    p.add_argument("-o", "--output", default=None, help="folder for the depth maps and previews (optional)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    _add_pipeline_options(p, baseline_required=False)
    p.set_defaults(func=cmd_demo)

    _add_eval_parsers(sub)

    from vpp4dc.testing.cli import add_command as add_test_matcher

    add_test_matcher(sub)
    from vpp4dc.plugin_template import add_command as add_new_plugin

    add_new_plugin(sub)

    try:
        from vpp4dc.matching.registry import register_plugin_commands

        register_plugin_commands(sub)  # one plugin at a time; a clashing command name is skipped
    except VPP4DCError as exc:  # a broken plugin must not make the CLI unusable
        print(f"vpp4dc: warning: plugin commands unavailable: {exc}", file=sys.stderr)
    return parser


def format_cli_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                       line: str | None = None) -> str:
    """``warnings.formatwarning`` of the CLI: ``vpp4dc: warning: MESSAGE`` (a ``vpp4dc: `` the
    message starts with is not repeated), without the file, line and source line Python adds."""
    text = str(message)
    text = text[len("vpp4dc: "):] if text.startswith("vpp4dc: ") else text
    return f"vpp4dc: warning: {text}\n"


#: exit code after the reader of stdout went away (``vpp4dc plugins | head``): 128 + SIGPIPE, as a shell reports it
EXIT_BROKEN_PIPE = 141


def _quiet_broken_pipe() -> int:
    """The reader of stdout closed the pipe: stop without a traceback, and point stdout at
    devnull so that the interpreter's final flush does not report it either."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout without a file descriptor (captured)
        pass
    return EXIT_BROKEN_PIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vpp4dc`` command; returns the exit code.

    Warnings print as ``vpp4dc: warning: MESSAGE`` (`format_cli_warning`); a closed stdout
    (``vpp4dc plugins | head``) ends the command quietly with `EXIT_BROKEN_PIPE`.
    """
    import warnings

    previous = warnings.formatwarning
    warnings.formatwarning = format_cli_warning  # type: ignore[assignment]
    try:
        code = _main(argv)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's final flush
        return code
    except BrokenPipeError:
        return _quiet_broken_pipe()
    finally:
        warnings.formatwarning = previous


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        raise
    except (VPP4DCError, FileNotFoundError) as exc:
        print(f"vpp4dc {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except (ValueError, TypeError) as exc:  # option errors raised by matchers and patterns
        print(f"vpp4dc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
