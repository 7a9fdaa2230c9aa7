"""Fit the coefficients of ``vpp4dc.completion.confidence.COEFFICIENTS`` on procedural scenes.

Renders random scenes with ``vpp4dc.training.synthetic`` (never an evaluation set), samples
random hints from their depth (5 % of the pixels, or 100 .. 3000 hints), completes each with
VPP + SGM with ``lr_check=True``, and fits one logistic regression per model (``hints``,
``matcher``, ``checked``) to the label "depth within GOOD_REL_ERROR of the truth" on the
pixels that are not hints (for ``hints``, the model of methods without a matcher, the depth
of nearest interpolation of the hints). Prints the coefficients as the Python literal to paste into
``vpp4dc/completion/confidence.py``, and the fit's log-loss.

    python benchmarks/fit_confidence.py [--scenes 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from vpp4dc.completion.baselines import nearest_interpolation
from vpp4dc.completion.confidence import (
    FEATURES,
    GOOD_REL_ERROR,
    confidence_features,
    lr_difference,
    merged_error,
)
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.training.synthetic import generate_scene

PIXELS_PER_FRAME = 6000


def frame_samples(rng: np.random.Generator, height: int, width: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{model: (features (N, F), labels (N,))}`` of one random scene."""
    scene = generate_scene(rng, height, width)
    gt = scene.depth
    valid = np.flatnonzero(gt > 0)
    n = int(0.05 * valid.size) if rng.random() < 0.4 else int(rng.integers(100, 3000))
    pick = rng.choice(valid, size=min(n, valid.size), replace=False)
    sparse = np.zeros_like(gt)
    sparse.flat[pick] = gt.flat[pick]
    z_med = float(np.median(gt[gt > 0]))
    baseline = float(rng.uniform(8, 40)) * z_med / scene.intrinsics.fx
    pipe = Pipeline(rig=VirtualRig(scene.intrinsics, baseline=baseline), matcher="sgm", lr_check=True,
                    seed=int(rng.integers(1 << 30)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = pipe.complete(scene.image, sparse)
    assert out.pair is not None
    mask = sparse > 0
    virtual = (pipe.rig.bf / out.depth).astype(np.float32)
    # the left-right difference the pipeline folded in, recomputed as a feature
    options = {"disparity_range": (float(out.hints.disparity.min()), float(out.hints.disparity.max()))}
    raw = pipe.matcher.compute(out.pair.left, out.pair.right, context=None, **options)
    lr = lr_difference(pipe, out.pair, raw, options)
    feats = {
        "hints": confidence_features(mask),
        "matcher": confidence_features(mask, disparity=virtual, matched=out.valid),
        "checked": confidence_features(mask, disparity=virtual, matched=out.valid,
                                       error=merged_error([lr], mask.shape)),
    }
    with np.errstate(invalid="ignore"):
        good = np.abs(out.depth - gt) <= GOOD_REL_ERROR * gt
        # the hints-only model scores methods without a matcher: fit it on nearest interpolation
        good_nearest = np.abs(nearest_interpolation(sparse) - gt) <= GOOD_REL_ERROR * gt
    sel = np.flatnonzero((gt > 0) & ~mask & np.isfinite(out.depth))
    sel = rng.choice(sel, size=min(PIXELS_PER_FRAME, sel.size), replace=False)
    labels = {"hints": good_nearest, "matcher": good, "checked": good}
    return {k: (f.reshape(f.shape[0], -1)[:, sel].T, labels[k].ravel()[sel].astype(np.float64)) for k, f in feats.items()}


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-3, iters: int = 50) -> tuple[np.ndarray, float]:
    """Newton's method for the L2-regularised logistic regression; ``(coefficients, log-loss)``."""
    w = np.zeros(x.shape[1])
    for _ in range(iters):
        p = 1 / (1 + np.exp(-np.clip(x @ w, -30, 30)))
        grad = x.T @ (p - y) / len(y) + l2 * w
        hess = (x * (p * (1 - p))[:, None]).T @ x / len(y) + l2 * np.eye(len(w))
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    p = np.clip(1 / (1 + np.exp(-x @ w)), 1e-9, 1 - 1e-9)
    return w, float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, nargs=2, default=(192, 256), metavar=("H", "W"))
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    data: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for i in range(args.scenes):
        for k, v in frame_samples(rng, *args.size).items():
            data.setdefault(k, []).append(v)
        print(f"scene {i + 1}/{args.scenes}", flush=True)
    coefficients = {}
    for k, parts in data.items():
        x = np.concatenate([p[0] for p in parts])
        y = np.concatenate([p[1] for p in parts])
        w, loss = fit_logistic(x, y)
        base = float(-(y.mean() * np.log(y.mean()) + (1 - y.mean()) * np.log(1 - y.mean())))
        print(f"{k}: {len(y)} pixels, {y.mean():.1%} good, log-loss {loss:.4f} (constant: {base:.4f}); "
              f"features {FEATURES[:x.shape[1]]}")
        coefficients[k] = tuple(round(float(v), 4) for v in w)
    print("COEFFICIENTS = {")
    for k, v in coefficients.items():
        print(f"    {k!r}: {v},")
    print("}")


if __name__ == "__main__":
    main()
