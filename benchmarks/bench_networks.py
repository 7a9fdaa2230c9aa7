"""CPU seconds per frame of the torch matchers, beside the official code's figures measured here.

    python benchmarks/bench_networks.py [--repeat 2] [--threads 2]

Weights: the reference checkpoints in ../shared/reference (random weights: speed does not
depend on their values) and the PSMNet KITTI 2015 checkpoint there; networks whose file is
missing are skipped with a message. Each row: median seconds of ``--repeat`` runs after one
warm-up, and the ratio to the official code's figure where one was measured on this
machine (2 threads; RAFT-Stereo default 12 iters ~10 s, realtime 7 iters ~1.7 s, IGEV-Stereo
12 iters ~7.3 s at 1216x256; PSMNet ~7.7 s at 256x512). A same-process baseline (a fixed
float32 matrix product) is timed too, so rows can be compared across machines.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

REF = Path(__file__).resolve().parents[1].parent / "shared" / "reference"

CASES = [
    # (label, matcher name, options, weights file, (H, W), official seconds or None)
    ("raft-stereo default, 12 iters", "raft-stereo", {"iters": 12}, "raftstereo-default.random.pth", (256, 1216), 10.0),
    ("raft-stereo default, 12 iters", "raft-stereo", {"iters": 12}, "raftstereo-default.random.pth", (240, 320), None),
    ("raft-stereo realtime, 7 iters", "raft-stereo", {"iters": 7, "config": "realtime"}, "raftstereo-realtime.random.pth", (256, 1216), 1.7),
    ("raft-stereo realtime, 7 iters", "raft-stereo", {"iters": 7, "config": "realtime"}, "raftstereo-realtime.random.pth", (240, 320), None),
    ("igev-stereo, 12 iters", "igev-stereo", {"iters": 12}, "igev-stereo.random.pth", (256, 1216), 7.3),
    ("igev-stereo, 12 iters", "igev-stereo", {"iters": 12}, "igev-stereo.random.pth", (240, 320), None),
    ("psmnet", "psmnet", {}, "psmnet/psmnet-kitti2015.tar", (256, 512), 7.7),
    ("psmnet", "psmnet", {}, "psmnet/psmnet-kitti2015.tar", (256, 1216), None),
    ("psmnet", "psmnet", {}, "psmnet/psmnet-kitti2015.tar", (240, 320), None),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    import torch

    from vpp4dc.matching.registry import create_matcher, list_matchers

    torch.set_num_threads(args.threads)
    a = torch.randn(1024, 1024)
    t = time.perf_counter()
    for _ in range(20):
        a @ a
    base = (time.perf_counter() - t) / 20
    print(f"torch {torch.__version__}, {args.threads} threads; baseline 1024^2 float32 matmul = {base * 1e3:.2f} ms")
    names = {r.name for r in list_matchers()}
    print(f"{'network':<32} {'size':>9} {'s/frame':>8} {'x official':>10} {'x baseline':>10}")
    g = np.random.default_rng(0)
    for label, name, options, weights, (h, w), official in CASES:
        path = REF / weights
        if name not in names or not path.exists():
            print(f"{label:<32} {w}x{h:>4}  skipped ({'not installed' if name not in names else f'needs {path}'})")
            continue
        m = create_matcher(name, weights=str(path), device="cpu", **options)
        left = g.integers(0, 256, (h, w, 3)).astype(np.float32)
        right = np.roll(left, -8, axis=1)
        ctx = left if m.info.uses_context else None
        m.compute(left, right, context=ctx)  # warm-up (first call at a size is slower)
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            m.compute(left, right, context=ctx)
            times.append(time.perf_counter() - t)
        s = statistics.median(times)
        ratio = f"{s / official:10.2f}" if official else f"{'-':>10}"
        print(f"{label:<32} {w:>4}x{h:<4} {s:8.2f} {ratio} {s / base:10.0f}")


if __name__ == "__main__":
    main()
