"""Shared helpers of the tuning experiments (``benchmarks/tuning/*.py``).

Data are read from ``../shared/data`` relative to the repository root (the folder holding
``pyproject.toml``); a missing dataset is reported and skipped, never faked. Every frame's
hints are sampled with a fixed seed (0), so reruns give the same numbers.

Regimes:

* ``5pct``: 5 % of the valid ground-truth pixels are hints (KITTI DC, NYU, Middlebury,
  Motorcycle); DDAD-like: 5 % of the projected LiDAR pixels are hints, the other 95 % the
  ground truth (the reader's ``holdout`` default).
* ``500``: 500 hints per frame (DDAD-like: the hold-out fraction that gives 500 hints).

Sizes: KITTI DC benchmark crop 1216x352; NYU paper protocol 304x228; Middlebury as read;
Motorcycle quarter size (741x500, ``vpp4dc.datasets.embedded.motorcycle``); DDAD-like frames 0 and 1
downscaled 2x to 968x608 (hints and ground truth pooled 2x2 keeping the nearest depth, K
scaled), to keep each run short.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import attrs
import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data"

DATASETS = {
    "kitti_dc": "kitti_dc",
    "nyu": "nyu_v2",
    "middlebury": "middlebury",
    "ddad": "ddad_like",
}


def _pool_nearest(depth: np.ndarray, f: int = 2) -> np.ndarray:
    """Downscale a sparse depth map by ``f``: each f x f block keeps its nearest (smallest > 0) depth."""
    h, w = depth.shape
    d = depth[: h - h % f, : w - w % f].reshape(h // f, f, w // f, f).transpose(0, 2, 1, 3).reshape(h // f, w // f, f * f)
    d = np.where(d > 0, d, np.inf).min(axis=2)
    return np.where(np.isfinite(d), d, 0).astype(np.float32)


def _downscale(sample: Any, f: int = 2) -> Any:
    h, w = sample.gt_depth.shape
    img = cv2.resize(sample.image, (w // f, h // f), interpolation=cv2.INTER_AREA)
    return attrs.evolve(
        sample,
        image=np.ascontiguousarray(img),
        sparse_depth=_pool_nearest(sample.sparse_depth, f),
        gt_depth=_pool_nearest(sample.gt_depth, f),
        intrinsics=sample.intrinsics.scaled(1.0 / f),
    )


def missing() -> list[str]:
    """The data folders the experiments want that are not there."""
    out = [str(DATA / sub) for sub in DATASETS.values() if not (DATA / sub).is_dir()]
    return out


def load_samples(regime: str, which: tuple[str, ...] = ("kitti_dc", "nyu", "middlebury", "ddad", "motorcycle")) -> list[tuple[str, Any]]:
    """``[(dataset, sample), ...]`` for ``regime`` ``"5pct"`` or ``"500"``."""
    from vpp4dc.datasets import open_dataset

    if regime not in ("5pct", "500"):
        raise SystemExit(f"regime: expected 5pct or 500, got {regime!r}")
    hint = {"density": 0.05} if regime == "5pct" else {"count": 500}
    out: list[tuple[str, Any]] = []
    for key in which:
        if key == "motorcycle":
            from vpp4dc.datasets.embedded import motorcycle

            try:
                out.append(("motorcycle", motorcycle(**({"count": 500} if regime == "500" else {"density": 0.05}))))
            except Exception as exc:  # scikit-image missing
                print(f"skipping motorcycle: {exc}", file=sys.stderr)
            continue
        path = DATA / DATASETS[key]
        if not path.is_dir():
            print(f"skipping {key}: {path} is missing (expected ../shared/data/{DATASETS[key]} next to the repository)", file=sys.stderr)
            continue
        if key == "kitti_dc":
            ds = open_dataset(path, "kitti_dc", crop="benchmark", **hint)
        elif key == "nyu":
            ds = open_dataset(path, "nyu", protocol="paper", **hint)
        elif key == "middlebury":
            ds = open_dataset(path, "middlebury", **hint)
        else:
            ds = open_dataset(path, "ddad", hint_fraction=0.05)
            names = ds.names()[:2]
            for name in names:
                s = ds.load(name)
                if regime == "500":
                    projected = int((s.sparse_depth > 0).sum() + (s.gt_depth > 0).sum())
                    s = open_dataset(path, "ddad", hint_fraction=min(1.0, 500 / projected)).load(name)
                out.append(("ddad", _downscale(s)))
            continue
        for s in ds:
            out.append((key, s))
    return out


def metrics(depth: np.ndarray, sample: Any) -> dict[str, float]:
    """MAE / RMSE (m) on valid-GT pixels that are not hints (NaN / 0 predictions count as missing)."""
    from vpp4dc.evaluation.metrics import depth_metrics

    m = depth_metrics(np.nan_to_num(depth, nan=0.0), sample.gt_depth, mask=sample.sparse_depth == 0)
    return {"mae": float(m.mae), "rmse": float(m.rmse), "coverage": float(m.coverage)}


class _WideSGM:
    """``SGMMatcher`` with a block larger than its validated 1..11 (for the reference-like 17)."""


def make_matcher(options: dict[str, Any]) -> Any:
    from vpp4dc.matching.registry import create_matcher

    opts = dict(options)
    bs = opts.get("block_size")
    if bs is not None and bs > 11:
        opts["block_size"] = 11
        m = create_matcher("sgm", **opts)
        m._options["block_size"] = int(bs)  # experiment only: OpenCV accepts any odd block
        return m
    return create_matcher("sgm", **opts)


def run_vpp(sample: Any, matcher: Any, pattern: str = "random", pattern_options: dict[str, Any] | None = None, seed: int = 0) -> tuple[Any, float]:
    """The pipeline's Completion (nearest hole filling on) and its seconds."""
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.matching.registry import create_pattern
    from vpp4dc.geometry.rig import VirtualRig

    pipe = Pipeline(
        rig=VirtualRig(sample.intrinsics, baseline=sample.baseline),
        matcher=matcher,
        pattern=create_pattern(pattern, **(pattern_options or {})),
        seed=seed,
    )
    t0 = time.perf_counter()
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = pipe.complete(sample.image, sample.sparse_depth)
    return out, time.perf_counter() - t0


def matcher_depth(out: Any, sample: Any) -> np.ndarray:
    """The matcher's own depth (NaN where it gave no estimate), before any hole filling."""
    bf = sample.baseline * sample.intrinsics.fx
    d = out.disparity
    z = np.full(d.shape, np.nan, np.float32)
    ok = np.isfinite(d) & (d > 0)
    z[ok] = (bf / d[ok].astype(np.float64)).astype(np.float32)
    return z
