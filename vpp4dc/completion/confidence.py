"""Per-pixel confidence of a completion: how far to trust each depth, a score in [0, 1].

Every [`Completion`][vpp4dc.completion.pipeline.Completion] the pipeline returns carries
``confidence``, an ``(H, W)`` float32 map in [0, 1] (higher = more trustworthy, 0 where there
is no depth). It combines, with one small logistic model (`confidence_map`):

* the distance in pixels to the nearest hint ([`hint_distance`][vpp4dc.completion.confidence.hint_distance]) and the number of hints
  in the `HINT_WINDOW` x `HINT_WINDOW` window around the pixel ([`hint_count`][vpp4dc.completion.confidence.hint_count]);
* whether the matcher itself gave the pixel an estimate (not a filled hole) and its virtual
  disparity in pixels (a disparity error of one pixel weighs more where the disparity is small);
* optionally, estimates of the disparity's error in pixels: the left-right consistency of the
  virtual pair (``Pipeline(..., lr_check=True)``, [`lr_consistency`][vpp4dc.completion.confidence.lr_consistency]: the matcher run on
  the mirrored pair), the spread of an ensemble of pattern seeds, or the matcher's own
  uncertainty (``MatcherInfo.gives_uncertainty``). Several are merged by their root mean
  square (`merged_error`).

The score is calibrated: it estimates the probability that the pixel's depth lies within
`GOOD_REL_ERROR` (5 %) of the true depth. The coefficients (`COEFFICIENTS`) were fit by
``benchmarks/fit_confidence.py`` on procedural scenes the project renders
([`vpp4dc.training.synthetic`][vpp4dc.training.synthetic]) with SGM, never on an evaluation set.
The baseline to beat is the distance to the nearest hint alone
([`hint_distance_confidence`][vpp4dc.completion.confidence.hint_distance_confidence]); ``vpp4dc eval`` reports the AUSE of both
([`vpp4dc.evaluation.sparsification`][vpp4dc.evaluation.sparsification]).

```pycon
>>> import numpy as np
>>> sparse = np.zeros((20, 30), np.float32); sparse[10, 15] = 5.0
>>> conf = confidence_map(sparse > 0, disparity=np.full((20, 30), 8.0, np.float32))
>>> conf.shape, conf.dtype, bool(conf[10, 15] > conf[0, 0])
((20, 30), dtype('float32'), True)

```
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

__all__ = [
    "COEFFICIENTS",
    "FEATURES",
    "GOOD_REL_ERROR",
    "HINT_WINDOW",
    "check_min_confidence",
    "LR_MISSING_PX",
    "confidence_features",
    "confidence_map",
    "hint_count",
    "hint_distance",
    "hint_distance_confidence",
    "lr_consistency",
    "lr_difference",
    "merged_error",
    "model_for",
    "pipeline_confidence",
    "split_uncertainty",
    "threshold_depth",
]

#: A pixel counts as good (label 1 of the fit) when its depth is within this fraction of the truth.
GOOD_REL_ERROR = 0.05
#: Side in pixels of the window in which [`hint_count`][vpp4dc.completion.confidence.hint_count] counts hints.
HINT_WINDOW = 31
#: The left-right difference in pixels given to a pixel whose match in the mirrored pair is missing.
LR_MISSING_PX = 16.0

#: The model's inputs, in the order of `COEFFICIENTS` (``log1p`` of pixels or counts).
FEATURES: tuple[str, ...] = ("bias", "log1p_hint_distance_px", "log1p_hint_count", "matched",
                             "log1p_disparity_px", "log1p_disparity_error_px")

#: Logistic-regression coefficients per model (the features each uses, in `FEATURES` order):
#: ``hints`` (no matcher: the two hint features), ``matcher`` (+ matched, disparity) and
#: ``checked`` (+ an error estimate in pixels). Fit by ``benchmarks/fit_confidence.py``
#: (see docs/tuning.md, "Confidence").
#: ``python benchmarks/fit_confidence.py --scenes 80 --seed 0`` (192 x 256 scenes, 480 000 pixels;
#: SGM 89.6 % good, log-loss 0.257 / 0.242 against 0.333 for a constant; ``hints`` on nearest
#: interpolation, 93.1 % good, 0.229 against 0.251). Changing them changes eval records' AUSE:
#: bump ``vpp4dc.evaluation.runner.METRICS_VERSION`` with them.
COEFFICIENTS: dict[str, tuple[float, ...]] = {
    "hints": (2.5398, -1.1258, 0.4685),
    "matcher": (-0.078, -0.6095, 0.0309, 2.8577, 0.2108),
    "checked": (0.5297, -0.3614, 0.1491, 0.8956, 0.519, -0.9142),
}


def _mask(hint_mask: Any) -> NDArray[np.bool_]:
    mask = np.asarray(hint_mask)
    if mask.ndim != 2 or mask.dtype != np.bool_:
        raise InputError(f"hint_mask: expected an (H, W) bool array (sparse_depth > 0), got {mask.dtype} "
                         f"{mask.shape}")
    return mask


def hint_distance(hint_mask: Any) -> NDArray[np.float32]:
    """``(H, W)`` float32 Euclidean distance in pixels from each pixel to the nearest hint
    (``hint_mask`` ``(H, W)`` bool, True at hints); ``H + W`` everywhere when there is none."""
    import cv2

    mask = _mask(hint_mask)
    if not mask.any():
        return np.full(mask.shape, float(sum(mask.shape)), np.float32)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)


def hint_count(hint_mask: Any, window: int = HINT_WINDOW) -> NDArray[np.float32]:
    """``(H, W)`` float32 number of hints in the ``window`` x ``window`` pixels centred on
    each pixel (the window cut at the border)."""
    import cv2

    mask = _mask(hint_mask)
    counts = cv2.boxFilter(mask.astype(np.float32), -1, (window, window), normalize=False,
                           borderType=cv2.BORDER_CONSTANT)
    return np.asarray(counts, dtype=np.float32)


def hint_distance_confidence(hint_mask: Any) -> NDArray[np.float32]:
    """The baseline confidence: ``1 / (1 + distance to the nearest hint in px)``, ``(H, W)`` float32."""
    return (1.0 / (1.0 + hint_distance(hint_mask))).astype(np.float32)


def lr_consistency(left_disparity: Any, right_disparity: Any) -> NDArray[np.float32]:
    """``(H, W)`` float32 left-right difference in pixels: ``|d_L(x) - d_R(x - d_L(x))|``.

    Args:
        left_disparity: ``(H, W)`` disparity referenced to the left view (px, NaN = none).
        right_disparity: ``(H, W)`` disparity referenced to the right view (px, NaN = none),
            e.g. ``fliplr`` of the matcher's output on the mirrored pair
            ``(fliplr(right), fliplr(left))``.

    Returns:
        The difference (linear interpolation in ``d_R``); NaN where ``d_L`` is NaN,
        `LR_MISSING_PX` where ``x - d_L`` falls outside the image or on a NaN of ``d_R``.
    """
    dl = np.asarray(left_disparity, dtype=np.float32)
    dr = np.asarray(right_disparity, dtype=np.float32)
    if dl.ndim != 2 or dl.shape != dr.shape:
        raise InputError(f"lr_consistency: disparities must be two (H, W) arrays of one shape, got {dl.shape} "
                         f"and {dr.shape}")
    h, w = dl.shape
    u = np.arange(w, dtype=np.float32)[None, :] - dl
    inside = np.isfinite(u) & (u >= 0) & (u <= w - 1)
    u0 = np.clip(np.floor(np.where(inside, u, 0)), 0, w - 1).astype(np.int64)
    u1 = np.minimum(u0 + 1, w - 1)
    t = np.where(inside, u, 0) - u0
    rows = np.arange(h)[:, None]
    at = (1 - t) * dr[rows, u0] + t * dr[rows, u1]
    with np.errstate(invalid="ignore"):
        out = np.abs(dl - at)
    out[~inside | ~np.isfinite(at)] = LR_MISSING_PX
    out[~np.isfinite(dl)] = np.nan
    return out.astype(np.float32)


def merged_error(errors: Sequence[Any], shape: tuple[int, int]) -> NDArray[np.float32] | None:
    """The root mean square of the ``(H, W)`` disparity-error estimates in pixels (None given
    none); a NaN in one is left out at that pixel, `LR_MISSING_PX` where all are NaN."""
    maps = [np.asarray(e, dtype=np.float32) for e in errors if e is not None]
    if not maps:
        return None
    for e in maps:
        if e.shape != tuple(shape):
            raise InputError(f"confidence: an error estimate has shape {e.shape}, expected {tuple(shape)} (H, W)")
    stack = np.stack(maps)
    finite = np.isfinite(stack)
    n = finite.sum(axis=0)
    sq = np.where(finite, np.square(np.where(finite, stack, 0)), 0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(sq / n)
    return np.where(n > 0, rms, LR_MISSING_PX).astype(np.float32)


def model_for(has_matcher: bool, has_error: bool) -> str:
    """The name of the `COEFFICIENTS` model for the inputs at hand."""
    return "checked" if has_matcher and has_error else "matcher" if has_matcher else "hints"


def confidence_features(
    hint_mask: Any,
    *,
    disparity: Any | None = None,
    matched: Any | None = None,
    error: Any | None = None,
) -> NDArray[np.float32]:
    """``(F, H, W)`` float32 features of the model (the first ``F`` of `FEATURES`, ``F`` = 3, 5 or 6).

    Args:
        hint_mask: ``(H, W)`` bool, True at hints.
        disparity: ``(H, W)`` virtual disparity in px of the completed depth (None: the
            ``hints`` model); NaN or <= 0 counts as 0.
        matched: ``(H, W)`` bool, the matcher gave the pixel an estimate (None = all True).
        error: ``(H, W)`` disparity-error estimate in px (`merged_error`), NaN = `LR_MISSING_PX`.
    """
    mask = _mask(hint_mask)
    feats = [np.ones(mask.shape, np.float32), np.log1p(hint_distance(mask)), np.log1p(hint_count(mask))]
    if disparity is not None:
        d = np.asarray(disparity, dtype=np.float32)
        if d.shape != mask.shape:
            raise InputError(f"confidence: disparity has shape {d.shape}, expected {mask.shape} (H, W)")
        d = np.where(np.isfinite(d) & (d > 0), d, 0)
        m = np.ones(mask.shape, bool) if matched is None else np.asarray(matched, dtype=bool)
        feats += [m.astype(np.float32), np.log1p(d)]
        if error is not None:
            e = np.asarray(error, dtype=np.float32)
            feats.append(np.log1p(np.where(np.isfinite(e), np.maximum(e, 0), LR_MISSING_PX)))
    return np.stack(feats).astype(np.float32)


def confidence_map(
    hint_mask: Any,
    *,
    disparity: Any | None = None,
    matched: Any | None = None,
    errors: Sequence[Any] = (),
    depth: Any | None = None,
) -> NDArray[np.float32]:
    """The combined, calibrated confidence ``(H, W)`` float32 in [0, 1].

    Args:
        hint_mask: ``(H, W)`` bool, True at hints (``sparse_depth > 0``).
        disparity: ``(H, W)`` virtual disparity in px of the completed depth (None: only the
            hint features are used, as for an interpolation baseline).
        matched: ``(H, W)`` bool, pixels the matcher estimated itself (the rest was filled).
        errors: ``(H, W)`` disparity-error estimates in px (left-right difference, ensemble
            spread, matcher uncertainty), merged by `merged_error`.
        depth: ``(H, W)`` completed depth in metres: confidence 0 where it is not finite or <= 0.

    Returns:
        ``P(|depth - truth| <= GOOD_REL_ERROR * truth)`` as the model estimates it.
    """
    mask = _mask(hint_mask)
    error = merged_error(errors, mask.shape) if disparity is not None else None
    feats = confidence_features(mask, disparity=disparity, matched=matched, error=error)
    coef = np.asarray(COEFFICIENTS[model_for(disparity is not None, error is not None)], dtype=np.float32)
    z = np.tensordot(coef, feats, axes=1)
    conf = (1.0 / (1.0 + np.exp(-np.clip(z, -30, 30)))).astype(np.float32)
    if depth is not None:
        d = np.asarray(depth)
        with np.errstate(invalid="ignore"):
            conf[~(np.isfinite(d) & (d > 0))] = 0.0
    return conf


def check_min_confidence(min_confidence: Any, what: str = "min_confidence") -> float:
    """``min_confidence`` as a float when it is a number in [0, 1]; InputError naming ``what`` otherwise."""
    ok = isinstance(min_confidence, (int, float, np.floating, np.integer)) and not isinstance(min_confidence, bool)
    if not ok or not 0.0 <= float(min_confidence) <= 1.0:
        raise InputError(f"{what}: must be a number in [0, 1] (a confidence), got {min_confidence!r}")
    return float(min_confidence)


def threshold_depth(depth: Any, confidence: Any, min_confidence: float) -> NDArray[np.float32]:
    """``depth`` ``(H, W)`` m with the pixels whose confidence is below ``min_confidence``
    set to 0 (no estimate); ``min_confidence`` in [0, 1].

    Raises:
        InputError: ``min_confidence`` not a number in [0, 1], or the shapes differ.
    """
    threshold = check_min_confidence(min_confidence)
    d = np.array(depth, dtype=np.float32)
    c = np.asarray(confidence, dtype=np.float32)
    if c.shape != d.shape:
        raise InputError(f"min_confidence: confidence {c.shape} and depth {d.shape} differ in shape")
    with np.errstate(invalid="ignore"):
        d[~(c >= threshold)] = 0.0
    return d


def split_uncertainty(raw: Any, info: Any, shape: tuple[int, int]) -> tuple[Any, NDArray[np.float32] | None]:
    """``(disparity, uncertainty)`` of a matcher's raw output: for a matcher whose
    ``info.gives_uncertainty`` the ``(disparity, uncertainty)`` pair its
    ``compute_with_uncertainty`` returned (the uncertainty checked: ``shape`` ``(H, W)``,
    finite, >= 0 px), else ``(raw, None)``.

    Raises:
        PluginError: not a pair, or a bad uncertainty (names the matcher).
    """
    if not info.gives_uncertainty:
        return raw, None
    from vpp4dc.errors import PluginError
    from vpp4dc.matching.matcher import check_uncertainty_output
    from vpp4dc.matching.registry import matcher_origin

    origin = matcher_origin(info.name)
    if not isinstance(raw, tuple) or len(raw) != 2:
        who = f"matcher {info.name!r}" + (f" (from distribution {origin!r})" if origin else "")
        raise PluginError(f"{who} declares gives_uncertainty, but compute_with_uncertainty returned "
                          f"{type(raw).__name__}, expected a (disparity, uncertainty) pair")
    return raw[0], check_uncertainty_output(raw[1], shape, info.name, origin)


def _mirrored_disparity(pipe: Any, pair: Any, options: dict[str, Any]) -> NDArray[np.float32] | None:
    """``(Hp, Wp)`` disparity referenced to the pair's right view: the matcher on the mirrored
    pair ``(fliplr(right), fliplr(left))``, flipped back; None for a matcher that reads the
    RGB context or the hints (those are aligned with the left view only)."""
    from vpp4dc.matching.matcher import check_disparity_output
    from vpp4dc.matching.registry import matcher_origin

    info = pipe.matcher.info
    if info.uses_context or info.uses_hints:
        return None
    kwargs = {k: v for k, v in options.items() if k == "disparity_range"}
    out = pipe.matcher.compute(np.ascontiguousarray(pair.right[:, ::-1]), np.ascontiguousarray(pair.left[:, ::-1]),
                               context=None, **kwargs)
    out = check_disparity_output(out, pair.padded_shape, info.name, matcher_origin(info.name))
    right = np.ascontiguousarray(out[:, ::-1], dtype=np.float32)
    right[~(right > 0)] = np.nan
    return right


def lr_difference(pipe: Any, pair: Any, disparity: NDArray[np.float32],
                  options: dict[str, Any]) -> NDArray[np.float32] | None:
    """``(H, W)`` float32 left-right difference in px (image orientation, cropped) of the
    matcher's ``(Hp, Wp)`` ``disparity`` on ``pair``: [`lr_consistency`][vpp4dc.completion.confidence.lr_consistency] against the
    matcher run on the mirrored pair (``options``: the keywords ``compute`` was called with).
    None for a matcher that reads the RGB context or the hints (not mirrored)."""
    right = _mirrored_disparity(pipe, pair, options)
    if right is None:
        return None
    left = np.where(disparity > 0, disparity, np.nan).astype(np.float32)
    return np.asarray(pipe.rig.from_canonical(pair.crop(lr_consistency(left, right))), dtype=np.float32)


def pipeline_confidence(
    pipe: Any,
    pair: Any,
    disparity: NDArray[np.float32],
    uncertainty: NDArray[np.float32] | None,
    sparse_depth: NDArray[np.float32],
    depth: NDArray[np.float32],
    matched: NDArray[np.bool_],
    options: dict[str, Any],
    *,
    spread: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """``Completion.confidence`` ``(H, W)`` of one frame of a [`Pipeline`][vpp4dc.completion.pipeline.Pipeline] ``pipe``.

    Args:
        pipe: the pipeline (its rig, matcher and ``lr_check``).
        pair: the frame's virtual pair (canonical, padded ``(Hp, Wp)``).
        disparity: ``(Hp, Wp)`` the matcher's checked disparity on ``pair`` (px).
        uncertainty: ``(Hp, Wp)`` the matcher's own uncertainty (px), or None.
        sparse_depth: ``(H, W)`` the frame's hints (m, 0 = none), image orientation.
        depth: ``(H, W)`` the completed depth (m), image orientation.
        matched: ``(H, W)`` pixels the matcher estimated itself.
        options: the keyword arguments ``compute`` was called with.
        spread: ``(H, W)`` spread in metres of an ensemble's depths (NaN where fewer than two
            members have an estimate), turned into pixels of disparity (``spread · b·f / z²``).
    """
    def image_frame(canonical: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.asarray(pipe.rig.from_canonical(pair.crop(canonical)), dtype=np.float32)

    errors = [] if uncertainty is None else [image_frame(uncertainty)]
    lr = lr_difference(pipe, pair, disparity, options) if pipe.lr_check else None
    if lr is not None:
        errors.append(lr)
    with np.errstate(divide="ignore", invalid="ignore"):
        virtual = (pipe.rig.bf / depth).astype(np.float32)
        if spread is not None:
            errors.append((np.asarray(spread, dtype=np.float32) * virtual / depth).astype(np.float32))
    return confidence_map(sparse_depth > 0, disparity=virtual, matched=matched, errors=errors, depth=depth)
