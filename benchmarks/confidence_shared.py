"""AUSE / AURG of the completion confidence on the shared datasets (docs/tuning.md, "Confidence").

For each dataset of ``../shared/data`` (kitti_dc, nyu_v2, middlebury, ddad_like) at 5 % and 500
hints (random from the ground truth, seed 0; DDAD-like: from its LiDAR, the rest the ground truth; as ``vpp4dc eval --density 0.05`` / ``--hints 500``),
completes every frame with VPP + SGM (the ``vpp:sgm:random`` method of ``eval``) and scores
three confidences on the ground-truth pixels that are not hints: the distance to the nearest
hint (the baseline), the combined confidence (``Completion.confidence``) and the combined
confidence with ``lr_check=True``. Prints a markdown table of the means over frames.

    python benchmarks/confidence_shared.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import attrs
import numpy as np

from vpp4dc.completion.confidence import hint_distance_confidence
from vpp4dc.completion.methods import MethodSpec, build_method
from vpp4dc.datasets import open_dataset
from vpp4dc.evaluation.sparsification import sparsification_metrics

DATASETS = ("kitti_dc", "nyu_v2", "middlebury", "ddad_like")
REGIMES = {"5 %": {"density": 0.05}, "500": {"count": 500}}


def frame_scores(method, sample) -> dict[str, dict[str, float]]:  # type: ignore[no-untyped-def]
    """``{confidence: {ause_mae, ...}}`` of one frame, plus the seconds of each run."""
    pipe = method.pipeline(sample.intrinsics, sample.baseline)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        out = pipe.complete(sample.image, sample.sparse_depth)
        t1 = time.perf_counter()
        checked = attrs.evolve(pipe, lr_check=True).complete(sample.image, sample.sparse_depth)
        t2 = time.perf_counter()
    mask = sample.sparse_depth > 0
    holes = ~mask
    scores = {name: sparsification_metrics(out.depth, sample.gt_depth, conf, mask=holes) for name, conf in (
        ("hint distance", hint_distance_confidence(mask)), ("combined", out.confidence),
        ("combined + lr_check", checked.confidence))}
    scores["seconds"] = {"plain": t1 - t0, "lr_check": t2 - t1}
    return scores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--datasets", default=",".join(DATASETS), help="comma-separated (default: all four)")
    args = ap.parse_args()
    method = build_method(MethodSpec.parse("vpp:sgm:random"))
    print("| dataset | hints | frames | confidence | AUSE MAE | AUSE RMSE | AURG MAE | AURG RMSE |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.datasets.split(","):
        root = Path(args.data) / name
        if not root.is_dir():
            print(f"| {name} | (missing: {root}) |")
            continue
        for regime, options in REGIMES.items():
            dataset = open_dataset(str(root), None, **options)
            frames = [frame_scores(method, loader.load()) for loader in dataset.loaders(len(dataset))]
            for conf in ("hint distance", "combined", "combined + lr_check"):
                m = {k: float(np.mean([f[conf][k] for f in frames])) for k in frames[0][conf]}
                print(f"| {name} | {regime} | {len(frames)} | {conf} | {m['ause_mae']:.3f} | {m['ause_rmse']:.3f} "
                      f"| {m['aurg_mae']:.3f} | {m['aurg_rmse']:.3f} |", flush=True)
            secs = {k: float(np.mean([f["seconds"][k] for f in frames])) for k in ("plain", "lr_check")}
            print(f"<!-- {name} {regime}: {secs['plain']:.2f} s per frame, {secs['lr_check']:.2f} s with lr_check -->")


if __name__ == "__main__":
    main()
