"""Confidence-aware fusion of a matcher's depth with the interpolated hints.

A classical matcher on a virtual pair is reliable where the pattern is: on and next to the
painted hints. Far from every hint it only propagates its smoothness prior across the black
background, and where it gives no estimate at all (uniqueness / left-right checks, speckle
filter, occlusions) the pipeline used to copy the nearest estimate. This module replaces
both with the interpolation of the hints themselves, by a per-pixel weight on the matcher:

* ``w = 0`` where the matcher has no estimate (NaN or 0) or an optional ``valid`` mask says no;
* ``w = 1`` within ``radius`` px (Euclidean distance transform) of the nearest hint, falling
  linearly to 0 at ``radius + falloff`` px (``falloff=0``: a hard cut);
* optionally ``w = 0`` where the matcher and the interpolation disagree by more than
  ``max_rel_diff`` (relative to the interpolated depth);

and ``fused = w * matcher + (1 - w) * interpolated``; hint pixels keep the hint value
(``keep_hints``). With ``radius=inf`` the rule reduces to "fill the matcher's holes from the
interpolation instead of the nearest estimate". The interpolation is
[`vpp4dc.completion.baselines.linear_interpolation`][vpp4dc.completion.baselines.linear_interpolation] (Delaunay, nearest outside the hull) or
[`nearest_interpolation`][vpp4dc.completion.baselines.nearest_interpolation], in depth.

```pycon
>>> import numpy as np
>>> sparse_depth = np.zeros((4, 4), np.float32)
>>> sparse_depth[0, 0], sparse_depth[3, 3] = 2.0, 4.0           # two hints, metres
>>> matcher_depth = np.full((4, 4), np.nan, np.float32)         # a matcher that found nothing
>>> fused = fuse(matcher_depth, sparse_depth)                   # its holes come from the hints
>>> bool(np.isfinite(fused).all()), float(fused[0, 0]), float(fused[3, 3])
(True, 2.0, 4.0)
>>> bool(np.array_equal(Fusion()(matcher_depth, sparse_depth), fused))   # the same, as an object
True

```

The default (``radius=inf``: keep every matcher estimate, fill only its holes from the linear
interpolation) is the measured choice of ``docs/tuning.md``: it lowers VPP + SGM's error on
every dataset tried against nearest-estimate filling. A finite ``radius`` lowers the error
further, but only by moving the result towards the plain linear interpolation, which it then
matches within noise without beating it.
"""

from __future__ import annotations

import math
from typing import Any

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

__all__ = ["FUSION_METHODS", "Fusion", "confidence", "distance_to_hints", "fuse"]

#: Interpolations :func:`fuse` can blend towards.
FUSION_METHODS: tuple[str, ...] = ("linear", "nearest")

DEFAULT_RADIUS = math.inf
DEFAULT_FALLOFF = 0.0


def _map(value: Any, name: str, *, allow_nan: bool) -> NDArray[np.float32]:
    a = np.asarray(value)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise InputError(f"{name}: expected a 2-D (H, W) map, got shape {np.shape(value)}")
    if a.size == 0:
        raise InputError(f"{name}: map is empty, shape {a.shape}")
    if a.dtype == np.bool_ or a.dtype.kind not in "fiu":
        raise InputError(f"{name}: dtype {a.dtype} is not numeric")
    f = a.astype(np.float32)  # a copy: inputs are never modified
    if np.isinf(f).any():
        raise InputError(f"{name}: contains inf values")
    if not allow_nan and np.isnan(f).any():
        raise InputError(f"{name}: contains NaN values (use 0 for 'no hint')")
    if (f < 0).any():
        raise InputError(f"{name}: contains negative depth")
    return f


def _nonneg(name: str, value: Any, *, allow_inf: bool) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or math.isnan(v) or v < 0 or (math.isinf(v) and not allow_inf):
        raise InputError(f"{name}: must be a number >= 0{' (inf allowed)' if allow_inf else ''}, got {value!r}")
    return v


def distance_to_hints(sparse_depth: Any) -> NDArray[np.float32]:
    """``(H, W)`` float32 Euclidean distance in pixels to the nearest hint (``> 0``); 0 on hints.

    Raises:
        InputError: bad map, or no hint at all.
    """
    s = _map(sparse_depth, "sparse_depth", allow_nan=False)
    hints = s > 0
    if not hints.any():
        raise InputError("sparse_depth: no hint (all zero): nothing to fuse with")
    src = np.where(hints, 0, 1).astype(np.uint8)
    return cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)


def confidence(
    matcher_depth: Any,
    sparse_depth: Any,
    *,
    radius: float = DEFAULT_RADIUS,
    falloff: float = DEFAULT_FALLOFF,
    valid: Any = None,
    interpolated: Any = None,
    max_rel_diff: float | None = None,
) -> NDArray[np.float32]:
    """The matcher's weight ``w`` in ``[0, 1]`` used by [`fuse`][vpp4dc.completion.fusion.fuse] (see the module docs).

    Args:
        matcher_depth: ``(H, W)`` matcher depth in metres, NaN (or 0) = no estimate.
        sparse_depth: ``(H, W)`` hints in metres, 0 = none.
        radius: full matcher weight within this many pixels of a hint (``inf``: everywhere).
        falloff: the weight falls linearly from 1 at ``radius`` to 0 at ``radius + falloff``.
        valid: optional ``(H, W)`` bool mask of matcher pixels to trust at all (e.g. a stricter
            left-right check); False gives weight 0.
        interpolated: the interpolated hints, needed only with ``max_rel_diff``.
        max_rel_diff: if set, weight 0 where ``|matcher - interpolated| > max_rel_diff * interpolated``.
    """
    m = _map(matcher_depth, "matcher_depth", allow_nan=True)
    s = _map(sparse_depth, "sparse_depth", allow_nan=False)
    if m.shape != s.shape:
        raise InputError(f"matcher_depth has shape {m.shape} but sparse_depth has shape {s.shape}; they must match")
    r = _nonneg("radius", radius, allow_inf=True)
    fo = _nonneg("falloff", falloff, allow_inf=False)
    has = np.isfinite(m) & (m > 0)
    if valid is not None:
        v = np.asarray(valid)
        if v.dtype != np.bool_ or v.shape != m.shape:
            raise InputError(f"valid: expected a boolean mask of shape {m.shape}, got {v.dtype} {v.shape}")
        has &= v
    if math.isinf(r):
        w = np.ones(m.shape, np.float32)
    else:
        dist = distance_to_hints(s)
        if fo == 0:
            w = (dist <= r).astype(np.float32)
        else:
            w = np.clip((r + fo - dist) / fo, 0.0, 1.0).astype(np.float32)
    if max_rel_diff is not None:
        tol = _nonneg("max_rel_diff", max_rel_diff, allow_inf=False)
        if interpolated is None:
            raise InputError("max_rel_diff needs the interpolated hints (interpolated=...)")
        i = _map(interpolated, "interpolated", allow_nan=False)
        if i.shape != m.shape:
            raise InputError(f"interpolated has shape {i.shape} but matcher_depth has shape {m.shape}")
        with np.errstate(invalid="ignore"):
            has &= np.abs(m - i) <= tol * i
    w[~has] = 0.0
    return w


def fuse(
    matcher_depth: Any,
    sparse_depth: Any,
    *,
    method: str = "linear",
    radius: float = DEFAULT_RADIUS,
    falloff: float = DEFAULT_FALLOFF,
    valid: Any = None,
    max_rel_diff: float | None = None,
    keep_hints: bool = True,
    interpolated: Any = None,
) -> NDArray[np.float32]:
    """Blend the matcher's depth with the interpolation of the hints, by confidence.

    Args:
        matcher_depth: ``(H, W)`` float depth of the matcher in metres, NaN (or 0) where it
            gave no estimate (``Completion.disparity`` converted, *before* hole filling).
        sparse_depth: ``(H, W)`` hints in metres, 0 = none (the pipeline's input).
        method: ``"linear"`` or ``"nearest"`` interpolation of the hints.
        radius: see [`confidence`][vpp4dc.completion.fusion.confidence] (the matcher's weight).
        falloff: see [`confidence`][vpp4dc.completion.fusion.confidence].
        valid: see [`confidence`][vpp4dc.completion.fusion.confidence].
        max_rel_diff: see [`confidence`][vpp4dc.completion.fusion.confidence].
        keep_hints: hint pixels take the hint value exactly.
        interpolated: a precomputed interpolation of ``sparse_depth`` (skips recomputing it).

    Returns:
        ``(H, W)`` float32 dense depth in metres, finite and > 0 everywhere.

    Raises:
        InputError: bad shapes, dtypes or values (inf, negative depth, NaN hints), bad
            options, or no hint at all.
    """
    if method not in FUSION_METHODS:
        raise InputError(f"method: expected one of {FUSION_METHODS}, got {method!r}")
    m = _map(matcher_depth, "matcher_depth", allow_nan=True)
    s = _map(sparse_depth, "sparse_depth", allow_nan=False)
    if m.shape != s.shape:
        raise InputError(f"matcher_depth has shape {m.shape} but sparse_depth has shape {s.shape}; they must match")
    if not (s > 0).any():
        raise InputError("sparse_depth: no hint (all zero): nothing to fuse with")
    if interpolated is None:
        from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation

        interp = (linear_interpolation if method == "linear" else nearest_interpolation)(s)
    else:
        interp = _map(interpolated, "interpolated", allow_nan=False)
        if interp.shape != s.shape:
            raise InputError(f"interpolated has shape {interp.shape} but sparse_depth has shape {s.shape}")
    w = confidence(m, s, radius=radius, falloff=falloff, valid=valid, interpolated=interp, max_rel_diff=max_rel_diff)
    mm = np.where(w > 0, m, 0.0).astype(np.float32)  # NaN * 0 would stay NaN
    out = (w * mm + (1.0 - w) * interp).astype(np.float32)
    if keep_hints:
        hints = s > 0
        out[hints] = s[hints]
    return out


@attrs.frozen
class Fusion:
    """[`fuse`][vpp4dc.completion.fusion.fuse] with fixed options, as one object a pipeline can hold.

    ``Fusion(radius=2.0)(matcher_depth, sparse_depth)`` equals
    ``fuse(matcher_depth, sparse_depth, radius=2.0)``.
    """

    method: str = attrs.field(default="linear")
    radius: float = DEFAULT_RADIUS
    falloff: float = DEFAULT_FALLOFF
    max_rel_diff: float | None = None
    keep_hints: bool = True

    @method.validator
    def _check_method(self, attribute: attrs.Attribute, value: str) -> None:
        if value not in FUSION_METHODS:
            raise InputError(f"method: expected one of {FUSION_METHODS}, got {value!r}")

    def __attrs_post_init__(self) -> None:
        _nonneg("radius", self.radius, allow_inf=True)
        _nonneg("falloff", self.falloff, allow_inf=False)
        if self.max_rel_diff is not None:
            _nonneg("max_rel_diff", self.max_rel_diff, allow_inf=False)

    def __call__(self, matcher_depth: Any, sparse_depth: Any, *, valid: Any = None) -> NDArray[np.float32]:
        return fuse(
            matcher_depth,
            sparse_depth,
            method=self.method,
            radius=self.radius,
            falloff=self.falloff,
            valid=valid,
            max_rel_diff=self.max_rel_diff,
            keep_hints=self.keep_hints,
        )
