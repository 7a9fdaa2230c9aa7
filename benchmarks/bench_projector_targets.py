"""The projector's performance targets, each as a ratio against the plain implementation.

    python benchmarks/bench_projector_targets.py [--runs 30] [--plot scaling.png] [--no-reference] [--synthetic]

Runs from any folder; stops when the real KITTI-DC frame (``../shared/data`` beside the
checkout, or ``$VPP4DC_DATA``) is missing, unless ``--synthetic`` (then it says so).

Rows (adaptive 5x5 pattern, occlusion handling and left padding on, paper defaults):

1. KITTI-DC 1216x352, 18 000 hints sampled from the real frame's ground truth: steady state
   per frame.
1b. The same frame with 500 hints, and with every ground-truth point (~90 000).
2. Middlebury size 741x500, 500 hints: steady state per frame.
3. A fresh process: interpreter start -> import -> first completed KITTI-DC frame with SGM
   (``Pipeline.complete``), median of 3 fresh processes.
(Batched projection on a GPU, ``vpp4dc_torch.projection.TorchProjector``, was removed in 0.2:
the CPU projector is the one implementation.)

Each row shows the compiled backend (``backend="native"``, on the threads it takes by default,
and on one thread) and the numpy backend (medians of ``--runs`` runs, the three interleaved
run by run), and the plain
implementation (``ReferenceProjector``: loops in Python, the readable oracle; timed once,
it takes seconds) in the same process, absolute ms and ratios. Then a stage breakdown of
row 1 and, with ``--plot``, a scaling plot (time against the number of hints, and against
the image area for a fixed set of hints), with the data as CSV beside it. The machine's load
average is printed at the start and the end. Nothing asserts on time.

The authors' numba projection (occlusion heuristic + bilateral fill + scan projection) is not
part of this repository; the ``authors ms`` column repeats the medians issue 21 measured for it
on the project's 2-core VM (:data:`AUTHORS_MS`), so ``x authors`` is against a documented
figure, not a run in this process: compare it only on that machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_projector as bp  # noqa: E402

from vpp4dc.geometry.hints import Hints  # noqa: E402
from vpp4dc.projection.pattern import AdaptivePattern  # noqa: E402
from vpp4dc.projection.projector import VirtualPatternProjector  # noqa: E402
from vpp4dc.projection.reference_projector import ReferenceProjector  # noqa: E402
from vpp4dc.validation import thread_limit  # noqa: E402


#: Medians (ms) of the authors' numba projection measured in issue 21 on the project's 2-core VM,
#: KITTI-DC 1216x352, adaptive 5x5 pattern, their README's flags (not re-run here).
AUTHORS_MS = {500: 6.1, 18000: 41.4, 90000: 175.0}


def _ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def _backends_ms(hints: Hints, pattern: object, rgb: np.ndarray, runs: int,
                 warmup: int = 3) -> tuple[float, float, float]:
    """``(native ms, native on one thread ms, numpy ms)``: medians of ``runs`` runs of each,
    interleaved (a change in load hits all three)."""
    projectors = [VirtualPatternProjector(backend="native"), VirtualPatternProjector(backend="native", threads=1),
                  VirtualPatternProjector(backend="numpy")]
    times: list[list[float]] = [[], [], []]
    for p in projectors:
        for _ in range(warmup):
            p.project(hints, pattern, rgb, np.random.default_rng(0))
    for _ in range(runs):
        for p, t in zip(projectors, times):
            t0 = time.perf_counter()
            p.project(hints, pattern, rgb, np.random.default_rng(0))
            t.append(time.perf_counter() - t0)
    return tuple(1e3 * statistics.median(t) for t in times)  # type: ignore[return-value]


def _middlebury_case(rgb_a: np.ndarray) -> tuple[np.ndarray, Hints]:
    import cv2

    rgb = cv2.resize(rgb_a, (741, 500), interpolation=cv2.INTER_AREA)
    rng = np.random.default_rng(bp.SEED)
    flat = np.sort(rng.choice(741 * 500, size=500, replace=False))
    y, x = flat // 741, flat % 741
    return rgb, Hints(y=y, x=x, disparity=20.0 + 100.0 * y / 500.0 + rng.uniform(0, 2, 500), shape=(500, 741))


FRESH = textwrap.dedent("""
    import time, sys
    t0 = time.perf_counter()
    import numpy as np
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.projection.pattern import AdaptivePattern
    from vpp4dc.matching.registry import create_matcher
    from vpp4dc.projection.projector import VirtualPatternProjector
    from vpp4dc.geometry.rig import VirtualRig
    sys.path.insert(0, {bench!r})
    import bench_projector as bp
    t_import = time.perf_counter() - t0
    rgb, depth, _ = bp.kitti_frame({synthetic!r})
    sparse = np.where(np.random.default_rng(0).random(depth.shape) < 0.05, depth, 0.0).astype(np.float32)
    t1 = time.perf_counter()
    pipe = Pipeline(rig=VirtualRig(Intrinsics(fx=bp.FOCAL_PX, fy=bp.FOCAL_PX, cx=608.0, cy=176.0), baseline=0.54),
                    matcher=create_matcher("sgm", num_disparities=192), pattern=AdaptivePattern(),
                    projector=VirtualPatternProjector(backend={backend!r}))
    out = pipe.complete(rgb.astype(np.uint8), sparse)
    t_frame = time.perf_counter() - t1
    print(t_import, t_frame, out.timings.get("project", float("nan")), float(np.isfinite(out.depth).mean()))
""")


def _fresh(backend: str, synthetic: bool = False) -> tuple[float, float, float, float]:
    """``(total s from interpreter start, import s, first frame s, projection s)`` of one fresh process."""
    code = FRESH.format(bench=str(ROOT / "benchmarks"), backend=backend, synthetic=synthetic)
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    total = time.perf_counter() - t
    t_import, t_frame, t_proj, _ = (float(v) for v in out.stdout.split())
    return total, t_import, t_frame, t_proj


def _stages(hints: Hints, pattern: AdaptivePattern, rgb: np.ndarray, runs: int) -> list[tuple[str, float]]:
    """Time of each named step of ``VirtualPatternProjector.project`` (compiled backend), ms."""
    import vpp4dc.projection.projector as pj

    proj = VirtualPatternProjector(backend="native")
    weights = np.asarray(pattern.weights(hints, rgb))
    whint, wk = pj.winning_taps(hints, weights, 5, native=True)
    taps = pj.painted_taps(hints, pattern, rgb, np.random.default_rng(0), whint, wk)
    pad_left, hp, wp = pj.pair_padding(taps, hints.shape, 1, pad=True, splat=True)
    rows = (int(hints.y.min()) - 2, min(int(hints.y.max()) + 2, hints.shape[0] - 1))
    out = [
        ("1a pattern.weights (adaptive; compiled lookups)", _ms(lambda: pattern.weights(hints, rgb), runs)),
        ("1b winning taps (compiled)", _ms(lambda: pj.winning_taps(hints, weights, 5, native=True), runs)),
        ("1c positions, values at the taps (rng)",
         _ms(lambda: pj.painted_taps(hints, pattern, rgb, np.random.default_rng(0), whint, wk), runs)),
        ("2 padding", _ms(lambda: pj.pair_padding(taps, hints.shape, 1, pad=True, splat=True), runs)),
        ("3-5 render (compiled; output planes, splat)",
         _ms(lambda: proj.render(taps, len(hints), pad_left, (hp, wp), hints.shape, rows), runs)),
    ]
    full = _ms(lambda: proj.project(hints, pattern, rgb, np.random.default_rng(0)), runs)
    out.append(("rest (project - the above)", full - sum(v for _, v in out)))
    out.append(("project, total", full))
    return out


def _scaling(rgb_a: np.ndarray, depth_a: np.ndarray, runs: int) -> list[tuple[str, float, float, float]]:
    """Rows ``(series, x, native ms, numpy ms)``: hints 1k..50k on the KITTI frame; area x0.25..x4."""
    pattern = AdaptivePattern()
    rows = []
    for n in (1000, 2000, 5000, 10000, 18000, 30000, 50000):
        hints = bp.sample_hints(depth_a, n)
        nat, num = _backends_ms(hints, pattern, rgb_a, runs)
        rows.append(("hints", float(len(hints)), nat, num))
    base = bp.sample_hints(depth_a, 5000)
    h, w = depth_a.shape
    for f in (1, 2, 3, 4):  # the same 5 000 hints in frames of f x f the area... (f x in each side)
        rgb = np.ascontiguousarray(np.pad(rgb_a, ((0, (f - 1) * h), (0, (f - 1) * w), (0, 0)), mode="wrap"))
        hints = Hints(y=base.y, x=base.x, disparity=base.disparity, shape=(f * h, f * w))
        nat, num = _backends_ms(hints, pattern, rgb, runs)
        rows.append(("area", float(f * f * h * w) / 1e6, nat, num))
    return rows


def _plot(rows: list[tuple[str, float, float, float]], path: Path) -> None:
    """Two panels drawn with OpenCV (no plotting library needed): ms against hints and against area."""
    import cv2

    panels = []
    for series, xlabel in (("hints", "hints"), ("area", "image area (Mpx), 5 000 hints")):
        data = [(x, a, b) for s, x, a, b in rows if s == series]
        W, H, m = 520, 360, 60
        img = np.full((H, W, 3), 255, np.uint8)
        xmax = max(d[0] for d in data) * 1.05
        ymax = max(max(d[1], d[2]) for d in data) * 1.1
        def pt(x: float, y: float, xmax: float = xmax, ymax: float = ymax, W: int = W, H: int = H,
               m: int = m) -> tuple[int, int]:
            return int(m + (W - 1.5 * m) * x / xmax), int(H - m - (H - 1.7 * m) * y / ymax)
        cv2.line(img, pt(0, 0), pt(xmax, 0), (0, 0, 0), 1)
        cv2.line(img, pt(0, 0), pt(0, ymax), (0, 0, 0), 1)
        for frac in (0.25, 0.5, 0.75, 1.0):
            y = ymax * frac / 1.1
            cv2.putText(img, f"{y:.0f}", (5, pt(0, y)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
            x = xmax * frac / 1.05
            cv2.putText(img, f"{x:.3g}", (pt(x, 0)[0] - 15, H - m + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        for col, (name, colour) in enumerate((("native", (200, 60, 0)), ("numpy", (0, 0, 200)))):
            pts = [pt(d[0], d[1 + col]) for d in data]
            for p0, p1 in zip(pts, pts[1:]):
                cv2.line(img, p0, p1, colour, 2)
            for p in pts:
                cv2.circle(img, p, 3, colour, -1)
            cv2.putText(img, name, (W - 110, 25 + 18 * col), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1)
        cv2.putText(img, f"ms per frame vs {xlabel}", (m, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
        panels.append(img)
    cv2.imwrite(str(path), np.hstack(panels))
    with open(path.with_suffix(".csv"), "w") as fh:
        fh.write("series,x,native_ms,numpy_ms\n")
        for s, x, a, b in rows:
            fh.write(f"{s},{x:g},{a:.3f},{b:.3f}\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--plot", type=Path, default=None, help="write the scaling plot (PNG) and its CSV here")
    p.add_argument("--no-reference", action="store_true", help="skip the (slow) plain implementation")
    p.add_argument("--fresh-runs", type=int, default=3)
    p.add_argument("--synthetic", action="store_true", help="measure on the synthetic frame (says so)")
    args = p.parse_args(argv)
    print(f"load average at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())}; "
          f"compiled backend {'built' if VirtualPatternProjector().native else 'NOT built'}")
    print(bp.describe_setup())
    rgb_a, depth_a, source = bp.kitti_frame(args.synthetic)
    hints_a = bp.sample_hints(depth_a, bp.N_HINTS)
    rgb_c, hints_c = _middlebury_case(rgb_a)
    pattern = AdaptivePattern()
    copy_ms = _ms(lambda: np.copy(rgb_a), 50)
    print(f"case 1 frame: {source}; baseline np.copy of the 1216x352x3 float32 frame = {copy_ms:.3f} ms")
    print()
    print(f"native: the compiled backend on {VirtualPatternProjector().native and thread_limit()} thread(s) "
          "(the default: the CPUs this process may use); 1 thr: the same on one thread")
    print(f"{'row':<44} {'native ms':>9} {'1 thr ms':>9} {'numpy ms':>9} {'plain ms':>9} {'x plain':>8} {'x numpy':>8}"
          f" {'target':>8} {'authors ms':>10} {'x authors':>9} {'1 thr x authors':>15}")
    hints_all = bp.sample_hints(depth_a, int((depth_a > 0).sum()))
    for label, rgb, hints, target in (("1 KITTI-DC 1216x352, 18k hints", rgb_a, hints_a, "<= 7 ms"),
                                      ("1b KITTI-DC 1216x352, 500 hints", rgb_a, bp.sample_hints(depth_a, 500), "<= 1 ms"),
                                      (f"1b KITTI-DC 1216x352, all {len(hints_all)} GT", rgb_a, hints_all, ""),
                                      ("2 Middlebury 741x500, 500 hints", rgb_c, hints_c, "")):
        nat, one, num = _backends_ms(hints, pattern, rgb, args.runs)
        ref = float("nan")
        if not args.no_reference:
            reference = ReferenceProjector()
            ref = _ms(lambda p=reference, h=hints, r=rgb: p.project(h, pattern, r, np.random.default_rng(0)), 1, warmup=0)
        authors = AUTHORS_MS.get(min(AUTHORS_MS, key=lambda k: abs(k - len(hints)))) if label.startswith("1") else None
        theirs = f"{authors:10.1f} {authors / nat:9.2f} {authors / one:15.2f}" if authors else ""
        print(f"{label:<44} {nat:9.2f} {one:9.2f} {num:9.2f} {ref:9.0f} {ref / nat:8.0f} {num / nat:8.2f} {target:>8} "
              f"{theirs}", flush=True)
    fresh = {b: [_fresh(b, args.synthetic) for _ in range(args.fresh_runs)] for b in ("native", "numpy")}
    med = {b: [statistics.median(v[i] for v in fresh[b]) for i in range(4)] for b in fresh}
    n, u = med["native"], med["numpy"]
    print(f"{'3 fresh process -> first KITTI frame (SGM), s':<44} {n[0]:9.2f} {'':>9} {u[0]:9.2f} {'':>9} {'':>8} "
          f"{u[0] / n[0]:8.2f} {'<= 1.0 s':>8}")
    print(f"    of which: import {n[1]:.2f} s, first frame {n[2]:.2f} s (projection in it {n[3] * 1e3:.1f} ms; numpy "
          f"backend {u[3] * 1e3:.1f} ms), interpreter start and the rest {n[0] - n[1] - n[2]:.2f} s")
    print()
    print("stage breakdown of row 1 (compiled backend):")
    for name, ms in _stages(hints_a, pattern, rgb_a, args.runs):
        print(f"    {name:<46} {ms:7.2f} ms")
    if args.plot:
        rows = _scaling(rgb_a, depth_a, max(5, args.runs // 3))
        _plot(rows, args.plot)
        print(f"\nscaling data ({args.plot.with_suffix('.csv').name}):")
        for s, x, a, b in rows:
            print(f"    {s:<6} {x:>9g}  native {a:7.2f} ms  numpy {b:7.2f} ms")
        print(f"plot written to {args.plot}")
    print(f"load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
