"""The whole SGM frame on KITTI-DC, stage by stage, against a reference configuration in the same process.

    python benchmarks/bench_sgm_frame.py [--runs 7] [--hints 18000] [--fresh-runs 3] [--synthetic]

Runs from any folder (it finds the checkout and ``../shared/data`` from its own path, or the
data from ``$VPP4DC_DATA``); stops when the real KITTI-DC frame is missing unless
``--synthetic`` is given (then every line says SYNTHETIC).

Two configurations, run interleaved (reference, current, reference, ...) on the same frame and
hints, the same rig (baseline 0.54 m, f = 707.0493 px), the default pattern (random 5x5):

* **reference**: what ``vpp4dc complete --method vpp:sgm`` did before issue 21, reproduced with
  today's parts: ``SGMMatcher(adapt_range=False)`` (the full 0..191 search) and the numpy
  nearest fill (``nearest_valid_pixel(native=False)``, the pre-issue-21 algorithm);
* **current**: the defaults: the search range from the hints (``adapt_range=True``) and the
  compiled O(pixels) nearest fill.

Both fill the same way (exact nearest, the same ties), so their depth maps differ only where
the narrower search changes SGM's own output. The table gives min and median ms per stage
(``Completion.timings``; the fill timed separately on the same frame) and the ratio of the
medians. Then a fresh process (interpreter start -> import -> first SGM depth of the frame),
``--fresh-runs`` times, median and min in seconds. The load average is printed at the start
and the end: on a shared machine every absolute figure moves with it, the ratios much less.
Nothing asserts on time.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_projector as bp  # noqa: E402

from vpp4dc.completion.baselines import nearest_valid_pixel  # noqa: E402
from vpp4dc.completion.pipeline import Pipeline  # noqa: E402
from vpp4dc.geometry.camera import Intrinsics  # noqa: E402
from vpp4dc.geometry.rig import VirtualRig  # noqa: E402
from vpp4dc.matching.opencv_matchers import SGMMatcher  # noqa: E402

STAGES = ("hints", "project", "match", "fill", "total")


def rig() -> VirtualRig:
    return VirtualRig(Intrinsics(fx=bp.FOCAL_PX, fy=bp.FOCAL_PX, cx=608.0, cy=176.0), baseline=bp.BASELINE_M)


def sparse_depth(depth: np.ndarray, n: int) -> np.ndarray:
    """``(H, W)`` float32 metres: ``n`` ground-truth pixels (fixed seed), 0 elsewhere."""
    ys, xs = np.nonzero(depth > 0)
    pick = np.random.default_rng(bp.SEED).choice(ys.size, size=min(n, ys.size), replace=False)
    out = np.zeros(depth.shape, np.float32)
    out[ys[pick], xs[pick]] = depth[ys[pick], xs[pick]]
    return out


def one_frame(pipe: Pipeline, native_fill: bool, rgb: np.ndarray, sparse: np.ndarray) -> dict[str, float]:
    """Seconds per stage of one frame: the pipeline without its fill, then the fill timed apart."""
    c = pipe.complete(rgb, sparse)
    t = time.perf_counter()
    depth = c.depth  # NaN where the matcher left a hole
    idx = nearest_valid_pixel(c.valid, native=native_fill)
    filled = depth.ravel()[idx].reshape(depth.shape)
    fill = time.perf_counter() - t
    assert np.isfinite(filled).all()
    times = {k: c.timings[k] for k in ("hints", "project", "match")}
    times["fill"] = fill
    times["total"] = c.timings["total"] + fill
    return times


FRESH = textwrap.dedent("""
    import time
    t0 = time.perf_counter()
    import numpy as np
    import vpp4dc
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.geometry.rig import VirtualRig
    from vpp4dc.matching.registry import create_matcher
    t_import = time.perf_counter() - t0
    data = np.load({npz!r})
    rig = VirtualRig(Intrinsics(fx={f!r}, fy={f!r}, cx=608.0, cy=176.0), baseline={b!r})
    out = Pipeline(rig=rig, matcher=create_matcher("sgm")).complete(data["rgb"], data["sparse"])
    assert np.isfinite(out.depth).all()
    print(t_import, time.perf_counter() - t0)
""")


def fresh_process(npz: Path, runs: int) -> list[tuple[float, float, float]]:
    """``(whole process s, import s, import -> first depth s)`` of ``runs`` fresh interpreters."""
    code = FRESH.format(npz=str(npz), f=bp.FOCAL_PX, b=bp.BASELINE_M)
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             cwd=str(npz.parent))
        whole = time.perf_counter() - t
        t_import, t_first = (float(v) for v in res.stdout.split())
        out.append((whole, t_import, t_first))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=7, help="timed frames per configuration (after one warm-up)")
    p.add_argument("--hints", type=int, default=bp.N_HINTS, help="hints sampled from the ground truth")
    p.add_argument("--fresh-runs", type=int, default=3)
    p.add_argument("--synthetic", action="store_true", help="measure on the synthetic frame (says so everywhere)")
    args = p.parse_args(argv)
    print(bp.describe_setup())
    rgb, depth, source = bp.kitti_frame(args.synthetic)
    sparse = sparse_depth(depth, args.hints)
    configs = {
        "reference": (Pipeline(rig=rig(), matcher=SGMMatcher(adapt_range=False), fill_holes=False), False),
        "current": (Pipeline(rig=rig(), matcher=SGMMatcher(), fill_holes=False), True),
    }
    print(f"frame: {source}, {int((sparse > 0).sum())} hints; search range: reference "
          f"{configs['reference'][0].matcher.search_range(None)}, current "  # type: ignore[attr-defined]
          f"{configs['current'][0].matcher.search_range(_hint_range(configs['current'][0], sparse))} "  # type: ignore[attr-defined]
          "(min_disparity, num_disparities)")
    samples: dict[str, list[dict[str, float]]] = {k: [] for k in configs}
    for name, (pipe, native) in configs.items():  # warm-up
        one_frame(pipe, native, rgb, sparse)
    for _ in range(args.runs):
        for name, (pipe, native) in configs.items():
            samples[name].append(one_frame(pipe, native, rgb, sparse))
    print(f"\n{'stage':<9} {'reference min/med ms':>22} {'current min/med ms':>20} {'x faster (medians)':>19}")
    for stage in STAGES:
        ref = [s[stage] * 1e3 for s in samples["reference"]]
        cur = [s[stage] * 1e3 for s in samples["current"]]
        print(f"{stage:<9} {min(ref):10.1f} / {statistics.median(ref):8.1f} {min(cur):9.1f} / {statistics.median(cur):8.1f} "
              f"{statistics.median(ref) / statistics.median(cur):19.2f}")
    if args.fresh_runs:
        with tempfile.TemporaryDirectory() as tmp:  # the frame for the fresh processes (not the repo)
            npz = Path(tmp) / "frame.npz"
            np.savez(npz, rgb=rgb.astype(np.uint8), sparse=sparse)
            runs = fresh_process(npz, args.fresh_runs)
        whole = [r[0] for r in runs]
        print(f"\nfresh process -> first SGM depth (current), {len(runs)} runs: whole process median "
              f"{statistics.median(whole):.2f} s, min {min(whole):.2f} s; import {statistics.median(r[1] for r in runs):.2f} s, "
              f"import -> depth {statistics.median(r[2] for r in runs):.2f} s")
    print(bp.describe_setup().split("; ")[-1] + " (end)")
    return 0


def _hint_range(pipe: Pipeline, sparse: np.ndarray) -> tuple[float, float]:
    d = pipe.hints_from_depth(sparse).disparity
    return float(d.min()), float(d.max())


if __name__ == "__main__":
    raise SystemExit(main())
