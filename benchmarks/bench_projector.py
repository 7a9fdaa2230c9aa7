"""Steady-state cost of ``VirtualPatternProjector.project`` (see benchmarks/README.md).

Run from any folder (the checkout is found from this file's path)::

    python benchmarks/bench_projector.py               # the checked-out vpp4dc
    python benchmarks/bench_projector.py --runs 50     # more runs per case
    python benchmarks/bench_projector.py --synthetic   # a synthetic frame instead (it says so)
    PYTHONPATH=/old python benchmarks/bench_projector.py --package oldcopy  # another copy

Cases (each for ``AdaptivePattern()`` 5x5 and ``RandomPattern()`` 5x5, padding on):

a. a KITTI-DC frame 1216x352 with 18 000 hints (the real frame from
   ``../shared/data/kitti_dc/metric3d_kitti_demo_0000000005/``, or under ``$VPP4DC_DATA``;
   without it the script stops unless ``--synthetic`` asks for a synthetic KITTI-like frame,
   which a warning and the header then name);
b. the same 18 000 hints in a frame of 4x the area (2432x704): the cost should follow the
   hints, not the area;
c. a Middlebury-size frame 741x500 with 500 hints.

Times are medians (and minima) of ``--runs`` runs after warm-up, in ms per frame. Ratios
are against baselines measured in the same process (``np.copy`` of the float32 RGB frame
of case a, and case a itself), so numbers from different machines can be compared. The
last column is the minor page faults per frame (fresh memory the kernel had to map).
Nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]  # the checkout, wherever the script is run from
sys.path.insert(0, str(ROOT))  # benchmark this checkout's vpp4dc, not another installed copy

import vpp4dc  # noqa: E402
from vpp4dc.geometry.hints import Hints  # noqa: E402

#: The shared evaluation data: $VPP4DC_DATA, else ../shared/data beside the checkout.
DATA_DIR = Path(os.environ.get("VPP4DC_DATA", ROOT.parent / "shared" / "data"))
KITTI_DIR = DATA_DIR / "kitti_dc" / "metric3d_kitti_demo_0000000005"
BASELINE_M = 0.54
FOCAL_PX = 707.0493
N_HINTS = 18_000
SEED = 0


def _minor_faults() -> int:
    """Minor page faults of this process so far (0 where ``resource`` is unavailable)."""
    try:
        import resource
    except ImportError:  # Windows
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)


def _time_ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> tuple[float, float, float]:
    """``(median ms, min ms, minor page faults)`` per call, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    faults = _minor_faults()
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times), (_minor_faults() - faults) / runs


def describe_setup() -> str:
    """One line naming what is measured: the vpp4dc imported (its folder), the load average."""
    load = " ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return f"vpp4dc {getattr(vpp4dc, '__version__', '?')} from {Path(vpp4dc.__file__).parent}; load average {load}"


def kitti_frame(synthetic: bool = False) -> tuple[np.ndarray, np.ndarray, str]:
    """``(image (352, 1216, 3) float32 RGB, depth (352, 1216) metres, 0 = none, source)``.

    The real frame: ground truth uint16 / 256 m and RGB, both cropped to the bottom 352 rows
    and columns 13..1228 (the usual KITTI-DC 1216x352 crop). When it is missing the benchmark
    stops (SystemExit naming the folder) unless ``synthetic`` is True: then the synthetic frame
    is used and a warning says so on stderr, so that no figure silently comes from it.
    """
    gt_path, rgb_path = KITTI_DIR / "groundtruth_depth.png", KITTI_DIR / "image.png"
    if not synthetic and gt_path.is_file() and rgb_path.is_file():
        import cv2

        gt = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if gt is not None and bgr is not None:
            rows, cols = slice(-352, None), slice(13, 1229)
            depth = gt[rows, cols].astype(np.float64) / 256.0
            rgb = bgr[rows, cols, ::-1].astype(np.float32)
            return np.ascontiguousarray(rgb), depth, f"real KITTI-DC frame ({KITTI_DIR.name})"
    if not synthetic:
        raise SystemExit(f"the KITTI-DC frame is not at {KITTI_DIR} (set VPP4DC_DATA to the shared data folder); "
                         "pass --synthetic to measure on a synthetic frame instead (its figures are not KITTI's)")
    print("WARNING: SYNTHETIC KITTI-like frame, not the real one: the figures are not comparable to KITTI's",
          file=sys.stderr)
    return (*synthetic_kitti(), "SYNTHETIC KITTI-like frame (as asked)")


def synthetic_kitti(h: int = 352, w: int = 1216) -> tuple[np.ndarray, np.ndarray]:
    """A road scene: ground plane, a few boxes, textured image; LiDAR-like valid depth."""
    rng = np.random.default_rng(SEED)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    horizon = 0.25 * h
    depth = np.where(yy > horizon + 1, 1.65 * FOCAL_PX / np.maximum(yy - horizon, 1.0), 80.0)
    depth = np.minimum(depth, 80.0)
    for _ in range(8):  # boxes (cars, poles) in front of the ground
        x0, y0 = rng.integers(0, w - 100), rng.integers(int(horizon), h - 60)
        bw, bh, z = rng.integers(20, 200), rng.integers(30, 120), rng.uniform(4.0, 30.0)
        box = depth[y0 : y0 + bh, x0 : x0 + bw]
        box[...] = np.minimum(box, z)
    img = 128 + 60 * np.sin(xx / 7.0) * np.cos(yy / 11.0) + rng.normal(0, 20, (h, w))
    img = np.clip(img, 0, 255)
    rgb = np.stack([img, np.roll(img, 3, 1), np.roll(img, 5, 0)], axis=-1).astype(np.float32)
    lidar = rng.random((h, w)) < 0.25  # GT-like density, top rows mostly empty
    lidar &= yy > 0.2 * h
    return rgb, np.where(lidar, depth, 0.0)


def sample_hints(depth: np.ndarray, n: int, shape: tuple[int, int] | None = None) -> Hints:
    ys, xs = np.nonzero(depth > 0)
    pick = np.sort(np.random.default_rng(SEED).choice(ys.size, size=min(n, ys.size), replace=False))
    ys, xs = ys[pick], xs[pick]
    disparity = BASELINE_M * FOCAL_PX / depth[ys, xs]
    return Hints(y=ys, x=xs, disparity=disparity, shape=shape or depth.shape)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=25, help="timed runs per case (>= 20 recommended)")
    parser.add_argument("--synthetic", action="store_true", help="use the synthetic frame for case a")
    parser.add_argument(
        "--package", default="vpp4dc.projection",
        help="package providing .projector and .pattern (e.g. an old copy: --package vpp4dc there)"
    )
    args = parser.parse_args(argv)
    projector_mod = importlib.import_module(f"{args.package}.projector")
    pattern_mod = importlib.import_module(f"{args.package}.pattern")
    projector = projector_mod.VirtualPatternProjector()  # paper defaults, padding on
    patterns = {"adaptive 5x5": pattern_mod.AdaptivePattern(), "random 5x5": pattern_mod.RandomPattern()}

    # case a: the KITTI-size frame, 18 000 hints sampled from its ground truth
    rgb_a, depth_a, source = kitti_frame(args.synthetic)
    hints_a = sample_hints(depth_a, N_HINTS)
    # case b: the same hints in a frame of 4x the area (the image mirrored into the rest, so
    # the adaptive pattern sees a plausible image everywhere)
    h, w = depth_a.shape
    rgb_b = np.ascontiguousarray(np.pad(rgb_a, ((0, h), (0, w), (0, 0)), mode="reflect"))
    hints_b = Hints(y=hints_a.y, x=hints_a.x, disparity=hints_a.disparity, shape=(2 * h, 2 * w))
    # case c: a Middlebury-size frame, 500 hints with Middlebury-like disparities (20..122 px)
    import cv2

    rgb_c = cv2.resize(rgb_a, (741, 500), interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(SEED)
    flat = np.sort(rng.choice(741 * 500, size=500, replace=False))
    yc, xc = flat // 741, flat % 741
    hints_c = Hints(y=yc, x=xc, disparity=20.0 + 100.0 * yc / 500.0 + rng.uniform(0, 2, 500), shape=(500, 741))
    cases = [
        ("a", f"{w}x{h}, {len(hints_a)} hints", rgb_a, hints_a),
        ("b", f"{2 * w}x{2 * h}, {len(hints_b)} hints", rgb_b, hints_b),
        ("c", f"741x500, {len(hints_c)} hints", rgb_c, hints_c),
    ]

    base_ms, _, _ = _time_ms(lambda: np.copy(rgb_a), max(args.runs, 50))
    print(f"vpp4dc projector benchmark ({args.package}); case a: {source}")
    print(describe_setup())
    print(f"baseline: np.copy of the {w}x{h}x3 float32 RGB frame = {base_ms:.3f} ms (median)")
    print(f"median of {args.runs} runs after 3 warm-up runs; 'x copy' and 'x case a' are ratios of medians")
    print()
    header = f"{'pattern':<13} {'case':<4} {'frame':<25} {'ms median':>9} {'ms min':>7} {'x copy':>7} {'x case a':>8} {'faults':>7}"
    print(header)
    print("-" * len(header))
    for pname, pattern in patterns.items():
        ms_a = None
        for label, desc, rgb, hints in cases:

            def run(rgb: np.ndarray = rgb, hints: Hints = hints, pattern: object = pattern) -> object:
                return projector.project(hints, pattern, rgb, np.random.default_rng(SEED))

            ms, ms_min, faults = _time_ms(run, args.runs)
            ms_a = ms if ms_a is None else ms_a
            print(
                f"{pname:<13} {label:<4} {desc:<25} {ms:9.2f} {ms_min:7.2f} {ms / base_ms:7.1f} {ms / ms_a:8.2f} {faults:7.0f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
