"""Pictures for people: colour-coded depth, disparity and error maps, and side-by-side panels.

Every function returns a uint8 ``(H, W, 3)`` **RGB** array (write it with
[`vpp4dc.io.write_image`][vpp4dc.io.write_image]). Pixels without a value are pure black ``(0, 0, 0)``.
Colour maps are OpenCV's (``cv2.applyColorMap``); the names accepted are the keys of
`COLORMAPS`. Inputs are never modified.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.validation import positive_finite

__all__ = [
    "COLORMAPS",
    "ERROR_SCALE",
    "color_ramp",
    "colorize_depth",
    "colorize_disparity",
    "colorize_error",
    "depth_color_range",
    "depth_legend",
    "depth_preview",
    "depth_ticks",
    "pair_images",
    "side_by_side",
    "with_colorbar",
]

#: Colour-map names accepted by the ``cmap`` arguments, and the OpenCV constant behind each.
#: (Maps whose low end is pure black, such as ``hot``, are left out: black means "no value".)
COLORMAPS: dict[str, int] = {
    "turbo": cv2.COLORMAP_TURBO,
    "inferno": cv2.COLORMAP_INFERNO,
    "magma": cv2.COLORMAP_MAGMA,
    "plasma": cv2.COLORMAP_PLASMA,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "cividis": cv2.COLORMAP_CIVIDIS,
    "jet": cv2.COLORMAP_JET,
}

_LOW_PERCENTILE = 2.0
_HIGH_PERCENTILE = 98.0


@cache
def _lut(cmap: str) -> NDArray[np.uint8]:
    """The ``(256, 3)`` RGB lookup table of a colour map (index 0 = cold/low end)."""
    ramp = np.arange(256, dtype=np.uint8).reshape(256, 1)
    lut: NDArray[np.uint8] = np.ascontiguousarray(cv2.applyColorMap(ramp, COLORMAPS[cmap])[:, 0, ::-1], dtype=np.uint8)
    lut.setflags(write=False)
    return lut


def _check_cmap(cmap: str) -> str:
    if not isinstance(cmap, str) or cmap.lower() not in COLORMAPS:
        raise InputError(f"cmap: unknown colour map {cmap!r}; expected one of {tuple(COLORMAPS)}")
    return cmap.lower()


def _as_map(values: Any, name: str) -> NDArray[np.float64]:
    """Validate a 2-D numeric map and return a float64 copy."""
    arr = np.asarray(values)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise InputError(f"{name}: expected a 2-D (H, W) map, got shape {arr.shape}")
    if arr.dtype == np.bool_ or arr.dtype.kind not in "fiu":
        raise InputError(f"{name}: dtype {arr.dtype} is not a real numeric dtype")
    return arr.astype(np.float64)


def _optional_positive(value: float | None, name: str) -> float | None:
    return None if value is None else positive_finite(value, name)


def _paint(
    unit: NDArray[np.float64], valid: NDArray[np.bool_], lut: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """Colour ``unit`` values in 0..1 (1 = warm end of ``lut``); black where not ``valid``."""
    idx = np.rint(np.clip(np.where(valid, unit, 0.0), 0.0, 1.0) * 255.0).astype(np.intp)
    out = lut[idx]
    out[~valid] = 0
    return out


def _depth_unit(
    depth: NDArray[np.float64], valid: NDArray[np.bool_], vmin: float, vmax: float
) -> NDArray[np.float64]:
    """Inverse-depth position in 0..1: 1 at ``vmin`` (near), 0 at ``vmax`` (far), clipped."""
    inv_near, inv_far = 1.0 / vmin, 1.0 / vmax
    safe = np.where(valid, depth, 1.0)
    if inv_near == inv_far:
        return np.full(depth.shape, 0.5)
    return np.clip((1.0 / safe - inv_far) / (inv_near - inv_far), 0.0, 1.0)


def colorize_depth(
    depth: NDArray[Any],
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "turbo",
) -> NDArray[np.uint8]:
    """Colour a depth map by inverse depth: near = warm end of ``cmap``, far = cold end.

    Args:
        depth: ``(H, W)`` (or ``(H, W, 1)``) depth, any real numeric dtype, in any unit (metres
            in vpp4dc). ``0``, negative, NaN and inf mean "no value".
        vmin: depth (same unit) that gets the warmest colour; nearer pixels saturate.
            Default: the 2nd percentile of the valid depths.
        vmax: depth that gets the coldest colour; farther pixels saturate. Default: the 98th
            percentile of the valid depths.
        cmap: a name from `COLORMAPS`. Note that the cold end of ``inferno``/``magma``
            is itself nearly black.

    Returns:
        uint8 ``(H, W, 3)`` RGB; invalid pixels are ``(0, 0, 0)``. Colour is linear in
        ``1 / depth`` between ``1 / vmax`` and ``1 / vmin``.

    Raises:
        InputError: wrong shape or dtype, unknown ``cmap``, ``vmin``/``vmax`` not > 0, or
            ``vmin > vmax`` (``vmin == vmax``, e.g. the range of a flat wall, paints every
            valid pixel the middle colour).
    """
    lut = _lut(_check_cmap(cmap))
    d = _as_map(depth, "depth")
    valid = np.isfinite(d) & (d > 0)
    span = _resolve_range(d, valid, _optional_positive(vmin, "vmin"), _optional_positive(vmax, "vmax"))
    if span is None:
        return np.zeros((*d.shape, 3), dtype=np.uint8)
    return _paint(_depth_unit(d, valid, *span), valid, lut)


def _resolve_range(d: NDArray[np.float64], valid: NDArray[np.bool_], lo: float | None,
                   hi: float | None) -> tuple[float, float] | None:
    """The ``(vmin, vmax)`` colorize_depth uses: the given ends, the missing ones from the 2nd /
    98th percentiles of the valid depths; None when no depth is valid."""
    if not valid.any():
        return None
    if lo is not None and hi is not None and lo > hi:
        raise InputError(f"vmin ({lo:g}) must not exceed vmax ({hi:g})")
    if lo is None or hi is None:
        pct = np.percentile(d[valid], [_LOW_PERCENTILE, _HIGH_PERCENTILE])
        p_lo, p_hi = float(pct[0]), float(pct[1])
        if lo is None:
            lo = p_lo if hi is None else min(p_lo, hi)
        if hi is None:
            hi = max(p_hi, lo)
    return lo, hi


def depth_color_range(
    depth: NDArray[Any], *, vmin: float | None = None, vmax: float | None = None
) -> tuple[float, float] | None:
    """The depth range ``(near, far)`` (the map's unit, metres in vpp4dc) that
    [`colorize_depth`][vpp4dc.visualize.colorize_depth] paints from the warmest to the coldest
    colour with these arguments: by default the 2nd and 98th percentiles of the valid depths.
    None when no pixel has a depth (the picture is all black).

    Raises:
        InputError: as ``colorize_depth``.
    """
    d = _as_map(depth, "depth")
    return _resolve_range(d, np.isfinite(d) & (d > 0), _optional_positive(vmin, "vmin"),
                          _optional_positive(vmax, "vmax"))


def colorize_disparity(
    disparity: NDArray[Any],
    *,
    vmax: float | None = None,
    cmap: str = "turbo",
) -> NDArray[np.uint8]:
    """Colour a disparity map: larger disparity (nearer) = warmer.

    Args:
        disparity: ``(H, W)`` (or ``(H, W, 1)``) disparity in pixels. NaN, inf and negative
            values mean "no estimate" (the matcher contract uses NaN); ``0`` is a valid
            disparity (a point at infinity) and gets the coldest colour.
        vmax: disparity (pixels) that gets the warmest colour; larger values saturate.
            Default: the 98th percentile of the valid disparities.
        cmap: a name from `COLORMAPS`.

    Returns:
        uint8 ``(H, W, 3)`` RGB, linear in disparity over ``0..vmax``; invalid pixels black.

    Raises:
        InputError: wrong shape or dtype, unknown ``cmap``, or ``vmax`` not > 0.
    """
    lut = _lut(_check_cmap(cmap))
    d = _as_map(disparity, "disparity")
    hi = _optional_positive(vmax, "vmax")
    valid = np.isfinite(d) & (d >= 0)
    if not valid.any():
        return np.zeros((*d.shape, 3), dtype=np.uint8)
    if hi is None:
        hi = float(np.percentile(d[valid], _HIGH_PERCENTILE))
        if hi <= 0:  # every valid disparity is 0
            hi = 1.0
    return _paint(np.where(valid, d, 0.0) / hi, valid, lut)


def _green_red(unit: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Green (0) -> yellow (0.5) -> red (1); red rises then green falls, blue stays 0."""
    t = np.clip(unit, 0.0, 1.0)
    out = np.zeros((*t.shape, 3), dtype=np.uint8)
    out[..., 0] = np.rint(np.minimum(1.0, 2.0 * t) * 255.0).astype(np.uint8)
    out[..., 1] = np.rint(np.minimum(1.0, 2.0 * (1.0 - t)) * 255.0).astype(np.uint8)
    return out


def colorize_error(
    pred: NDArray[Any],
    gt: NDArray[Any],
    *,
    max_error: float | None = None,
    cmap: str | None = None,
) -> NDArray[np.uint8]:
    """Colour the absolute error ``|pred - gt|``: green (0) -> yellow -> red (``max_error``).

    Args:
        pred: ``(H, W)`` prediction (depth in metres, or disparity in pixels, ...).
        gt: ``(H, W)`` ground truth in the **same unit**; ``0``, negative, NaN and inf mean
            "no ground truth".
        max_error: error (same unit as the inputs) that is fully red; larger errors saturate.
            Default: the 98th percentile of the errors over pixels with ground truth.
        cmap: None for the green-yellow-red scale, or a name from `COLORMAPS` (low
            error = cold end).

    Returns:
        uint8 ``(H, W, 3)`` RGB. Pixels without ground truth are black ``(0, 0, 0)``; pixels
        with ground truth but no prediction (``pred`` 0, negative, NaN or inf) are white
        ``(255, 255, 255)`` so that missing output is visible.

    Raises:
        InputError: wrong shapes or dtypes, shapes that differ, unknown ``cmap``, or
            ``max_error`` not > 0.
    """
    lut = None if cmap is None else _lut(_check_cmap(cmap))
    p = _as_map(pred, "pred")
    g = _as_map(gt, "gt")
    if p.shape != g.shape:
        raise InputError(f"pred has shape {p.shape} but gt has shape {g.shape}; they must match")
    limit = _optional_positive(max_error, "max_error")
    has_gt = np.isfinite(g) & (g > 0)
    has_pred = np.isfinite(p) & (p > 0)
    scored = has_gt & has_pred
    err = np.where(scored, np.abs(np.where(scored, p, 0.0) - np.where(scored, g, 0.0)), 0.0)
    if limit is None:
        limit = float(np.percentile(err[scored], _HIGH_PERCENTILE)) if scored.any() else 1.0
        if limit <= 0:  # a perfect prediction: everything green
            limit = 1.0
    unit = err / limit
    out = _green_red(unit) if lut is None else _paint(unit, scored, lut)
    out[~has_gt] = 0
    out[has_gt & ~has_pred] = 255
    return out


def pair_images(pair: Any) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """The left and right views of a [`VirtualPair`][vpp4dc.projection.projector.VirtualPair] as
    uint8 ``(Hp, Wp, 3)`` RGB pictures (grey views repeated to three channels, clipped to 0..255)."""
    views = []
    for side in (pair.left, pair.right):
        img = np.clip(side, 0, 255).astype(np.uint8)
        views.append(np.repeat(img, 3, axis=2) if img.ndim == 3 and img.shape[2] == 1 else img)
    return views[0], views[1]


def _as_panel(image: Any, index: int) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    name = f"images[{index}]"
    if arr.dtype != np.uint8:
        raise InputError(
            f"{name}: dtype {arr.dtype}, expected uint8 (colour depth/disparity maps with "
            "colorize_depth / colorize_disparity first)"
        )
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{name}: expected shape (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{name}: image is empty, shape {arr.shape}")
    return arr


def _draw_label(panel: NDArray[np.uint8], text: str) -> None:
    """Draw ``text`` in white on a black box in the top-left corner of ``panel`` (in place)."""
    h = panel.shape[0]
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = max(0.35, h / 600.0)
    thickness = max(1, round(scale * 1.5))
    (tw, th), baseline = cv2.getTextSize(text, font, scale, thickness)
    pad = max(2, round(4 * scale))
    cv2.rectangle(panel, (0, 0), (tw + 2 * pad, th + baseline + 2 * pad), (0, 0, 0), cv2.FILLED)
    cv2.putText(
        panel, text, (pad, pad + th), font, scale, (255, 255, 255), thickness, cv2.LINE_AA
    )


def side_by_side(
    images: Sequence[NDArray[Any]],
    *,
    labels: Sequence[str | None] | None = None,
) -> NDArray[np.uint8]:
    """Concatenate images left to right, scaling each to the tallest height.

    Args:
        images: one or more uint8 images, ``(H, W, 3)`` RGB, ``(H, W)`` grey (repeated to 3
            channels) or ``(H, W, 4)`` (alpha dropped). Widths are scaled with the height so
            aspect ratios are kept.
        labels: optional text per image (None or ``""`` to skip one), drawn white on black
            in each panel's top-left corner with ``cv2.putText``. OpenCV's Hershey fonts
            draw ASCII only; other characters come out as ``?``.

    Returns:
        uint8 ``(max H, sum of scaled W, 3)`` RGB.

    Raises:
        InputError: no images, a non-uint8 or badly shaped image, or a ``labels`` length
            that differs from ``images``.
    """
    panels = [_as_panel(im, i) for i, im in enumerate(images)]
    if not panels:
        raise InputError("images: need at least one image")
    if labels is not None:
        if isinstance(labels, str):
            raise InputError("labels: expected a sequence of strings, got a single string")
        labels = list(labels)
        if len(labels) != len(panels):
            raise InputError(f"labels: got {len(labels)} labels for {len(panels)} images")
    height = max(p.shape[0] for p in panels)
    scaled: list[NDArray[np.uint8]] = []
    for i, panel in enumerate(panels):
        h, w = panel.shape[:2]
        if h != height:
            new_w = max(1, round(w * height / h))
            panel = np.asarray(cv2.resize(panel, (new_w, height), interpolation=cv2.INTER_LINEAR), dtype=np.uint8)
        else:
            panel = panel.copy()  # labels are drawn in place: never on the caller's array
        if labels is not None and labels[i]:
            _draw_label(panel, str(labels[i]))
        scaled.append(panel)
    return np.ascontiguousarray(np.concatenate(scaled, axis=1))


#: The name [`color_ramp`][vpp4dc.visualize.color_ramp] takes for the green-yellow-red scale of
#: [`colorize_error`][vpp4dc.visualize.colorize_error] (its default, ``cmap=None``).
ERROR_SCALE = "green-red"


def color_ramp(cmap: str = "turbo", n: int = 256) -> NDArray[np.uint8]:
    """``(n, 3)`` uint8 RGB colours of a colour scale from its low end (row 0: far depth, small
    disparity, zero error) to its high end (row ``n - 1``: near, large, ``max_error``), as
    the ``colorize_*`` functions paint them. ``cmap``: a name from `COLORMAPS`, or
    `ERROR_SCALE` for the green-yellow-red error scale.

    Raises:
        InputError: an unknown ``cmap`` or ``n`` < 2.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise InputError(f"n: expected an integer >= 2, got {n!r}")
    unit = np.linspace(0.0, 1.0, n)
    if cmap == ERROR_SCALE:
        return _green_red(unit)
    return _lut(_check_cmap(cmap))[np.rint(unit * 255.0).astype(np.intp)].copy()


def depth_ticks(near: float, far: float, n: int = 5) -> list[tuple[float, float]]:
    """``n`` labelled points of a depth colour bar drawn from ``near`` (position 0, the warm
    end) to ``far`` (position 1): ``[(position 0..1, depth), ...]``, evenly spaced in
    position. Colour is linear in inverse depth (see [`colorize_depth`][vpp4dc.visualize.colorize_depth]),
    so the depths are evenly spaced in ``1 / depth``; ``near == far`` gives one tick at 0.5.

    Raises:
        InputError: ``near`` or ``far`` not > 0, ``near > far`` or ``n`` < 2.
    """
    lo, hi = positive_finite(near, "near"), positive_finite(far, "far")
    if lo > hi:
        raise InputError(f"near ({lo:g}) must not exceed far ({hi:g})")
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise InputError(f"n: expected an integer >= 2, got {n!r}")
    if lo == hi:
        return [(0.5, lo)]
    inv_near, inv_far = 1.0 / lo, 1.0 / hi
    return [(float(x), float(1.0 / (inv_near + x * (inv_far - inv_near)))) for x in np.linspace(0.0, 1.0, n)]


def _bar_pixels(cmap: str, width: int, height: int, reverse: bool) -> NDArray[np.uint8]:
    ramp = color_ramp(cmap, max(2, width))
    row = ramp[::-1] if reverse else ramp
    return np.ascontiguousarray(np.repeat(row[None, :, :], height, axis=0))


def with_colorbar(
    image: NDArray[Any],
    ticks: Sequence[tuple[float, str]],
    *,
    cmap: str = "turbo",
    reverse: bool = False,
) -> NDArray[np.uint8]:
    """``image`` with a colour bar strip below it: the scale ``cmap`` (a name from `COLORMAPS` or
    `ERROR_SCALE`) from left to right (``reverse``: high end on the left, as a depth bar with
    near on the left), then the labels ``ticks`` = ``[(position 0..1 along the bar, text), ...]``
    in white on black (say the unit in them, e.g. ``"2.5 m"``); a label that would overlap
    one already drawn (the two ends first) is left out.

    Returns:
        uint8 ``(H + strip, W, 3)`` RGB; the strip is about ``W / 16`` pixels tall (at least 24).
        Labels use OpenCV's Hershey font (ASCII only; other characters come out as ``?``).

    Raises:
        InputError: as [`side_by_side`][vpp4dc.visualize.side_by_side] for ``image``; an unknown ``cmap``.
    """
    top = _as_panel(image, 0)
    h, w = top.shape[:2]
    strip_h = max(24, round(w / 16))
    bar_h = max(6, strip_h // 3)
    strip = np.zeros((strip_h, w, 3), dtype=np.uint8)
    strip[1:1 + bar_h] = _bar_pixels(cmap, w, bar_h, reverse)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, max(0.3, (strip_h - bar_h) / 40.0)
    base = strip_h - max(2, round(4 * scale))
    taken: list[tuple[int, int]] = []  # the ends first, then the middle labels that fit between them
    order = list(ticks)
    order = order[:1] + order[-1:] + order[1:-1] if len(order) > 2 else order
    for pos, text in order:
        (tw, _), _ = cv2.getTextSize(text, font, scale, 1)
        x = int(np.clip(round(float(pos) * (w - 1) - tw / 2), 0, max(0, w - tw)))
        if any(x < right + 6 and left < x + tw + 6 for left, right in taken):
            continue
        taken.append((x, x + tw))
        cv2.putText(strip, text, (x, base), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return np.ascontiguousarray(np.concatenate([top, strip], axis=0))


def depth_legend(depth: NDArray[Any], *, cmap: str = "turbo") -> dict[str, Any]:
    """What the colours of [`depth_preview`][vpp4dc.visualize.depth_preview] mean, as JSON values:
    ``{"cmap", "scale": "inverse depth", "near_m", "far_m"}``; ``near_m`` / ``far_m`` (metres) are
    the depths of the warm and cold ends (see [`depth_color_range`][vpp4dc.visualize.depth_color_range]),
    None for a map without depth.

    Raises:
        InputError: as [`colorize_depth`][vpp4dc.visualize.colorize_depth].
    """
    span = depth_color_range(depth)
    return {"cmap": _check_cmap(cmap), "scale": "inverse depth",
            "near_m": None if span is None else span[0], "far_m": None if span is None else span[1]}


def depth_preview(depth: NDArray[Any], *, cmap: str = "turbo") -> tuple[NDArray[np.uint8], dict[str, Any]]:
    """A depth map as people look at it: [`colorize_depth`][vpp4dc.visualize.colorize_depth] with
    a colour bar below it that states its range (near on the left, warm; far on the right).

    Args:
        depth: ``(H, W)`` depth in metres; 0, negative, NaN and inf mean "no value" (black).
        cmap: a name from `COLORMAPS`.

    Returns:
        ``(picture, legend)``: the uint8 ``(H + strip, W, 3)`` RGB picture (see
        [`with_colorbar`][vpp4dc.visualize.with_colorbar]) and its
        [`depth_legend`][vpp4dc.visualize.depth_legend].
    """
    legend = depth_legend(depth, cmap=cmap)
    rgb = colorize_depth(depth, cmap=cmap)
    if legend["near_m"] is None:
        return with_colorbar(rgb, [(0.5, "no depth")], cmap=cmap, reverse=True), legend
    ticks = [(x, f"{d:.3g} m") for x, d in depth_ticks(legend["near_m"], legend["far_m"], 5)]
    ticks[0], ticks[-1] = (0.0, f"near {ticks[0][1]}"), (1.0, f"{ticks[-1][1]} far")
    return with_colorbar(rgb, ticks, cmap=cmap, reverse=True), legend
