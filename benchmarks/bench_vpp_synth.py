"""Seconds per frame of the VPP networks (v1 `vpp-synth`, v2 `vpp-synth-v2` or a candidate) on this CPU, in one process.

    python benchmarks/bench_vpp_synth.py [--v2 TAG|RUN_DIR|FILE ...] [--v2-config fast] [--v2-iters 6]
        [--threads 2] [--repeat 3] [--ddad] [--onnx [--v2-onnx TAG|FILE]]

Every row times ``matcher.compute`` (the network only) on the same virtual pair: the KITTI DC
frame of ``../shared/data/kitti_dc`` cut to the benchmark's 1216x352 crop, 5 % of its ground
truth as hints, the adaptive pattern, baseline 0.54 m (``--ddad``: the DDAD-like 1936x1216
frame with its real LiDAR, baseline 0.30 m, one timed run per network since v1 takes minutes
there). VPP + SGM on the same pair is the same-process baseline: each row prints its median
seconds and its ratio to SGM and to v1, so rows compare across machines and loads.

``--onnx`` adds ONNX Runtime rows: v1 by its shipped tag and v2 by ``--v2-onnx`` (default the
shipped tag ``vpp-synth-v2``, or a file of ``vpp4dc export``). ``--v2`` is the shipped tag
``vpp-synth-v2`` (default: its own options), a `vpp4dc train` run folder (its newest
checkpoint; speed does not depend on how far it trained) or a weights file with
``--v2-config`` / ``--v2-iters``; both ``--v2`` and ``--v2-onnx`` repeat, one row each. Nothing asserts on time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def kitti_pair(seed: int = 0) -> tuple[Any, Any, Any]:
    """The KITTI frame's crop, its hints and rig: ``(rgb, sparse, rig)``."""
    from vpp4dc import Intrinsics, VirtualRig, read_depth, read_image
    from vpp4dc.datasets.hint_sampling import sample_random_hints

    frame = sorted(p for p in (SHARED / "kitti_dc").iterdir() if (p / "image.png").is_file())[0]
    rgb = read_image(frame / "image.png")
    gt = read_depth(frame / "groundtruth_depth.png")
    K = Intrinsics.from_matrix(np.loadtxt(frame / "intrinsics.txt"))
    top, left = rgb.shape[0] - 352, 13
    rgb, gt = rgb[top:, left:left + 1216], gt[top:, left:left + 1216]
    K = K.cropped(left=left, top=top)
    sparse, _ = sample_random_hints(gt, density=0.05, seed=seed)
    return rgb, sparse, VirtualRig(K, baseline=0.54)


def ddad_pair() -> tuple[Any, Any, Any]:
    """The first DDAD-like frame, its projected LiDAR as hints, and its rig."""
    from vpp4dc import Intrinsics, VirtualRig, read_depth, read_image

    frame = sorted(p for p in (SHARED / "ddad_like").iterdir() if (p / "projected_lidar_depth.png").is_file())[0]
    rgb = read_image(next(frame.glob("rgb_*.jpg")))
    sparse = read_depth(frame / "projected_lidar_depth.png")
    K = Intrinsics.from_matrix(np.loadtxt(next(frame.glob("K_*.txt"))))
    return rgb, sparse, VirtualRig(K, baseline=0.30)


def time_matcher(matcher: Any, pair: Any, hints: Any, context: Any, repeat: int) -> float:
    kwargs: dict[str, Any] = {}
    if matcher.info.uses_context:
        kwargs["context"] = context
    if matcher.info.uses_hints:
        kwargs["hints"] = hints
    matcher.compute(pair.left, pair.right, **kwargs)  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        matcher.compute(pair.left, pair.right, **kwargs)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--v2", action="append", default=None,
                   help="a shipped tag, a vpp4dc train run folder or a weights file (repeat for several rows; "
                        "default vpp-synth-v2)")
    p.add_argument("--v2-config", default="fast", help="with a weights file: its configuration")
    p.add_argument("--v2-iters", type=int, default=None, help="iterations (default: the tag's, else 6)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--ddad", action="store_true", help="the DDAD-like frame instead of KITTI (one run each)")
    p.add_argument("--onnx", action="store_true",
                   help="also ONNX Runtime rows (vpp4dc-onnx): v1 by its tag, v2 from --v2-onnx")
    p.add_argument("--v2-onnx", action="append", default=None,
                   help="v2 for ONNX Runtime: a shipped tag or an .onnx file (repeatable; default vpp-synth-v2)")
    args = p.parse_args()
    import torch

    from vpp4dc import AdaptivePattern, Pipeline, create_matcher

    torch.set_num_threads(args.threads)
    rgb, sparse, rig = ddad_pair() if args.ddad else kitti_pair()
    repeat = 1 if args.ddad else args.repeat
    v1 = create_matcher("raft-stereo", weights="vpp-synth")
    out = Pipeline(rig=rig, matcher=v1, pattern=AdaptivePattern()).complete(rgb, sparse)
    pair = out.pair
    from vpp4dc.completion.pipeline import hint_map

    hints = hint_map(pair, out.hints)  # what the pipeline hands a matcher with info.uses_hints
    context = pair.pad(np.ascontiguousarray(rgb), mode="edge").astype(np.float32)  # horizontal rig
    rows: list[tuple[str, float]] = []
    sgm = create_matcher("sgm", num_disparities=192 if not args.ddad else 256)
    rows.append(("VPP + SGM (baseline)", time_matcher(sgm, pair, hints, context, repeat)))
    rows.append(("v1 vpp-synth (small, 12 iters)", time_matcher(v1, pair, hints, context, repeat)))
    from vpp4dc_torch.pretrained import get_weights
    from vpp4dc_torch.trained import matcher_from_run

    for spec in args.v2 or ["vpp-synth-v2"]:
        src = Path(spec)
        iters = {} if args.v2_iters is None else {"iters": args.v2_iters}
        if get_weights("raft-stereo", spec) is not None:
            v2 = create_matcher("raft-stereo", weights=spec, **iters)
        elif src.is_dir():
            v2 = matcher_from_run(src, checkpoint="latest", **iters)
        else:
            v2 = create_matcher("raft-stereo", weights=str(src), config=args.v2_config, context_variant=True,
                                normalize=True, init_from_hints=True, **({"iters": 6} | iters))
        rows.append((f"v2 {spec if not src.exists() else v2.config}, {v2.iters} iters",
                     time_matcher(v2, pair, hints, context, repeat)))
    if args.onnx:
        rows.append(("v1 vpp-synth, ONNX Runtime", time_matcher(
            create_matcher("onnx", model="vpp-synth", threads=args.threads), pair, hints, context, repeat)))
        for model in args.v2_onnx or ["vpp-synth-v2"]:
            rows.append((f"v2 {Path(model).name}, ONNX Runtime", time_matcher(
                create_matcher("onnx", model=model, threads=args.threads), pair, hints, context, repeat)))
    base, first = rows[0][1], rows[1][1]
    print(f"frame {pair.left.shape[1]}x{pair.left.shape[0]} (padded pair), torch {torch.__version__}, "
          f"{args.threads} threads, load average {os.getloadavg()[0]:.2f}, median of {repeat}")
    width = max(34, *(len(name) for name, _ in rows))
    print(f"{'network':<{width}} {'s/frame':>8} {'x SGM':>7} {'v1 / this':>9}")
    for name, sec in rows:
        print(f"{name:<{width}} {sec:8.2f} {sec / base:7.1f} {first / sec:9.2f}")


if __name__ == "__main__":
    main()
