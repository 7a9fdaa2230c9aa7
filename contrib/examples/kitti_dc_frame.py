"""Complete one KITTI Depth Completion frame and compare with interpolation.

    python contrib/examples/kitti_dc_frame.py FRAME_DIR [--density 0.05] [--matcher sgm]

FRAME_DIR holds ``image.png``, ``groundtruth_depth.png`` (uint16 / 256 m) and
``intrinsics.txt`` (3x3 K). The frame is cut to the benchmark's 1216x352 crop (bottom 352
rows, columns 13..1228) with the principal point moved accordingly. KITTI frames here have
no independent sparse input, so hints are sampled at random from the ground truth (say so
when you quote the numbers).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image
from vpp4dc.evaluation.metrics import depth_metrics
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.matching.registry import create_matcher, create_pattern
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.datasets.hint_sampling import sample_random_hints


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("frame", type=Path)
    p.add_argument("--density", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--matcher", default="sgm")
    p.add_argument("--matcher-options", default='{"num_disparities": 192}')
    p.add_argument("--pattern", default="random")
    p.add_argument("--baseline", type=float, default=0.54)
    args = p.parse_args()

    rgb = read_image(args.frame / "image.png")
    gt = read_depth(args.frame / "groundtruth_depth.png", format="kitti")
    K = Intrinsics.from_matrix(np.loadtxt(args.frame / "intrinsics.txt"))
    top, left = rgb.shape[0] - 352, 13
    rgb, gt = rgb[top:, left : left + 1216], gt[top:, left : left + 1216]
    K = K.cropped(left=left, top=top)

    sparse, sampling = sample_random_hints(gt, density=args.density, seed=args.seed)
    pipe = Pipeline(
        rig=VirtualRig(K, baseline=args.baseline),
        matcher=create_matcher(args.matcher, **json.loads(args.matcher_options)),
        pattern=create_pattern(args.pattern),
    )
    out = pipe.complete(rgb, sparse)
    holes = sparse == 0
    rows = {
        f"VPP + {args.matcher}": out.depth,
        "nearest": nearest_interpolation(sparse),
        "linear": linear_interpolation(sparse),
    }
    print(f"{args.frame.name}: {sampling.count} hints sampled from GT ({sampling.density:.1%}, seed {sampling.seed})")
    for name, pred in rows.items():
        m = depth_metrics(pred, gt, mask=holes)
        print(f"  {name:<14} MAE {m.mae:.3f} m  RMSE {m.rmse:.3f} m  iMAE {m.imae:.2f} 1/km  (non-hint GT pixels)")


if __name__ == "__main__":
    main()
