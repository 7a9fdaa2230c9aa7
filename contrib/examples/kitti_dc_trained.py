"""Complete KITTI DC frames with a `vpp4dc train` run and compare with interpolation.

    python contrib/examples/kitti_dc_trained.py RUN_DIR FRAME_DIR [FRAME_DIR ...] \
        [--checkpoint latest] [--density 0.05] [--baseline 0.54] [--pattern adaptive]

Each FRAME_DIR holds ``image.png``, ``groundtruth_depth.png`` (uint16 / 256 m) and
``intrinsics.txt``; frames are cut to the benchmark's 1216x352 crop as in
``kitti_dc_frame.py``. Hints are sampled at random from the ground truth (say so when you
quote the numbers); errors are on the ground-truth pixels that are not hints.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from vpp4dc_torch.trained import matcher_from_run, run_config

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.io import read_depth, read_image
from vpp4dc.evaluation.metrics import depth_metrics
from vpp4dc.matching.registry import create_pattern
from vpp4dc.datasets.hint_sampling import sample_random_hints


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("frames", type=Path, nargs="+")
    p.add_argument("--checkpoint", default=None, help="a checkpoint file or 'latest' (default: the exported weights)")
    p.add_argument("--density", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", type=float, default=0.54)
    p.add_argument("--pattern", default="adaptive")
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    matcher = matcher_from_run(args.run, checkpoint=args.checkpoint,
                               **({} if args.iters is None else {"iters": args.iters}))
    cfg = run_config(args.run)
    pattern = create_pattern(args.pattern)
    for frame in args.frames:
        rgb = read_image(frame / "image.png")
        gt = read_depth(frame / "groundtruth_depth.png", format="kitti")
        k = Intrinsics.from_matrix(np.loadtxt(frame / "intrinsics.txt"))
        top, left = rgb.shape[0] - 352, 13
        rgb, gt = rgb[top:, left : left + 1216], gt[top:, left : left + 1216]
        k = k.cropped(left=left, top=top)
        sparse, sampling = sample_random_hints(gt, density=args.density, seed=args.seed)
        pipe = Pipeline(rig=VirtualRig(k, baseline=args.baseline), matcher=matcher, pattern=pattern)
        rows = {
            f"trained ({cfg.config}{', init' if cfg.init_from_hints else ''})": pipe.complete(rgb, sparse).depth,
            "nearest": nearest_interpolation(sparse),
            "linear": linear_interpolation(sparse),
        }
        holes = sparse == 0
        print(f"{frame.name}: {sampling.count} hints sampled from GT ({sampling.density:.1%}, seed {sampling.seed})")
        for name, pred in rows.items():
            m = depth_metrics(pred, gt, mask=holes)
            print(f"  {name:<24} MAE {m.mae:.3f} m  RMSE {m.rmse:.3f} m  (non-hint GT pixels)")


if __name__ == "__main__":
    main()
