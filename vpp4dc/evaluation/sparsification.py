"""Sparsification curves, AUSE and AURG: how well a confidence map orders a depth map's errors.

Remove the least confident pixels step by step (a fraction ``f`` of them, ``f = 0, 1/S, ...,
(S-1)/S``) and compute the error (MAE or RMSE) of the pixels left: the **sparsification
curve**. The **oracle** curve removes the pixels with the largest true error first (the best
any confidence can do); a random confidence keeps the error flat at its full-set value. Both
curves are divided by the full-set error (so every frame counts alike, and the areas have no
unit):

* ``AUSE`` = area between the curve and the oracle's (0 = perfect, lower is better);
* ``AURG`` = area between the random (flat, 1) curve and the curve (> 0: better than
  random, higher is better).

The areas are the means over the ``S`` steps (``f`` in [0, 1)). Ties in confidence are broken
at random with a fixed seed (a confidence that is constant scores as random, ``AURG`` ~ 0).

```pycon
>>> import numpy as np
>>> err = np.array([0.1, 0.2, 0.3, 4.0])
>>> s = sparsification(err, confidence=-err)         # confidence = the oracle
>>> round(s.ause["mae"], 6), s.aurg["mae"] > 0
(0.0, True)

```
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

__all__ = ["RECORD_KEYS", "SPARSIFICATION_KEYS", "STEPS", "Sparsification", "plot_sparsification", "sparsification",
           "sparsification_metrics", "sparsification_record"]

#: Number of removal steps of a curve (fractions 0, 1/STEPS, ..., (STEPS-1)/STEPS removed).
STEPS = 50
#: The keys [`sparsification_metrics`][vpp4dc.evaluation.sparsification.sparsification_metrics] returns.
SPARSIFICATION_KEYS: tuple[str, ...] = ("ause_mae", "ause_rmse", "aurg_mae", "aurg_rmse")
#: The keys of an evaluation record's ``metrics["sparsification"]``
#: ([`sparsification_record`][vpp4dc.evaluation.sparsification.sparsification_record]): the method's confidence, then
#: (``hint_...``) the baseline confidence "distance to the nearest hint".
RECORD_KEYS: tuple[str, ...] = SPARSIFICATION_KEYS + tuple(f"hint_{k}" for k in SPARSIFICATION_KEYS)


@attrs.frozen(eq=False)
class Sparsification:
    """Sparsification of one error map by one confidence.

    Attributes:
        fractions: ``(S,)`` fraction of the pixels removed at each step.
        curves: ``{"mae", "rmse"}`` -> ``(S,)`` error of the pixels left, divided by the
            full-set error.
        oracles: the same, removing the largest true errors first.
        ause: ``{"mae", "rmse"}`` area between curve and oracle (lower is better).
        aurg: ``{"mae", "rmse"}`` area between the random curve (1) and the curve.
        n: number of pixels.
    """

    fractions: NDArray[np.float64]
    curves: dict[str, NDArray[np.float64]]
    oracles: dict[str, NDArray[np.float64]]
    ause: dict[str, float]
    aurg: dict[str, float]
    n: int


def _curves(abs_err: NDArray[np.float64], order: NDArray[np.int64], fractions: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """MAE and RMSE of the pixels left after removing ``fractions`` of them from the end of ``order``."""
    n = abs_err.size
    e = abs_err[order]
    keep = n - np.floor(fractions * n).astype(np.int64)
    c1 = np.cumsum(e)[keep - 1] / keep
    c2 = np.sqrt(np.cumsum(e * e)[keep - 1] / keep)
    return {"mae": c1, "rmse": c2}


def sparsification(error: Any, confidence: Any, *, steps: int = STEPS, seed: int = 0) -> Sparsification:
    """Sparsification curves and their areas for ``error`` ordered by ``confidence``.

    Args:
        error: the per-pixel errors (any shape; metres, or any unit: the curves are relative),
            every value finite.
        confidence: the same shape, higher = more trustworthy (removed last), finite.
        steps: number of removal steps ``S`` (>= 2).
        seed: seed of the random tie-breaking.

    Raises:
        InputError: shapes differ, no pixel, a non-finite value, or ``steps < 2``.
    """
    err = np.abs(np.asarray(error, dtype=np.float64)).ravel()
    conf = np.asarray(confidence, dtype=np.float64)
    if conf.shape != np.shape(error):
        raise InputError(f"sparsification: confidence {conf.shape} and error {np.shape(error)} differ in shape")
    conf = conf.ravel()
    if err.size == 0:
        raise InputError("sparsification: no pixel to evaluate")
    if not (np.isfinite(err).all() and np.isfinite(conf).all()):
        raise InputError("sparsification: error and confidence must be finite everywhere (select the valid pixels)")
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 2:
        raise InputError(f"sparsification: steps must be an integer >= 2, got {steps!r}")
    fractions = np.arange(steps, dtype=np.float64) / steps
    perm = np.random.default_rng(seed).permutation(err.size)
    by_conf = perm[np.argsort(-conf[perm], kind="stable")]
    curves = _curves(err, by_conf, fractions)
    oracles = _curves(err, np.argsort(err, kind="stable"), fractions)
    ause, aurg = {}, {}
    for key in ("mae", "rmse"):
        full = curves[key][0]
        scale = 1.0 / full if full > 0 else 0.0  # an error-free map: every curve is 0
        curves[key] = curves[key] * scale
        oracles[key] = oracles[key] * scale
        ause[key] = float(np.mean(curves[key] - oracles[key]))
        aurg[key] = float(np.mean((1.0 if full > 0 else 0.0) - curves[key]))
    return Sparsification(fractions, curves, oracles, ause, aurg, int(err.size))


def _selected(depth: Any, gt_depth: Any, confidence: Any, mask: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(error, confidence)`` of the evaluated pixels (see `sparsification_metrics`)."""
    d = np.asarray(depth, dtype=np.float64)
    gt = np.asarray(gt_depth, dtype=np.float64)
    c = np.asarray(confidence, dtype=np.float64)
    if not (d.shape == gt.shape == c.shape) or d.ndim != 2:
        raise InputError(f"sparsification_metrics: depth {d.shape}, gt_depth {gt.shape} and confidence {c.shape} "
                         "must be (H, W) arrays of one shape")
    sel = np.isfinite(gt) & (gt > 0)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != d.shape:
            raise InputError(f"sparsification_metrics: mask {m.shape} differs from depth {d.shape}")
        sel &= m
    if not sel.any():
        raise InputError("sparsification_metrics: no pixel with valid ground truth to evaluate")
    est = np.where(np.isfinite(d) & (d > 0), d, 0.0)[sel]
    return est - gt[sel], np.nan_to_num(c[sel], nan=0.0, posinf=1.0, neginf=0.0)


def _flat(s: Sparsification) -> dict[str, float]:
    return {"ause_mae": s.ause["mae"], "ause_rmse": s.ause["rmse"], "aurg_mae": s.aurg["mae"], "aurg_rmse": s.aurg["rmse"]}


def sparsification_metrics(depth: Any, gt_depth: Any, confidence: Any, mask: Any = None) -> dict[str, float]:
    """``{"ause_mae", "ause_rmse", "aurg_mae", "aurg_rmse"}`` of a depth map and its confidence.

    Args:
        depth: ``(H, W)`` estimated depth in metres.
        gt_depth: ``(H, W)`` ground truth in metres (valid where finite and > 0).
        confidence: ``(H, W)`` confidence, higher = more trustworthy.
        mask: optional ``(H, W)`` bool, the pixels to evaluate (e.g. ``sparse_depth == 0``).

    Evaluated where the ground truth is valid and ``mask`` is True; a pixel without a finite
    depth > 0 counts with the error of depth 0 (it is as wrong as a missing estimate is) and
    its confidence as given (NaN as 0).

    Raises:
        InputError: shapes differ, or no pixel to evaluate.
    """
    return _flat(sparsification(*_selected(depth, gt_depth, confidence, mask)))


def sparsification_record(depth: Any, completion: Any, sample: Any) -> dict[str, Any]:
    """``{key: value for key in RECORD_KEYS}`` of one evaluated frame, on the ground-truth
    pixels that are not hints (the eval split ``non_hint``), and the MAE curves for
    [`plot_sparsification`][vpp4dc.evaluation.sparsification.plot_sparsification]: ``curve_mae``, ``oracle_mae`` and ``hint_curve_mae``
    (`STEPS` values each).

    Args:
        depth: ``(H, W)`` the method's depth in metres.
        completion: its [`Completion`][vpp4dc.completion.pipeline.Completion] (its ``confidence`` is used), or None for a
            method without one (an interpolation baseline): then the hints-only model of
            [`confidence_map`][vpp4dc.completion.confidence.confidence_map].
        sample: the frame (``sparse_depth``, ``gt_depth``, ``(H, W)`` metres).
    """
    from vpp4dc.completion.confidence import confidence_map, hint_distance_confidence

    mask = np.asarray(sample.sparse_depth) > 0
    conf = getattr(completion, "confidence", None)
    if conf is None or np.shape(conf) != mask.shape:
        conf = confidence_map(mask, depth=depth)
    ours = sparsification(*_selected(depth, sample.gt_depth, conf, ~mask))
    base = sparsification(*_selected(depth, sample.gt_depth, hint_distance_confidence(mask), ~mask))
    curves = {"curve_mae": ours.curves["mae"].tolist(), "oracle_mae": ours.oracles["mae"].tolist(),
              "hint_curve_mae": base.curves["mae"].tolist()}
    return _flat(ours) | {f"hint_{k}": v for k, v in _flat(base).items()} | curves


#: BGR colours of the methods' lines in [`plot_sparsification`][vpp4dc.evaluation.sparsification.plot_sparsification] (cycled).
_COLOURS = [(180, 80, 30), (40, 120, 230), (60, 160, 60), (40, 40, 200), (160, 60, 160), (30, 160, 200), (90, 90, 90)]


def plot_sparsification(path: Any, records: Sequence[dict[str, Any]], labels: Sequence[str]) -> Any:
    """Write the mean sparsification curves (MAE, relative to the full set) of each method in
    ``labels`` over its ``records`` as a PNG (OpenCV drawing): solid = the method's
    confidence, dashed = distance to the nearest hint, thin grey = the oracle. Returns the
    path, or None when no record holds curves."""
    import cv2

    from vpp4dc.io import write_image

    w, h, m = 720, 460, 60
    img = np.full((h, w, 3), 255, np.uint8)

    def px(f: float, y: float) -> tuple[int, int]:
        return int(m + f * (w - 2 * m)), int(h - m - min(max(y, 0.0), 1.2) / 1.2 * (h - 2 * m))

    drawn = 0
    for i, label in enumerate(labels):
        spars = [r["metrics"].get("sparsification", {}) for r in records if r.get("method") == label]
        spars = [s for s in spars if isinstance(s.get("curve_mae"), list)]
        if not spars:
            continue
        colour = _COLOURS[i % len(_COLOURS)]
        fr = np.arange(len(spars[0]["curve_mae"])) / len(spars[0]["curve_mae"])
        for key, style, c, width in (("oracle_mae", "solid", (170, 170, 170), 1), ("curve_mae", "solid", colour, 2),
                                     ("hint_curve_mae", "dashed", colour, 1)):
            ys = np.mean([s[key] for s in spars if len(s[key]) == len(fr)], axis=0)
            pts = [px(float(f), float(y)) for f, y in zip(fr, ys)]
            for j, (a, b) in enumerate(zip(pts, pts[1:])):
                if style == "solid" or j % 2 == 0:
                    cv2.line(img, a, b, c, width, cv2.LINE_AA)
        cv2.putText(img, label[:40], (w - m - 250, m + 18 + 18 * drawn), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
        drawn += 1
    if not drawn:
        Path(path).unlink(missing_ok=True)  # no stale plot of an older run
        return None
    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    for y in (0.0, 0.5, 1.0):
        cv2.putText(img, f"{y:.1f}", (m - 30, px(0, y)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, "fraction of pixels removed (least confident first) 0 .. 1", (m, h - 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "MAE / full-set MAE: solid = confidence, dashed = hint distance, grey = oracle", (m, 30),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return write_image(path, img[:, :, ::-1].copy())
