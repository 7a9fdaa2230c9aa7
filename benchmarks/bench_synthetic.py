"""Cost of the procedural scene generator and of one VPP training sample.

    python benchmarks/bench_synthetic.py [--frames 40] [--size 240 320]

Prints the median and maximum milliseconds per frame of ``generate_scene`` (seeds 0..N-1)
and of the whole training sample (scene + ``VPPAugmentation``) at the same size. Nothing
asserts on time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vpp4dc.training.augmentation import ProceduralSource, VPPAugmentation, sample_rng
from vpp4dc.training.synthetic import generate_scene


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    args = p.parse_args()
    h, w = args.size
    scene, sample = [], []
    src, aug = ProceduralSource(h, w), VPPAugmentation()
    for i in range(args.frames):
        t = time.perf_counter()
        generate_scene(np.random.default_rng(i), h, w)
        scene.append(time.perf_counter() - t)
        rng = sample_rng(0, i)
        t = time.perf_counter()
        image, disparity = src.frame(rng, i)
        aug(rng, image, disparity)
        sample.append(time.perf_counter() - t)
    for name, ts in (("generate_scene", scene), ("scene + VPPAugmentation", sample)):
        ms = 1000 * np.asarray(ts)
        print(f"{name:<26} {w}x{h}: median {np.median(ms):6.1f} ms, max {ms.max():6.1f} ms ({args.frames} frames)")


if __name__ == "__main__":
    main()
