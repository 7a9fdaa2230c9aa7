"""``vpp4dc demo``: the whole pipeline on the embedded Motorcycle sample, next to nearest and
linear interpolation of the same hints.

Without ``--matcher`` the demo runs the default method
([`default_method`][vpp4dc.completion.methods.default_method]: the shipped network through ONNX Runtime
or torch) beside VPP + SGM; with neither runtime installed, VPP + SGM alone and a one-line note
on what to install."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.completion.methods import (
    MethodChoice,
    MethodSpec,
    build_method,
    choice_from_args,
    choose_method,
)
from vpp4dc.completion.pipeline import Completion
from vpp4dc.datasets.embedded import (
    MOTORCYCLE_BASELINE,
    MOTORCYCLE_DOFFS,
    MOTORCYCLE_FOCAL,
    Sample,
    motorcycle,
)
from vpp4dc.evaluation.metrics import depth_metrics, disparity_metrics
from vpp4dc.geometry.conversions import depth_to_disparity


def _middlebury_disparity(depth: np.ndarray) -> np.ndarray:
    """Depth (m) -> the Motorcycle pair's own disparity in quarter-size px (``f·B/z - doffs``)."""
    d = depth_to_disparity(depth, MOTORCYCLE_FOCAL, MOTORCYCLE_BASELINE, invalid=np.nan)
    return (d - np.float32(MOTORCYCLE_DOFFS)).astype(np.float32)


#: Width of the method column of the printed table.
_NAME_WIDTH = 34


def _row(name: str, m_all: Any, m_holes: Any, epe: Any) -> str:
    return (
        f"{name:<{_NAME_WIDTH}} {m_all.mae:8.4f} {m_all.rmse:8.4f} {m_holes.mae:8.4f} {m_holes.rmse:8.4f}"
        f" {m_holes.rel * 100:7.2f}% {epe.epe:8.3f} {m_all.coverage * 100:6.1f}%"
    )


def row_label(choice: MethodChoice) -> str:
    """The table row of a VPP method, e.g. ``VPP + vpp-synth (onnx, adaptive)`` for the default
    network, ``VPP + sgm (random)`` otherwise (``, fusion`` when it fuses)."""
    spec: MethodSpec = choice.spec
    name = f"{spec.options.get('model') or spec.options.get('weights')} ({choice.runtime}, " if choice.runtime \
        else f"{spec.name} ("
    return f"VPP + {name}{spec.pattern}{', fusion' if spec.fusion is not None else ''})"


def demo_choices(args: argparse.Namespace) -> list[MethodChoice]:
    """The VPP rows of the demo: the method of the flags (the default method without
    ``--matcher``) and, when that default is the shipped network, VPP + SGM with the same
    other flags beside it. The note of the first (the SGM fallback) is printed on stderr."""
    first = choice_from_args(args, label="demo").announce()
    if first.runtime is None:
        return [first]
    return [first, choose_method({**vars(args), "matcher": "sgm"}, label="demo-sgm")]


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo for parsed CLI ``args`` (see ``vpp4dc demo --help``); returns the exit code."""
    from vpp4dc.completion.pipeline import require_depth

    sample = motorcycle(density=args.density, count=args.hints, seed=args.hint_seed)
    baseline = args.baseline if args.baseline is not None else sample.baseline
    choices = demo_choices(args)
    results: dict[str, Completion] = {}
    for choice in choices:
        pipe = build_method(choice.spec, matcher=choice.matcher).pipeline(sample.intrinsics, baseline)
        results[row_label(choice)] = pipe.complete(sample.image, sample.sparse_depth)
        require_depth(results[row_label(choice)], f"demo {row_label(choice)}")  # never a NaN row with exit 0
    nearest = nearest_interpolation(sample.sparse_depth)
    rows = {label: r.depth for label, r in results.items()}
    rows |= {"nearest interpolation": nearest, "linear interpolation": linear_interpolation(sample.sparse_depth)}
    metrics = _metrics(rows, sample)
    first = next(iter(results))
    assert sample.sampling is not None
    if args.json:
        print(json.dumps({
            "sample": sample.name,
            "hints": {"method": sample.sampling.method, "count": sample.sampling.count,
                      "density": sample.sampling.density, "seed": sample.sampling.seed},
            "baseline_m": baseline,
            "methods": {row_label(c): {"matcher": c.spec.name, "options": c.spec.options, "pattern": c.spec.pattern,
                                       "reason": c.reason} for c in choices},
            "metrics": {k: {s: m.as_dict() for s, m in v.items()} for k, v in metrics.items()},
            "timings_s": results[first].timings,
            "timings_s_by_method": {k: r.timings for k, r in results.items()},
        }, indent=2))
    else:
        _print_table(choices[0], sample, baseline, metrics, results)
    if args.output:
        _write_files(Path(args.output), sample, results[first], nearest, first)
    return 0


def _metrics(rows: dict[str, NDArray[np.float32]], sample: Sample) -> dict[str, dict[str, Any]]:
    """Depth metrics on all GT pixels and on the non-hint ones, and the non-hint EPE, per row."""
    holes = sample.sparse_depth == 0
    gt_disp = _middlebury_disparity(sample.gt_depth)
    return {
        name: {
            "all": depth_metrics(pred, sample.gt_depth),
            "non_hint": depth_metrics(pred, sample.gt_depth, mask=holes),
            "non_hint_disparity_px": disparity_metrics(_middlebury_disparity(pred), gt_disp, mask=holes),
        }
        for name, pred in rows.items()
    }


def _print_table(choice: MethodChoice, sample: Sample, baseline: float, metrics: dict[str, dict[str, Any]],
                 results: dict[str, Completion]) -> None:
    assert sample.sampling is not None
    print(f"sample: {sample.name} ({sample.image.shape[1]}x{sample.image.shape[0]}), ground-truth depth from "
          "scikit-image's Middlebury 2014 disparity")
    print(f"hints: {sample.sampling.count} sampled at random from the ground truth "
          f"({sample.sampling.density * 100:.1f}% of GT pixels, seed {sample.sampling.seed}); "
          f"virtual baseline {baseline:.3f} m, matcher {choice.spec.name}, pattern {choice.spec.pattern} "
          f"({choice.reason})")
    w = _NAME_WIDTH
    print(f"{'method':<{w}} {'MAE all':>8} {'RMSE all':>8} {'MAE hole':>8} {'RMSE hol':>8} {'REL hol':>8}"
          f" {'EPE hol':>8} {'cover':>7}")
    print(f"{'':<{w}} {'(m)':>8} {'(m)':>8} {'(m)':>8} {'(m)':>8} {'':>8} {'(px)':>8}")
    for name, m in metrics.items():
        print(_row(name, m["all"], m["non_hint"], m["non_hint_disparity_px"]))
    for name, result in results.items():
        t = result.timings
        print(f"time, {name}: project {t['project'] * 1e3:.1f} ms, match {t['match'] * 1e3:.1f} ms, "
              f"total {t['total'] * 1e3:.1f} ms")
    print("'hole' = ground-truth pixels that are not hints; EPE in the Motorcycle pair's own disparity (px)")


def _write_files(out: Path, sample: Sample, result: Completion, nearest: NDArray[np.float32], label: str) -> None:
    """``demo_panel.png``, ``virtual_pair.png``, ``vpp_depth.png`` and ``nearest_depth.png`` in ``out``."""
    from vpp4dc.completion.methods import finite_depth, write_outputs
    from vpp4dc.visualize import (
        colorize_depth,
        colorize_error,
        pair_images,
        side_by_side,
    )
    from vpp4dc.io import write_image

    out.mkdir(parents=True, exist_ok=True)
    depth = finite_depth(result.depth)
    write_outputs({"png": out / "vpp_depth.png"}, depth)
    write_outputs({"png": out / "nearest_depth.png"}, nearest)
    vmin, vmax = float(sample.gt_depth[sample.gt_depth > 0].min()), float(sample.gt_depth.max())
    panel = side_by_side(
        [
            sample.image,
            colorize_depth(sample.gt_depth, vmin=vmin, vmax=vmax),
            colorize_depth(depth, vmin=vmin, vmax=vmax),
            colorize_depth(nearest, vmin=vmin, vmax=vmax),
            colorize_error(depth, sample.gt_depth, max_error=0.5),
        ],
        labels=["RGB", "ground truth", label, "nearest", "VPP error (0-0.5 m)"],
    )
    write_image(out / "demo_panel.png", panel)
    if result.pair is not None:
        left, right = pair_images(result.pair)
        write_image(out / "virtual_pair.png", side_by_side([left, right], labels=["virtual left", "virtual right"]))
    print(f"wrote {out}/demo_panel.png, virtual_pair.png, vpp_depth.png, nearest_depth.png")
