"""Error metrics for dense depth and disparity maps, as reported in depth-completion papers.

Depth ([`depth_metrics`][vpp4dc.evaluation.metrics.depth_metrics]), following the KITTI depth-completion benchmark:

* ``mae``, ``rmse``: mean absolute / root-mean-square error of depth, in metres;
* ``imae``, ``irmse``: the same on inverse depth, in 1/km (``1000 * |1/pred - 1/gt|`` with
  depths in metres);
* ``rel``: mean absolute relative error, ``mean(|pred - gt| / gt)`` (unitless);
* ``n``: number of evaluated pixels (valid ground truth inside the caps and the mask, not
  excluded: ``exclude=sparse_depth > 0`` leaves the hints out, as every table in the docs);
* ``coverage``: fraction of the evaluated pixels where the prediction is finite and > 0.

Errors are averaged over the evaluated pixels that have a prediction, i.e. over
``round(n * coverage)`` pixels; pixels without a prediction lower ``coverage`` instead of the
errors. A method should therefore always be reported with its coverage (vpp4dc outputs are
dense, coverage 1, unless a matcher leaves holes).

KITTI leaderboard ([`kitti_leaderboard_metrics`][vpp4dc.evaluation.metrics.kitti_leaderboard_metrics]): the
benchmark's own protocol and units. The prediction is encoded as its submission PNG would hold
it (uint16, depth x 256), its holes are filled with the devkit's background interpolation
([`devkit_fill`][vpp4dc.evaluation.metrics.devkit_fill]) and every ground-truth pixel is scored (hints included,
no caps); ``mae`` / ``rmse`` in mm and ``imae`` / ``irmse`` in 1/km, as the leaderboard
lists them. The mean over frames is the devkit's: the mean of the per-frame values.

Disparity ([`disparity_metrics`][vpp4dc.evaluation.metrics.disparity_metrics]): end-point error ``epe`` and ``rmse`` in pixels, and
``bad1`` / ``bad2`` / ``bad3``, the percentage (0..100) of pixels with an estimate whose
absolute error exceeds 1 / 2 / 3 pixels.
"""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

__all__ = ["DepthMetrics", "DisparityMetrics", "LeaderboardMetrics", "depth_metrics", "devkit_fill",
           "disparity_metrics", "kitti_leaderboard_metrics"]


@attrs.frozen
class DepthMetrics:
    """Depth errors of a prediction against ground truth.

    Attributes:
        mae: mean absolute error, metres.
        rmse: root-mean-square error, metres.
        imae: mean absolute error of inverse depth, 1/km.
        irmse: root-mean-square error of inverse depth, 1/km.
        rel: mean absolute relative error ``|pred - gt| / gt``, unitless.
        n: number of evaluated pixels (valid ground truth within the caps and the mask).
        coverage: fraction (0..1) of the ``n`` evaluated pixels where the prediction is
            finite and > 0; the errors are averaged over those pixels only. When it is 0 the
            errors are NaN.
    """

    mae: float
    rmse: float
    imae: float
    irmse: float
    rel: float
    n: int
    coverage: float

    def as_dict(self) -> dict[str, float]:
        """The metrics as a plain ``{name: value}`` dict (``n`` as an int), in field order."""
        return attrs.asdict(self)


@attrs.frozen
class DisparityMetrics:
    """Disparity errors of a prediction against ground truth.

    Attributes:
        epe: mean absolute error (end-point error), pixels.
        rmse: root-mean-square error, pixels.
        bad1, bad2, bad3: percentage (0..100) of pixels with an estimate whose absolute error
            is > 1, > 2, > 3 pixels.
        n: number of evaluated pixels (valid ground truth within the mask).
        coverage: fraction (0..1) of the ``n`` evaluated pixels where the prediction is
            finite and >= 0; the errors are computed over those pixels only (NaN if none).
    """

    epe: float
    rmse: float
    bad1: float
    bad2: float
    bad3: float
    n: int
    coverage: float

    def as_dict(self) -> dict[str, float]:
        """The metrics as a plain ``{name: value}`` dict (``n`` as an int), in field order."""
        return attrs.asdict(self)


def _as_float_map(arr: Any, name: str) -> NDArray[np.float64]:
    a = np.asarray(arr)
    if a.dtype == np.bool_ or a.dtype.kind != "f":
        hint = (
            " (read KITTI PNGs with vpp4dc.io.read_depth, which divides by 256)"
            if a.dtype.kind in "iu"
            else ""
        )
        raise InputError(f"{name}: expected a float array, got dtype {a.dtype}{hint}")
    if a.size == 0:
        raise InputError(f"{name}: array is empty, shape {a.shape}")
    return a.astype(np.float64, copy=False)


def _as_mask(value: Any, name: str, shape: tuple[int, ...], example: str) -> NDArray[np.bool_] | None:
    """``value`` as a boolean array of ``shape`` (None stays None)."""
    if value is None:
        return None
    m = np.asarray(value)
    if m.dtype != np.bool_:
        raise InputError(f"{name}: expected a boolean array (e.g. {example}), got dtype {m.dtype}")
    if m.shape != shape:
        raise InputError(f"{name} has shape {m.shape} but gt has shape {shape}; they must match")
    return m


def _check_inputs(
    pred: Any, gt: Any, mask: Any, exclude: Any = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_] | None]:
    """``(pred, gt, selection)``: the float maps and the pixels ``mask`` keeps and ``exclude``
    does not (None: no restriction)."""
    p = _as_float_map(pred, "pred")
    g = _as_float_map(gt, "gt")
    if p.shape != g.shape:
        raise InputError(f"pred has shape {p.shape} but gt has shape {g.shape}; they must match")
    m = _as_mask(mask, "mask", g.shape, "mask=valid_region")
    x = _as_mask(exclude, "exclude", g.shape, "exclude=sparse_depth > 0, the hints")
    if x is None:
        return p, g, m
    return p, g, ~x if m is None else m & ~x


def _evaluated(
    g: NDArray[np.float64], m: NDArray[np.bool_] | None, what: str, selector: str = "mask"
) -> NDArray[np.bool_]:
    sel = np.isfinite(g) & (g > 0)
    if not sel.any():
        raise InputError(f"gt: no pixel holds a finite {what} > 0, nothing to evaluate")
    if m is not None:
        sel &= m
        if not sel.any():
            raise InputError(
                f"{selector}: selects no pixel with valid gt ({int(m.sum())} pixel(s) selected, "
                f"gt has {int((np.isfinite(g) & (g > 0)).sum())} valid pixel(s))"
            )
    return sel


def _selector(mask: Any, exclude: Any) -> str:
    """The arguments that chose the evaluated pixels, for the messages."""
    return "mask" if exclude is None else "exclude" if mask is None else "mask and exclude"


def _cap(value: Any, name: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number of metres or None, got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise InputError(f"{name}: must be a finite number of metres >= 0, got {value!r}")
    return v


def depth_metrics(
    pred: NDArray[np.floating],
    gt: NDArray[np.floating],
    *,
    mask: NDArray[np.bool_] | None = None,
    exclude: NDArray[np.bool_] | None = None,
    min_depth: float | None = None,
    max_depth: float | None = None,
) -> DepthMetrics:
    """Depth errors of ``pred`` against ``gt`` (the usual depth-completion protocol).

    Evaluated pixels: ``gt`` finite and > 0, and within ``[min_depth, max_depth]`` when caps
    are given, ``mask`` True when given and ``exclude`` False when given. Among them, pixels where ``pred`` is NaN, inf or
    <= 0 count as "no prediction": they are left out of the errors and lower ``coverage``.

    The caps act on both maps, as in the common NYU/KITTI evaluation code: ground truth
    outside ``[min_depth, max_depth]`` is not evaluated, and valid predictions are clipped to
    ``[min_depth, max_depth]`` before the errors are computed (so a wild outlier costs at most
    the cap range). Missing predictions are never turned into valid ones by the clipping.

    Args:
        pred: predicted depth, float ``(H, W)`` (any shape equal to ``gt``'s), metres.
        gt: ground-truth depth, float, same shape, metres; 0 / NaN / inf = no ground truth.
        mask: optional boolean array, same shape; only True pixels are evaluated.
        exclude: optional boolean array, same shape; True pixels are not evaluated. Pass the
            hints, ``exclude=sparse_depth > 0``, to score only the pixels that are not hints,
            as every table in vpp4dc's docs does (a completion is exact at its hints).
        min_depth: optional lower cap in metres (>= 0).
        max_depth: optional upper cap in metres (> ``min_depth``).

    Returns:
        [`DepthMetrics`][vpp4dc.evaluation.metrics.DepthMetrics] (``mae``/``rmse`` in m, ``imae``/``irmse`` in 1/km).

    Raises:
        InputError: shapes differ, an input is not a float array or is empty, a cap is
            invalid, or no pixel can be evaluated (the message says why).
    """
    p, g, m = _check_inputs(pred, gt, mask, exclude)
    lo = _cap(min_depth, "min_depth")
    hi = _cap(max_depth, "max_depth")
    if lo is not None and hi is not None and hi <= lo:
        raise InputError(f"max_depth ({hi:g} m) must be greater than min_depth ({lo:g} m)")
    sel = _evaluated(g, m, "depth", _selector(mask, exclude))
    if lo is not None or hi is not None:
        lo_g = lo if lo is not None else -np.inf
        hi_g = hi if hi is not None else np.inf
        capped = sel & (g >= lo_g) & (g <= hi_g)
        if not capped.any():
            raise InputError(
                f"gt: none of the {int(sel.sum())} valid gt pixel(s) lies within "
                f"[{lo if lo is not None else 0:g}, {hi if hi is not None else np.inf:g}] m "
                f"(gt spans {g[sel].min():g}..{g[sel].max():g} m)"
            )
        sel = capped
    n = int(sel.sum())
    pv = p[sel]
    gv = g[sel]
    has = np.isfinite(pv) & (pv > 0)
    coverage = float(has.mean())
    if not has.any():
        nan = float("nan")
        return DepthMetrics(mae=nan, rmse=nan, imae=nan, irmse=nan, rel=nan, n=n, coverage=0.0)
    pv = pv[has]
    gv = gv[has]
    if lo is not None or hi is not None:
        pv = np.clip(pv, lo, hi)
    err = pv - gv
    ierr = 1000.0 * (1.0 / pv - 1.0 / gv)  # 1/m -> 1/km
    return DepthMetrics(
        mae=float(np.mean(np.abs(err))),
        rmse=float(np.sqrt(np.mean(err**2))),
        imae=float(np.mean(np.abs(ierr))),
        irmse=float(np.sqrt(np.mean(ierr**2))),
        rel=float(np.mean(np.abs(err) / gv)),
        n=n,
        coverage=coverage,
    )


def disparity_metrics(
    pred: NDArray[np.floating],
    gt: NDArray[np.floating],
    *,
    mask: NDArray[np.bool_] | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> DisparityMetrics:
    """Disparity errors of ``pred`` against ``gt``.

    Evaluated pixels: ``gt`` finite and > 0 (0 is the usual "no ground truth" value, as in
    KITTI), ``mask`` True when given and ``exclude`` False when given. Among them, pixels where ``pred`` is NaN, inf or
    negative count as "no estimate": they are left out of the errors and lower ``coverage``.

    Args:
        pred: predicted disparity, float ``(H, W)`` (any shape equal to ``gt``'s), pixels.
        gt: ground-truth disparity, float, same shape, pixels; 0 / NaN / inf = no ground truth.
        mask: optional boolean array, same shape; only True pixels are evaluated.
        exclude: optional boolean array, same shape; True pixels are not evaluated (e.g. the
            hints: ``exclude=hint_disparity > 0``).

    Returns:
        [`DisparityMetrics`][vpp4dc.evaluation.metrics.DisparityMetrics] (``epe``/``rmse`` in px, ``bad*`` in percent).

    Raises:
        InputError: shapes differ, an input is not a float array or is empty, or no pixel can
            be evaluated (the message says why).
    """
    p, g, m = _check_inputs(pred, gt, mask, exclude)
    sel = _evaluated(g, m, "disparity", _selector(mask, exclude))
    n = int(sel.sum())
    pv = p[sel]
    has = np.isfinite(pv) & (pv >= 0)
    coverage = float(has.mean())
    if not has.any():
        nan = float("nan")
        return DisparityMetrics(
            epe=nan, rmse=nan, bad1=nan, bad2=nan, bad3=nan, n=n, coverage=0.0
        )
    err = np.abs(pv[has] - g[sel][has])
    return DisparityMetrics(
        epe=float(err.mean()),
        rmse=float(np.sqrt(np.mean(err**2))),
        bad1=float(100.0 * np.mean(err > 1.0)),
        bad2=float(100.0 * np.mean(err > 2.0)),
        bad3=float(100.0 * np.mean(err > 3.0)),
        n=n,
        coverage=coverage,
    )


# --------------------------------------------------------------------------- KITTI leaderboard


@attrs.frozen
class LeaderboardMetrics:
    """Depth errors as the KITTI depth-completion leaderboard reports them (see
    [`kitti_leaderboard_metrics`][vpp4dc.evaluation.metrics.kitti_leaderboard_metrics]).

    Attributes:
        mae: mean absolute error, millimetres.
        rmse: root-mean-square error, millimetres.
        imae: mean absolute error of inverse depth, 1/km.
        irmse: root-mean-square error of inverse depth, 1/km.
        n: number of scored pixels: every valid ground-truth pixel.
        coverage: fraction (0..1) of the ``n`` pixels where the prediction itself had a depth;
            the others were scored with the devkit's fill.
        filled: how many of the ``n`` pixels were scored with a value of the fill.
        unfilled: how many of the ``n`` pixels the fill cannot reach (a whole row without
            prediction between rows with one, or an empty prediction); the devkit scores them
            with its "invalid" value, -1 m, and so does this function.
    """

    mae: float
    rmse: float
    imae: float
    irmse: float
    n: int
    coverage: float
    filled: int
    unfilled: int

    def as_dict(self) -> dict[str, float]:
        """The metrics as a plain ``{name: value}`` dict (counts as ints), in field order."""
        return attrs.asdict(self)


#: The devkit's value of a pixel without depth (its ``DepthImage`` stores -1 for PNG value 0).
DEVKIT_INVALID = -1.0


def _fill_along(d: NDArray[np.float64], axis: int, interior: bool) -> NDArray[np.float64]:
    """One pass of the devkit's interpolation along ``axis`` (1: rows, 0: columns): runs of
    invalid (< 0) values between two valid ones get the smaller of the two (when ``interior``),
    leading runs the first valid value, trailing runs the last one."""
    a = np.moveaxis(d, axis, -1)
    valid = a >= 0
    n = a.shape[-1]
    idx = np.broadcast_to(np.arange(n), a.shape)
    prev_i = np.maximum.accumulate(np.where(valid, idx, -1), axis=-1)
    next_i = np.flip(np.minimum.accumulate(np.flip(np.where(valid, idx, n), -1), axis=-1), -1)
    has_prev, has_next = prev_i >= 0, next_i < n
    prev_v = np.take_along_axis(a, np.clip(prev_i, 0, n - 1), axis=-1)
    next_v = np.take_along_axis(a, np.clip(next_i, 0, n - 1), axis=-1)
    out = a.copy()
    lead = ~valid & ~has_prev & has_next
    trail = ~valid & has_prev & ~has_next
    out[lead] = next_v[lead]
    out[trail] = prev_v[trail]
    if interior:
        mid = ~valid & has_prev & has_next
        out[mid] = np.minimum(prev_v, next_v)[mid]
    return np.moveaxis(out, -1, axis)


def devkit_fill(pred: NDArray[np.floating]) -> NDArray[np.float64]:
    """Fill a prediction's holes as the KITTI depth devkit does (``DepthImage::interpolateBackground``).

    Pixels without depth are those that are not finite or <= 0. Row by row: a run of holes
    between two depths takes the smaller of the two, the run before the row's first depth
    takes that depth and the run after its last depth takes that one (a row without any depth
    stays empty). Then column by column: the rows above the first filled row take its values,
    the rows below the last one take its values. Empty rows *between* filled rows stay empty,
    as in the devkit; they hold its invalid value -1.

    Args:
        pred: ``(H, W)`` depth, metres (any unit: the fill only copies values).

    Returns:
        ``(H, W)`` float64 depth; -1 where the fill cannot reach.

    Raises:
        InputError: not a non-empty 2-D float map.
    """
    p = _as_float_map(pred, "pred")
    if p.ndim != 2:
        raise InputError(f"pred: expected an (H, W) map, got shape {p.shape}")
    d = np.where(np.isfinite(p) & (p > 0), p, DEVKIT_INVALID)
    d = _fill_along(d, axis=1, interior=True)
    return _fill_along(d, axis=0, interior=False)


def _as_submitted(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """``p`` as a submission PNG holds it: valid depths round(d x 256) / 256 within 1..65535, holes -1."""
    has = np.isfinite(p) & (p > 0)
    q = np.clip(np.round(np.where(has, p, 0.0) * 256.0), 1, 65535) / 256.0
    return np.where(has, q, DEVKIT_INVALID)


def kitti_leaderboard_metrics(
    pred: NDArray[np.floating], gt: NDArray[np.floating], *, quantize: bool = True
) -> LeaderboardMetrics:
    """Score ``pred`` as the KITTI depth-completion benchmark scores a submission.

    The prediction is taken as its uint16 PNG would hold it (``quantize``: round(depth x 256)
    / 256, capped at 255.996 m, a positive depth never 0), its holes (not finite or <= 0)
    are filled by [`devkit_fill`][vpp4dc.evaluation.metrics.devkit_fill], and every valid ground-truth pixel is
    scored: hints included, no depth caps, no mask, nothing dropped (unlike
    [`depth_metrics`][vpp4dc.evaluation.metrics.depth_metrics], which leaves holes out and reports coverage).

    Args:
        pred: predicted depth, float ``(H, W)``, metres.
        gt: ground-truth depth, float, same shape, metres; 0 / NaN / inf = no ground truth.
        quantize: encode ``pred`` as the submission PNG first (default True, as the server
            sees it); False scores the float values.

    Returns:
        [`LeaderboardMetrics`][vpp4dc.evaluation.metrics.LeaderboardMetrics]: ``mae`` / ``rmse`` in mm,
        ``imae`` / ``irmse`` in 1/km.

    Raises:
        InputError: shapes differ, an input is not a 2-D float array, or ``gt`` has no valid pixel.
    """
    p, g, _ = _check_inputs(pred, gt, None)
    if p.ndim != 2:
        raise InputError(f"pred: expected an (H, W) map, got shape {p.shape}")
    sel = _evaluated(g, None, "depth")
    own = np.isfinite(p) & (p > 0)
    submitted = _as_submitted(p) if quantize else np.where(own, p, DEVKIT_INVALID)
    filled = devkit_fill(submitted)
    pv, gv = filled[sel], g[sel]
    err = np.abs(gv - pv)
    ierr = np.abs(1.0 / gv - 1.0 / pv)
    n = int(sel.sum())
    return LeaderboardMetrics(
        mae=float(1000.0 * err.mean()),  # m -> mm
        rmse=float(1000.0 * np.sqrt(np.mean(err**2))),
        imae=float(1000.0 * ierr.mean()),  # 1/m -> 1/km
        irmse=float(1000.0 * np.sqrt(np.mean(ierr**2))),
        n=n,
        coverage=float(own[sel].mean()),
        filled=int((~own[sel] & (pv >= 0)).sum()),
        unfilled=int((pv < 0).sum()),
    )
